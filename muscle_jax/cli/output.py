"""Writing a command's results: the check of the output folder and the atomic move into it.

Outputs are written to a temporary sibling of the output folder and moved into it only once all
of them are complete, so an interrupted or failed run leaves the previous results or nothing.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from muscle_jax.cli.options import UsageError


def check_out(out: Path, names: Sequence[str], force: bool) -> None:
    """Refuse an output folder that is a file, or holds this command's results (unless forced)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    present = [name for name in names if (out / name).exists()]
    if present and not force:
        raise UsageError(
            f"--out {out}: already holds {', '.join(present)}; use --force to overwrite"
        )


def write_outputs(out: Path, writers: dict[str, Callable[[Path], Any]]) -> list[Path]:
    """Run each ``writer(path)`` into a temporary sibling folder of ``out``, then move the files
    into ``out``; on any failure nothing reaches ``out`` and the temporary folder is removed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        for name, write in writers.items():
            write(staging / name)
        out.mkdir(exist_ok=True)
        for name in writers:
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / name for name in writers]

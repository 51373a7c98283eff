"""Writing a command's results: the output folder held for the run, its checks, and the atomic
move of the results into it.

A command claims its output folder (:func:`claim_out`) before any work: the folder is locked
for the run (:func:`muscle_jax.files.output_lock`), so two runs into one folder cannot both pass
the check that it holds no earlier results; the check is made again under the lock just before
the move. The results are written to a temporary sibling of the folder and moved into it only
once all of them are complete, so an interrupted or failed run leaves the previous results or
nothing. No command writes over one of its own inputs (:func:`muscle_jax.files.check_inputs_kept`).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

from muscle_jax.cli.options import UsageError
from muscle_jax.datasets import Dataset
from muscle_jax.errors import SolverError
from muscle_jax.files import check_inputs_kept, output_lock
from muscle_jax.params import parameter_files
from muscle_jax.status import SolverStatus


class WriteError(Exception):
    """An output could not be written (the :class:`OSError` it came from is its cause); nothing
    reached the output folder. ``muscle-jax`` exits 1 for it, and only for it."""

    def __init__(self, error: OSError):
        where = f"{error.filename}: " if error.filename else ""
        super().__init__(f"cannot write output: {where}{error.strerror or error}")


@contextlib.contextmanager
def writing() -> Iterator[None]:
    """Turn an :class:`OSError` raised inside the block into :class:`WriteError`."""
    try:
        yield
    except OSError as exc:
        raise WriteError(exc) from exc


def check_out(out: Path, names: Sequence[str], force: bool) -> None:
    """Refuse an output folder that is a file, or holds this command's results (unless forced)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    present = [name for name in names if (out / name).exists()]
    if present and not force:
        raise UsageError(
            f"--out {out}: already holds {', '.join(present)}; use --force to overwrite"
        )


def require_solved(status: SolverStatus) -> None:
    """Refuse to write a result whose simulation did not solve its force balance: raise
    :class:`~muscle_jax.errors.SolverError` (exit status 2, one line naming the contraction, the
    time and the residual) unless ``status`` converged. Called before anything is written."""
    if not status.converged:
        raise SolverError(f"nothing written: {status.message()}")


def write_outputs(out: Path, writers: dict[str, Callable[[Path], Any]]) -> list[Path]:
    """Run each ``writer(path)`` into a temporary sibling folder of ``out``, then move the files
    into ``out``; on any failure nothing reaches ``out`` and the temporary folder is removed.
    An :class:`OSError` on the way is raised as :class:`WriteError`."""
    with writing():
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


def command_inputs(
    args: argparse.Namespace, dataset: Dataset | None = None
) -> list[tuple[str, Path]]:
    """The files a command reads, as ``(option, path)``: its ``--params`` file and the files of
    its ``base`` chain, and the manifest and trial files of its dataset."""
    inputs: list[tuple[str, Path]] = []
    if getattr(args, "params", None) is not None:
        inputs += [("--params", p) for p in parameter_files(args.params)]
    if dataset is not None:
        inputs += [("the dataset", p) for p in dataset.files]
    return inputs


class OutputFolder:
    """A command's output folder, held for the run (see the module's docstring)."""

    def __init__(
        self,
        out: Path,
        names: Sequence[str],
        *,
        force: bool,
        inputs: Iterable[tuple[str, Path]],
    ):
        self.out, self.names, self.force, self.inputs = out, tuple(names), force, list(inputs)

    def check(self) -> None:
        """The folder may take this run's results: no earlier ones unless forced, and no input
        among the files about to be written."""
        check_out(self.out, self.names, self.force)
        check_inputs_kept([self.out / n for n in self.names], self.inputs)

    def write(self, writers: dict[str, Callable[[Path], Any]]) -> list[Path]:
        """Check again, then :func:`write_outputs`."""
        self.check()
        return write_outputs(self.out, writers)


def claim_out(
    args: argparse.Namespace,
    out: Path,
    names: Sequence[str],
    inputs: Iterable[tuple[str, Path]] = (),
) -> OutputFolder:
    """Lock ``out`` for the rest of the command (released by :func:`muscle_jax.cli.main`) and
    check it; results are then written with :meth:`OutputFolder.write`. An ``out`` that is not a
    folder is refused before the lock file is made beside it.

    Earlier results in the command's default folder (``out/<command>-<model>``, no ``--out``
    given) are replaced, so that a command can simply be run again; a folder named by ``--out``
    keeps its results unless ``--force`` is given."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    with writing():
        args.resources.enter_context(output_lock(out))
    default = getattr(args, "out", None) is None
    folder = OutputFolder(out, names, force=args.force or default, inputs=inputs)
    folder.check()
    return folder

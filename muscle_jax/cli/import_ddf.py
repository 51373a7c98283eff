"""``muscle-jax import FILE.ddf [FILE.ddf ...]`` and ``muscle-jax import FOLDER_OF_DDF``: Aurora
Scientific ``.ddf`` recordings as a dataset folder, one trial per file
(:func:`muscle_jax.importers.ddf_dataset.ddf_dataset`); :mod:`muscle_jax.cli.import_` dispatches
here on a ``.ddf`` file or a folder."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from muscle_jax.activation import EXCITATION_S
from muscle_jax.cli.options import UsageError
from muscle_jax.cli.output import writing
from muscle_jax.datasets import MAX_EXCITATION_S, Dataset, write_dataset
from muscle_jax.files import check_inputs_kept, display_path, output_lock
from muscle_jax.importers.ddf_dataset import SUFFIX, ddf_dataset, ddf_files

#: Options of ``import`` that a wide export takes and a ``.ddf`` import does not (the file's own
#: channels, protocol and Stim channel say what they would).
_WIDE_ONLY = {
    "mapping": "--mapping",
    "length_smoothing": "--length-smoothing",
    "stim_on": "--stim-on",
    "stim_off": "--stim-off",
}


def is_ddf_source(path: Path) -> bool:
    """Whether ``import`` reads ``path`` as ``.ddf`` recordings: a ``.ddf`` file (any letter
    case) or a folder."""
    return path.is_dir() or path.suffix.lower() == SUFFIX


def summary(dataset: Dataset, out: Path) -> dict[str, Any]:
    """The JSON summary ``import FILE.ddf --json`` prints."""
    return {
        "out": str(out),
        "muscle": dataset.muscle,
        "trials": [
            {
                "id": t.id,
                "file": t.info["source_file"],
                "kind": t.info["kind"],
                "samples": len(t.protocol.time),
                "sample_dt_s": t.protocol.sample_dt,
                "pulses": t.info["pulses"],
                "excitation_s": t.info["excitation_s"],
                "length_offset_mm": t.info["length_offset_mm"],
                "length_offset_source": t.info["length_offset_source"],
            }
            for t in dataset.trials
        ],
    }


def run(args: argparse.Namespace) -> int:
    given = [flag for key, flag in _WIDE_ONLY.items() if getattr(args, key) is not None]
    given += ["--trial"] if args.trial else []
    if given:
        raise UsageError(
            f"{', '.join(given)}: not for a .ddf import (its channels, protocol and Stim channel "
            "give the trial); see docs/ddf.md"
        )
    excitation_ms = EXCITATION_S * 1000.0 if args.excitation_ms is None else args.excitation_ms
    if not (math.isfinite(excitation_ms) and 0 < excitation_ms <= MAX_EXCITATION_S * 1000.0):
        raise UsageError(
            f"--excitation-ms: the excitation time of a pulse must be a number of ms in "
            f"(0, {MAX_EXCITATION_S * 1000.0:g}], got {excitation_ms:g}"
        )
    out = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    with writing():
        args.resources.enter_context(output_lock(out))
    sources = [args.file, *args.more]
    files = [f for source in sources for f in ddf_files(source)]
    check_inputs_kept([], [("a .ddf file", f) for f in files], replaced=out)
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise UsageError(f"--out {out}: exists and is not empty; use --force to replace it")
    dataset = ddf_dataset(
        files,
        gear_ratio=1.0 if args.gear_ratio is None else args.gear_ratio,
        muscle=args.muscle,
        length_offset_mm=args.length_offset,
        provenance=args.provenance,
        temperature_C=args.temperature,
        excitation_s=excitation_ms / 1000.0,
    )
    with writing():
        write_dataset(dataset, out, overwrite=args.force)
    if args.json:
        print(json.dumps(summary(dataset, out)))
        return 0
    named = ", ".join(display_path(source) for source in sources)
    print(f"imported {named}: {len(dataset.trials)} trial(s) of {dataset.muscle}")
    for t in dataset.trials:
        print(
            f"  {t.id:>12}  {t.info['kind']:<8}  {len(t.protocol.time)} samples at "
            f"{t.protocol.sample_dt:g} s, {t.info['pulses']} stimulation pulse(s), l_m = "
            f"{t.info['length_offset_mm']:g} mm ({t.info['length_offset_source']}) + position"
        )
    print(f"wrote {out} (manifest.json, {len(dataset.trials)} trial CSV(s))")
    return 0

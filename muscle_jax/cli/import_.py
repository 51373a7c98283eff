"""``muscle-jax import``: a wide lab export (one time column, then force/length columns per trial)
as a dataset folder (manifest.json, one CSV per trial, overview.png;
:mod:`muscle_jax.importers.wide`), or ``.ddf`` recordings, a file or a folder of them
(:mod:`muscle_jax.cli.import_ddf`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from muscle_jax.activation import EXCITATION_S
from muscle_jax.cli import import_ddf
from muscle_jax.cli.options import PROG, UsageError, path_arg
from muscle_jax.cli.output import writing
from muscle_jax.datasets import Dataset
from muscle_jax.files import check_inputs_kept, output_lock
from muscle_jax.importers.mapping import (
    mapping_document,
    parse_mapping,
    read_mapping_document,
    trial_option,
)
from muscle_jax.importers.report import ImportReport
from muscle_jax.importers.wide import import_wide
from muscle_jax.importers.write import write_import


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "import",
        allow_abbrev=False,
        help="import a wide lab export (time, then force/length per trial) as a dataset",
        description="Import a wide lab export (one time column, then a force and a length column "
        "per trial) as a dataset folder: manifest.json, one CSV per trial, overview.png. What each "
        "trial is comes from a mapping file (docs/importing.md) or the options below, which "
        "override it. Warnings and notes go to stderr.",
    )
    parser.add_argument(
        "file",
        type=path_arg,
        metavar="FILE",
        help="the export (CSV), or a .ddf file or a folder of them (docs/ddf.md)",
    )
    parser.add_argument(
        "--gear-ratio",
        type=float,
        metavar="R",
        help=".ddf only: the lever's arm ratio, force x R, position / R (default 1)",
    )
    parser.add_argument(
        "--excitation-ms",
        type=float,
        metavar="MS",
        help=".ddf only: how long each recorded stimulation pulse excites the model, T_e "
        f"(ms; default {EXCITATION_S * 1000:g}; docs/model.md item 10)",
    )
    parser.add_argument("--mapping", type=path_arg, metavar="MAP.json", help="mapping file")
    parser.add_argument("--muscle", metavar="NAME", help="what muscle")
    parser.add_argument("--temperature", type=float, metavar="C", help="temperature (degrees C)")
    parser.add_argument("--provenance", metavar="TEXT", help="where the data come from")
    parser.add_argument(
        "--length-offset", type=float, metavar="MM", help="MTC length at the file's 0 mm (mm)"
    )
    parser.add_argument(
        "--length-smoothing",
        type=float,
        metavar="S",
        help="centred moving average of the length columns over S seconds (sensor noise)",
    )
    parser.add_argument(
        "--trial",
        action="append",
        default=[],
        metavar="LABEL:ID[:ROLE[:KEY=VALUE,...]]",
        help="one trial, e.g. 43:hl43:isometric or 51:hl51:isometric:length_mm=0 (repeat; "
        "replaces the mapping's trial of that label)",
    )
    parser.add_argument(
        "--stim-on", type=float, metavar="S", help="stimulation onset (s; default: inferred)"
    )
    parser.add_argument(
        "--stim-off", type=float, metavar="S", help="stimulation end (s; default: inferred)"
    )
    parser.add_argument("--out", type=path_arg, required=True, metavar="DIR", help="dataset folder")
    parser.add_argument("--force", action="store_true", help="replace an existing output folder")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def import_summary(report: ImportReport, dataset: Dataset, out: Path) -> dict[str, Any]:
    """The JSON summary ``muscle-jax import --json`` prints."""
    return {
        "file": str(report.source),
        "out": str(out),
        "muscle": dataset.muscle,
        "stimulation_source": report.stimulation_source,
        "trials": [
            {
                "id": t.id,
                "role": t.info.get("role"),
                "samples": len(t.protocol.time),
                "sample_dt_s": t.protocol.sample_dt,
                "stim_on_s": t.info.get("stim_on_s"),
                "stim_off_s": t.info.get("stim_off_s"),
            }
            for t in dataset.trials
        ],
        "messages": [{"level": m.level, "text": m.text, "trial": m.trial} for m in report.messages],
    }


def run(args: argparse.Namespace) -> int:
    if import_ddf.is_ddf_source(args.file):
        return import_ddf.run(args)
    if args.gear_ratio is not None:
        raise UsageError("--gear-ratio: only for a .ddf file or a folder of them")
    if args.excitation_ms is not None:
        raise UsageError("--excitation-ms: only for a .ddf file or a folder of them")
    out = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    with writing():
        args.resources.enter_context(output_lock(out))
    inputs = [("the export", args.file)]
    if args.mapping is not None:
        inputs.append(("--mapping", args.mapping))
    check_inputs_kept([], inputs, replaced=out)
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise UsageError(f"--out {out}: exists and is not empty; use --force to replace it")
    base = read_mapping_document(args.mapping) if args.mapping is not None else None
    where = str(args.mapping) if args.mapping is not None else "the command line"
    given = (
        args.muscle,
        args.temperature,
        args.provenance,
        args.length_offset,
        args.length_smoothing,
    )
    if args.mapping is not None and (
        args.trial or any(v is not None for v in (*given, args.stim_on, args.stim_off))
    ):
        where += " with the command line's options"
    doc = mapping_document(
        base,
        muscle=args.muscle,
        temperature_C=args.temperature,
        provenance=args.provenance,
        length_offset_mm=args.length_offset,
        length_smoothing_s=args.length_smoothing,
        trials=[trial_option(text) for text in args.trial],
        stim_on_s=args.stim_on,
        stim_off_s=args.stim_off,
        where=str(args.mapping),
    )
    dataset, report = import_wide(args.file, parse_mapping(doc, where))
    for line in report.lines():
        text = f"{PROG}: {line}"
        print(text.encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)
    with writing():
        write_import(dataset, report, out, overwrite=args.force)
    if args.json:
        print(json.dumps(import_summary(report, dataset, out)))
        return 0
    lengths = sorted({len(t.protocol.time) for t in dataset.trials})
    dt = dataset.trials[0].protocol.sample_dt
    print(
        f"imported {args.file}: {len(dataset.trials)} trials of "
        + "/".join(str(n) for n in lengths)
        + f" samples at {dt:g} s"
    )
    for t in dataset.trials:
        stim = (
            f"stimulation {t.info['stim_on_s']:g}-{t.info['stim_off_s']:g} s"
            if t.info.get("stimulated")
            else "no stimulation"
        )
        print(
            f"  {t.id:>8}  {t.info.get('role')!s:<10}  l_m {t.protocol.l_m[0]:7.2f} to "
            f"{t.protocol.l_m[-1]:7.2f} mm  {stim}"
        )
    print(f"stimulation {report.stimulation_source}")
    print(f"{len(report.messages)} message(s), {len(report.warnings)} warning(s), on stderr")
    print(f"wrote {out} (manifest.json, {len(dataset.trials)} trial CSVs, overview.png)")
    return 0

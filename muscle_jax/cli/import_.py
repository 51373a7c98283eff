"""``muscle-jax import``: lab recordings as a dataset folder (manifest.json, one CSV per trial,
overview.png): a wide export (one time column, then force/length columns per trial;
:mod:`muscle_jax.importers.wide`), long-format files (a trial per file;
:mod:`muscle_jax.importers.long_csv`), digitised curves (:mod:`muscle_jax.importers.digitised`),
or ``.ddf`` recordings, a file or a folder of them (:mod:`muscle_jax.cli.import_ddf`). The format
is ``--format``'s, or told from the paths (:func:`source_format`).
"""

from __future__ import annotations

import argparse
import csv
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
from muscle_jax.importers.ddf_dataset import SUFFIX as DDF_SUFFIX
from muscle_jax.importers.digitised import import_digitised
from muscle_jax.importers.long_csv import LONG_FORCE, import_long
from muscle_jax.importers.long_csv import SUFFIX as CSV_SUFFIX
from muscle_jax.importers.mapping import (
    END,
    mapping_document,
    parse_mapping,
    read_mapping_document,
    trial_option,
)
from muscle_jax.importers.report import ImportReport
from muscle_jax.importers.wide import import_wide
from muscle_jax.importers.wide_csv import FORCE_NAME, HEADER_UNIT, LENGTH_NAME, TIME_UNITS
from muscle_jax.importers.write import write_import

#: The formats ``--format`` names.
FORMATS = ("wide", "long", "digitised", "ddf")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "import",
        allow_abbrev=False,
        help="import lab recordings (wide or long CSV, digitised curves, .ddf) as a dataset",
        description="Import lab recordings as a dataset folder: manifest.json, one CSV per trial, "
        "overview.png. A wide export (one time column, then a force and a length column per "
        "trial), long-format files (a trial per CSV file), digitised curves (--format digitised), "
        "or .ddf recordings; the format is told from the paths unless --format gives it "
        "(docs/importing.md). What each trial is comes from a mapping file or the options below, "
        "which override it. Warnings and notes go to stderr.",
    )
    parser.add_argument(
        "file",
        type=path_arg,
        metavar="PATH",
        help="the export (CSV), a long-format or digitised CSV or a folder of them, or a .ddf "
        "file or a folder of them (docs/ddf.md)",
    )
    parser.add_argument(
        "more",
        nargs="*",
        type=path_arg,
        metavar="PATH",
        help="more long-format or digitised files (or folders of them)",
    )
    parser.add_argument(
        "--format",
        choices=FORMATS,
        help="the paths' format (default: .ddf for .ddf files or a folder of them, long for "
        "several files or a folder of CSV files, long or wide for one CSV by its header; "
        "digitised only when given; docs/importing.md)",
    )
    parser.add_argument(
        "--resample",
        type=float,
        metavar="DT",
        help="long and digitised only: resample each trial onto a uniform grid of step DT "
        "seconds by linear interpolation (time that is not uniform is refused without it)",
    )
    parser.add_argument(
        "--time-unit",
        choices=sorted(TIME_UNITS),
        help="digitised only: the unit of a bare 'x' column (default s)",
    )
    parser.add_argument(
        "--remove-spikes",
        action="store_true",
        help="replace single-sample force spikes by their neighbours' mean (they are reported "
        "either way)",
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
        "--stim-off",
        type=_off_s,
        metavar="S",
        help="stimulation end (s, or 'end': to the end of the recording; default: inferred)",
    )
    parser.add_argument("--out", type=path_arg, required=True, metavar="DIR", help="dataset folder")
    parser.add_argument("--force", action="store_true", help="replace an existing output folder")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _off_s(text: str) -> float | str:
    """``--stim-off``: seconds, or ``end``."""
    if text.strip() == END:
        return END
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds or 'end'") from None


#: The most of a file's first line read to tell its format (bytes).
_SNIFF_BYTES = 65536


def _header_cells(path: Path) -> list[str] | None:
    """The cells of a regular CSV file's first line; ``None`` for anything else (a FIFO or a
    device must not be opened here: the reader refuses it with its message)."""
    if not path.is_file():
        return None
    try:
        with path.open(newline="", encoding="utf-8-sig", errors="replace") as fh:
            return next(csv.reader([fh.readline(_SNIFF_BYTES)]), [])
    except OSError:
        return None


def source_format(paths: list[Path], given: str | None) -> str:
    """The format ``import`` reads ``paths`` in: ``given``, or ``"ddf"`` for a ``.ddf`` file or a
    folder holding one or several ``.ddf`` files, ``"long"`` for other sets of paths or a folder
    of CSV files (and no ``.ddf``),
    and for one CSV file ``"long"`` where its header names an unlabelled force column
    (``Force (N)``),
    ``"wide"`` where it names a trial's force or length column (``F43 (N)``), else ``"long"``.
    Digitised curves are read only with ``--format digitised``. A folder holding neither
    ``.ddf`` nor ``.csv`` files is ``"ddf"``, whose reader refuses it."""
    if given is not None:
        return given
    first = paths[0]
    if len(paths) == 1 and first.is_dir():
        names = [p.suffix.lower() for p in first.iterdir()]
        return "long" if CSV_SUFFIX in names and DDF_SUFFIX not in names else "ddf"
    if len(paths) == 1 and first.suffix.lower() == DDF_SUFFIX:
        return "ddf"
    if len(paths) > 1:
        ddf = [not p.is_dir() and p.suffix.lower() == DDF_SUFFIX for p in paths]
        return "ddf" if all(ddf) else "long"
    cells = _header_cells(first)
    if cells is None:
        return "wide"
    names = [m["name"].strip() for c in cells if (m := HEADER_UNIT.match(c.strip()))]
    if any(LONG_FORCE.match(name) for name in names):
        return "long"
    # Else wide where a column is a trial's force or length (F43 (N)); a header that is neither
    # (or none) is refused by the long reader, which needs no mapping to say so.
    return "wide" if any(FORCE_NAME.match(n) or LENGTH_NAME.match(n) for n in names) else "long"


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
    paths = [args.file, *args.more]
    kind = source_format(paths, args.format)
    per_trial = {"--resample": args.resample, "--time-unit": args.time_unit}
    if kind == "ddf":
        extra = [flag for flag, v in per_trial.items() if v is not None]
        extra += ["--remove-spikes"] if args.remove_spikes else []
        if extra:
            raise UsageError(f"{', '.join(extra)}: not for a .ddf import; see docs/ddf.md")
        return import_ddf.run(args)
    if any(p.suffix.lower() == DDF_SUFFIX for p in paths):
        raise UsageError(
            "PATH: .ddf recordings and CSV files in one import; import them as two datasets"
        )
    if args.gear_ratio is not None:
        raise UsageError("--gear-ratio: only for a .ddf file or a folder of them")
    if args.excitation_ms is not None:
        raise UsageError("--excitation-ms: only for a .ddf file or a folder of them")
    if kind == "wide" and (args.more or args.resample is not None):
        raise UsageError(
            ("--resample" if args.resample is not None else "more than one PATH")
            + ": not for a wide export (one file, uniformly sampled); see docs/importing.md"
        )
    if kind != "digitised" and args.time_unit is not None:
        raise UsageError("--time-unit: only for digitised curves (--format digitised)")
    out = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    with writing():
        args.resources.enter_context(output_lock(out))
    what = {"wide": "the export", "long": "a long-format file", "digitised": "a digitised file"}
    inputs: list[tuple[str, Path]] = [(what[kind], p) for p in paths]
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
    if args.mapping is None:
        _require_options(args, kind)
    mapping = parse_mapping(doc, where, require_trials=kind == "wide")
    if kind == "wide":
        dataset, report = import_wide(args.file, mapping, remove_spikes=args.remove_spikes)
    elif kind == "long":
        dataset, report = import_long(
            paths, mapping, resample_dt=args.resample, remove_spikes=args.remove_spikes
        )
    else:
        dataset, report = import_digitised(
            paths,
            mapping,
            resample_dt=args.resample,
            time_unit=args.time_unit or "s",
            remove_spikes=args.remove_spikes,
        )
    for line in report.lines():
        text = f"{PROG}: {line}"
        print(text.encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)
    with writing():
        write_import(dataset, report, out, overwrite=args.force)
    if args.json:
        print(json.dumps(import_summary(report, dataset, out)))
        return 0
    lengths = sorted({len(t.protocol.time) for t in dataset.trials})
    steps = sorted({round(t.protocol.sample_dt, 12) for t in dataset.trials})
    print(
        f"imported {' '.join(str(p) for p in paths)}{'' if kind == 'wide' else f' ({kind})'}: "
        f"{len(dataset.trials)} trials of "
        + "/".join(str(n) for n in lengths)
        + " samples at "
        + "/".join(f"{dt:g}" for dt in steps)
        + " s"
    )
    for t in dataset.trials:
        if "stim_on_s" in t.info:
            stim = f"stimulation {t.info['stim_on_s']:g}-{t.info['stim_off_s']:g} s"
        elif t.info.get("stimulated"):
            stim = "stimulation from its file's column"
        else:
            stim = "no stimulation"
        print(
            f"  {t.id:>8}  {t.info.get('role')!s:<10}  l_m {t.protocol.l_m[0]:7.2f} to "
            f"{t.protocol.l_m[-1]:7.2f} mm  {stim}"
        )
    print(f"stimulation {report.stimulation_source}")
    print(f"{len(report.messages)} message(s), {len(report.warnings)} warning(s), on stderr")
    print(f"wrote {out} (manifest.json, {len(dataset.trials)} trial CSVs, overview.png)")
    return 0


#: What a mapping file's keys are as options, for an import without ``--mapping``.
_KEY_OPTIONS = (
    ("muscle", "--muscle NAME"),
    ("provenance", "--provenance TEXT"),
    ("length_offset", "--length-offset MM"),
)


def _require_options(args, kind: str) -> None:
    """Name the options an import without ``--mapping`` lacks, as options (not mapping keys)."""
    missing = [option for attr, option in _KEY_OPTIONS if getattr(args, attr) is None]
    if kind == "wide" and not args.trial:
        missing.append("--trial LABEL:ID (one per trial)")
    if missing:
        raise UsageError(
            f"{', '.join(missing)}: required without --mapping MAP.json (docs/importing.md)"
        )

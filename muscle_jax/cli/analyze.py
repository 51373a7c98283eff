"""``muscle-jax analyze DIR``: each trial of a dataset analysed by its kind
(:func:`muscle_jax.analysis.trials.analyze_trial`): a work loop's cycles (1-based index in the
whole recording, net work, net power), a twitch's or tetanus's timing; a CSV and a JSON table and
the plots (each work loop in the force-length plane, each timed force trace with its marks)
written to the output folder (default ``out/analyze-<dataset folder's name>``).

The default convention is ``workloopr``: the issue's acceptance is agreement with workloopR's
``analyze_workloop`` to 1 %, which the closed-loop convention misses by 1.3-1.4 % in work and up
to 8.6 % in net power on ``workloop.ddf`` (``docs/analysis.md``)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import re
from pathlib import Path
from typing import Any

from muscle_jax.analysis.recording import RecordingAnalysis
from muscle_jax.analysis.trials import analyze_trial
from muscle_jax.analysis.workloop import CONVENTIONS, CYCLE_DEFINITIONS
from muscle_jax.cli.options import UsageError, finite_tree, path_arg
from muscle_jax.cli.output import claim_out, command_inputs
from muscle_jax.datasets import Trial, load_dataset
from muscle_jax.errors import AnalysisError
from muscle_jax.files import display_path

#: The CSV and JSON tables ``analyze`` writes.
TABLE_CSV, TABLE_JSON = "analysis.csv", "analysis.json"
#: The columns of the CSV table: a cycle's row fills ``cycle`` to ``net_power_W``, a timing
#: point's row ``point`` to ``force_N``.
CSV_COLUMNS = ("trial", "kind", "cycle", "work_J", "net_power_W", "point", "time_s", "force_N")
DEFAULT_CONVENTION = "workloopr"

_RANGE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "analyze",
        allow_abbrev=False,
        help="work-loop cycles and twitch/tetanus timing of a dataset's trials",
        description="Analyse each trial of a dataset by its kind (docs/analysis.md): a work "
        "loop's cycles (net work and net power), a twitch's or tetanus's timing. Writes "
        f"{TABLE_CSV}, {TABLE_JSON} and plots to the output folder.",
    )
    parser.add_argument("dataset", type=path_arg, metavar="DIR", help="dataset folder")
    parser.add_argument(
        "--cycles",
        metavar="K-M|K,L,...",
        help="work-loop cycles, 1-based in the whole recording, e.g. 4-6 (default: all)",
    )
    parser.add_argument(
        "--cycle-def",
        choices=CYCLE_DEFINITIONS,
        default="lo",
        help="cycle definition: L0 to L0, peak to peak, trough to trough (default %(default)s)",
    )
    parser.add_argument(
        "--convention",
        choices=CONVENTIONS,
        default=DEFAULT_CONVENTION,
        help="which samples a cycle has: 'workloopr' reproduces workloopR's analyze_workloop, "
        "'closed' is the closed loop's area and work x frequency (default %(default)s)",
    )
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (default: out/analyze-<dataset>)"
    )
    parser.add_argument(
        "--force", action="store_true", help="overwrite result files already in the output folder"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout instead of a summary"
    )


def parse_cycles(text: str | None) -> list[int] | None:
    """``"4-6"`` as ``[4, 5, 6]``, ``"4,6"`` as ``[4, 6]``, ``None`` as ``None`` (all)."""
    if text is None:
        return None
    match = _RANGE.match(text)
    if match:
        first, last = int(match[1]), int(match[2])
        if last < first:
            raise UsageError(f"--cycles {text}: the range ends before it starts")
        return list(range(first, last + 1))
    items = [item.strip() for item in text.split(",")]
    if not all(item.isdigit() for item in items):
        raise UsageError(
            f"--cycles {text!r}: expected 1-based cycle numbers as a range or a list, e.g. 4-6 "
            "or 4,5,6"
        )
    return [int(item) for item in items]


def trial_result(trial: Trial, analysis: RecordingAnalysis) -> dict[str, Any]:
    """A trial's entry of the JSON contract: ``id``, ``kind``, ``cycles`` (empty but for a work
    loop), ``timing`` (``None`` but for a twitch or tetanus)."""
    loop, timing = analysis.workloop, analysis.timing
    return {
        "id": trial.id,
        "kind": analysis.kind,
        "cycles": [
            {"index": c.index, "work_J": c.work_J, "net_power_W": c.net_power_W}
            for c in (loop.cycles if loop is not None else ())
        ],
        "timing": timing.as_dict() if timing is not None else None,
    }


def _csv_text(results: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for r in results:
        for c in r["cycles"]:
            writer.writerow(
                [r["id"], r["kind"], c["index"], repr(c["work_J"]), repr(c["net_power_W"])]
                + [""] * 3
            )
        timing = r["timing"] or {}
        for key, value in timing.items():
            if key.startswith("time_"):
                point = key.removeprefix("time_").removesuffix("_s")
                force = timing[f"force_{point}_N"]
                writer.writerow([r["id"], r["kind"], "", "", "", point, repr(value), repr(force)])
    return buffer.getvalue()


def run(args: argparse.Namespace) -> int:
    cycles = parse_cycles(args.cycles)
    dataset = load_dataset(args.dataset)
    name = args.dataset.resolve().name or "dataset"
    out = args.out if args.out is not None else Path("out") / f"analyze-{name}"
    analyses = []
    for trial in dataset.trials:
        try:
            analyses.append(
                analyze_trial(
                    trial,
                    cycles=cycles if trial.info.get("kind") == "workloop" else None,
                    definition=args.cycle_def,
                    convention=args.convention,
                )
            )
        except AnalysisError as error:
            raise AnalysisError(f"{display_path(args.dataset)}: {error}") from None
    plots: dict[str, Any] = {}
    for trial, analysis in zip(dataset.trials, analyses, strict=True):
        if analysis.workloop is not None:
            plots[f"workloop-{trial.id}.png"] = (trial, analysis)
        elif analysis.timing is not None:
            plots[f"timing-{trial.id}.png"] = (trial, analysis)
    folder = claim_out(args, out, [TABLE_CSV, TABLE_JSON, *plots], command_inputs(args, dataset))
    results = [
        finite_tree(trial_result(t, a)) for t, a in zip(dataset.trials, analyses, strict=True)
    ]
    document = {"trials": results}
    table = {
        "dataset": display_path(args.dataset),
        "cycle_def": args.cycle_def,
        "convention": args.convention,
        "cycles": cycles,
        **document,
    }
    writers: dict[str, Any] = {
        TABLE_CSV: lambda path: path.write_text(_csv_text(results), encoding="utf-8"),
        TABLE_JSON: lambda path: path.write_text(json.dumps(table, indent=2) + "\n", "utf-8"),
    }
    for file_name, (trial, analysis) in plots.items():
        writers[file_name] = _plot_writer(trial, analysis, args.convention)
    written = folder.write(writers)
    if args.json:
        print(json.dumps(document))
        return 0
    for r in results:
        print(f"{r['id']} ({r['kind']})")
        for c in r["cycles"]:
            print(
                f"  cycle {c['index']}: work {c['work_J']:.9g} J, net power "
                f"{c['net_power_W']:.9g} W"
            )
        for key, value in (r["timing"] or {}).items():
            print(f"  {key} {value:.7g}")
        if not r["cycles"] and r["timing"] is None:
            print("  not analysed: neither a work loop nor a twitch or tetanus")
    print(
        f"cycles {args.cycle_def!r}, convention {args.convention!r}; wrote {len(written)} "
        f"files to {out}"
    )
    return 0


def _plot_writer(trial: Trial, analysis: RecordingAnalysis, convention: str):
    """Write the trial's plot: its work loop (force against length) or its timed force trace."""
    from muscle_jax.analysis.plots import plot_timing, plot_workloop

    def write(path: Path) -> None:
        if analysis.workloop is not None:
            fig = plot_workloop(analysis.workloop, title=f"{trial.id}: {convention} convention")
        else:
            assert analysis.timing is not None
            fig = plot_timing(
                trial.protocol.time, trial.force, analysis.timing, title=f"{trial.id}: timing"
            )
        fig.savefig(path, format="png", dpi=100)

    return write

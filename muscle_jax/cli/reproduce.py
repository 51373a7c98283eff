"""``muscle-jax reproduce``: the paper's Figs 2-5, its seven findings and its Sect. 4.1 errors
(report.md and the figures beside it; :mod:`muscle_jax.paper`)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from muscle_jax.budget import reproduce_budget
from muscle_jax.cli.options import (
    PROG,
    REFERENCE_DATA,
    UsageError,
    check_request,
    finite_tree,
    path_arg,
    shown,
)
from muscle_jax.cli.output import claim_out
from muscle_jax.datasets import load_dataset
from muscle_jax.files import atomic_open
from muscle_jax.paper.build import build_report
from muscle_jax.paper.figures import FIGURES
from muscle_jax.paper.tables import error_table_text
from muscle_jax.plotting import save_figure
from muscle_jax.simulate import DEFAULT_DT

#: The files the command writes into its output folder.
RESULT_FILES = ("report.md", *FIGURES)


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "reproduce",
        allow_abbrev=False,
        help="the paper's Figs 2-5, its seven findings and its Sect. 4.1 errors: report.md",
        description="Regenerate Ettema & Meijer's Figs 2-5 from the models (default parameter "
        "sets) and a dataset, check the paper's seven findings on them, and score each model "
        "against the dataset's isokinetic trials with the CE at optimum length during the ramp "
        "and in the after-period "
        "(report.md and the figures' PNGs beside it).",
    )
    parser.add_argument(
        "--out", type=path_arg, required=True, metavar="DIR", help="output folder (must not exist)"
    )
    parser.add_argument("--force", action="store_true", help="write into an existing --out")
    parser.add_argument(
        "--dt",
        type=float,
        default=DEFAULT_DT,
        metavar="S",
        help="integration step (s; must divide the 1 ms sample interval; default %(default)s)",
    )
    parser.add_argument(
        "--data",
        type=path_arg,
        metavar="DIR",
        help="dataset folder to compare with (default: the built-in synthetic rat GM set)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print the error table and findings as JSON"
    )


def run(args: argparse.Namespace) -> int:
    out = args.out
    if out.exists() and not args.force:
        raise UsageError(f"--out {out}: already exists; use --force to write into it")
    dataset = load_dataset(args.data if args.data is not None else REFERENCE_DATA)
    check_request(args, reproduce_budget(dataset, dt=args.dt))
    target = claim_out(args, out, RESULT_FILES, [("the dataset", p) for p in dataset.files])
    data = "data/rat_gm" if args.data is None else shown(args.data)
    command = f"{PROG} reproduce --out DIR"
    if args.data is not None:
        command += f" --data {data}"
    if args.dt != DEFAULT_DT:
        command += f" --dt {args.dt:g}"
    report = build_report(
        dataset, data=data, command=command, dt=args.dt, progress=sys.stderr.isatty()
    )

    def write_markdown(path: Path) -> None:
        with atomic_open(path, binary=True) as fh:
            fh.write(report.markdown.encode("utf-8"))

    def write_figure(name: str) -> Callable[[Path], Any]:
        return lambda path: save_figure(report.figures[name], path)

    writers = {"report.md": write_markdown} | {name: write_figure(name) for name in FIGURES}
    files = target.write(writers)
    if args.json:
        print(json.dumps(finite_tree(report.document() | {"files": [str(f) for f in files]})))
    else:
        trials = report.table[0].trials
        print(f"|F_model - F_data| over the {trials} isokinetic trials of {data}, dt {args.dt:g} s")
        print(error_table_text(report.table))
        print(report.note)
        held = sum(f.holds for f in report.findings)
        print(f"findings: {held} of {len(report.findings)} hold")
        for f in report.findings:
            print(f"  {f.number}. {'holds' if f.holds else 'NOT REPRODUCED'}: {f.claim}")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0

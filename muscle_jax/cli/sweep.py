"""``muscle-jax sweep``: isokinetic ramps at several velocities and their isometric references,
as in the paper's Fig. 3, or work loops over their phase, frequency or pulse count
(:mod:`muscle_jax.cli.pulse`); sweep.csv, sweep.png."""

from __future__ import annotations

import argparse
import json

from muscle_jax.budget import ramps_budget
from muscle_jax.cli.options import (
    add_cores,
    add_ramp_options,
    check_request,
    mesh,
    parse_velocities,
    ramp,
    row_json,
    setup,
)
from muscle_jax.cli.output import claim_out, command_inputs, require_solved
from muscle_jax.cli.pulse import (
    SWEEP_PROTOCOLS,
    add_pulse_options,
    check_options,
    sweep_workloops,
)
from muscle_jax.io import write_sweep_csv
from muscle_jax.plotting import plot_sweep, save_figure
from muscle_jax.sweep import isokinetic_sweep

#: Ramp velocities of the paper's Fig. 3 (mm/s), the default of ``muscle-jax sweep``.
FIG3_VELOCITIES = (-60.0, -45.0, -27.0, -15.0, -8.0, 4.0, 8.0)
#: The files the command writes into its output folder.
RESULT_FILES = ("sweep.csv", "sweep.png")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "sweep",
        allow_abbrev=False,
        help="isokinetic ramps at several velocities, or work loops: sweep.csv and sweep.png",
        description="Simulate isokinetic ramps at several velocities and their isometric "
        "references; write the forces as in the paper's Fig. 3 (sweep.csv, sweep.png). With "
        "--protocol workloop, work loops over --over phase|frequency|pulses=V1,V2,... "
        "(docs/protocols.md).",
    )
    parser.add_argument(
        "--velocities",
        default=",".join(f"{v:g}" for v in FIG3_VELOCITIES),
        metavar="V1,V2,...",
        help="comma-separated MTC ramp velocities (mm/s; default %(default)s, the paper's Fig. 3)",
    )
    add_ramp_options(parser, "sweep")
    add_cores(parser)
    add_pulse_options(parser, SWEEP_PROTOCOLS)


def run(args: argparse.Namespace) -> int:
    params, params_name, out = setup(args, "sweep")
    if args.protocol == "workloop":
        return sweep_workloops(args, params, params_name, out, RESULT_FILES)
    check_options(args)
    ramps = [ramp(v, args) for v in parse_velocities(args.velocities)]
    check_request(args, ramps_budget(ramps, dt=args.dt, what=f"sweep of {len(ramps):,} ramps"))
    target = claim_out(args, out, RESULT_FILES, command_inputs(args))
    result = isokinetic_sweep(
        args.model,
        params,
        ramps,
        dt=args.dt,
        mesh=mesh(args, 2 * len(ramps)),
        scheme=args.scheme,
    )
    require_solved(result.status)
    rows = result.rows
    csv_name, png_name = RESULT_FILES
    files = target.write(
        {
            csv_name: lambda path: write_sweep_csv(rows, path),
            png_name: lambda path: save_figure(plot_sweep(rows, model=args.model), path),
        },
    )
    if args.json:
        doc = {
            "model": args.model,
            "params": str(params_name),
            "dt_s": args.dt,
            "rows": [row_json(r) for r in rows],
            "files": [str(f) for f in files],
        }
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
        header = (
            "velocity (mm/s)",
            "amplitude (mm)",
            "F mid-ramp (N)",
            "F after (N)",
            "F isometric (N)",
        )
        print("  ".join(f"{h:>15}" for h in header))
        for r in rows:
            print("  ".join(f"{float(v):15.4f}" for v in r))
        print("wrote " + ", ".join(str(f) for f in files))
    return 0

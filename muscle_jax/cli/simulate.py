"""``muscle-jax simulate``: one isokinetic ramp and its isometric reference, or one work loop,
twitch or tetanus (:mod:`muscle_jax.cli.pulse`); trace.csv, trace.png."""

from __future__ import annotations

import argparse
import json

import jax

from muscle_jax.budget import ramps_budget
from muscle_jax.cli.options import (
    add_ramp_options,
    check_request,
    ramp,
    row_json,
    setup,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, require_solved
from muscle_jax.cli.pulse import (
    SIMULATE_PROTOCOLS,
    add_pulse_options,
    check_options,
    simulate_pulses,
)
from muscle_jax.io import write_trace_csv
from muscle_jax.plotting import plot_trace, save_figure
from muscle_jax.sweep import isokinetic_sweep

#: The files the command writes into its output folder.
RESULT_FILES = ("trace.csv", "trace.png")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "simulate",
        allow_abbrev=False,
        help="one isokinetic ramp, work loop, twitch or tetanus: trace.csv and trace.png",
        description="Simulate one isokinetic ramp and its isometric reference (write the ramp's "
        "trace), or one work loop, twitch or tetanus (--protocol; docs/protocols.md): "
        "trace.csv, trace.png.",
    )
    parser.add_argument(
        "--velocity",
        type=float,
        default=-27.0,
        metavar="MM_S",
        help="MTC ramp velocity (mm/s, shortening negative; default %(default)s)",
    )
    add_ramp_options(parser, "simulate")
    add_pulse_options(parser, SIMULATE_PROTOCOLS)


def run(args: argparse.Namespace) -> int:
    params, params_name, out = setup(args, "simulate")
    if args.protocol != "ramp":
        return simulate_pulses(args, params, params_name, out, RESULT_FILES)
    check_options(args)
    the_ramp = ramp(args.velocity, args)
    check_request(args, ramps_budget([the_ramp], dt=args.dt, what="simulate"))
    target = claim_out(args, out, RESULT_FILES, command_inputs(args))
    result = isokinetic_sweep(args.model, params, [the_ramp], dt=args.dt, scheme=args.scheme)
    require_solved(result.status)
    trace = jax.tree_util.tree_map(lambda a: a[0], result.traces)
    (row,) = result.rows
    title = (
        f"{args.model.upper()} model ({shown(params_name)}): {row.velocity_mm_s:+g} mm/s ramp over "
        f"{row.amplitude_mm:g} mm"
    )
    csv_name, png_name = RESULT_FILES
    files = target.write(
        {
            csv_name: lambda path: write_trace_csv(trace, path),
            png_name: lambda path: save_figure(plot_trace(trace, title=title), path),
        },
    )
    if args.json:
        doc = {"model": args.model, "params": str(params_name), "dt_s": args.dt}
        doc |= row_json(row)
        doc["files"] = [str(f) for f in files]
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
        print(f"ramp: {row.velocity_mm_s:+g} mm/s over {row.amplitude_mm:g} mm")
        print(f"force at mid-ramp:              {row.force_mid_ramp_N:10.4f} N")
        print(f"force at end of after-period:   {row.force_after_N:10.4f} N")
        print(f"isometric reference force:      {row.force_isometric_after_N:10.4f} N")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0

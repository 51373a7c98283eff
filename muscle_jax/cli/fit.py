"""``muscle-jax fit``: fit a model's free constants to a dataset's force traces (fit.json,
params.json, fit.png)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from pathlib import Path

from fitting.loss import make_batches
from fitting.optimize import FitResult, fit
from fitting.recipes import PAPER_RECIPES, paper_recipe, run_recipe, stage_checkpoints
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.options import (
    UsageError,
    add_cores,
    add_dataset_options,
    add_model_and_params,
    add_scheme,
    check_request,
    command_line,
    data_and_params,
    finite_tree,
    mesh,
    path_arg,
    seed_arg,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, require_solved, writing
from muscle_jax.cli.predict import dataset_traces
from muscle_jax.files import write_text_atomic
from muscle_jax.params import params_document
from muscle_jax.plotting import plot_fit, save_figure
from muscle_jax.simulate import DEFAULT_DT

#: The files the command writes into its output folder.
RESULT_FILES = ("fit.json", "params.json", "fit.png")
#: The constants ``muscle-jax fit`` frees when ``--free`` is not given.
DEFAULT_FREE = {
    "h": ("fv_k", "fv_vmax", "fv_c_ec", "fv_b_ec"),
    "mh": ("T_ec", "T_co"),
    "ed": ("A", "B", "C", "D", "xi_ec"),
}


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "fit",
        allow_abbrev=False,
        help="fit model constants to measured force traces: fit.json, params.json, fit.png",
        description="Fit the free constants of a model to the force traces of a dataset by "
        "backpropagating through whole contractions; write the fitted constants with standard "
        "errors (fit.json), a parameter file the simulator loads (params.json) and measured "
        "against fitted traces (fit.png).",
    )
    add_model_and_params(parser, "the starting and fixed constants")
    add_dataset_options(
        parser,
        "comma-separated trial ids or roles to fit (default: every trial of the dataset)",
    )
    parser.add_argument(
        "--free",
        metavar="NAMES",
        help="comma-separated constants to fit (default: "
        + "; ".join(f"{m}: {','.join(f)}" for m, f in sorted(DEFAULT_FREE.items()))
        + ")",
    )
    parser.add_argument(
        "--optimizer",
        choices=("lbfgs", "adam", "lm"),
        default="lbfgs",
        help="lbfgs (default; many free constants), adam, or lm: Levenberg-Marquardt on the "
        "force residuals, for a few free constants (docs/fitting.md)",
    )
    parser.add_argument("--steps", type=int, default=100, help="most optimiser steps (%(default)s)")
    parser.add_argument(
        "--starts", type=int, default=1, help="starts run together, best kept (%(default)s)"
    )
    parser.add_argument("--seed", type=seed_arg, default=0, help="seed of the extra starts")
    parser.add_argument(
        "--recipe",
        choices=("paper",),
        help="the paper's staged procedure instead of one fit (MH: T_co, then T_ec; ED: A-D, "
        "then xi_ec)",
    )
    parser.add_argument("--dt", type=float, default=DEFAULT_DT, metavar="S", help="time step (s)")
    add_scheme(parser)
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (out/fit-<model>)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted fit from its checkpoint (.<out>.checkpoint beside the "
        "output folder, written after every step) to the result it would have reached; a "
        "checkpoint of another fit (other constants, data, options or code) is refused",
    )
    parser.add_argument("--json", action="store_true", help="print fit.json on stdout too")
    add_cores(parser)


def fit_document(result: FitResult, *, data: str, command: str, extra: dict) -> dict:
    """The contents of ``fit.json`` (units: the constants' own, forces in N)."""
    u = result.uncertainty
    return finite_tree(
        {
            "model": result.model,
            "free": list(result.free),
            "parameters": result.values,
            "stderr": u.stderr,
            "correlation": u.correlation,
            "not_identifiable": u.unidentifiable,
            "condition_number": u.condition,
            "loss": result.loss,
            "rmse_N": result.rmse_N,
            "per_trial_rmse_N": result.per_trial_rmse_N,
            "n_samples": result.n_samples,
            "converged": result.converged,
            "message": result.message,
            "steps": result.steps,
            "seconds": result.seconds,
            "data": data,
            "command": command,
            **extra,
        }
    )


def run(args: argparse.Namespace) -> int:
    data_dir, dataset, params_name, params = data_and_params(args)
    out = args.out if args.out is not None else Path("out") / f"fit-{args.model}"
    if args.recipe and args.free:
        raise UsageError("--free and --recipe exclude each other: the recipe names its constants")
    if args.recipe and args.model not in PAPER_RECIPES:
        raise UsageError(f"--recipe paper: the paper gives no procedure for model {args.model!r}")
    if args.recipe:
        n_free = max(len(stage.free) for stage in paper_recipe(args.model))
    else:
        free = [n.strip() for n in (args.free or ",".join(DEFAULT_FREE[args.model])).split(",")]
        n_free = len([n for n in free if n])
    what = f"fit of {len(dataset.trials)} trial(s) from {args.starts} start(s)"
    request = dataset_budget(
        dataset, dt=args.dt, what=what, gradient=True, starts=max(args.starts, 1), free=n_free
    )
    check_request(args, request)
    target = claim_out(args, out, RESULT_FILES, command_inputs(args, dataset))
    checkpoint = out.parent / f".{out.name}.checkpoint"
    with writing():
        out.parent.mkdir(parents=True, exist_ok=True)
    device_mesh = mesh(args, len(dataset.trials))
    options = {
        "optimizer": args.optimizer,
        "steps": args.steps,
        "starts": args.starts,
        "seed": args.seed,
        "progress": sys.stderr.isatty(),
        "resume": args.resume,
        "mesh": device_mesh,
        "scheme": args.scheme,
    }
    # Without --resume the fit reads no file: its only file I/O is writing the checkpoint.
    with contextlib.nullcontext() if args.resume else writing():
        if args.recipe:
            result, _ = run_recipe(
                args.model, params, dataset, dt=args.dt, checkpoint=checkpoint, **options
            )
        else:
            batches = make_batches(dataset, params)
            result = fit(
                args.model,
                params,
                batches,
                [n for n in free if n],
                dt=args.dt,
                checkpoint=checkpoint,
                **options,
            )
    require_solved(result.solver)
    command = command_line(args)
    # The trials the RMSE is over (with --recipe, those its stages used).
    used = tuple(t for t in dataset.trials if t.id in result.per_trial_rmse_N)
    trials = [t.id for t in used]
    extra = {
        "params": str(params_name),
        "optimizer": args.optimizer,
        "starts": args.starts,
        "seed": args.seed,
        "recipe": args.recipe,
        "dt_s": args.dt,
        "scheme": args.scheme,
        "trials": trials,
    }
    doc = fit_document(result, data=str(data_dir), command=command, extra=extra)
    provenance = {
        "command": command,
        "data": str(data_dir),
        "synthetic_data": dataset.synthetic,
        "trials": trials,
        "dt_s": args.dt,
        "scheme": args.scheme,
        "free": list(result.free),
        "loss": result.loss,
        "rmse_N": result.rmse_N,
        "stderr": doc["stderr"],
        "converged": result.converged,
    }
    params_text = params_document(
        result.params,
        name="params",
        model=args.model,
        description=f"Constants fitted by `{command}`.",
        provenance=provenance,
    )
    ids, time, measured, fitted = dataset_traces(
        args.model,
        result.params,
        dataclasses.replace(dataset, trials=used),
        args.dt,
        device_mesh,
        args.scheme,
    )
    title = f"{args.model.upper()} fit to {shown(Path(data_dir).name)}: RMSE {result.rmse_N:.4f} N"
    files = target.write(
        {
            "fit.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
            "params.json": lambda path: write_text_atomic(path, params_text),
            "fit.png": lambda path: save_figure(
                plot_fit(ids, time, measured, fitted, title=title), path
            ),
        },
    )
    for written in stage_checkpoints(args.model, checkpoint) if args.recipe else [checkpoint]:
        written.unlink(missing_ok=True)
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{args.model.upper()} fit to {data_dir} ({result.n_samples} samples): {result.message}"
        )
        for name in result.free:
            se = result.uncertainty.stderr[name]
            print(f"  {name:>8} = {result.values[name]:12.6g}  +- {se:.3g}")
        for name, why in result.uncertainty.unidentifiable.items():
            print(f"  warning: {name} is not identifiable from these data: {why}")
        print(f"  RMSE {result.rmse_N:.4f} N in {result.steps} steps, {result.seconds:.1f} s")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0

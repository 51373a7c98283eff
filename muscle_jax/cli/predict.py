"""``muscle-jax predict``: a dataset's force under given constants, without fitting
(predict.json, predict.png)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from jax.sharding import Mesh

from fitting.loss import make_batches, predict
from muscle_jax.budget import dataset_budget
from muscle_jax.cli.options import (
    PROG,
    add_cores,
    add_dataset_options,
    add_model_and_params,
    check_request,
    command_line,
    data_and_params,
    finite_tree,
    mesh,
    path_arg,
    shown,
)
from muscle_jax.cli.output import claim_out, command_inputs, require_solved
from muscle_jax.datasets import Dataset
from muscle_jax.files import write_text_atomic
from muscle_jax.models import Params
from muscle_jax.params import params_provenance
from muscle_jax.plotting import plot_fit, save_figure
from muscle_jax.sharding import gather
from muscle_jax.simulate import DEFAULT_DT
from muscle_jax.status import first_failure, solver_status

#: The files the command writes into its output folder.
RESULT_FILES = ("predict.json", "predict.png")


def add_parser(commands) -> None:
    parser = commands.add_parser(
        "predict",
        allow_abbrev=False,
        help="a dataset's force under given constants, without fitting: predict.json, predict.png",
        description="Simulate every trial of a dataset with the given constants (e.g. the "
        "params.json of a fit on other trials) and compare with the measured force: RMSE per "
        "trial (predict.json) and measured against predicted traces (predict.png).",
    )
    add_model_and_params(parser, "the constants")
    add_dataset_options(
        parser, "comma-separated trial ids or roles (default: every trial of the dataset)"
    )
    parser.add_argument(
        "--dt",
        type=float,
        metavar="S",
        help="time step (s; default: the dt_s a fit recorded in its params.json, given as "
        f"--params, else {DEFAULT_DT:g})",
    )
    parser.add_argument(
        "--out", type=path_arg, metavar="DIR", help="output folder (out/predict-<model>)"
    )
    parser.add_argument("--force", action="store_true", help="overwrite earlier results")
    parser.add_argument("--json", action="store_true", help="print predict.json on stdout too")
    add_cores(parser)


def dataset_traces(
    model: str, params: Params, data: Dataset, dt: float, device_mesh: Mesh | None = None
):
    """Trial ids, and time (s), measured and simulated force (N) of each trial, by id; raises
    :class:`~muscle_jax.errors.SolverError` where a trial's simulation is not solved."""
    time, measured, simulated = {}, {}, {}
    statuses = []
    for b in make_batches(data, params):
        force, record = predict(model, params, b, {}, dt=dt, mesh=device_mesh, with_status=True)
        statuses.append(solver_status(record, [f"trial {i}" for i in b.ids]))
        force = gather(force)
        for i, trial_id in enumerate(b.ids):
            n = int(b.mask[i].sum())
            time[trial_id] = b.protocols.time[i][:n]
            measured[trial_id] = b.force[i][:n]
            simulated[trial_id] = force[i][:n]
    require_solved(first_failure(statuses))
    return [t.id for t in data.trials], time, measured, simulated


def time_step(args: argparse.Namespace) -> float:
    """``--dt``, or else the ``dt_s`` that the ``--params`` file's provenance records (the step a
    fit was made at, so that predict reproduces its RMSE), or else :data:`DEFAULT_DT`. A ``--dt``
    other than the recorded one is warned about on stderr."""
    recorded = None if args.params is None else params_provenance(args.params).get("dt_s")
    if isinstance(recorded, bool) or not (isinstance(recorded, int | float) and recorded > 0):
        recorded = None
    if args.dt is None:
        return DEFAULT_DT if recorded is None else recorded
    if recorded is not None and args.dt != recorded:
        print(
            f"{PROG}: warning: --params {args.params} was fitted at dt {recorded:g} s; at "
            f"--dt {args.dt:g} s the RMSE is not the fit's",
            file=sys.stderr,
        )
    return args.dt


def run(args: argparse.Namespace) -> int:
    data_dir, dataset, params_name, params = data_and_params(args)
    dt = time_step(args)
    out = args.out if args.out is not None else Path("out") / f"predict-{args.model}"
    what = f"predict of {len(dataset.trials)} trial(s)"
    check_request(args, dataset_budget(dataset, dt=dt, what=what))
    target = claim_out(args, out, RESULT_FILES, command_inputs(args, dataset))
    device_mesh = mesh(args, len(dataset.trials))
    ids, time, measured, simulated = dataset_traces(args.model, params, dataset, dt, device_mesh)
    per_trial = {i: float(np.sqrt(np.mean((simulated[i] - measured[i]) ** 2))) for i in ids}
    err = np.concatenate([simulated[i] - measured[i] for i in ids])
    rmse = float(np.sqrt(np.mean(err**2)))
    doc = finite_tree(
        {
            "model": args.model,
            "params": str(params_name),
            "data": str(data_dir),
            "trials": ids,
            "rmse_N": rmse,
            "per_trial_rmse_N": per_trial,
            "n_samples": int(err.size),
            "dt_s": dt,
            "command": command_line(args),
        }
    )
    title = f"{args.model.upper()} prediction of {shown(Path(data_dir).name)}: RMSE {rmse:.4f} N"
    files = target.write(
        {
            "predict.json": lambda path: write_text_atomic(path, json.dumps(doc, indent=2) + "\n"),
            "predict.png": lambda path: save_figure(
                plot_fit(ids, time, measured, simulated, title=title, label="predicted"), path
            ),
        },
    )
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{args.model.upper()} with {params_name} on {data_dir} ({err.size} samples):")
        for i in ids:
            print(f"  {i:>12}  RMSE {per_trial[i]:.4f} N")
        print(f"  all          RMSE {rmse:.4f} N")
        print("wrote " + ", ".join(str(f) for f in files))
    return 0

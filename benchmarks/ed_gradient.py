"""ED value-and-gradient over its forward pass at the batches of issue 15's target (16 and 1024).

    python benchmarks/ed_gradient.py [--batches 16 1024] [--budget S] [--cores N] [--out FILE]

The same measurement as ``run.py``'s ``bench_gradient`` for the ED model alone, at any batch:
the fitting loss over ``n`` isokinetic contractions (``run.gradient_dataset``, 0.35 s, the MH
model's force plus noise), with ED's free constants ``A, B, C, D, xi_ec`` (``run.FREE``), in
the gradient mode ``fitting.fit`` takes (``auto``: forward mode up to 256 contractions per device,
reverse mode beyond; ``fitting.gradients.gradient_mode``) and, where that is forward mode, in
reverse mode too, timed by
``run._gradient_cost`` (after compilation, minimum of at least 3 calls and until ``--budget``
seconds). As in ``run.py``, the batch is split across the CPU devices where
``muscle_jax.sharding.split_mesh`` splits it. Prints one JSON document (machine, load average
from ``os.getloadavg`` before and after each batch, and per batch the loss and value-and-gradient
seconds and their ratio, with reverse mode's under ``reverse``) and writes it to ``FILE`` if
given.
"""

from __future__ import annotations

import argparse
import datetime
import os
from pathlib import Path

import common
import jax
import run as bench

import fitting
import muscle_jax as mj
from muscle_jax.sharding import split_mesh

MODEL = "ed"


def measure(batch: int, budget_s: float) -> dict:
    """Loss and value-and-gradient seconds of ED's fitting loss over ``batch`` contractions."""
    load_before = os.getloadavg()
    params = mj.load_params(None, model=MODEL)
    batches = fitting.make_batches(bench.gradient_dataset(batch), params)
    mesh = split_mesh(batch) if len(jax.devices()) > 1 else None
    cost = bench._gradient_cost(MODEL, params, batches, budget_s, mesh, "auto")
    entry = {
        "batch": batch,
        "devices": 1 if mesh is None else len(jax.devices()),
        "mode": cost["mode"],
        "forward_s": cost["loss_s"]["min_s"],
        "value_and_grad_s": cost["value_and_grad_s"]["min_s"],
        "ratio": cost["ratio"],
        "detail": cost,
    }
    if cost["mode"] != "reverse":
        entry["reverse"] = bench._gradient_cost(MODEL, params, batches, budget_s, mesh, "reverse")
    entry["load_before"], entry["load_after"] = load_before, os.getloadavg()
    return entry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[16, 1024])
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per timed figure")
    parser.add_argument("--cores", type=int, default=None, help="JAX CPU devices (default: all)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()
    mj.use_cpu_cores(args.cores)
    results = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": common.machine(),
        "model": MODEL,
        "free": list(bench.FREE[MODEL]),
        "batches": [],
    }
    for batch in args.batches:
        entry = measure(batch, args.budget)
        reverse = f", reverse mode {entry['reverse']['ratio']:.2f} x" if "reverse" in entry else ""
        common.log(f"batch {batch} ({entry['mode']} mode): {entry['ratio']:.2f} x{reverse}")
        results["batches"].append(entry)
    common.emit_json(results, args.out)


if __name__ == "__main__":
    main()

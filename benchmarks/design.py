"""Time to choose a design: ``--trials`` trials from ``--candidates`` random candidates
(:func:`fitting.design.random_candidates`, the candidate space of ``muscle-jax design``) for the
MH constants ``T_ec, T_co, h_ec, f_ec`` (or ED's ``A, B, C, D, xi_ec`` with ``--model ed``), at
the rat_gm subject m1, by :func:`fitting.design.design` as the command calls it: screening every
candidate at ``SCREEN_DT``, greedy and exchange search, the chosen trials and the reference
simulated again at the default ``dt``. One run, compilation included (a first call is what a
user waits for), on the CPU split into one JAX device per core; prints one JSON object.

    python benchmarks/design.py [--model mh] [--candidates 10000] [--trials 14]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax

import muscle_jax as mj
from fitting.design import SCREEN_DT, design, random_candidates, reference_design
from muscle_jax.sharding import available_cores, batch_mesh

jax.config.update("jax_enable_x64", True)

FREE = {"mh": ("T_ec", "T_co", "h_ec", "f_ec"), "ed": ("A", "B", "C", "D", "xi_ec")}
DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "rat_gm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=sorted(FREE), default="mh")
    parser.add_argument("--candidates", type=int, default=10_000)
    parser.add_argument("--trials", type=int, default=14)
    args = parser.parse_args()
    cores = mj.use_cpu_cores()
    params = mj.load_params(None, model=args.model)
    reference = reference_design(mj.load_dataset(DATA), params.muscle, "m1")
    params = params._replace(muscle=reference.muscle)
    candidates = random_candidates(params.muscle, args.candidates, seed=0)
    start = time.perf_counter()
    result = design(
        args.model,
        params,
        FREE[args.model],
        trials=args.trials,
        candidates=candidates,
        reference=reference,
        mesh=batch_mesh() if cores > 1 else None,
    )
    seconds = time.perf_counter() - start
    print(
        json.dumps(
            {
                "model": args.model,
                "free": list(result.free),
                "candidates": result.candidates,
                "candidates_failed": result.failed,
                "trials": len(result.chosen),
                "seconds": seconds,
                "screen_dt_s": SCREEN_DT,
                "cores": available_cores(),
                "devices": len(jax.devices()),
                "machine": platform.processor() or platform.machine(),
                "predicted_stderr": result.predicted.stderr,
                "reference_stderr": result.reference.stderr if result.reference else None,
            }
        )
    )


if __name__ == "__main__":
    main()

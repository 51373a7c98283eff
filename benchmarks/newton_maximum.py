"""Forward cost of the Newton iteration maximum: 4 (the previous ``NEWTON_ITERATIONS``) against
the current one, on ``run.py``'s forward batch.

For each model, 1024 isokinetic contractions (the paper's protocol, 0.35 s at 1 kHz, velocities
spread as in ``run.py``; default ``dt``; one CPU device), ``mj.sweep(...).F`` under ``jit`` with
each maximum, both compiled first; then rounds that alternate the two, each the smallest wall time
(s) of 5 calls; the figure per maximum is the smallest over the rounds. Also the largest force
difference (N) between the two, which is 0 where no step needs more than 4.

    python benchmarks/newton_maximum.py [--rounds 3] [--batch 1024]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import muscle_jax as mj
from muscle_jax.simulate import NEWTON_ITERATIONS

jax.config.update("jax_enable_x64", True)

#: The maximum before ``NEWTON_ITERATIONS`` became 8.
PREVIOUS_ITERATIONS = 4
#: Calls per round; the round's figure is their smallest wall time.
CALLS = 5
#: Ramp velocities (mm/s) of the batch, as ``run.py``'s ``VELOCITY_RANGE``.
VELOCITY_RANGE = (-60.0, 8.0)


def _seconds(fn, *args) -> float:
    """Smallest wall time (s) of :data:`CALLS` calls of ``fn(*args)``, each to completion."""
    best = np.inf
    for _ in range(CALLS):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    parser.add_argument("--batch", type=int, default=1024, help="contractions (default 1024)")
    args = parser.parse_args()
    velocities = np.linspace(*VELOCITY_RANGE, args.batch)
    protocols = mj.stack([mj.isokinetic(mj.Ramp(float(v))) for v in velocities])
    maxima = (PREVIOUS_ITERATIONS, NEWTON_ITERATIONS)
    print(f"batch {args.batch}, {args.rounds} rounds of {CALLS} calls, device {jax.devices()[0]}")
    print(f"| model | {maxima[0]} iterations (s) | {maxima[1]} iterations (s) | max |dF| (N) |")
    print("| --- | --- | --- | --- |")
    for model in mj.MODELS:
        params = mj.load_params(None, model=model)
        compiled = {
            n: jax.jit(lambda p, b, m=model, n=n: mj.sweep(m, p, b, iterations=n).F)
            .lower(params, protocols)
            .compile()
            for n in maxima
        }
        forces = {n: np.asarray(compiled[n](params, protocols)) for n in maxima}
        best = dict.fromkeys(maxima, np.inf)
        for _ in range(args.rounds):
            for n in maxima:
                best[n] = min(best[n], _seconds(compiled[n], params, protocols))
        change = float(np.max(np.abs(forces[maxima[0]] - forces[maxima[1]])))
        print(f"| {model} | {best[maxima[0]]:.4f} | {best[maxima[1]]:.4f} | {change:.1e} |")


if __name__ == "__main__":
    main()

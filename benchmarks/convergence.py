"""Time-step convergence study on the paper's protocols (Figs 2-5), for every model.

For each model and step ``dt``, the largest change of any force sample (N and % F_o) when ``dt`` is
halved, over all of the paper's ramps and their isometric references; and the largest difference
between float32 and float64 at the default ``dt``, and between a few Newton iterations per step
(1, 2, 3, the previous maximum 4 and ``NEWTON_ITERATIONS``) and 40. Prints a Markdown table;
``--json`` prints JSON.

    python benchmarks/convergence.py [--json]
"""

from __future__ import annotations

import argparse
import json
import platform

import jax
import jax.numpy as jnp
import numpy as np

import muscle_jax as mj
from muscle_jax.simulate import DEFAULT_DT, NEWTON_ITERATIONS

FIGURES = ("fig2", "fig3", "fig4", "fig5a", "fig5b")
STEPS = (5e-4, 2.5e-4, 1e-4, 5e-5)
#: The most Newton iterations per step before ``NEWTON_ITERATIONS`` became 8.
PREVIOUS_ITERATIONS = 4


def _forces(model, params, ramps, dt, dtype=jnp.float64, iterations=NEWTON_ITERATIONS):
    res = mj.isokinetic_sweep(model, params, ramps, dt=dt, dtype=dtype, iterations=iterations)
    return np.concatenate([np.asarray(res.traces.F), np.asarray(res.references.F)])


def study() -> dict:
    ramps = [r for fig in FIGURES for r in mj.paper_ramps(fig).values()]
    results: dict = {"default_dt_s": DEFAULT_DT, "protocols": len(ramps), "models": {}}
    for model in mj.MODELS:
        params = mj.load_params(None, model=model)
        fo = params.muscle.F_o
        steps = sorted({*STEPS, *(dt / 2 for dt in STEPS)})
        forces = {dt: _forces(model, params, ramps, dt) for dt in steps}
        rows = {}
        for dt in STEPS:
            worst = float(np.max(np.abs(forces[dt] - forces[dt / 2])))
            rows[f"{dt:g}"] = {"max_change_N": worst, "max_change_pct_Fo": 100 * worst / fo}
        f32 = _forces(model, params, ramps, DEFAULT_DT, jnp.float32)
        worst32 = float(np.max(np.abs(f32 - forces[DEFAULT_DT])))
        newton = {}
        for n in sorted({1, 2, 3, PREVIOUS_ITERATIONS, NEWTON_ITERATIONS}):
            worst_n = float(
                np.max(
                    np.abs(
                        _forces(model, params, ramps, DEFAULT_DT, iterations=n)
                        - _forces(model, params, ramps, DEFAULT_DT, iterations=40)
                    )
                )
            )
            newton[str(n)] = worst_n
        results["models"][model] = {
            "halving": rows,
            "newton_iterations_vs_40_N": newton,
            "float32_vs_float64_N": worst32,
            "float32_vs_float64_pct_Fo": 100 * worst32 / fo,
        }
    results["machine"] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = parser.parse_args()
    results = study()
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{results['protocols']} ramps of Figs 2-5 and their isometric references\n")
    print("| model | dt (s) | max change when dt is halved (N) | (% F_o) |")
    print("| --- | --- | --- | --- |")
    for model, r in results["models"].items():
        for dt, row in r["halving"].items():
            change, pct = row["max_change_N"], row["max_change_pct_Fo"]
            print(f"| {model} | {dt} | {change:.4f} | {pct:.3f} |")
    print("\n| model | float32 vs float64 at the default dt (N) | (% F_o) |")
    print("| --- | --- | --- |")
    for model, r in results["models"].items():
        change, pct = r["float32_vs_float64_N"], r["float32_vs_float64_pct_Fo"]
        print(f"| {model} | {change:.4f} | {pct:.3f} |")
    print("\n| model | Newton iterations | max difference from 40 iterations (N) |")
    print("| --- | --- | --- |")
    for model, r in results["models"].items():
        for n, worst in r["newton_iterations_vs_40_N"].items():
            print(f"| {model} | {n} | {worst:.2e} |")
    print(f"\nmachine: {results['machine']}")


if __name__ == "__main__":
    main()

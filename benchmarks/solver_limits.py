"""What the solver status flags: the largest residual ``|F_ce - F_see|`` (in ``F_o``) over every
sample of a trace, and whether the trace is solved, for stiff tendons and fast activation.

Rat GM's constants, the constants traced (``jit``) so that the physical ranges do not refuse
them first: ``see_s`` (N/mm^2) from 1e6 to 1e10 on the -27 and -60 mm/s ramps at the default
``dt`` and at dt = 1 ms; ``tau_rise`` = ``tau_decay`` = 0.11 ms at dt = 1 ms on the -60 and
+8 mm/s ramps, every model. Prints a Markdown table.

    python benchmarks/solver_limits.py [--iterations N]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import muscle_jax as mj
from muscle_jax.params import with_values
from muscle_jax.simulate import DEFAULT_DT, NEWTON_ITERATIONS

jax.config.update("jax_enable_x64", True)

#: Tendon stiffnesses (N/mm^2): 1.2e6 is at the stiff end of the physical range.
SEE_S = (1e6, 1.2e6, 1e8, 1e10)
#: Activation time constants (s) far below a 1 ms step.
FAST = {"tau_rise": 1.1e-4, "tau_decay": 1.1e-4}


def _row(
    model: str, values: dict, velocity: float, dt: float, iterations: int
) -> tuple[float, bool, float]:
    """Largest residual (F_o), whether solved, and the largest SEE force (F_o)."""
    p = mj.load_params(None, model=model)
    protocol = mj.isokinetic(mj.Ramp(velocity), muscle=p.muscle)
    trace = jax.jit(
        lambda q: mj.simulate(model, with_values(p, q), protocol, dt=dt, iterations=iterations)
    )(values)
    fo = float(p.muscle.F_o)
    worst = float(np.max(np.asarray(trace.residual))) / fo
    return worst, mj.solver_status(trace).converged, float(np.max(np.asarray(trace.F_see))) / fo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--iterations",
        type=int,
        default=NEWTON_ITERATIONS,
        help="most Newton iterations per step (default %(default)s)",
    )
    args = parser.parse_args()
    print(f"at most {args.iterations} Newton iterations per step\n")
    header = ("model", "constants", "ramp (mm/s)", "dt (s)", "max residual (F_o)", "solved")
    print(f"| {' | '.join(header)} | max F_see (F_o) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    cases = [
        ("h", {"see_s": s}, v, dt)
        for dt in (DEFAULT_DT, 1e-3)
        for s in SEE_S
        for v in (-27.0, -60.0)
    ]
    cases += [(m, FAST, v, 1e-3) for m in mj.MODELS for v in (-60.0, 8.0)]
    for model, values, velocity, dt in cases:
        worst, solved, peak = _row(model, values, velocity, dt, args.iterations)
        named = ", ".join(f"{k} = {v:g}" for k, v in values.items())
        print(
            f"| {model} | {named} | {velocity:g} | {dt:g} | {worst:.2g} | "
            f"{'yes' if solved else 'no'} | {peak:.3g} |"
        )


if __name__ == "__main__":
    main()

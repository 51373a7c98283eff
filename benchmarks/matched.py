"""Speed at matched accuracy: the SciPy LSODA and OpenSim baselines at the loosest tolerance that
keeps their force within the documented accuracy of their own converged solution, against
muscle_jax at the scheme and step that reach it at least cost.

    python benchmarks/matched.py [--scheme sdirk2] [--dt 0.001] [--budget S] [--out FILE]

Each baseline is run at every tolerance of a list, loosest first: LSODA (the H and MH models
written in NumPy, ``baseline_scipy``) at ``rtol`` :data:`SCIPY_RTOLS` with ``atol = rtol / 1000``
(the ratio of its default, 1e-6 and 1e-9), OpenSim's Millard muscle (``baseline_opensim``) at
the integrator accuracies :data:`OPENSIM_ACCURACIES`. Its error is the largest ``|F - F_ref|``
over every 1 kHz sample, in % of its ``F_o``, against itself at a far tighter tolerance
(:data:`SCIPY_REFERENCE`, :data:`OPENSIM_REFERENCE`; that reference's own change when its
tolerance is loosened ten times is reported): over the timing ramps and the Fig. 5B ramps for
LSODA, over the timing ramps for OpenSim. The matched tolerance is the loosest whose error is at
most :data:`~work_precision.DOCUMENTED_ACCURACY_PCT_FO`; its seconds per contraction (minimum of
repeats over the 8 timing ramps) are set against muscle_jax's at batch
:data:`~common.COMPARE_BATCH` with the scheme and step that reach the same accuracy at least cost
(``run.bench_schemes``), whose own error against the LSODA reference is reported beside it.
OpenSim's muscle is not muscle_jax's (its curves are its own), so each side is held to the same
accuracy against its own converged solution. ``run.py`` includes this study (``matched_accuracy``,
``speedup_vs_scipy_matched``, ``speedup_vs_opensim_matched``); run alone, it times muscle_jax at
``--scheme`` and ``--dt`` and prints one JSON document.
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path
from typing import Any

import baseline_scipy
import numpy as np
import work_precision
from common import (
    COMPARE_BATCH,
    accuracy_protocols,
    emit_json,
    log,
    machine,
    repeat,
    versions,
)

import muscle_jax as mj
from muscle_jax.params import params_to_values

#: LSODA's relative tolerances, loosest first; ``atol = rtol * ATOL_RATIO``.
SCIPY_RTOLS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
ATOL_RATIO = 1e-3
#: LSODA's reference ``rtol`` (``atol = rtol * ATOL_RATIO``), checked at ten times it.
SCIPY_REFERENCE = 1e-10
#: OpenSim's integrator accuracies, loosest first, and its reference's.
OPENSIM_ACCURACIES = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
OPENSIM_REFERENCE = 1e-9
#: The models the SciPy baseline has.
SCIPY_MODELS = ("h", "mh")


def _largest(forces, reference, F_o: float) -> float:
    """The largest ``|forces - reference|`` over every sample of every protocol, in % ``F_o``."""
    return max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for a, b in zip(forces, reference, strict=True)
    ) * (100.0 / F_o)


def _rows(run, tolerances, reference_tolerance, F_o: float, budget_s: float, every) -> dict:
    """``run(tolerance, protocols) -> forces`` at every tolerance against the reference on the
    protocols ``every``: each row's tolerance, seconds per contraction over the timing ramps and
    largest error; the matched row (the loosest within the documented accuracy, None if none
    is)."""
    timing = [p for _, p in accuracy_protocols()["ramps"]]
    reference = run(reference_tolerance, every)
    check = _largest(run(10 * reference_tolerance, every), reference, F_o)
    rows = []
    for tolerance in tolerances:
        error = _largest(run(tolerance, every), reference, F_o)
        stats = repeat(partial(run, tolerance, timing), budget_s)
        rows.append(
            {
                "tolerance": tolerance,
                "seconds_per_contraction": stats["min_s"] / len(timing),
                "repeats": stats["repeats"],
                "max_error_pct_Fo": error,
            }
        )
        log(
            f"  tolerance {tolerance:g}: {rows[-1]['seconds_per_contraction']:.4g} s, {error:.3g} %"
        )
    within = [r for r in rows if r["max_error_pct_Fo"] <= work_precision.DOCUMENTED_ACCURACY_PCT_FO]
    return {
        "reference_tolerance": reference_tolerance,
        "reference_change_pct_Fo": check,
        "reference_forces": reference,
        "rows": rows,
        "matched": within[0] if within else None,
    }


def _muscle_jax_error(model: str, scheme: str, dt: float, reference) -> float:
    """muscle_jax's largest force error (% ``F_o``) at ``scheme`` and ``dt`` on the accuracy
    protocols against the LSODA reference forces (in the order of :func:`accuracy_protocols`)."""
    params = mj.load_params(None, model=model)
    forces = []
    for group in accuracy_protocols().values():
        batch = mj.stack([p for _, p in group])
        forces += list(np.asarray(mj.sweep(model, params, batch, dt=dt, scheme=scheme).F))
    return _largest(forces, reference, params.muscle.F_o)


def cheapest(schemes_forward: dict, model: str) -> dict | None:
    """The scheme of ``run.bench_schemes``'s ``model`` entry with the least forward time at batch
    :data:`COMPARE_BATCH` (each entry reaches the documented accuracy on the paper's ramps)."""
    entries = [
        {"scheme": scheme, **entry}
        for scheme, entry in schemes_forward[model].items()
        if entry is not None
    ]
    return min(entries, key=lambda e: e["seconds"]) if entries else None


def scipy_study(schemes_forward: dict, budget_s: float) -> dict:
    """LSODA's rows and matched tolerance per model, and muscle_jax's speed-up over it there."""
    out: dict[str, Any] = {
        "integrator": (
            "scipy.integrate.solve_ivp LSODA, atol = rtol * 1e-3, one contraction at a time"
        ),
        "error_protocols": "the 8 timing ramps and the Fig. 5B ramps",
        "models": {},
    }
    for model in SCIPY_MODELS:
        log(f"matched accuracy: LSODA, {model}")
        c = baseline_scipy.Constants(params_to_values(mj.load_params(None, model=model)))

        def run(rtol, protocols, model=model, c=c):
            return [
                baseline_scipy.simulate(
                    model, c, p.time, p.l_m, p.stimulation, rtol=rtol, atol=rtol * ATOL_RATIO
                )
                for p in protocols
            ]

        F_o = mj.load_params(None, model=model).muscle.F_o
        every = [p for group in accuracy_protocols().values() for _, p in group]
        rows = _rows(run, SCIPY_RTOLS, SCIPY_REFERENCE, F_o, budget_s, every)
        reference = rows.pop("reference_forces")
        ours = cheapest(schemes_forward, model)
        entry: dict[str, Any] = {**rows, "muscle_jax": None, "speedup": None}
        if ours is not None:
            seconds = ours["seconds"] / COMPARE_BATCH
            error = _muscle_jax_error(model, ours["scheme"], ours["dt_s"], reference)
            entry["muscle_jax"] = {
                "scheme": ours["scheme"],
                "dt_s": ours["dt_s"],
                "batch": COMPARE_BATCH,
                "seconds_per_contraction": seconds,
                "max_error_pct_Fo": error,
            }
            if rows["matched"] is not None:
                entry["speedup"] = rows["matched"]["seconds_per_contraction"] / seconds
        out["models"][model] = entry
    return out


def opensim_study(schemes_forward: dict, budget_s: float) -> dict:
    """OpenSim's rows (with a 1 kHz trace, and bare integration at the matched accuracy) and
    muscle_jax's H model's speed-up over both; ``available: false`` with the reason where
    OpenSim cannot be imported or run."""
    try:
        import baseline_opensim
    except ImportError as exc:
        return {"available": False, "reason": f"opensim is not importable: {exc}"}
    mtc = baseline_opensim.MillardMTC()

    def run(accuracy, protocols, trace=True):
        return [
            mtc.simulate(p.time, p.l_m * 1e-3, p.stimulation, trace=trace, accuracy=accuracy)
            for p in protocols
        ]

    timing = [p for _, p in accuracy_protocols()["ramps"]]
    log("matched accuracy: OpenSim")
    try:
        rows = _rows(
            run,
            OPENSIM_ACCURACIES,
            OPENSIM_REFERENCE,
            baseline_opensim.MAX_ISOMETRIC_FORCE,
            budget_s,
            timing,
        )
    except RuntimeError as exc:
        return {"available": False, "reason": f"OpenSim failed: {exc}"}
    rows.pop("reference_forces")
    ours = cheapest(schemes_forward, "h")
    out: dict[str, Any] = {
        "available": True,
        "error_protocols": "the 8 timing ramps",
        **rows,
        "muscle_jax": None,
        "speedup": None,
    }
    if ours is None or rows["matched"] is None:
        return out
    accuracy = rows["matched"]["tolerance"]
    bare = repeat(partial(run, accuracy, timing, False), budget_s)["min_s"] / len(timing)
    seconds = ours["seconds"] / COMPARE_BATCH
    out["matched"]["bare_seconds_per_contraction"] = bare
    out["muscle_jax"] = {
        "model": "h",
        "scheme": ours["scheme"],
        "dt_s": ours["dt_s"],
        "batch": COMPARE_BATCH,
        "seconds_per_contraction": seconds,
    }
    out["speedup"] = {
        "trace_1khz": rows["matched"]["seconds_per_contraction"] / seconds,
        "bare_integration": bare / seconds,
    }
    return out


def study(schemes_forward: dict, budget_s: float) -> dict:
    """Both baselines at matched accuracy (:func:`scipy_study`, :func:`opensim_study`)."""
    return {
        "documented_accuracy_pct_Fo": work_precision.DOCUMENTED_ACCURACY_PCT_FO,
        "scipy": scipy_study(schemes_forward, budget_s),
        "opensim": opensim_study(schemes_forward, budget_s),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scheme", default="sdirk2", help="muscle_jax's scheme (default sdirk2)")
    parser.add_argument("--dt", type=float, default=1e-3, help="its step in s (default 0.001)")
    parser.add_argument("--budget", type=float, default=1.0, help="seconds per timed figure")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()
    mj.use_cpu_cores()
    from run import bench_schemes

    accuracy = {m: {args.scheme: {"dt_s": args.dt}} for m in SCIPY_MODELS}
    mesh = mj.batch_mesh()
    forward = bench_schemes(accuracy, args.budget, mesh, models=SCIPY_MODELS)
    emit_json(
        {"machine": machine(), "versions": versions(), **study(forward, args.budget)}, args.out
    )


if __name__ == "__main__":
    main()

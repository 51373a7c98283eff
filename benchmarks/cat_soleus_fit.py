"""Time of the cat soleus MH history fit of the README, as it is run today and in faster
configurations, each timed after compilation, with the fitted model checked against a fine
reference simulation.

The fit is the ``history`` stage of ``data/pipelines/cat_soleus.json`` for MH (``h_ec, f_ec,
T_ec`` on ``hl44`` and the three stretches of the 3 mm/s file, L-BFGS, 100 steps, backward Euler
at dt 1 ms), started from the pipeline's ``elements`` stage (H on the isometric and passive
trials), which runs once here (or is read from ``--start`` where an earlier run saved it there).

Each configuration (:data:`CONFIGS`: optimiser, scheme, dt) is fitted ``1 + --repeats`` times
from that start: the first call compiles, the others, identical, are timed (wall time; the figure
is their minimum, and the tracing and compilation JAX reports during them, which should be none,
is reported beside it). For its fitted constants the benchmark
then simulates the four trials with the reference (SDIRK2 at dt 0.1 ms, :data:`REFERENCE`; its
change when that step is halved is reported too) and reports

- ``loss_reference_N2``: the fit's loss (mean squared force error, N²) with the reference
  simulation, beside ``loss_N2``, the loss the fit itself saw (its own scheme and dt);
- ``scheme_error_N``: the largest ``|F(scheme, dt) - F(reference)|`` at the fitted constants over
  every sample of the four trials: the force error of that configuration's simulation;
- ``vs_today_N``: the largest ``|F_ref(fitted) - F_ref(fitted today)|``: how far this
  configuration's fitted model is from today's, both simulated with the reference.

The documented accuracy of the CE step is 0.15 % ``F_o`` (docs/numerics.md), 0.032 N for the
fitted ``F_o``. Run from the repository root after the README's import command::

    python benchmarks/cat_soleus_fit.py [--data out/hl-3mm-s] [--configs NAME,...] [--repeats N]
        [--out FILE]

It prints the JSON document and writes it to ``--out`` (default
``out/bench-cat-soleus-fit.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import common
import numpy as np

import muscle_jax as mj
from fitting.loss import make_batches, predict
from fitting.optimize import fit
from fitting.pipeline import calibrate, load_pipeline, stage_dataset
from muscle_jax.datasets import load_dataset
from muscle_jax.models import MODELS, Params
from muscle_jax.params import params_from_values, params_to_values

#: The pipeline whose history stage is timed, and its target model.
PIPELINE = "data/pipelines/cat_soleus.json"
MODEL = "mh"
#: The configurations timed: name -> (optimiser, scheme, dt in s). ``today`` is the pipeline's.
CONFIGS: dict[str, tuple[str, str, float]] = {
    "today": ("lbfgs", "backward_euler", 1e-3),
    "lbfgs-sdirk2-5ms": ("lbfgs", "sdirk2", 5e-3),
    "lbfgs-sdirk2-10ms": ("lbfgs", "sdirk2", 1e-2),
    "lm-backward_euler-1ms": ("lm", "backward_euler", 1e-3),
    "lm-sdirk2-5ms": ("lm", "sdirk2", 5e-3),
    "lm-sdirk2-10ms": ("lm", "sdirk2", 1e-2),
}
#: The reference simulation (scheme, dt in s) and the step of its own check (dt halved).
REFERENCE = ("sdirk2", 1e-4)
REFERENCE_CHECK_DT = 5e-5
#: The documented accuracy of the CE step, a fraction of F_o (docs/numerics.md).
ACCURACY = 0.0015


def uptime() -> str:
    """The line ``uptime`` prints (load averages over 1, 5 and 15 minutes)."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def elements_start(pipeline, dataset, path: Path | None) -> tuple[Params, float]:
    """The MH constants after the pipeline's ``elements`` stage (what the history stage starts
    from), read from ``path`` where an earlier run saved them, else fitted here (and saved to
    ``path``); with the seconds that stage took (0 where read)."""
    if path is not None and path.exists():
        values = json.loads(path.read_text())
        return params_from_values(MODELS[MODEL], values, str(path)), 0.0
    first = dataclasses.replace(pipeline, stages=pipeline.stages[:1])
    result = calibrate(first, dataset, model=MODEL)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(params_to_values(result.params), indent=1))
    return result.params, result.seconds


def forces(params: Params, batches, scheme: str, dt: float) -> np.ndarray:
    """Simulated force of every real sample of every batch (N), in one vector."""
    out = []
    for b in batches:
        F = np.asarray(predict(MODEL, params, b, {}, dt=dt, scheme=scheme))
        out.append(F[np.asarray(b.mask) > 0])
    return np.concatenate(out)


def measured(batches) -> np.ndarray:
    """Measured force of every real sample (N), in the order of :func:`forces`."""
    return np.concatenate([np.asarray(b.force)[np.asarray(b.mask) > 0] for b in batches])


def run_config(name, start, batches, free, stage, timer: common.CompileClock, repeats: int) -> dict:
    """Fit configuration ``name`` once to compile, then ``repeats`` times timed; describe the
    last fit and the fastest time."""
    optimizer, scheme, dt = CONFIGS[name]

    def once():
        return fit(
            MODEL,
            start,
            batches,
            free,
            optimizer=optimizer,
            steps=stage.steps,
            dt=dt,
            scheme=scheme,
        )

    t0 = time.perf_counter()
    compiled_before = timer.seconds
    once()
    first_s = time.perf_counter() - t0
    first_compile = timer.seconds - compiled_before
    compiled_before = timer.seconds
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = once()
        walls.append(time.perf_counter() - t0)
    return {
        "optimizer": optimizer,
        "scheme": scheme,
        "dt_s": dt,
        "seconds_after_compile": min(walls),
        "seconds_each_repeat": walls,
        "compile_s_in_timed_call": timer.seconds - compiled_before,
        "first_call_s": first_s,
        "first_call_compile_s": first_compile,
        "steps": result.steps,
        "converged": result.converged,
        "message": result.message,
        "loss_N2": result.loss,
        "rmse_N": result.rmse_N,
        "values": result.values,
        "stderr": result.uncertainty.stderr,
        "_params": result.params,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="out/hl-3mm-s", help="the imported 3 mm/s recordings")
    parser.add_argument(
        "--start",
        default="out/bench-cat-soleus-elements.json",
        help="where the elements stage's constants are read from or saved to",
    )
    parser.add_argument(
        "--configs", default=",".join(CONFIGS), help="comma-separated names of CONFIGS"
    )
    parser.add_argument("--repeats", type=int, default=2, help="timed fits after the first")
    parser.add_argument("--out", default="out/bench-cat-soleus-fit.json", help="JSON file")
    args = parser.parse_args(argv)
    names = [n for n in args.configs.split(",") if n]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown or "today" not in names:
        print(f"--configs: unknown {unknown}; 'today' must be among them", file=sys.stderr)
        return 2
    if args.repeats < 1:
        print("--repeats: at least 1", file=sys.stderr)
        return 2
    mj.use_cpu_cores()
    load_before = uptime()
    timer = common.CompileClock()
    pipeline = load_pipeline(PIPELINE)
    dataset = load_dataset(args.data)
    start, elements_s = elements_start(pipeline, dataset, Path(args.start))
    stage = pipeline.stages[1]
    free = stage.free_for(MODEL)
    assert free is not None
    data = stage_dataset(dataset, stage, free)
    batches = make_batches(data, start)
    results = {}
    for name in names:
        print(f"{name} ...", file=sys.stderr, flush=True)
        results[name] = run_config(name, start, batches, free, stage, timer, args.repeats)
        print(
            f"{name}: {results[name]['seconds_after_compile']:.2f} s, "
            f"{results[name]['steps']} steps, loss {results[name]['loss_N2']:.6g}",
            file=sys.stderr,
            flush=True,
        )
    load_after = uptime()
    ref_scheme, ref_dt = REFERENCE
    F_meas = measured(batches)
    today_ref = forces(results["today"]["_params"], batches, ref_scheme, ref_dt)
    check = forces(results["today"]["_params"], batches, ref_scheme, REFERENCE_CHECK_DT)
    F_o = float(results["today"]["_params"].muscle.F_o)
    for r in results.values():
        p = r.pop("_params")
        ref = forces(p, batches, ref_scheme, ref_dt)
        own = forces(p, batches, r["scheme"], r["dt_s"])
        r["loss_reference_N2"] = float(np.mean((ref - F_meas) ** 2))
        r["rmse_reference_N"] = float(np.sqrt(r["loss_reference_N2"]))
        r["scheme_error_N"] = float(np.max(np.abs(own - ref)))
        r["vs_today_N"] = float(np.max(np.abs(ref - today_ref)))
        r["speedup_vs_today"] = (
            results["today"]["seconds_after_compile"] / r["seconds_after_compile"]
        )
    doc = {
        "benchmark": "benchmarks/cat_soleus_fit.py",
        "command": " ".join(["python", "benchmarks/cat_soleus_fit.py", *(argv or sys.argv[1:])]),
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "machine": {**common.machine(), "jax": metadata.version("jax")},
        "uptime_before": load_before,
        "uptime_after": load_after,
        "pipeline": PIPELINE,
        "data": args.data,
        "model": MODEL,
        "free": list(free),
        "trials": [t.id for t in data.trials],
        "samples": int(F_meas.size),
        "elements_stage_s": elements_s,
        "start": {n: params_to_values(start)[n] for n in free},
        "reference": {"scheme": ref_scheme, "dt_s": ref_dt},
        "reference_change_at_half_dt_N": float(np.max(np.abs(check - today_ref))),
        "F_o_N": F_o,
        "accuracy_N": ACCURACY * F_o,
        "configs": results,
    }
    text = json.dumps(doc, indent=1)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

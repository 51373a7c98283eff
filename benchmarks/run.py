"""Speed benchmarks of muscle_jax against NumPy/SciPy, OpenSim and a SciPy least-squares fit.

Forward throughput and gradient cost of muscle_jax, and the same work done by the H and MH models
written in NumPy and integrated by LSODA, by OpenSim's Millard muscle (if installed) and by a
finite-difference least-squares fit of a NumPy ED model; and the work-precision figures of
``work_precision.py`` (``work_precision``).

    python benchmarks/run.py [--quick] [--json] [--out FILE] [--cores N]

Prints Markdown tables (``--json``: the JSON document instead) and writes the JSON document to
``FILE`` (default ``benchmarks/results.json``). Every timing is taken after compilation, with
``jax.block_until_ready``, as the minimum and median of repeats; compile time is reported on its
own. Ratios are taken from the minimum times. ``--quick`` times fewer repeats and leaves out the
larger fit (listed under ``skipped``). The CPU runs as one JAX device per core (``--cores``,
default every core: :func:`muscle_jax.use_cpu_cores`) and muscle_jax's batches are split across
them, as the ``muscle-jax`` command does; the forward, gradient and baseline figures are also
taken on one device. What each figure means: benchmarks/README.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import baseline_fit
import baseline_scipy
import jax
import matched
import numpy as np
import work_precision
from common import (
    BASELINE_CONTRACTIONS,
    COMPARE_BATCH,
    FINE_DT,
    GRADIENT_BATCH,
    MODELS,
    ROOT,
    CompileClock,
    accuracy_protocols,
    ce_steps,
    compile_aot,
    isokinetic_protocols,
    log,
    machine,
    repeat,
    repeat_interleaved,
    versions,
)
from report import tables

import fitting
import muscle_jax as mj
from fitting.gradients import gradient_mode, tangent_group, value_and_grad
from fitting.loss import contractions_per_device
from fitting.optimize import evaluate
from muscle_jax.datasets import (
    Dataset,
    Trial,
    load_dataset,
    model_protocol,
    select_trials,
    subject_muscle,
)
from muscle_jax.files import write_text_atomic
from muscle_jax.params import params_to_values
from muscle_jax.schemes import DEFAULT_SCHEME
from muscle_jax.sharding import MIN_CONTRACTIONS_PER_DEVICE, split_mesh
from muscle_jax.simulate import DEFAULT_DT

DATA = ROOT / "data" / "rat_gm"
BATCHES = (1, 16, 256, 1024, 4096)
#: Each model's default free constants (those ``muscle-jax fit`` fits).
FREE = {
    "h": ("fv_k", "fv_vmax", "fv_c_ec", "fv_b_ec"),
    "mh": ("T_ec", "T_co"),
    "ed": ("A", "B", "C", "D", "xi_ec"),
}
#: Batches also timed with the parameters folded into the compiled code as constants.
FOLDED_BATCHES = (1, COMPARE_BATCH)
#: Noise (N) added to the MH-simulated force that the gradient's loss is measured against.
NOISE_N = 0.02
#: The ED fit: trials of the reference set, start, and the larger set of the full run.
FIT_TRIALS = ("m1_ramp_-60", "m2_ramp_-27", "m3_ramp_-8", "m4_ramp_8")
FIT_START = "ed_provisional"
LARGE_FIT_SUBJECTS = ("m1", "m2")


# --- muscle_jax --------------------------------------------------------------------------------


def _forward_force(
    model: str,
    mesh,
    params: mj.Params,
    protocols: mj.Protocol,
    scheme: str = DEFAULT_SCHEME,
    dt: float = DEFAULT_DT,
):
    """MTC force (N) of a batch of protocols, ``(contractions, samples)``, split across
    ``mesh``'s devices (None: one device), with ``scheme`` (default: the default scheme) at
    ``dt``."""
    return mj.sweep(model, params, protocols, mesh=mesh, scheme=scheme, dt=dt).F


def bench_schemes(accuracy: dict, budget_s: float, mesh, models: Sequence[str] = MODELS) -> dict:
    """Forward seconds at batch :data:`COMPARE_BATCH` (the isokinetic batch of
    :func:`bench_forward`) of backward Euler at its default dt and of every scheme at the step
    with which it reaches the documented accuracy on the paper's ramps (``accuracy``:
    :func:`work_precision.at_accuracy`), timed in turn (:func:`common.repeat_interleaved`); per
    model and scheme, the dt, both times and the speed-up (None where the scheme reaches the
    accuracy at no step measured), for each of ``models``."""
    protocols = mj.stack(isokinetic_protocols(COMPARE_BATCH))
    chosen = split_mesh(COMPARE_BATCH) if mesh is not None else None
    base = work_precision.BASELINE
    out: dict[str, dict] = {}
    for model in models:
        params = mj.load_params(None, model=model)
        chosen_steps = {(scheme, at["dt_s"]) for scheme, at in accuracy[model].items() if at}
        calls = {}
        for scheme, dt in sorted({base, *chosen_steps}):
            run = partial(_forward_force, model, chosen, scheme=scheme, dt=dt)
            compiled, _ = compile_aot(run, params, protocols)
            calls[f"{scheme} {dt:g}"] = partial(compiled, params, protocols)
        seconds = {k: v["min_s"] for k, v in repeat_interleaved(calls, budget_s).items()}
        for key, value in seconds.items():
            log(f"forward {model} batch {COMPARE_BATCH}, {key} s: {value:.4g} s")
        base_s = seconds[f"{base[0]} {base[1]:g}"]
        out[model] = {
            scheme: None
            if at is None
            else {
                "dt_s": at["dt_s"],
                "seconds": seconds[f"{scheme} {at['dt_s']:g}"],
                "backward_euler_seconds": base_s,
                "speedup": base_s / seconds[f"{scheme} {at['dt_s']:g}"],
            }
            for scheme, at in accuracy[model].items()
        }
    return out


def bench_forward(budget_s: float, mesh) -> dict:
    """Forward throughput of every model and batch, the parameters passed as arguments (as
    ``mj.sweep`` and the fitting loss trace them): seconds per batch, compile seconds,
    contractions/s and CE steps/s with the batch where the ``muscle-jax`` command puts it
    (split across ``mesh``'s devices where :func:`muscle_jax.sharding.split_mesh` splits it, else
    one device); the seconds per batch on one device (``forward_one_device_s``) and split across
    every device (``forward_split_s``, when ``mesh`` has several); and, at
    :data:`FOLDED_BATCHES`, the seconds per batch with the parameters closed over as compile-time
    constants instead."""
    out: dict[str, dict] = {
        k: {m: {} for m in MODELS}
        for k in (
            "forward_s",
            "forward_median_s",
            "forward_compile_s",
            "forward_repeats",
            "forward_one_device_s",
            "forward_split_s",
        )
    }
    out |= {
        k: {m: {} for m in MODELS}
        for k in ("contractions_per_s", "ce_steps_per_s", "forward_params_folded_s")
    }
    for n in BATCHES:
        protocols = isokinetic_protocols(n)
        steps = ce_steps(protocols[0])
        batch = mj.stack(protocols)
        chosen = split_mesh(n) if mesh is not None else None
        for model in MODELS:
            params = mj.load_params(None, model=model)
            key = str(n)
            timed = {}
            for name, m in (("one_device", None), ("split", mesh)):
                if name == "split" and mesh is None:
                    continue
                compiled, compile_s = compile_aot(partial(_forward_force, model, m), params, batch)
                timed[name] = (repeat(partial(compiled, params, batch), budget_s), compile_s)
                out[f"forward_{name}_s"][model][key] = timed[name][0]["min_s"]
                log(f"forward {model} batch {n}, {name}: {timed[name][0]['min_s']:.4g} s")
            stats, compile_s = timed["one_device" if chosen is None else "split"]
            out["forward_s"][model][key] = stats["min_s"]
            out["forward_median_s"][model][key] = stats["median_s"]
            out["forward_compile_s"][model][key] = compile_s
            out["forward_repeats"][model][key] = stats["repeats"]
            out["contractions_per_s"][model][key] = n / stats["min_s"]
            out["ce_steps_per_s"][model][key] = n * steps / stats["min_s"]
            if n in FOLDED_BATCHES:
                folded, _ = compile_aot(partial(_forward_force, model, chosen, params), batch)
                out["forward_params_folded_s"][model][key] = repeat(
                    partial(folded, batch), budget_s
                )["min_s"]
    out["ce_steps_per_contraction"] = ce_steps(isokinetic_protocols(1)[0])
    return out


def simulated_dataset(
    model: str, params: mj.Params, protocols: list[mj.Protocol], prefix: str, what: str
) -> Dataset:
    """Isokinetic trials ``<prefix>_<i>`` with 'measured' force: ``model``'s with ``params``, plus
    Gaussian noise of :data:`NOISE_N` (seeded); ``what`` names the contractions in the
    provenance."""
    force = np.asarray(mj.sweep(model, params, mj.stack(protocols)).F)
    force = force + np.random.default_rng(0).normal(0.0, NOISE_N, force.shape)
    trials = tuple(
        Trial(f"{prefix}_{i}", None, p, f, {"kind": "isokinetic"})
        for i, (p, f) in enumerate(zip(protocols, force, strict=True))
    )
    return Dataset(
        muscle="rat medial gastrocnemius (benchmark)",
        temperature_C=None,
        provenance=f"{model.upper()}-simulated {what} with {NOISE_N} N noise",
        synthetic=True,
        subjects={},
        trials=trials,
    )


def gradient_dataset(n: int) -> Dataset:
    """``n`` isokinetic contractions with the MH model's force plus noise
    (:func:`simulated_dataset`)."""
    params = mj.load_params(None, model="mh")
    return simulated_dataset(
        "mh", params, isokinetic_protocols(n), "ramp", "isokinetic contractions"
    )


def _loss(model: str, params: mj.Params, mesh, x: jax.Array, batches: list) -> jax.Array:
    """The fitting loss (N²) with the free constants :data:`FREE` at the values ``x``, the batch
    split across ``mesh``'s devices (None: one device)."""
    values = dict(zip(FREE[model], x, strict=True))
    return fitting.weighted_loss(model, params, batches, values, mesh=mesh)


def _gradient_cost(model: str, params: mj.Params, batches: list, budget_s: float, mesh, mode):
    """Loss value and value-and-gradient times of one model in gradient ``mode``
    (:mod:`fitting.gradients`), and their ratio.

    Both are compiled with the batches as arguments, as ``fitting.fit`` compiles its loss and
    gradient: folded into the program as constants, they let XLA settle each step's choice of
    SEE path (``models.base.square_see``) at compile time, which made ED's value and gradient
    14 % cheaper than with the batches passed at batch 16 and 28 % at batch 1024, and so its
    ratio over the loss (passed) as much lower than like for like (docs/numerics.md, "ED's
    value and gradient against the target of 4"). The two are timed in turn
    (:func:`common.repeat_interleaved`), so that a change of the machine's speed reaches both.
    """
    x = jax.numpy.asarray([params_to_values(params)[name] for name in FREE[model]])
    f_value, compile_value = compile_aot(partial(_loss, model, params, mesh), x, batches)

    contractions = contractions_per_device(batches, mesh)

    def vg(y, b):
        return value_and_grad(lambda z: _loss(model, params, mesh, z, b), mode, contractions)(y)

    f_grad, compile_grad = compile_aot(vg, x, batches)
    timed = repeat_interleaved(
        {"loss": partial(f_value, x, batches), "value_and_grad": partial(f_grad, x, batches)},
        budget_s,
    )
    forward, both = timed["loss"], timed["value_and_grad"]
    chosen = gradient_mode(mode, len(x), contractions)
    return {
        "mode": chosen,
        "tangent_group": (
            tangent_group(len(x), contractions, jax.default_backend())
            if chosen == "forward"
            else None
        ),
        "loss_s": forward,
        "value_and_grad_s": both,
        "compile_loss_s": compile_value,
        "compile_value_and_grad_s": compile_grad,
        "ratio": both["min_s"] / forward["min_s"],
    }


def bench_gradient(budget_s: float, mesh, batch: int = GRADIENT_BATCH) -> dict:
    """Value and gradient of the fitting loss over ``batch`` contractions, against the loss
    value alone (the forward simulation plus the loss), per model, as ``fitting.fit`` runs it from
    the command: in its gradient mode (``auto``, :func:`fitting.gradients.gradient_mode`: forward
    mode for up to 4 free constants, and for more at up to 256 contractions per device) and
    with the batch where :func:`muscle_jax.sharding.split_mesh` puts it; and in reverse mode
    (``reverse``, where ``auto`` takes forward mode)."""
    dataset = gradient_dataset(batch)
    chosen = split_mesh(batch) if mesh is not None else None
    out: dict[str, Any] = {
        "batch": batch,
        "devices": 1 if chosen is None else len(jax.devices()),
        "models": {},
    }
    for model in MODELS:
        params = mj.load_params(None, model=model)
        batches = fitting.make_batches(dataset, params)
        cost = _gradient_cost(model, params, batches, budget_s, chosen, "auto")
        out["models"][model] = entry = {"free": list(FREE[model]), **cost}
        log(
            f"gradient {model}, batch {batch} ({cost['mode']} mode): "
            f"{cost['ratio']:.2f} x the forward time"
        )
        if cost["mode"] != "reverse":
            entry["reverse"] = _gradient_cost(model, params, batches, budget_s, chosen, "reverse")
            log(f"gradient {model}, reverse mode: {entry['reverse']['ratio']:.2f} x")
    return out


# --- baselines ---------------------------------------------------------------------------------


def _max_difference(forces: np.ndarray, reference: np.ndarray, labels: Sequence[str], dt_s):
    """The largest ``|forces - reference|`` (N), where it is, as a JSON object."""
    diff = np.abs(np.asarray(forces) - np.asarray(reference))
    i, k = np.unravel_index(int(np.argmax(diff)), diff.shape)
    return {"N": float(diff[i, k]), "protocol": labels[i], "time_s": round(float(k * dt_s), 6)}


def _scipy_forces(model: str, c: baseline_scipy.Constants, protocols: Sequence[mj.Protocol]):
    """The SciPy baseline's force (N) of each protocol, one contraction at a time."""
    return [baseline_scipy.simulate(model, c, p.time, p.l_m, p.stimulation) for p in protocols]


def bench_scipy(budget_s: float, forward: dict) -> dict:
    """The NumPy/LSODA H and MH models: contractions/s, the ratio to muscle_jax at
    :data:`COMPARE_BATCH`, and the largest force difference from muscle_jax."""
    protocols = isokinetic_protocols(BASELINE_CONTRACTIONS)
    groups = accuracy_protocols()
    out: dict[str, Any] = {
        "integrator": (
            f"scipy.integrate.solve_ivp LSODA, rtol {baseline_scipy.RTOL:g}, "
            f"atol {baseline_scipy.ATOL:g}, one contraction at a time"
        ),
        "contractions_timed": BASELINE_CONTRACTIONS,
        "accuracy_protocols": [label for g in groups.values() for label, _ in g],
        "models": {},
    }
    for model in ("h", "mh"):
        params = mj.load_params(None, model=model)
        run = partial(_scipy_forces, model, baseline_scipy.Constants(params_to_values(params)))
        stats = repeat(partial(run, protocols), budget_s)
        per = {k: stats[k] / len(protocols) for k in ("min_s", "median_s")}
        worst: dict[str, dict] = {}
        for dt in (DEFAULT_DT, FINE_DT):
            found = []
            for group in groups.values():
                labels = [label for label, _ in group]
                batch = [p for _, p in group]
                ours = mj.sweep(model, params, mj.stack(batch), dt=dt).F
                found.append(_max_difference(run(batch), ours, labels, batch[0].sample_dt))
            worst[f"{dt:g}"] = max(found, key=lambda d: d["N"])
            worst[f"{dt:g}"]["pct_Fo"] = 100 * worst[f"{dt:g}"]["N"] / params.muscle.F_o
        cps = 1.0 / per["min_s"]
        out["models"][model] = {
            "seconds_per_contraction": per,
            "repeats": stats["repeats"],
            "contractions_per_s": cps,
            "speedup": forward["contractions_per_s"][model][str(COMPARE_BATCH)] / cps,
            "speedup_one_device": _one_device_cps(forward, model) / cps,
            "max_force_difference_by_dt_s": worst,
        }
        largest = worst[f"{DEFAULT_DT:g}"]["N"]
        log(f"scipy {model}: {cps:.1f} contractions/s, max |dF| {largest:.4f} N")
    return out


def _one_device_cps(forward: dict, model: str) -> float:
    """muscle_jax's contractions/s on one device at :data:`COMPARE_BATCH`."""
    return COMPARE_BATCH / forward["forward_one_device_s"][model][str(COMPARE_BATCH)]


def bench_opensim(budget_s: float, forward: dict) -> dict:
    """OpenSim's Millard2012EquilibriumMuscle on the timing ramps: contractions/s with and
    without a 1 kHz force trace, and muscle_jax's H model at :data:`COMPARE_BATCH` against
    them; ``available: false`` with the reason if OpenSim cannot be imported or run."""
    try:
        import baseline_opensim
        import opensim
    except ImportError as exc:
        return {"available": False, "reason": f"opensim is not importable: {exc}"}
    protocols = isokinetic_protocols(BASELINE_CONTRACTIONS)
    mtc = baseline_opensim.MillardMTC()

    def run(trace: bool):
        return [mtc.simulate(p.time, p.l_m * 1e-3, p.stimulation, trace=trace) for p in protocols]

    try:
        bare = repeat(partial(run, False), budget_s)
        traced = repeat(partial(run, True), budget_s)
    except RuntimeError as exc:
        return {"available": False, "reason": f"OpenSim failed: {exc}"}
    jax_cps = forward["contractions_per_s"]["h"][str(COMPARE_BATCH)]
    out: dict[str, Any] = {
        "available": True,
        "version": opensim.__version__,
        "muscle": "Millard2012EquilibriumMuscle, F_o 11.5 N, l_opt 14.2 mm, l_slack 30.8 mm",
        "integrator_accuracy": baseline_opensim.ACCURACY,
        "contractions_timed": BASELINE_CONTRACTIONS,
        "compared_with": f"muscle_jax H model at batch {COMPARE_BATCH}",
    }
    for key, stats in (("bare_integration", bare), ("trace_1khz", traced)):
        cps = len(protocols) / stats["min_s"]
        out[key] = {
            "seconds_per_contraction": {
                k: stats[k] / len(protocols) for k in ("min_s", "median_s")
            },
            "repeats": stats["repeats"],
            "contractions_per_s": cps,
            "speedup": jax_cps / cps,
            "speedup_one_device": _one_device_cps(forward, "h") / cps,
        }
        log(f"opensim {key}: {cps:.1f} contractions/s")
    return out


def _fit_trials(dataset: Dataset, start: mj.Params) -> list[baseline_fit.FitTrial]:
    """The dataset's trials for the NumPy fit, each with its subject's element constants."""
    values = params_to_values(start)
    return [
        baseline_fit.FitTrial(
            {**values, **subject_muscle(dataset, t, start.muscle)._asdict()},
            t.protocol.time,
            t.protocol.l_m,
            model_protocol(t).stimulation,
            t.force,
        )
        for t in dataset.trials
    ]


def _jax_fit(optimizer: str, batches, repeats: int, clock: CompileClock, mesh) -> dict:
    """``fitting.fit`` of the ED constants with ``optimizer``: its time after compilation (each
    call's wall time less the compile time JAX reports during it, :class:`CompileClock`, over
    ``repeats`` calls after the first), the first call, the result."""
    start = mj.load_params(FIT_START, model="ed")
    free = FREE["ed"]
    calls = []
    for _ in range(1 + repeats):
        compiled_before, t0 = clock.seconds, time.perf_counter()
        result = fitting.fit("ed", start, batches, free, optimizer=optimizer, mesh=mesh)
        calls.append((time.perf_counter() - t0, clock.seconds - compiled_before))
    warm = [wall - compile_s for wall, compile_s in calls[1:]]
    final = repeat(partial(evaluate, "ed", result.params, batches, free), 0.0)
    out = {
        "optimizer": optimizer,
        "min_s": min(warm),
        "median_s": statistics.median(warm),
        "repeats": repeats,
        "compile_s_per_call": statistics.median(c for _, c in calls[1:]),
        "first_call": {"wall_s": calls[0][0], "compile_s": calls[0][1]},
        "final_evaluation_and_uncertainty_s": final["min_s"],
        "steps": result.steps,
        "converged": result.converged,
        "loss_N2": result.loss,
        "values": result.values,
    }
    log(f"fit {optimizer}: {out['min_s']:.2f} s after compilation, loss {result.loss:.10g} N^2")
    return out


def bench_fit(trial_ids: Sequence[str], repeats: int, clock: CompileClock, mesh) -> dict:
    """The ED fit of ``FREE["ed"]`` from :data:`FIT_START` on ``trial_ids`` of the reference set:
    ``fitting.fit`` (Levenberg-Marquardt, ``jax``, and L-BFGS, ``jax_lbfgs``, with derivatives
    through the simulator) against ``least_squares`` on the NumPy model."""
    dataset = select_trials(load_dataset(DATA), trial_ids)
    start = mj.load_params(FIT_START, model="ed")
    free = FREE["ed"]
    batches = fitting.make_batches(dataset, start)
    # Where the command puts the trials: split across the devices only if each gets enough.
    chosen = split_mesh(len(dataset.trials)) if mesh is not None else None
    jax_fit = _jax_fit("lm", batches, repeats, clock, chosen)
    lbfgs_fit = _jax_fit("lbfgs", batches, repeats, clock, chosen)
    trials = _fit_trials(dataset, start)
    start_values = [params_to_values(start)[n] for n in free]
    runs = [baseline_fit.fit_scipy(trials, free, start_values) for _ in range(repeats)]
    times = [r["seconds"] for r in runs]
    scipy_fit = {
        **{k: v for k, v in runs[0].items() if k != "seconds"},
        "min_s": min(times),
        "median_s": statistics.median(times),
        "repeats": repeats,
        "method": "least_squares trf, 2-point finite-difference Jacobian, x_scale = |start|",
    }
    log(f"fit scipy: {scipy_fit['min_s']:.2f} s, loss {scipy_fit['loss_N2']:.10g} N^2")
    jax_errors = fitting.loss.force_errors("ed", start, batches, {})
    numpy_errors = baseline_fit.residuals(trials, free, np.asarray(start_values))
    jax_in_order = np.concatenate([jax_errors[t.id] for t in dataset.trials])
    return {
        "trials": list(trial_ids),
        "samples": len(numpy_errors),
        "start": FIT_START,
        "free": list(free),
        "devices": 1 if chosen is None else len(jax.devices()),
        "jax": jax_fit,
        "jax_lbfgs": lbfgs_fit,
        "scipy": scipy_fit,
        "speedup": scipy_fit["min_s"] / jax_fit["min_s"],
        "speedup_first_call": scipy_fit["min_s"] / jax_fit["first_call"]["wall_s"],
        "speedup_lbfgs": scipy_fit["min_s"] / lbfgs_fit["min_s"],
        "numpy_ed_vs_jax_max_force_difference_N": float(
            np.max(np.abs(jax_in_order - numpy_errors))
        ),
    }


# --- report ------------------------------------------------------------------------------------


def run(quick: bool) -> dict:
    """Every benchmark, muscle_jax's batches split across all of JAX's devices; the JSON
    document."""
    t0 = time.perf_counter()
    mesh = mj.batch_mesh() if len(jax.devices()) > 1 else None
    clock = CompileClock()
    budget, fit_repeats = (0.3, 2) if quick else (2.0, 3)
    results: dict[str, Any] = {
        "mode": "quick" if quick else "full",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "versions": versions(),
        "timing": (
            "after compilation, jax.block_until_ready, minimum and median of repeats (at least "
            f"3, until {budget} s per figure); ratios from the minimum times"
        ),
        "default_scheme": DEFAULT_SCHEME,
        "skipped": [],
        "notes": [],
    }
    results["batch_split"] = (
        f"{len(jax.devices())} CPU devices; a batch is split across them where "
        "muscle_jax.sharding.split_mesh splits it (at least "
        f"{MIN_CONTRACTIONS_PER_DEVICE} contractions per device), as the muscle-jax command does"
        if mesh is not None
        else "one device"
    )
    results |= bench_forward(budget, mesh)
    gradient = bench_gradient(budget, mesh)
    results["grad_over_forward"] = {m: d["ratio"] for m, d in gradient["models"].items()}
    results["gradient"] = gradient
    gradient_1024 = bench_gradient(budget, mesh, COMPARE_BATCH)
    results["grad_over_forward_1024"] = {m: d["ratio"] for m, d in gradient_1024["models"].items()}
    results["gradient_1024"] = gradient_1024
    scipy = bench_scipy(budget, results)
    results["speedup_vs_scipy"] = {m: d["speedup"] for m, d in scipy["models"].items()}
    results["scipy"] = scipy
    opensim = bench_opensim(budget, results)
    results["speedup_vs_opensim"] = (
        {k: opensim[k]["speedup"] for k in ("trace_1khz", "bare_integration")}
        if opensim["available"]
        else None
    )
    results["speedup_vs_opensim_note"] = (
        f"muscle_jax's H model at batch {COMPARE_BATCH} over OpenSim with a 1 kHz force trace "
        "(trace_1khz) and integrating without output (bare_integration)"
        if opensim["available"]
        else opensim["reason"]
    )
    results["opensim"] = opensim
    fit = bench_fit(FIT_TRIALS, fit_repeats, clock, mesh)
    results["fit_speedup_vs_scipy"] = fit["speedup"]
    results["fit_loss"] = {
        "jax": fit["jax"]["loss_N2"],
        "jax_lbfgs": fit["jax_lbfgs"]["loss_N2"],
        "scipy": fit["scipy"]["loss_N2"],
    }
    results["fit"] = fit
    dataset = load_dataset(DATA)
    large = [t.id for t in dataset.trials if t.subject in LARGE_FIT_SUBJECTS]
    if quick:
        results["skipped"].append(
            f"the ED fit on all {len(large)} trials of subjects {', '.join(LARGE_FIT_SUBJECTS)} "
            "(full run only)"
        )
        results["notes"].append(
            "quick run: every timing repeats until 0.3 s (at least 3 calls; full run: 2 s) and "
            "the fits are repeated twice (full run: 3 times); the 4-trial SciPy fit is the same "
            "as in the full run, without a cap on evaluations, as it finishes in seconds"
        )
    else:
        results["fit_large"] = bench_fit(large, 2, clock, mesh)
    log("work-precision")
    study = work_precision.study(quick)
    results["work_precision"] = work_precision.summary(study)
    results["work_precision_run"] = {k: v for k, v in study.items() if k != "cases"}
    accuracy = study["at_documented_accuracy"]
    results["steps_ratio_vs_backward_euler"] = {
        model: {s: a and a["steps_ratio_vs_backward_euler"] for s, a in schemes.items()}
        for model, schemes in accuracy.items()
    }
    log("schemes at the documented accuracy")
    schemes = bench_schemes(accuracy, budget, mesh)
    results["forward_speedup_vs_backward_euler_1024"] = {
        model: {s: a and a["speedup"] for s, a in by_scheme.items()}
        for model, by_scheme in schemes.items()
    }
    results["schemes_forward_1024"] = schemes
    matched_accuracy = matched.study(schemes, budget)
    results["speedup_vs_scipy_matched"] = {
        m: e["speedup"] for m, e in matched_accuracy["scipy"]["models"].items()
    }
    opensim_matched = matched_accuracy["opensim"]
    results["speedup_vs_opensim_matched"] = (
        opensim_matched["speedup"] if opensim_matched["available"] else None
    )
    results["matched_accuracy"] = matched_accuracy
    results["runtime_s"] = time.perf_counter() - t0
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no large fit")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the tables")
    parser.add_argument(
        "--out",
        type=Path,
        default=ROOT / "benchmarks" / "results.json",
        help="where the JSON goes (default benchmarks/results.json)",
    )
    parser.add_argument(
        "--cores",
        type=int,
        default=None,
        help="JAX CPU devices, one per core (default: every core this process may use)",
    )
    args = parser.parse_args()
    mj.use_cpu_cores(args.cores)
    results = run(args.quick)
    document = json.dumps(results, indent=2, allow_nan=False) + "\n"
    write_text_atomic(args.out, document)
    sys.stdout.write(document if args.json else tables(results) + "\n")


if __name__ == "__main__":
    main()

"""Work-precision benchmark of the CE step: force error against cost, per model, scheme and dt.

For H, MH and ED on three protocol sets (the paper's ramps of Figs 2-5 with their isometric
references; a 4 Hz, 1 mm work loop of 2 cycles, phase 0.5; one cat soleus stretch of Herzog &
Leonard 2002, imported from ``../shared/data/external/herzog_leonard_2002/`` with
``data/herzog_leonard_2002/figure7b.json``), each scheme of :data:`SCHEMES` is run at each of
its own :data:`STEPS`. The error of a run is the largest ``|F - F_ref|`` over every output sample of
every contraction of the set (N and % ``F_o``), ``F_ref`` being the same scheme at
:data:`REFERENCE_DT`; its change from a run at twice that step (``reference_change_pct_Fo``)
estimates the reference's own error. The cost is the CE steps per contraction and the wall time
after compilation (``jax.block_until_ready``, median of repeats) at a batch of
:data:`TIMING_BATCH` contractions (the set's contractions repeated) and, for the paper's ramps,
at batch 1, on one JAX device.

    python benchmarks/work_precision.py [--quick] [--json]

Prints a Markdown table (``--json``: the JSON document) and writes the diagram to
docs/images/work-precision.png. ``--quick``: the paper's ramps only, two steps, a coarser reference.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

import muscle_jax as mj
from muscle_jax.datasets import model_protocol
from muscle_jax.importers.mapping import load_mapping
from muscle_jax.importers.wide import import_wide
from muscle_jax.pulse_protocols import WorkLoop, pad_with_rest, work_loop
from muscle_jax.simulate import substeps

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "images" / "work-precision.png"
CAT_RECORDING = (
    ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002" / "Figure7B.csv"
)
CAT_MAPPING = ROOT / "data" / "herzog_leonard_2002" / "figure7b.json"
#: The cat soleus trial: a stretch from +6 to +9 mm at 9 mm/s (3.04-3.38 s) of a 13.5 s
#: recording sampled at 100 Hz, stimulated from 0.99 s; its first CAT_WINDOW_S seconds are used.
CAT_TRIAL = "hl53"
CAT_WINDOW_S = 4.5
FIGURES = ("fig2", "fig3", "fig4", "fig5a", "fig5b")
PAPER_CASE = "paper ramps"
WORK_LOOP = WorkLoop(frequency_Hz=4.0, amplitude_mm=1.0, cycles=2, phase=0.5)
MODELS = ("h", "mh", "ed")
#: A scheme: ``(model, params, protocols, dt) -> Trace`` for a stacked batch of protocols, one
#: per name of :data:`muscle_jax.schemes.SCHEMES`.
SCHEMES: dict[str, Callable[..., mj.Trace]] = {
    name: partial(
        lambda scheme, model, params, protocols, dt: mj.sweep(
            model, params, protocols, dt=dt, scheme=scheme
        ),
        name,
    )
    for name in ("backward_euler", "sdirk2")
}
#: CE steps (s) of the diagram per scheme, each dividing every protocol's sample interval.
STEPS = {
    "backward_euler": (1e-3, 2.5e-4, 1e-4, 5e-5, 2.5e-5),
    "sdirk2": (1e-3, 5e-4, 2.5e-4, 1.25e-4),
}
QUICK_STEPS = {"backward_euler": (1e-3, 1e-4), "sdirk2": (1e-3, 5e-4, 2.5e-4)}
#: The step (s) every scheme is compared with: backward Euler at the default dt.
BASELINE = ("backward_euler", 1e-4)
#: The reference's step (s), checked against a run at twice this step.
REFERENCE_DT = 1.25e-6
QUICK_REFERENCE_DT = 1e-5
#: Contractions in the batched timing.
TIMING_BATCH = 64
REPEATS = 5
QUICK_REPEATS = 3
#: The scheme's documented accuracy (docs/numerics.md): halving the default dt moves no force
#: sample by more than this (ED, the largest of the three models).
DOCUMENTED_ACCURACY_PCT_FO = 0.15


class Case(NamedTuple):
    """A protocol set: its parameter set (built-in name, None for each model's default), the
    contractions padded with rest to one length, each one's label and unpadded sample count."""

    name: str
    params_source: str | None
    protocols: list[mj.Protocol]
    labels: list[str]
    samples: list[int]

    def params(self, model: str) -> mj.Params:
        return mj.load_params(self.params_source, model=model)

    def batch(self, n: int | None = None) -> mj.Protocol:
        """The contractions stacked; ``n``: that many, the set repeated in order."""
        chosen = (
            self.protocols
            if n is None
            else [self.protocols[i % len(self.protocols)] for i in range(n)]
        )
        return mj.stack(chosen)


class Error(NamedTuple):
    """The largest force error of a run: N, % ``F_o``, which contraction and when (s)."""

    N: float
    pct_Fo: float
    contraction: str
    t_s: float


def padded_case(name: str, params_source: str | None, protocols, labels) -> Case:
    """A :class:`Case` of ``protocols``, padded with rest to the longest (the simulation is
    causal, so the padding changes nothing before it; errors are taken on each one's own
    samples)."""
    longest = max(len(p.time) for p in protocols)
    samples = [len(p.time) for p in protocols]
    padded = [pad_with_rest(p, longest) for p in protocols]
    return Case(name, params_source, padded, list(labels), samples)


def paper_case() -> Case:
    """The 14 ramps of Figs 2-5 and their isometric references, as
    :func:`muscle_jax.isokinetic_sweep` builds them (one end time, rat GM muscle)."""
    ramps = {f"{fig} {k}": r for fig in FIGURES for k, r in mj.paper_ramps(fig).items()}
    muscle = mj.load_params(None, model="h").muscle
    t_end = max(r.t_end for r in ramps.values())
    protocols = [mj.isokinetic(r, muscle=muscle, t_end=t_end) for r in ramps.values()]
    references = [
        mj.isometric_reference(r, p) for r, p in zip(ramps.values(), protocols, strict=True)
    ]
    labels = [*ramps, *(f"isometric reference of {k}" for k in ramps)]
    return padded_case(PAPER_CASE, None, protocols + references, labels)


def work_loop_case() -> Case:
    """:data:`WORK_LOOP` (0.1 s of rest before and after its cycles) on the rat GM muscle."""
    muscle = mj.load_params(None, model="h").muscle
    return padded_case("work loop", None, [work_loop(WORK_LOOP, muscle=muscle)], ["work loop"])


def cat_soleus_case() -> Case:
    """The first :data:`CAT_WINDOW_S` seconds of :data:`CAT_TRIAL` of Figure7B.csv, imported with
    its mapping, with the ``cat_soleus`` element constants (history constants: each model's
    default set)."""
    dataset, _ = import_wide(CAT_RECORDING, load_mapping(CAT_MAPPING))
    trial = next(t for t in dataset.trials if t.id == CAT_TRIAL)
    full = model_protocol(trial)
    n = round(CAT_WINDOW_S / full.sample_dt) + 1
    window = mj.Protocol(full.time[:n], full.l_m[:n], full.stimulation[:n], full.sample_dt)
    return padded_case(
        "cat soleus", "cat_soleus", [window], [f"{CAT_TRIAL} (Figure7B), first {CAT_WINDOW_S} s"]
    )


def ce_steps(protocol: mj.Protocol, dt: float) -> int:
    """CE steps of one contraction of ``protocol`` (unbatched) at step ``dt`` (s)."""
    return (len(protocol.time) - 1) * substeps(protocol, dt)


def forces(case: Case, model: str, dt: float, scheme: str = "backward_euler") -> np.ndarray:
    """MTC force (N) of every contraction of ``case``, ``(contractions, samples)``."""
    return np.asarray(SCHEMES[scheme](model, case.params(model), case.batch(), dt).F)


def max_error(case: Case, force: np.ndarray, reference: np.ndarray, F_o: float) -> Error:
    """The largest ``|force - reference|`` over every contraction's own samples."""
    worst = Error(0.0, 0.0, case.labels[0], 0.0)
    for i, n in enumerate(case.samples):
        diff = np.abs(force[i, :n] - reference[i, :n])
        k = int(np.argmax(diff))
        if diff[k] > worst.N or i == 0:
            t = float(case.protocols[i].time[k])
            worst = Error(float(diff[k]), 100 * float(diff[k]) / F_o, case.labels[i], t)
    return worst


def timed_forces(
    case: Case, model: str, dt: float, n: int, repeats: int, scheme: str
) -> tuple[float, np.ndarray]:
    """Median wall time (s) of ``scheme`` on ``n`` contractions of ``case`` after compilation
    (the parameters passed as arguments), and the force of the case's own contractions."""
    params, batch = case.params(model), case.batch(n)
    run = SCHEMES[scheme]
    compiled = jax.jit(lambda p, b: run(model, p, b, dt).F).lower(params, batch).compile()
    times, force = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        force = jax.block_until_ready(compiled(params, batch))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), np.asarray(force)[: len(case.protocols)]


def log(message: str) -> None:
    """Progress on stderr, so that stdout holds only the table or the JSON."""
    print(message, file=sys.stderr, flush=True)


def measure(
    case: Case,
    model: str,
    scheme: str,
    steps: Sequence[float],
    reference_dt: float,
    repeats: int,
    batch_1: bool,
    batch: int = TIMING_BATCH,
) -> dict[str, Any]:
    """One line of the diagram: for each step, the CE steps per contraction, the seconds at
    ``batch`` contractions (and at batch 1 where ``batch_1``), and the largest force error of the
    case's contractions in the batched run against ``scheme`` at ``reference_dt``; and the change
    of that reference from a run at ``2 reference_dt`` (first order: about the coarser run's
    error, twice the reference's own)."""
    F_o = case.params(model).muscle.F_o
    reference = forces(case, model, reference_dt, scheme)
    change = max_error(case, forces(case, model, 2 * reference_dt, scheme), reference, F_o)
    rows = []
    for dt in steps:
        log(f"{case.name}, {model}, {scheme}, dt {dt:g} s")
        seconds, force = timed_forces(case, model, dt, batch, repeats, scheme)
        e = max_error(case, force, reference, F_o)
        row = {"dt_s": dt, "ce_steps": ce_steps(case.protocols[0], dt)}
        if batch_1:
            row["seconds_batch_1"] = timed_forces(case, model, dt, 1, repeats, scheme)[0]
        row |= {
            f"seconds_batch_{batch}": seconds,
            "max_error_N": e.N,
            "max_error_pct_Fo": e.pct_Fo,
            "where": {"contraction": e.contraction, "t_s": e.t_s},
        }
        rows.append(row)
    ratios = [
        a["max_error_N"] / b["max_error_N"]
        for a, b in itertools.pairwise(rows)
        if b["dt_s"] * 2 == a["dt_s"]
    ]
    return {
        "scheme": scheme,
        "rows": rows,
        "reference_change_pct_Fo": change.pct_Fo,
        "halving_ratios": ratios,
    }


def study(quick: bool = False) -> dict[str, Any]:
    """The benchmark's JSON document: ``cases[case]["models"][model][scheme]`` holds the steps,
    CE steps per contraction, seconds and the largest force errors (:func:`measure`)."""
    t0 = time.perf_counter()
    load_before = os.getloadavg()
    steps = QUICK_STEPS if quick else STEPS
    reference_dt = QUICK_REFERENCE_DT if quick else REFERENCE_DT
    repeats = QUICK_REPEATS if quick else REPEATS
    cases = [paper_case()]
    skipped = []
    if quick:
        skipped.append("the cat soleus trial and the work loop (full run only)")
    else:
        cases.append(work_loop_case())
        if CAT_RECORDING.exists():
            cases.append(cat_soleus_case())
        else:
            skipped.append(f"the cat soleus trial: {CAT_RECORDING.name} not found")
    out: dict[str, Any] = {
        "mode": "quick" if quick else "full",
        "reference_dt_s": reference_dt,
        "reference_check_dt_s": 2 * reference_dt,
        "timing_batch": TIMING_BATCH,
        "timing": (
            f"after compilation, jax.block_until_ready, median of {repeats} calls, one JAX "
            f"device, parameters as arguments; batch {TIMING_BATCH}: the set's contractions "
            "repeated; batch 1 (full run, paper ramps only): its first contraction"
        ),
        "error": "largest |F - F_ref| over every output sample of every contraction of the set",
        "documented_accuracy_pct_Fo": DOCUMENTED_ACCURACY_PCT_FO,
        "skipped": skipped,
        "cases": {},
    }
    for i, case in enumerate(cases):
        out["cases"][case.name] = {
            "contractions": len(case.protocols),
            "duration_s": [
                float(p.time[n - 1]) for p, n in zip(case.protocols, case.samples, strict=True)
            ],
            "sample_dt_s": case.protocols[0].sample_dt,
            "models": {
                model: {
                    scheme: measure(
                        case,
                        model,
                        scheme,
                        steps[scheme],
                        reference_dt,
                        repeats,
                        i == 0 and not quick,
                    )
                    for scheme in SCHEMES
                }
                for model in MODELS
            },
        }
    out["machine"] = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
    }
    out["at_documented_accuracy"] = at_accuracy(out)
    out["runtime_s"] = time.perf_counter() - t0
    return out


def summary(results: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """``run.py``'s ``work_precision`` field: per model, per scheme, the step sizes (s), and on the
    paper's ramps the CE steps per contraction, the seconds of a batch of
    :data:`TIMING_BATCH` and the largest force error (% ``F_o``); under ``cases`` the same three
    for every protocol set."""
    batch = results["timing_batch"]
    fields = {
        "ce_steps": "ce_steps",
        f"seconds_batch_{batch}": f"seconds_batch_{batch}",
        "max_error_pct_Fo": "max_error_pct_Fo",
    }
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for model in MODELS:
        out[model] = {}
        paper = results["cases"][PAPER_CASE]["models"][model]
        for scheme, line in paper.items():
            per_case = {
                name: {
                    k: [r[f] for r in case["models"][model][scheme]["rows"]]
                    for k, f in fields.items()
                }
                for name, case in results["cases"].items()
            }
            out[model][scheme] = {
                "dt_s": [r["dt_s"] for r in line["rows"]],
                **per_case[PAPER_CASE],
                "cases": per_case,
            }
    return out


def at_accuracy(results: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per model and scheme, on the paper's ramps: the coarsest step whose largest force error is
    at most :data:`DOCUMENTED_ACCURACY_PCT_FO` (``dt_s``, ``ce_steps``, ``max_error_pct_Fo``;
    None where no step of the run reaches it), and ``steps_ratio_vs_backward_euler``, the CE
    steps of :data:`BASELINE` over that step's."""
    out: dict[str, dict[str, Any]] = {}
    for model in MODELS:
        lines = results["cases"][PAPER_CASE]["models"][model]
        base_scheme, base_dt = BASELINE
        base = next(r for r in lines[base_scheme]["rows"] if r["dt_s"] == base_dt)
        out[model] = {}
        for scheme, line in lines.items():
            good = [r for r in line["rows"] if r["max_error_pct_Fo"] <= DOCUMENTED_ACCURACY_PCT_FO]
            if not good:
                out[model][scheme] = None
                continue
            r = max(good, key=lambda r: r["dt_s"])
            out[model][scheme] = {
                "dt_s": r["dt_s"],
                "ce_steps": r["ce_steps"],
                "max_error_pct_Fo": r["max_error_pct_Fo"],
                "steps_ratio_vs_backward_euler": base["ce_steps"] / r["ce_steps"],
            }
    return out


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def table(results: dict[str, Any]) -> str:
    """The Markdown table of every case, model, scheme and step."""
    batch = results["timing_batch"]
    lines = [
        f"Reference: the same scheme at dt = {results['reference_dt_s']:g} s; timings: "
        f"{results['timing']}",
        "",
        f"| case | model | scheme | dt (s) | CE steps | s, batch 1 | s, batch {batch} | "
        "max error (% F_o) | where | ratio per halving |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, case in results["cases"].items():
        for model, schemes in case["models"].items():
            for scheme, s in schemes.items():
                rows = s["rows"]
                for i, r in enumerate(rows):
                    prev = rows[i - 1] if i else None
                    ratio = (
                        f"{prev['max_error_N'] / r['max_error_N']:.2f}"
                        if prev and prev["dt_s"] == 2 * r["dt_s"]
                        else ""
                    )
                    where = f"{r['where']['contraction']}, t = {r['where']['t_s']:.3f} s"
                    lines.append(
                        f"| {name} | {model} | {scheme} | {r['dt_s']:g} | {r['ce_steps']:,} | "
                        f"{_cell(r.get('seconds_batch_1'))} | {r[f'seconds_batch_{batch}']:.4g} | "
                        f"{r['max_error_pct_Fo']:.4f} | {where} | {ratio} |"
                    )
    lines += ["", "| case | model | scheme | reference change when its dt is halved (% F_o) |"]
    lines.append("| --- | --- | --- | --- |")
    for name, case in results["cases"].items():
        for model, schemes in case["models"].items():
            for scheme, s in schemes.items():
                lines.append(
                    f"| {name} | {model} | {scheme} | {s['reference_change_pct_Fo']:.2e} |"
                )
    if results["skipped"]:
        lines += ["", "Skipped: " + "; ".join(results["skipped"])]
    lines += ["", f"machine: {results['machine']}, {results['runtime_s']:.0f} s"]
    return "\n".join(lines)


def figure(results: dict[str, Any], path: Path = FIGURE) -> None:
    """Log-log error against wall time (batch :data:`TIMING_BATCH`) and against CE steps: a row
    per case, a line per model and scheme, a marker per dt, the documented accuracy dashed."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = results["cases"]
    batch = results["timing_batch"]
    fig, axes = plt.subplots(len(cases), 2, figsize=(10, 3.2 * len(cases)), squeeze=False)
    every_dt = sorted({dt for steps in STEPS.values() for dt in steps})
    markers = {dt: "osD^vP*X"[i % 8] for i, dt in enumerate(every_dt)}
    colours = {"h": "tab:blue", "mh": "tab:orange", "ed": "tab:green"}
    styles = {"backward_euler": "-", "sdirk2": "--"}
    for row, (name, case) in zip(axes, cases.items(), strict=True):
        for model, schemes in case["models"].items():
            for scheme, s in schemes.items():
                rows = s["rows"]
                error = [r["max_error_pct_Fo"] for r in rows]
                costs = ([r[f"seconds_batch_{batch}"] for r in rows], [r["ce_steps"] for r in rows])
                for ax, cost in zip(row, costs, strict=True):
                    ax.plot(
                        cost,
                        error,
                        styles[scheme],
                        color=colours[model],
                        label=f"{model}, {scheme}",
                    )
                    for r, c, e in zip(rows, cost, error, strict=True):
                        ax.plot(c, e, markers.get(r["dt_s"], "x"), color=colours[model])
        xlabels = (f"wall time, batch {batch} (s)", "CE steps per contraction")
        for ax, xlabel in zip(row, xlabels, strict=True):
            ax.axhline(results["documented_accuracy_pct_Fo"], color="grey", ls=":", lw=1)
            ax.set(xscale="log", yscale="log", xlabel=xlabel, ylabel="max |F - F_ref| (% F_o)")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_title(name, fontsize=10)
        row[0].legend(fontsize=8)
    steps = ", ".join(f"{marker} {dt:g} s" for dt, marker in markers.items())
    fig.suptitle(
        f"markers: dt = {steps}\nsolid: backward Euler, dashed: SDIRK2; "
        "grey: the documented 0.15 % F_o",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps, coarser reference")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    args = parser.parse_args()
    results = study(args.quick)
    figure(results)
    print(json.dumps(results, indent=2) if args.json else table(results))


if __name__ == "__main__":
    main()

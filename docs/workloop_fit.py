"""Fit H, MH and ED to workloopR's twitch, tetanus and work loop (docs/workloop-tutorial.md).

Run from the project root: ``python docs/workloop_fit.py [--stage all|isometric|workloop]``.
Reads the recordings in place (``../shared/data/external/workloopr/``), prints every number the
tutorial quotes and writes ``docs/images/workloop-loops.png`` (measured and model loops) and
``docs/images/workloop-isometric.png`` (twitch and tetanus, measured and H).

Stage 1, isometric (H: an isometric contraction has no history to speak of): ``F_o``,
``tau_rise``, ``tau_decay`` and ``see_s`` from the twitch and the tetanus up to its peak, from
``rat_gm`` scaled to the tetanus (``scaled_start``); the result is
``data/workloopr/workloopr_muscle.json``. Stage 2, the work loop, cycles 4-6 (L0 to L0), on the
stage-1 constants (``RUNS``): H as it is, then H, MH and ED each with the activation time
constants refitted on the loop, MH and ED also with their own history amplitudes (H with the
activation refitted is the baseline without history). ``--stage workloop`` takes stage 1's
result from the file.

Pulses drive the activation through ``excitation_gate`` with ``T_e`` = ``EXCITATION_S`` (4 ms;
the tutorial gives the reason). ``dt`` is the recordings' sample interval, 0.1 ms.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

import fitting
import muscle_jax as mj
from muscle_jax.activation import excitation_gate
from muscle_jax.analysis.timing import isometric_timing
from muscle_jax.analysis.workloop import analyze_workloop
from muscle_jax.datasets import Dataset, Trial
from muscle_jax.errors import MuscleJaxError, SolverError
from muscle_jax.importers.ddf import read_ddf
from muscle_jax.params import params_to_values, with_values
from muscle_jax.protocols import Protocol

#: The recordings, relative to the project root (``--recordings`` to read them elsewhere).
RECORDINGS = Path("../shared/data/external/workloopr")
PARAMS = Path("data/workloopr/workloopr_muscle.json")
IMAGES = Path("docs/images")
#: The MTC length at the recordings' lever zero (and of the isometric trials), mm: rat_gm's
#: optimum, l_oce + l_osee + its SEE stretch at F_o (14.2 + 30.8 + 1.54).
L_MTC = 46.54
#: Integration step = the recordings' sample interval (10 kHz), s.
DT = 1e-4
#: The step and Newton iterations of every simulation whose numbers are reported, and the step of
#: the work-loop fits: at ``DT`` the CE-SEE balance is not solved at the first sample of the work
#: loop's pulse trains (the tutorial gives the residuals); at 25 us with 8 iterations it is.
CHECK_DT = 2.5e-5
CHECK_ITERATIONS = 8
#: Excitation time of one pulse, s: just above the 275 Hz tetanus's inter-pulse interval
#: (3.6 ms), so that its train and the work loop's 300 Hz trains give an unbroken gate.
EXCITATION_S = 0.004
#: The work loop's gear ratio (docs/ddf.md) and the cycles fitted and analysed (L0 to L0).
GEAR_RATIO = 2.0
CYCLES = (4, 5, 6)
ISOMETRIC_FREE = ("F_o", "tau_rise", "tau_decay", "see_s")
#: The work-loop runs, each on the isometric fit's element constants. H as it is (no constant
#: fitted to the loop: how far the isometric constants carry). Then each model with the same
#: activation time constants free on the loop, plus its own history constants: H nothing more (the
#: baseline without history); MH the length-independent amplitude ``h_j`` of each Eq 6 pair (``f_j``
#: and ``h_j`` are not both identifiable on one loop; Table 1's rates and ``f_j`` at
#: ``HISTORY_START_FRACTION`` of Table 1 kept); ED the amplitudes ``B`` (7 ms decay) and ``D``
#: (permanent) of its kernel, one of each pair the loop cannot tell apart (``A`` with ``D``, ``B``
#: with ``C``), Table 2's rates kept as in the paper's Sect. 2.4. MH and ED start from H's
#: activation refit and from ``HISTORY_START_FRACTION`` of their amplitudes. MH's amplitudes are
#: also fitted alone, on H's refitted activation (fewer free constants).
ACTIVATION = ("tau_rise", "tau_decay")
RUNS = (
    ("h", "H, isometric constants", ()),
    ("h", "H, activation fitted", ACTIVATION),
    ("mh", "MH, activation + h_ec, h_co fitted", (*ACTIVATION, "h_ec", "h_co")),
    ("mh", "MH, h_ec, h_co fitted on H's activation", ("h_ec", "h_co")),
    ("ed", "ED, activation + B, D fitted", (*ACTIVATION, "B", "D")),
)
STEPS = 60
#: The work-loop fits' most steps and integration step: they run at ``CHECK_DT``, so that they
#: minimise the loss of the simulation that is checked (at ``DT`` the fitted constants of MH and ED
#: ended where the check at ``CHECK_DT`` is not solved, docs/workloop-tutorial.md).
LOOP_STEPS = 100
#: MH's and ED's history amplitudes start at this fraction of Table 1's (MH) and ``ed_default``'s
#: (ED): Table 1's own values (fitted to ramps of at most 4 l_oce/s) clip the CE velocity at its
#: bound on most samples of this loop.
HISTORY_START_FRACTION = 0.1
HISTORY_AMPLITUDES = {"mh": ("f_ec", "h_ec", "f_co", "h_co"), "ed": ("A", "B", "C", "D")}
#: ED's kernel amplitudes and ``xi_ec`` as ``ed_default`` held them when this tutorial was run,
#: fitted before the paper recipe kept the amplitudes positive (docs/model.md, choice 15): the
#: tutorial's ED run starts from them, so that its numbers stay reproducible.
TUTORIAL_ED = {"A": 0.944462, "B": -48.233991, "C": 296.508041, "D": 0.154782, "xi_ec": 2.552033}


def default_set(model: str) -> mj.Params:
    """``model``'s default parameter set as this tutorial ran it (ED: :data:`TUTORIAL_ED`)."""
    params = mj.load_params(None, model=model)
    return with_values(params, TUTORIAL_ED) if model == "ed" else params


def passive_pee_p(params: mj.Params, force_N: float, l_m: float) -> float:
    """Eq 2's ``p`` that gives ``force_N`` of passive force at MTC length ``l_m`` (mm)."""
    return force_N / float(np.exp(float(params.muscle.pee_r) * l_m))


def recording_trial(folder: Path, name: str, params: mj.Params, *, gear_ratio: float, centre: bool):
    """A trial of a recording, its MTC length ``L_MTC`` plus the lever's position, the pulses as
    an excitation gate, and as the trial's PEE the passive force before the first pulse.

    ``centre``: for a lever held isometric (twitch, tetanus), its position less its mean before
    the pulse, so that the muscle sits at ``L_MTC`` wherever the file's zero is; otherwise (the
    work loop) the position as recorded, the lever's zero at ``L_MTC``.
    """
    rec = read_ddf(folder / name, gear_ratio=gear_ratio)
    before = rec.time_s < rec.pulse_onsets_s[0]
    l_m = L_MTC + rec.length_mm - (rec.length_mm[before].mean() if centre else 0.0)
    gate = excitation_gate(rec.stim, DT, EXCITATION_S)
    # The resting active state Q_min adds Q_min F_o (CE near l_oce) to the passive force.
    rest = float(rec.force_N[before].mean()) - float(params.muscle.Q_min * params.muscle.F_o)
    pee_p = passive_pee_p(params, rest, float(l_m[before].mean()))
    trial = Trial(
        Path(name).stem, Path(name).stem, Protocol(rec.time_s, l_m, gate, DT), rec.force_N, {}
    )
    return rec, trial, {"pee_p": pee_p}


def cut(trial: Trial, n: int) -> Trial:
    """The first ``n`` samples of a trial (the simulation is causal: the same as a zero weight
    on the rest, without simulating it)."""
    p = trial.protocol
    protocol = Protocol(p.time[:n], p.l_m[:n], p.stimulation[:n], p.sample_dt)
    return Trial(trial.id, trial.subject, protocol, trial.force[:n], trial.info)


def dataset(folder: Path, trials, subjects) -> Dataset:
    return Dataset(
        "unknown muscle (workloopR examples)", None, str(folder), False, subjects, tuple(trials)
    )


def simulated(model: str, params: mj.Params, trial: Trial, subject: dict) -> np.ndarray:
    """The model's force over the whole trial, N, at ``CHECK_DT`` with ``CHECK_ITERATIONS``;
    raises ``SolverError`` where a CE step did not solve its force balance (as the CLI refuses
    to write such a result)."""
    p = with_values(params, subject)
    trace = mj.simulate(model, p, trial.protocol, dt=CHECK_DT, iterations=CHECK_ITERATIONS)
    status = mj.solver_status(trace, [f"{model.upper()} on {trial.id}"])
    if not status.converged:
        raise SolverError(status.message())
    return np.asarray(trace.F)


def report_fit(label: str, result, wall_s: float) -> None:
    print(f"{label}: {result.steps} steps, converged {result.converged}, {wall_s:.1f} s")
    if result.message:
        print(f"  {result.message}")
    if not result.solver.converged:
        print(f"  solver: {result.solver.message()}")
    for name, value in result.values.items():
        print(f"  {name} = {value:.6g} +/- {result.uncertainty.stderr[name]:.3g}")
    for name, why in result.uncertainty.unidentifiable.items():
        print(f"  not identifiable: {name}: {why}")
    corr = np.asarray(result.uncertainty.correlation)
    pairs = [(abs(corr[i, j]), i, j) for i in range(len(corr)) for j in range(i)]
    if pairs:
        _, i, j = max(pairs)
        names = result.uncertainty.names
        print(f"  largest correlation: {names[i]}, {names[j]} {corr[i, j]:+.2f}")
    trials = ", ".join(f"{k} {v:.4f} N" for k, v in result.per_trial_rmse_N.items())
    print(
        f"  RMSE {np.sqrt(result.loss):.4f} N over the fitted samples; "
        f"{result.rmse_N:.4f} N over all ({trials})"
    )


def timing_line(label: str, time_s, force_N, stim) -> str:
    """workloopR's default timing points (``isometric_timing``), times from the stimulation."""
    t = isometric_timing(time_s, force_N, stim).as_dict()
    ms = {
        k: 1e3 * (v - t["time_stim_s"])
        for k, v in t.items()
        if k.startswith("time_") and k != "time_stim_s"
    }
    times = ", ".join(f"{k[5:-2]} {v:.1f}" for k, v in ms.items())
    return (
        f"  {label:8s} peak {t['force_peak_N']:.3f} N (at stimulation {t['force_stim_N']:.3f} N); "
        f"ms after stimulation: {times}"
    )


def scaled_start(folder: Path) -> mj.Params:
    """``rat_gm`` with ``F_o`` the tetanus's active peak (its force above the passive force
    before the train) and ``see_s`` for the same 5 % SEE strain at that ``F_o``."""
    rat = mj.load_params("rat_gm", model="h")
    rec = read_ddf(folder / "tetanus.ddf")
    F_o = float(np.max(rec.force_N) - rec.force_N[rec.time_s < rec.pulse_onsets_s[0]].mean())
    see_s = F_o / (0.05 * float(rat.muscle.l_osee)) ** 2
    print(f"start: rat_gm with F_o = {F_o:.4f} N (tetanus active peak), see_s = {see_s:.4f} N/mm^2")
    return with_values(rat, {"F_o": F_o, "see_s": see_s})


def isometric_stage(folder: Path, start: mj.Params) -> mj.Params:
    """H on the twitch and the tetanus up to its peak force. The trials' passive force is their
    rest force less ``Q_min F_o``, which needs ``F_o``: the fit runs twice, the second time
    from the first's constants with the passive force set from them."""
    params = start
    for run in (1, 2):
        recs, trials, subjects = {}, [], {}
        for name in ("twitch.ddf", "tetanus.ddf"):
            rec, trial, subject = recording_trial(folder, name, params, gear_ratio=1.0, centre=True)
            recs[trial.id], subjects[trial.id] = (rec, trial), subject
            # The tetanus to its peak: its force then falls while the train goes on.
            peak = int(np.argmax(rec.force_N)) + 1
            trials.append(cut(trial, peak) if trial.id == "tetanus" else trial)
        batches = fitting.make_batches(dataset(folder, trials, subjects), params)
        t0 = time.perf_counter()
        result = fitting.fit(
            "h", params, batches, ISOMETRIC_FREE, optimizer="lm", steps=STEPS, dt=DT
        )
        report_fit(
            f"isometric, H, twitch + tetanus to its peak, run {run}",
            result,
            time.perf_counter() - t0,
        )
        params = result.params
    fig = Figure(figsize=(10, 3.5))
    # The predictions: each trial's passive force from the fitted constants, the whole tetanus.
    for tid in list(recs):
        rec, trial, subjects[tid] = recording_trial(
            folder, f"{tid}.ddf", params, gear_ratio=1.0, centre=True
        )
        recs[tid] = (rec, trial)
    axes = fig.subplots(1, 2)
    for ax, (tid, (rec, trial)) in zip(axes, recs.items(), strict=True):
        model = simulated("h", result.params, trial, subjects[tid])
        peak = float(np.max(rec.force_N))
        rmse = float(np.sqrt(np.mean((model - rec.force_N) ** 2)))
        print(f"{tid} (whole recording): RMSE {rmse:.4f} N ({100 * rmse / peak:.1f} % of peak)")
        print(timing_line("measured", rec.time_s, rec.force_N, rec.stim))
        print(timing_line("H", rec.time_s, model, rec.stim))
        window = (rec.time_s > 0.08) & (rec.time_s < 0.3)
        ax.plot(1e3 * rec.time_s[window], rec.force_N[window], "k", lw=1, label="measured")
        ax.plot(1e3 * rec.time_s[window], model[window], "C0", lw=1, label="H")
        ax.set(title=f"{tid}.ddf", xlabel="time (ms)", ylabel="force (N)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(IMAGES / "workloop-isometric.png", dpi=110)
    return result.params


def workloop_stage(folder: Path, elements: mj.Params) -> None:
    rec, trial, subject = recording_trial(
        folder, "workloop.ddf", elements, gear_ratio=GEAR_RATIO, centre=False
    )
    measured = analyze_workloop(
        rec.time_s,
        rec.length_mm,
        rec.force_N,
        cycle_frequency_Hz=28.0,
        cycles=CYCLES,
        convention="workloopr",
    )
    first, last = measured.boundaries[CYCLES[0] - 1], measured.boundaries[CYCLES[-1]]
    fitted = cut(trial, last + 1)
    # Weight 0 before cycle 4: the loss is over cycles 4-6 only.
    windows = [(0.0, rec.time_s[first] - DT / 2, 0.0)]
    span = slice(first, last + 1)
    peak = float(np.max(rec.force_N[span]))
    print(
        f"work loop, cycles {CYCLES[0]}-{CYCLES[-1]} (samples {first}-{last}), workloopR convention"
    )
    print("  measured work: " + ", ".join(f"{c.work_J * 1e3:.3f}" for c in measured.cycles) + " mJ")
    loops = {}
    activation = {}
    for model, label, free in RUNS:
        start = default_set(model)
        start = with_values(
            start,
            {k: v for k, v in params_to_values(elements).items() if k in start.muscle._fields},
        )
        if model in HISTORY_AMPLITUDES:
            values = params_to_values(start)
            start = with_values(
                start,
                {k: HISTORY_START_FRACTION * values[k] for k in HISTORY_AMPLITUDES[model]}
                | activation,
            )
        params = start
        if free:
            batches = fitting.make_batches(
                dataset(folder, [fitted], {"workloop": subject}), start, windows=windows
            )
            t0 = time.perf_counter()
            try:
                result = fitting.fit(
                    model, start, batches, free, optimizer="lm", steps=LOOP_STEPS, dt=CHECK_DT
                )
            except MuscleJaxError as exc:
                print(f"work loop, {label}: refused after {time.perf_counter() - t0:.1f} s: {exc}")
                loops[label] = "fit refused"
                continue
            report_fit(f"work loop, {label}", result, time.perf_counter() - t0)
            params = result.params
            if model == "h" and free == ACTIVATION:
                activation = {k: result.values[k] for k in ACTIVATION}
        try:
            model_force = simulated(model, params, fitted, subject)
        except SolverError as exc:
            print(f"  {label}: not solved: {exc}")
            loops[label] = "not solved"
            continue
        # Cycles 4-6 use samples up to ``last`` only; the measured force after it keeps the
        # cycle boundaries, which the length alone sets, those of the whole recording.
        force = np.concatenate([model_force, rec.force_N[last + 1 :]])
        loop = analyze_workloop(
            rec.time_s,
            rec.length_mm,
            force,
            cycle_frequency_Hz=28.0,
            cycles=CYCLES,
            convention="workloopr",
        )
        if not np.array_equal(loop.boundaries, measured.boundaries):
            raise RuntimeError("the model's cycles are not the recording's")
        rmse = float(np.sqrt(np.mean((force[span] - rec.force_N[span]) ** 2)))
        works = ", ".join(f"{c.work_J * 1e3:.3f}" for c in loop.cycles)
        off = ", ".join(
            f"{100 * (c.work_J / m.work_J - 1):+.0f}"
            for c, m in zip(loop.cycles, measured.cycles, strict=True)
        )
        print(
            f"  {label}: work {works} mJ ({off} % against measured); force RMSE over "
            f"cycles 4-6 {rmse:.4f} N ({100 * rmse / peak:.1f} % of peak)"
        )
        loops[label] = force
    fig = Figure(figsize=(3.6 * len(loops), 3.6))
    axes = fig.subplots(1, len(loops), sharey=True)
    length = rec.length_mm[span]
    for ax, (label, force) in zip(axes, loops.items(), strict=True):
        ax.plot(length, rec.force_N[span], "k", lw=1, label="measured")
        if isinstance(force, str):
            ax.text(0.5, 0.3, force, transform=ax.transAxes, ha="center", color="C3")
        else:
            ax.plot(length, force[span], "C3", lw=1, label=label.split(",")[0])
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("position after gear ratio (mm)")
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("force (N)")
    fig.suptitle("workloop.ddf, cycles 4-6 (L0 to L0), gear ratio 2: measured and model loops")
    fig.tight_layout()
    fig.savefig(IMAGES / "workloop-loops.png", dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", choices=("all", "isometric", "workloop"), default="all")
    parser.add_argument("--recordings", type=Path, default=RECORDINGS)
    args = parser.parse_args()
    print(
        f"{jax.device_count()} JAX device(s): {jax.devices()[0].platform}; "
        f"dt = {DT} s, T_e = {EXCITATION_S} s"
    )
    t0 = time.perf_counter()
    if args.stage in ("all", "isometric"):
        elements = isometric_stage(args.recordings, scaled_start(args.recordings))
    else:
        elements = mj.load_params(PARAMS, model="h")
    if args.stage in ("all", "workloop"):
        workloop_stage(args.recordings, elements)
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

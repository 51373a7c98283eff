"""The paper's figures and its Sect. 4.1 comparison, regenerated from the models and a dataset:
what ``muscle-jax reproduce`` writes.

Two kinds of content, kept apart:

- **The models' own behaviour** (Figs 3a, 4, 5 and the seven findings of the paper, model spec
  §7): each model with its default parameter set (:data:`muscle_jax.params.DEFAULT_SETS`, on the
  rat GM elements of Table 3), driven by the paper's protocols (:func:`muscle_jax.paper_ramps`).
  Each finding is a computed statement: numbers from this run, and whether the paper's claim
  holds for them by the same criteria as ``tests/test_findings.py``.
- **The models against a dataset** (Figs 2, 3b and the Sect. 4.1 table): every isokinetic trial
  simulated from its recorded MTC length and stimulation, with its subject's element constants
  (:func:`muscle_jax.subject_muscle`) and the model's default history constants. Errors are
  ``|F_model - F_data|`` (N) at mid-ramp and just before stimulation ends, single samples, as
  :class:`muscle_jax.SweepRow` takes them; in % ``F_o`` with the trial's own ``F_o``.

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from muscle_jax.datasets import Dataset, Trial, model_protocol, subject_muscle
from muscle_jax.errors import DatasetError
from muscle_jax.models import MODELS, Params
from muscle_jax.params import DEFAULT_SETS, load_params
from muscle_jax.protocols import Ramp, isometric_reference, paper_ramps, stack
from muscle_jax.simulate import DEFAULT_DT, Trace
from muscle_jax.status import solver_status
from muscle_jax.sweep import SweepRow, isokinetic_sweep, sweep

#: The models in the order the report shows them, their labels and line colours.
MODEL_ORDER = ("h", "mh", "ed")
LABEL = {"h": "H", "mh": "MH", "ed": "ED"}
COLOR = {"h": "C0", "mh": "C3", "ed": "C2"}
#: The figures the report holds, by file name.
FIGURES = ("fig2.png", "fig3.png", "fig4.png", "fig5a.png", "fig5b.png")
#: The role of the dataset trials the models are scored on.
ISOKINETIC_ROLE = "isokinetic"
#: Finding 3 (no figure of the paper): at one velocity (mm/s), ramps of several amplitudes (mm).
AMPLITUDE_RAMPS = {"shortening": (-27.0, (1.0, 2.0, 3.0)), "stretch": (8.0, (0.4, 0.8, 1.2))}

# Criteria of the findings, as tests/test_findings.py states them (fractions of F_o, times in s).
#: Finding 1: 50 ms after the ramp, H's difference from its isometric reference is below half its
#: value at ramp end; from 150 ms after the ramp on it stays within 1 % F_o.
H_HALF_S, H_SETTLE_S, H_SETTLED = 0.05, 0.15, 0.01
#: Finding 2: depression and enhancement larger than 3 % F_o.
HISTORY_MIN = 0.03
#: Finding 3: each step up in amplitude grows the effect by more than 0.5 % F_o.
AMPLITUDE_STEP_MIN = 0.005
#: Finding 5: MH's depression at the end of the after-period is under 25 % of its value 50 ms
#: after the ramp; ED's is beyond 2 % F_o, decays over the last 300 ms at under 25 % of MH's
#: |T_co|, and equals the permanent term ``F_o Q D dX_D`` within 10 %.
EARLY_S, TRANSIENT_FRACTION = 0.05, 0.25
PERMANENT_MIN, PERMANENT_WINDOW_S, PERMANENT_RATE_FRACTION, D_TOLERANCE = 0.02, 0.3, 0.25, 0.1
#: Finding 6: mid-ramp force below 30 % of isometric at the fastest shortening, above 110 % at
#: the fastest stretch.
FV_SHORTENING_MAX, FV_STRETCH_MIN = 0.3, 1.1
#: Finding 7: at the fastest shortening ED's mid-ramp force is below MH's by more than 5 % F_o and
#: its depression more than twice MH's; at the slowest, under 1.25 times MH's.
ED_MID_GAP, ED_FAST_RATIO, ED_SLOW_RATIO = 0.05, 2.0, 1.25


@dataclass(frozen=True)
class RampRun:
    """One simulated ramp: its summary row and the traces (unbatched, NumPy) of the ramp and of
    the isometric contraction at its final length."""

    ramp: Ramp
    row: SweepRow
    trace: Trace
    reference: Trace

    def index(self, t: float) -> int:
        """The sample index of time ``t`` (s)."""
        time = np.asarray(self.trace.time)
        return round((t - time[0]) / (time[1] - time[0]))

    @property
    def difference(self) -> np.ndarray:
        """Force minus the isometric reference force (N), per sample."""
        return np.asarray(self.trace.F) - np.asarray(self.reference.F)


@dataclass(frozen=True)
class TrialRun:
    """One dataset trial and each model's simulation of it (forces in N, one per sample).

    Attributes:
      F_o: the trial's subject's maximal isometric force (N).
      mid, after: sample indices of mid-ramp and of the end of stimulation.
      F, F_ref: per model, the simulated force of the trial and of the isometric contraction at its
        final length with the same stimulation.
    """

    trial: Trial
    ramp: Ramp
    F_o: float
    mid: int
    after: int
    F: dict[str, np.ndarray]
    F_ref: dict[str, np.ndarray]

    @property
    def force(self) -> np.ndarray:
        """The recorded force (N)."""
        return np.asarray(self.trial.force)


class ErrorRow(NamedTuple):
    """The Sect. 4.1 comparison of one model: absolute force errors over the isokinetic trials,
    at mid-ramp and just before stimulation ends (N, and % of each trial's ``F_o``)."""

    model: str
    params: str
    trials: int
    mid_mean_N: float
    mid_max_N: float
    mid_mean_pct: float
    mid_max_pct: float
    after_mean_N: float
    after_max_N: float
    after_mean_pct: float
    after_max_pct: float


@dataclass(frozen=True)
class Finding:
    """One of the paper's findings (model spec §7), checked on this run's numbers.

    Attributes:
      number: 1-7, as in the spec.  claim: what the paper found.  figure: where it shows.
      evidence: the numbers of this run, in words.  holds: whether the claim holds for them.
      values: the numbers (N unless the key says otherwise).
    """

    number: int
    claim: str
    figure: str
    evidence: str
    holds: bool
    values: dict[str, float]

    @property
    def verdict(self) -> str:
        """A check mark, or "does not hold"."""
        return "✓ holds" if self.holds else "✗ does not hold"


@dataclass(frozen=True)
class Report:
    """What :func:`build_report` makes: ``report.md`` text, its figures by file name, the
    Sect. 4.1 table (overall and per velocity) and the findings."""

    markdown: str
    figures: dict[str, Figure]
    table: list[ErrorRow]
    by_velocity: list[dict[str, float]]
    findings: list[Finding]
    dt: float
    data: str
    note: str

    def document(self) -> dict[str, Any]:
        """The table and findings as one JSON-ready object (units in the keys)."""
        return {
            "data": self.data,
            "dt_s": self.dt,
            "note": self.note,
            "table": [r._asdict() for r in self.table],
            "by_velocity": self.by_velocity,
            "findings": [
                {
                    "number": f.number,
                    "claim": f.claim,
                    "figure": f.figure,
                    "evidence": f.evidence,
                    "holds": bool(f.holds),
                    "values": {k: float(v) for k, v in f.values.items()},
                }
                for f in self.findings
            ],
        }


# --- simulations -------------------------------------------------------------------------------


def _unbatch(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda a: np.asarray(a[i]), tree)


def run_ramps(
    model: str, params: Params, ramps: dict[str, Ramp], *, dt: float = DEFAULT_DT
) -> dict[str, RampRun]:
    """Simulate ``ramps`` (by name) and their isometric references in one compiled call
    (:func:`muscle_jax.isokinetic_sweep`, padded to the longest); SolverError where unsolved."""
    names = list(ramps)
    result = isokinetic_sweep(model, params, [ramps[n] for n in names], dt=dt)
    result.status.check()
    traces, references = jax.device_get((result.traces, result.references))
    return {
        name: RampRun(ramps[name], result.rows[i], _unbatch(traces, i), _unbatch(references, i))
        for i, name in enumerate(names)
    }


def trial_ramp(trial: Trial) -> Ramp:
    """The :class:`Ramp` a trial's manifest describes (keys ``velocity_mm_s``, ``duration_s``,
    ``start_s``, ``after_s``, ``stim_on_s``); raises :class:`DatasetError` naming the trial and the
    key that is missing or not a number."""
    info = trial.info
    values = {}
    for key in ("velocity_mm_s", "duration_s", "start_s", "after_s", "stim_on_s"):
        value = info.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DatasetError(
                f"trial {trial.id!r}: an {ISOKINETIC_ROLE} trial's protocol needs the number "
                f"{key!r}, got {value!r}"
            )
        values[key] = float(value)
    time = np.asarray(trial.protocol.time)
    stim_off = values["start_s"] + values["duration_s"] + values["after_s"]
    relaxation = float(time[-1]) - stim_off
    if relaxation < 0:
        raise DatasetError(
            f"trial {trial.id!r}: the recording ends at {time[-1]:g} s, before stimulation ends "
            f"({stim_off:g} s)"
        )
    try:
        return Ramp(
            values["velocity_mm_s"],
            values["duration_s"],
            values["start_s"],
            values["after_s"],
            values["stim_on_s"],
            relaxation,
        )
    except ValueError as exc:
        raise DatasetError(f"trial {trial.id!r}: {exc}") from None


def isokinetic_trials(dataset: Dataset) -> list[tuple[Trial, Ramp]]:
    """The dataset's trials with role ``isokinetic`` and the ramps they describe."""
    trials = [t for t in dataset.trials if t.info.get("role") == ISOKINETIC_ROLE]
    if not trials:
        where = dataset.root if dataset.root is not None else "the dataset"
        raise DatasetError(
            f"{where}: no trial has the role {ISOKINETIC_ROLE!r}; the report compares the models "
            "with isokinetic ramps"
        )
    return [(t, trial_ramp(t)) for t in trials]


def run_trials(
    model: str,
    params: Params,
    dataset: Dataset,
    trials: Sequence[tuple[Trial, Ramp]],
    *,
    dt: float = DEFAULT_DT,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per trial id, the simulated force (N) of the trial's recorded protocol and of the isometric
    contraction at its final length, with the subject's element constants in ``params``.

    Trials of one recording length run in one ``vmap``-ped call over protocols and parameters;
    :class:`~muscle_jax.errors.SolverError` where a simulation is not solved."""
    groups: dict[tuple[int, float], list[tuple[Trial, Ramp]]] = {}
    for trial, ramp in trials:
        key = (len(trial.protocol.time), trial.protocol.sample_dt)
        groups.setdefault(key, []).append((trial, ramp))
    out = {}
    for group in groups.values():
        protocols = [model_protocol(t) for t, _ in group]
        protocols += [isometric_reference(r, model_protocol(t)) for t, r in group]
        own = [params._replace(muscle=subject_muscle(dataset, t, params.muscle)) for t, _ in group]
        stacked = jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *(own + own))
        traces = sweep(model, stacked, stack(protocols), over="both", dt=dt)
        solver_status(traces, [f"{model} trial {t.id}" for t, _ in group] * 2).check()
        force = np.asarray(traces.F)
        for i, (trial, _) in enumerate(group):
            out[trial.id] = (force[i], force[len(group) + i])
    return out


def _sample(trial: Trial, t: float) -> int:
    """The index of the sample at time ``t`` (s), which must lie in the recording."""
    time = np.asarray(trial.protocol.time)
    k = round((t - time[0]) / trial.protocol.sample_dt)
    if not 0 <= k < len(time):
        raise DatasetError(f"trial {trial.id!r}: {t:g} s lies outside the recording")
    return k


# --- the Sect. 4.1 table -----------------------------------------------------------------------


def error_table(runs: Sequence[TrialRun], params_names: dict[str, str]) -> list[ErrorRow]:
    """Mean and largest ``|F_model - F_data|`` over the trials, at mid-ramp and just before
    stimulation ends, in N and in % of each trial's ``F_o``."""
    rows = []
    for model in MODEL_ORDER:
        mid = np.array([abs(r.F[model][r.mid] - r.force[r.mid]) for r in runs])
        after = np.array([abs(r.F[model][r.after] - r.force[r.after]) for r in runs])
        F_o = np.array([r.F_o for r in runs])
        rows.append(
            ErrorRow(
                model=model,
                params=params_names[model],
                trials=len(runs),
                mid_mean_N=float(mid.mean()),
                mid_max_N=float(mid.max()),
                mid_mean_pct=float(np.mean(100 * mid / F_o)),
                mid_max_pct=float(np.max(100 * mid / F_o)),
                after_mean_N=float(after.mean()),
                after_max_N=float(after.max()),
                after_mean_pct=float(np.mean(100 * after / F_o)),
                after_max_pct=float(np.max(100 * after / F_o)),
            )
        )
    return rows


def _by_velocity(runs: Sequence[TrialRun]) -> dict[float, list[TrialRun]]:
    groups: dict[float, list[TrialRun]] = {}
    for r in sorted(runs, key=lambda r: r.ramp.velocity):
        groups.setdefault(r.ramp.velocity, []).append(r)
    return groups


def velocity_table(runs: Sequence[TrialRun]) -> list[dict[str, float]]:
    """Per ramp velocity, the mean ``|F_model - F_data|`` (N) of each model at mid-ramp and just
    before stimulation ends."""
    rows = []
    for velocity, group in _by_velocity(runs).items():
        row = {"velocity_mm_s": velocity, "trials": float(len(group))}
        for model in MODEL_ORDER:
            row[f"{model}_mid_N"] = float(
                np.mean([abs(r.F[model][r.mid] - r.force[r.mid]) for r in group])
            )
            row[f"{model}_after_N"] = float(
                np.mean([abs(r.F[model][r.after] - r.force[r.after]) for r in group])
            )
        rows.append(row)
    return rows


# --- the findings ------------------------------------------------------------------------------


def _signed(values: Sequence[tuple[float, float]]) -> str:
    """``"-1.69 N (-60 mm/s), ..."`` from ``(velocity, force)`` pairs."""
    return ", ".join(f"{f:+.2f} N ({v:+g} mm/s)" for v, f in values)


def finding_1(h: dict[str, RampRun], F_o: float) -> Finding:
    """H has no history: its force minus the isometric reference halves within 50 ms of the ramp
    and stays within 1 % ``F_o`` from 150 ms on (Fig. 5B ramps, 600 ms after-period)."""
    parts: list[str] = []
    values: dict[str, float] = {}
    holds = True
    for name, run in h.items():
        diff = run.difference
        r = run.ramp
        at_end = abs(diff[run.index(r.end)])
        half = abs(diff[run.index(r.end + H_HALF_S)])
        settled = float(
            np.max(np.abs(diff[run.index(r.end + H_SETTLE_S) : run.index(r.stim_off) + 1]))
        )
        holds = holds and half < 0.5 * at_end and settled < H_SETTLED * F_o
        v = f"{r.velocity:+g} mm/s"
        values |= {
            f"{v} at ramp end": at_end,
            f"{v} 50 ms later": half,
            f"{v} settled max": settled,
        }
        parts.append(
            f"{name}: |F - F_iso| {at_end:.3f} N at ramp end, {half:.3f} N 50 ms later, at most "
            f"{settled:.4f} N ({100 * settled / F_o:.2f} % F_o) from 150 ms after the ramp to the "
            "end of stimulation"
        )
    return Finding(
        1,
        "H has no history: after a ramp, force returns to the isometric force at the new length "
        "(within about 50 ms) and stays there.",
        "Fig. 5B",
        "; ".join(parts)
        + f". Criterion: halved within 50 ms, then within {100 * H_SETTLED:g} % F_o "
        f"({H_SETTLED * F_o:.3f} N).",
        holds,
        values,
    )


def finding_2(fig3: dict[str, dict[str, RampRun]], F_o: dict[str, float]) -> Finding:
    """MH and ED: after every shortening ramp of Fig. 3 the after-period force is below the
    isometric one by more than 3 % ``F_o``; after every stretch, above it by as much."""
    parts: list[str] = []
    values: dict[str, float] = {}
    holds = True
    for model in ("mh", "ed"):
        pairs = []
        for run in sorted(fig3[model].values(), key=lambda r: r.ramp.velocity):
            change = run.row.force_after_N - run.row.force_isometric_after_N
            limit = HISTORY_MIN * F_o[model]
            holds = holds and (change < -limit if run.ramp.velocity < 0 else change > limit)
            pairs.append((run.ramp.velocity, change))
            values[f"{model} {run.ramp.velocity:+g} mm/s"] = change
        parts.append(f"{LABEL[model]}: {_signed(pairs)}")
    limit = HISTORY_MIN * F_o["mh"]
    return Finding(
        2,
        "MH and ED: shortening depresses and stretch enhances the isometric after-period force.",
        "Fig. 3A (right)",
        "After-period force minus the isometric reference: "
        + "; ".join(parts)
        + f". Criterion: beyond ∓{100 * HISTORY_MIN:g} % F_o (∓{limit:.3f} N) at every velocity.",
        holds,
        values,
    )


def finding_3(amp: dict[str, dict[str, RampRun]], F_o: dict[str, float]) -> Finding:
    """MH and ED: at one velocity, depression grows with the amplitude of shortening and
    enhancement with the amplitude of stretch, by more than 0.5 % ``F_o`` per step."""
    parts: list[str] = []
    values: dict[str, float] = {}
    holds = True
    for model in ("mh", "ed"):
        for kind, (velocity, amplitudes) in AMPLITUDE_RAMPS.items():
            effect = [
                abs(
                    amp[model][_amplitude_name(velocity, a)].row.force_after_N
                    - amp[model][_amplitude_name(velocity, a)].row.force_isometric_after_N
                )
                for a in amplitudes
            ]
            holds = holds and bool(np.all(np.diff(effect) > AMPLITUDE_STEP_MIN * F_o[model]))
            what = "depression" if kind == "shortening" else "enhancement"
            for a, e in zip(amplitudes, effect, strict=True):
                values[f"{model} {what} {velocity:+g} mm/s {a:g} mm"] = e
            parts.append(
                f"{LABEL[model]} {what} at {velocity:+g} mm/s after "
                + ", ".join(f"{a:g}" for a in amplitudes)
                + " mm: "
                + ", ".join(f"{e:.3f}" for e in effect)
                + " N"
            )
    return Finding(
        3,
        "At one velocity, depression grows with the amplitude of shortening, and enhancement "
        "with the amplitude of stretch.",
        "Fig. 4C",
        "; ".join(parts)
        + f". Criterion: each step up in amplitude adds more than {100 * AMPLITUDE_STEP_MIN:g} % "
        f"F_o ({AMPLITUDE_STEP_MIN * F_o['mh']:.4f} N).",
        holds,
        values,
    )


def _depression(run: RampRun) -> float:
    return run.row.force_isometric_after_N - run.row.force_after_N


def finding_4(fig4: dict[str, dict[str, RampRun]]) -> Finding:
    """Equal distance at two speeds: MH depresses less after the fast ramp, ED more."""
    dep = {}
    for model in ("mh", "ed"):
        fast, slow = sorted(fig4[model].values(), key=lambda r: r.ramp.velocity)
        dep[model] = (fast, slow, _depression(fast), _depression(slow))
    mh_fast, mh_slow, mh_f, mh_s = dep["mh"]
    _, _, ed_f, ed_s = dep["ed"]
    holds = 0 < mh_f < mh_s and ed_f > ed_s > 0
    v_fast, v_slow = mh_fast.ramp.velocity, mh_slow.ramp.velocity
    return Finding(
        4,
        "Equal distance (4 mm) at two speeds: MH gives less depression for the fast, "
        "short-lasting shortening than for the slow, long-lasting one (as Meijer et al. 1998 "
        "measured); ED gives the opposite.",
        "Fig. 4A, 4B",
        f"MH depression at {v_fast:g} mm/s: {mh_f:.2f} N, "
        f"{'less' if mh_f < mh_s else 'not less'} than {mh_s:.2f} N at {v_slow:g} mm/s; "
        f"ED: {ed_f:.2f} N, {'more' if ed_f > ed_s else 'not more'} than {ed_s:.2f} N.",
        holds,
        {
            f"mh {v_fast:g} mm/s": mh_f,
            f"mh {v_slow:g} mm/s": mh_s,
            f"ed {v_fast:g} mm/s": ed_f,
            f"ed {v_slow:g} mm/s": ed_s,
        },
    )


def permanent_term(run: RampRun, params: Params) -> np.ndarray:
    """ED's permanent term relative to the isometric reference, ``F_o Q D (X_D - X_D,iso)`` (N)
    per sample (Eq 8's ``D`` term)."""
    dX_D = np.asarray(run.trace.history.X_D) - np.asarray(run.reference.history.X_D)
    return params.muscle.F_o * np.asarray(run.trace.Q) * params.history.D * dX_D


def finding_5(fig5a: dict[str, RampRun], params: dict[str, Params]) -> Finding:
    """Fig. 5A: MH's depression decays away; ED's settles on the permanent term set by ``D``."""
    mh, ed = fig5a["mh"], fig5a["ed"]
    r = mh.ramp
    diff = mh.difference
    early, late = diff[mh.index(r.end + EARLY_S)], diff[mh.index(r.stim_off)]
    mh_ok = early < 0 and abs(late) < TRANSIENT_FRACTION * abs(early)
    d_ed = ed.difference
    end = ed.index(ed.ramp.stim_off)
    back = ed.index(ed.ramp.stim_off - PERMANENT_WINDOW_S)
    rate = float(np.log(d_ed[back] / d_ed[end]) / PERMANENT_WINDOW_S)
    predicted = float(permanent_term(ed, params["ed"])[end])
    F_o = params["ed"].muscle.F_o
    T_co = float(params["mh"].history.T_co)
    ed_ok = (
        d_ed[end] < -PERMANENT_MIN * F_o
        and abs(rate) < PERMANENT_RATE_FRACTION * abs(T_co)
        and abs(d_ed[end] - predicted) <= D_TOLERANCE * abs(predicted)
    )
    return Finding(
        5,
        "Fig. 5A: MH's depression is transient; ED's turns into a permanent depression set by D.",
        "Fig. 5A",
        f"MH: force minus isometric {early:+.3f} N 50 ms after the ramp, {late:+.3f} N at the end "
        f"of the {r.after:g} s after-period ({100 * abs(late / early):.0f} % of it; criterion "
        f"under {100 * TRANSIENT_FRACTION:g} %). ED: {d_ed[end]:+.3f} N at the end (criterion "
        f"beyond {100 * PERMANENT_MIN:g} % F_o, {PERMANENT_MIN * F_o:.3f} N), decaying at "
        f"{rate:.3f} 1/s over the last {1000 * PERMANENT_WINDOW_S:g} ms (criterion under "
        f"{100 * PERMANENT_RATE_FRACTION:g} % of MH's |T_co| = {abs(T_co):g} 1/s); the permanent "
        f"term F_o Q D ΔX_D alone gives {predicted:+.3f} N (criterion within "
        f"{100 * D_TOLERANCE:g} %).",
        bool(mh_ok and ed_ok),
        {
            "mh 50 ms after the ramp": float(early),
            "mh end of after-period": float(late),
            "ed end of after-period": float(d_ed[end]),
            "ed decay rate over the last 300 ms (1/s)": rate,
            "ed permanent term F_o Q D dX_D": predicted,
        },
    )


def finding_6(ed: dict[str, RampRun]) -> Finding:
    """ED has no force-velocity curve, yet its mid-ramp force rises with velocity, far below
    isometric in fast shortening and above it in stretch."""
    rows = sorted((r.row for r in ed.values()), key=lambda r: r.velocity_mm_s)
    mid = np.array([r.force_mid_ramp_N for r in rows])
    iso = np.array([r.force_isometric_after_N for r in rows])
    rising = bool(np.all(np.diff(mid) > 0))
    low, high = mid[0] / iso[0], mid[-1] / iso[-1]
    holds = rising and low < FV_SHORTENING_MAX and high > FV_STRETCH_MIN
    return Finding(
        6,
        "ED has no force-velocity curve, yet its isokinetic forces trace one.",
        "Fig. 3A (left)",
        "ED mid-ramp force "
        + ("rises" if rising else "does not rise")
        + " with velocity: "
        + ", ".join(f"{r.force_mid_ramp_N:.2f} N ({r.velocity_mm_s:+g} mm/s)" for r in rows)
        + f"; {100 * low:.0f} % of the isometric force at {rows[0].velocity_mm_s:+g} mm/s "
        f"(criterion under {100 * FV_SHORTENING_MAX:g} %), {100 * high:.0f} % at "
        f"{rows[-1].velocity_mm_s:+g} mm/s (criterion over {100 * FV_STRETCH_MIN:g} %).",
        holds,
        {f"ed mid-ramp {r.velocity_mm_s:+g} mm/s": r.force_mid_ramp_N for r in rows}
        | {
            "fastest shortening / isometric": float(low),
            "fastest stretch / isometric": float(high),
        },
    )


def finding_7(fig3: dict[str, dict[str, RampRun]], F_o: float) -> Finding:
    """ED overestimates depression at high shortening velocity (against MH, the paper's model
    that follows the data there)."""
    ed = {r.ramp.velocity: r for r in fig3["ed"].values()}
    mh = {r.ramp.velocity: r for r in fig3["mh"].values()}
    shortening = sorted(v for v in ed if v < 0)
    fast, slow = shortening[0], shortening[-1]
    gap = mh[fast].row.force_mid_ramp_N - ed[fast].row.force_mid_ramp_N
    dep = {
        (m, v): _depression(runs[v]) for m, runs in (("ed", ed), ("mh", mh)) for v in (fast, slow)
    }
    holds = (
        gap > ED_MID_GAP * F_o
        and dep["ed", fast] > ED_FAST_RATIO * dep["mh", fast]
        and dep["ed", slow] < ED_SLOW_RATIO * dep["mh", slow]
    )
    return Finding(
        7,
        "ED overestimates depression at high shortening velocity.",
        "Fig. 3A",
        f"At {fast:g} mm/s ED's mid-ramp force is {ed[fast].row.force_mid_ramp_N:.2f} N, "
        f"{gap:.2f} N ({100 * gap / F_o:.1f} % F_o) below MH's "
        f"{mh[fast].row.force_mid_ramp_N:.2f} N (criterion over {100 * ED_MID_GAP:g} %), and its "
        f"after-period depression {dep['ed', fast]:.2f} N is "
        f"{dep['ed', fast] / dep['mh', fast]:.1f} times MH's {dep['mh', fast]:.2f} N (criterion "
        f"over {ED_FAST_RATIO:g}); at {slow:g} mm/s ED's depression {dep['ed', slow]:.2f} N is "
        f"{dep['ed', slow] / dep['mh', slow]:.2f} times MH's {dep['mh', slow]:.2f} N (criterion "
        f"under {ED_SLOW_RATIO:g}).",
        bool(holds),
        {
            f"mid-ramp gap MH - ED {fast:g} mm/s": gap,
            f"ed depression {fast:g} mm/s": dep["ed", fast],
            f"mh depression {fast:g} mm/s": dep["mh", fast],
            f"ed depression {slow:g} mm/s": dep["ed", slow],
            f"mh depression {slow:g} mm/s": dep["mh", slow],
        },
    )


def _amplitude_name(velocity: float, amplitude: float) -> str:
    return f"{velocity:+g} mm/s over {amplitude:g} mm"


def amplitude_ramps() -> dict[str, Ramp]:
    """Finding 3's ramps: one velocity, several amplitudes (:data:`AMPLITUDE_RAMPS`)."""
    return {
        _amplitude_name(v, a): Ramp.of(v, amplitude=a)
        for v, amplitudes in AMPLITUDE_RAMPS.values()
        for a in amplitudes
    }


# --- figures -----------------------------------------------------------------------------------


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _mark_ramp(ax: Axes, ramp: Ramp) -> None:
    """Dotted lines at ramp start and end, and at the end of stimulation."""
    for t in (ramp.start, ramp.end, ramp.stim_off):
        ax.axvline(t, color="0.75", linestyle=":", linewidth=0.8, zorder=0)


def figure_2(runs: Sequence[TrialRun], subject: str | None) -> Figure:
    """Force traces of the -27 and +8 mm/s ramps of one virtual muscle: recorded (grey points),
    each model (solid) and each model's isometric contraction at the final length (dashed)."""
    fig = _figure(11.0, 4.2)
    axes = fig.subplots(1, max(len(runs), 1), sharey=True, squeeze=False)[0]
    fig.suptitle(f"Fig. 2: force traces, virtual muscle {subject}" if subject else "Fig. 2")
    for ax, run in zip(axes, runs, strict=False):
        t = np.asarray(run.trial.protocol.time)
        ax.plot(t, run.force, ".", color="0.55", markersize=2.0, label="reference data")
        for model in MODEL_ORDER:
            ax.plot(t, run.F[model], color=COLOR[model], linewidth=1.2, label=LABEL[model])
            ax.plot(
                t,
                run.F_ref[model],
                "--",
                color=COLOR[model],
                linewidth=0.8,
                label=f"{LABEL[model]} isometric at final length",
            )
        _mark_ramp(ax, run.ramp)
        ax.set_title(f"{run.ramp.velocity:+g} mm/s ramp ({run.trial.id})", fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("MTC force (N)")
    axes[0].legend(loc="upper left", fontsize="x-small")
    return fig


def figure_3(defaults: dict[str, dict[str, RampRun]], runs: Sequence[TrialRun]) -> Figure:
    """(A) mid-ramp and after-period force against ramp velocity for the default parameter
    sets; (B) the same for the dataset: each trial (grey), the mean over muscles (black, SD
    bars) and each model's mean over the same trials (lines)."""
    fig = _figure(11.0, 8.0)
    (a_mid, a_after), (b_mid, b_after) = fig.subplots(2, 2)
    fig.suptitle("Fig. 3: isokinetic contractions")
    for model in MODEL_ORDER:
        rows = sorted((r.row for r in defaults[model].values()), key=lambda r: r.velocity_mm_s)
        v = [r.velocity_mm_s for r in rows]
        style = {"color": COLOR[model], "marker": "o", "markersize": 3.5}
        a_mid.plot(v, [r.force_mid_ramp_N for r in rows], label=LABEL[model], **style)
        a_after.plot(v, [r.force_after_N for r in rows], label=LABEL[model], **style)
        a_after.plot(
            v,
            [r.force_isometric_after_N for r in rows],
            "--",
            color=COLOR[model],
            linewidth=0.8,
            label=f"{LABEL[model]} isometric at final length",
        )
    a_mid.set_title("(A) default parameter sets: force at mid-ramp", fontsize="medium")
    a_after.set_title(
        "(A) default parameter sets: force before stimulation ends", fontsize="medium"
    )

    groups = _by_velocity(runs)
    velocities = list(groups)
    for ax, attr in ((b_mid, "mid"), (b_after, "after")):
        for velocity, group in groups.items():
            data = [r.force[getattr(r, attr)] for r in group]
            ax.plot([velocity] * len(data), data, ".", color="0.65", markersize=4)
        data_mean = [np.mean([r.force[getattr(r, attr)] for r in g]) for g in groups.values()]
        data_sd = [np.std([r.force[getattr(r, attr)] for r in g]) for g in groups.values()]
        ax.errorbar(
            velocities,
            data_mean,
            yerr=data_sd,
            fmt="o",
            color="k",
            markersize=4,
            capsize=2,
            label="reference data: mean ± SD over muscles (grey: each)",
        )
        for model in MODEL_ORDER:
            mean = [np.mean([r.F[model][getattr(r, attr)] for r in g]) for g in groups.values()]
            ax.plot(velocities, mean, color=COLOR[model], label=LABEL[model])
            if attr == "after":
                ref = [np.mean([r.F_ref[model][r.after] for r in g]) for g in groups.values()]
                ax.plot(
                    velocities,
                    ref,
                    "--",
                    color=COLOR[model],
                    linewidth=0.8,
                    label=f"{LABEL[model]} isometric at final length",
                )
    b_mid.set_title("(B) against the reference data: force at mid-ramp", fontsize="medium")
    b_after.set_title(
        "(B) against the reference data: force before stimulation ends", fontsize="medium"
    )
    for ax, where in zip(
        (a_mid, a_after, b_mid, b_after), ("upper left", "lower right") * 2, strict=True
    ):
        ax.axvline(0.0, color="0.85", linewidth=0.8, zorder=0)
        ax.set_xlabel("MTC ramp velocity (mm/s)")
        ax.set_ylabel("MTC force (N)")
        ax.legend(loc=where, fontsize="x-small")
    return fig


def figure_4(fig4: dict[str, dict[str, RampRun]], amp: dict[str, dict[str, RampRun]]) -> Figure:
    """(A, B) 4 mm of shortening at two speeds, MH and ED, with the isometric references at the
    final length; (C) depression and enhancement against ramp amplitude at one velocity."""
    fig = _figure(14.0, 4.2)
    ax_mh, ax_ed, ax_amp = fig.subplots(1, 3)
    fig.suptitle("Fig. 4: equal distance at two speeds; (C) amplitude at one speed")
    for ax, model, letter in ((ax_mh, "mh", "A"), (ax_ed, "ed", "B")):
        runs = sorted(fig4[model].values(), key=lambda r: r.ramp.velocity)
        for run, style in zip(runs, ("-", "--"), strict=True):
            t = np.asarray(run.trace.time)
            r = run.ramp
            ax.plot(
                t,
                run.trace.F,
                style,
                color=COLOR[model],
                label=f"{r.velocity:g} mm/s for {r.duration:g} s: "
                f"depression {_depression(run):.2f} N",
            )
            ax.plot(
                t,
                run.reference.F,
                style,
                color="0.5",
                linewidth=0.8,
                label=f"isometric at final length (stimulated to {r.stim_off:g} s)",
            )
            ax.plot([r.stim_off], [run.row.force_after_N], "o", color=COLOR[model], markersize=4)
        ax.set_title(f"({letter}) {LABEL[model]}: 4 mm of shortening", fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("MTC force (N)")
        ax.legend(loc="lower left", fontsize="x-small")
    for model in ("mh", "ed"):
        for kind, (velocity, amplitudes) in AMPLITUDE_RAMPS.items():
            effect = [
                abs(
                    amp[model][_amplitude_name(velocity, a)].row.force_after_N
                    - amp[model][_amplitude_name(velocity, a)].row.force_isometric_after_N
                )
                for a in amplitudes
            ]
            what = "depression" if kind == "shortening" else "enhancement"
            ax_amp.plot(
                amplitudes,
                effect,
                "o-" if kind == "shortening" else "s--",
                color=COLOR[model],
                label=f"{LABEL[model]} {what}, {velocity:+g} mm/s",
            )
    ax_amp.set_title("(C) history effect against ramp amplitude", fontsize="medium")
    ax_amp.set_xlabel("ramp amplitude (mm)")
    ax_amp.set_ylabel("|force - isometric| before stimulation ends (N)")
    ax_amp.set_xlim(left=0)
    ax_amp.set_ylim(bottom=0)
    ax_amp.legend(loc="upper left", fontsize="x-small")
    return fig


def figure_5a(fig5a: dict[str, RampRun], ed_params: Params) -> Figure:
    """Shortening at -35 mm/s with a 1 s after-period: force traces with the isometric
    references, and force minus reference, with ED's permanent term ``F_o Q D dX_D``."""
    fig = _figure(12.0, 4.2)
    ax_f, ax_d = fig.subplots(1, 2)
    fig.suptitle("Fig. 5A: long isometric after-period")
    ramp = fig5a["mh"].ramp
    for model, run in fig5a.items():
        t = np.asarray(run.trace.time)
        ax_f.plot(t, run.trace.F, color=COLOR[model], label=LABEL[model])
        ax_f.plot(
            t,
            run.reference.F,
            "--",
            color=COLOR[model],
            linewidth=0.8,
            label=f"{LABEL[model]} isometric at final length",
        )
        ax_d.plot(t, run.difference, color=COLOR[model], label=f"{LABEL[model]}: force - isometric")
    ed = fig5a["ed"]
    ax_d.plot(
        np.asarray(ed.trace.time),
        permanent_term(ed, ed_params),
        ":",
        color=COLOR["ed"],
        label="ED permanent term $F_o Q D \\Delta X_D$",
    )
    ax_d.axhline(0.0, color="0.6", linewidth=0.8)
    ax_d.set_xlim(ramp.start, ramp.stim_off)
    ax_f.set_title(f"(A) {ramp.velocity:g} mm/s for {ramp.duration:g} s", fontsize="medium")
    ax_d.set_title("(B) force minus isometric reference", fontsize="medium")
    for ax, where in ((ax_f, "center"), (ax_d, "lower right")):
        _mark_ramp(ax, ramp)
        ax.set_xlabel("time (s)")
        ax.legend(loc=where, fontsize="x-small")
    ax_f.set_ylabel("MTC force (N)")
    ax_d.set_ylabel("force - isometric reference (N)")
    return fig


def figure_5b(fig5b: dict[str, dict[str, RampRun]], F_o: float) -> Figure:
    """Shortening and stretch with a 600 ms after-period: force minus isometric reference for H,
    MH and ED; the grey band is finding 1's ±1 % ``F_o`` from 150 ms after the ramp on."""
    names = list(fig5b["h"])
    fig = _figure(12.0, 4.2)
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    fig.suptitle("Fig. 5B: shortening and stretch, 600 ms after-period")
    for ax, name in zip(axes, names, strict=True):
        ramp = fig5b["h"][name].ramp
        for model in MODEL_ORDER:
            run = fig5b[model][name]
            ax.plot(
                np.asarray(run.trace.time), run.difference, color=COLOR[model], label=LABEL[model]
            )
        ax.fill_between(
            [ramp.end + H_SETTLE_S, ramp.stim_off],
            -H_SETTLED * F_o,
            H_SETTLED * F_o,
            color="0.85",
            zorder=0,
            label=f"±{100 * H_SETTLED:g} % $F_o$",
        )
        ax.axhline(0.0, color="0.6", linewidth=0.8)
        _mark_ramp(ax, ramp)
        ax.set_xlim(ramp.start - 0.05, ramp.t_end)
        ax.set_title(name, fontsize="medium")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("force - isometric reference (N)")
        ax.legend(loc="best", fontsize="x-small")
    return fig


# --- the report --------------------------------------------------------------------------------


def _same_ramp(a: Ramp, b: Ramp) -> bool:
    return all(
        math.isclose(x, y, abs_tol=1e-9)
        for x, y in ((a.velocity, b.velocity), (a.duration, b.duration), (a.after, b.after))
    )


def fig2_runs(runs: Sequence[TrialRun]) -> tuple[str | None, list[TrialRun]]:
    """The first subject (in dataset order) with a trial for each of Fig. 2's ramps, and those
    trials; ``(None, [])`` if no subject has them all."""
    wanted = list(paper_ramps("fig2").values())
    subjects = list(dict.fromkeys(r.trial.subject for r in runs))
    for subject in subjects:
        mine = [r for r in runs if r.trial.subject == subject]
        found = [next((r for r in mine if _same_ramp(r.ramp, w)), None) for w in wanted]
        chosen = [r for r in found if r is not None]
        if len(chosen) == len(wanted):
            return subject, chosen
    return None, []


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _findings_text(findings: Sequence[Finding]) -> str:
    return "\n\n".join(
        f"**Finding {f.number}.** {f.claim} — {f.evidence} **{f.verdict}.**" for f in findings
    )


def _ramp_list(name: str) -> str:
    ramps = paper_ramps(name)
    return ", ".join(
        f"{r.velocity:+g} mm/s for {r.duration:g} s, {1000 * r.after:g} ms after-period"
        for r in ramps.values()
    )


@dataclass(frozen=True)
class _Context:
    command: str
    data: str
    dt: float
    params_names: dict[str, str]
    trials: int
    subjects: list[str]

    def model_inputs(self, protocols: str) -> str:
        sets = ", ".join(f"{LABEL[m]} `{self.params_names[m]}`" for m in MODEL_ORDER)
        return (
            f"Made by `{self.command}`. Inputs: the default parameter sets ({sets}; rat GM "
            f"elements of Table 3), {protocols}, ramps centred on the optimum MTC length, "
            f"1 kHz samples, dt = {self.dt:g} s."
        )

    def data_inputs(self) -> str:
        sets = ", ".join(f"{LABEL[m]} `{self.params_names[m]}`" for m in MODEL_ORDER)
        return (
            f"Made by `{self.command}`. Inputs: the dataset `{self.data}` ({self.trials} trials "
            f"with role `{ISOKINETIC_ROLE}`, subjects {', '.join(self.subjects)}), each trial "
            "simulated from its recorded MTC length and stimulation with its subject's element "
            f"constants (`muscle_jax.subject_muscle`) on the default parameter sets ({sets}), "
            f"dt = {self.dt:g} s."
        )


def _data_note(dataset: Dataset) -> str:
    gen = dataset.generator or {}
    model = gen.get("model")
    if not dataset.synthetic:
        return (
            f"The data ({dataset.muscle}) are recorded: the errors below measure each model "
            "against muscle."
        )
    text = "The reference data are synthetic, not measurements."
    if isinstance(model, str) and model in MODELS:
        noise = gen.get("noise_sd_N")
        text += f" They were generated by the {LABEL.get(model, model)} model" + (
            f" (parameter set `{gen['parameter_set']}`)" if "parameter_set" in gen else ""
        )
        if isinstance(noise, int | float) and not isinstance(noise, bool):
            floor = noise * math.sqrt(2 / math.pi)
            text += (
                f" with Gaussian noise of SD {noise:g} N added to the force, so a model that "
                f"matched them exactly would still show a mean absolute error of about "
                f"{floor:.3f} N (SD sqrt(2/pi)) at single samples"
            )
        text += (
            f". {LABEL.get(model, model)}'s error is therefore the noise floor, not a validation; "
            "the other models' errors measure how far they are from "
            f"{LABEL.get(model, model)}, not from muscle."
        )
    return text


def build_report(
    dataset: Dataset,
    *,
    data: str,
    command: str,
    dt: float = DEFAULT_DT,
    progress: bool = False,
) -> Report:
    """Simulate the paper's protocols and ``dataset``'s isokinetic trials with each model's
    default parameter set; return the report, its figures, the Sect. 4.1 table and the findings.

    Args:
      data: how the report names the dataset (its path as given).
      command: the command that made the report, named in every caption.
      dt: integration step (s).
      progress: show a progress bar (tqdm) on stderr.
    """
    trials = isokinetic_trials(dataset)
    params = {m: load_params(None, model=m) for m in MODEL_ORDER}
    F_o = {m: float(p.muscle.F_o) for m, p in params.items()}
    groups = {
        "fig3": paper_ramps("fig3"),
        "fig4": paper_ramps("fig4"),
        "amp": amplitude_ramps(),
        "fig5a": paper_ramps("fig5a"),
        "fig5b": paper_ramps("fig5b"),
    }
    # One compiled call per model for the short recordings and one for the long ones.
    plan = {
        "h": (("fig3",), ("fig5b",)),
        "mh": (("fig3", "fig4", "amp"), ("fig5a", "fig5b")),
        "ed": (("fig3", "fig4", "amp"), ("fig5a", "fig5b")),
    }
    runs: dict[str, dict[str, dict[str, RampRun]]] = {m: {} for m in MODEL_ORDER}
    simulated: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}

    def paper(model: str, names: Sequence[str]) -> Callable[[], None]:
        def run() -> None:
            ramps = {f"{g}/{n}": r for g in names for n, r in groups[g].items()}
            done = run_ramps(model, params[model], ramps, dt=dt)
            for g in names:
                runs[model][g] = {n: done[f"{g}/{n}"] for n in groups[g]}

        return run

    def data_trials(model: str) -> Callable[[], None]:
        def run() -> None:
            simulated[model] = run_trials(model, params[model], dataset, trials, dt=dt)

        return run

    stages = []
    for model in MODEL_ORDER:
        short, long = plan[model]
        stages.append((f"{LABEL[model]}: paper protocols", paper(model, short)))
        stages.append((f"{LABEL[model]}: long after-periods", paper(model, long)))
        stages.append((f"{LABEL[model]}: {len(trials)} dataset trials", data_trials(model)))
    bar = tqdm(stages, desc="reproduce", unit="stage", leave=False, disable=not progress)
    for label, stage in bar:
        bar.set_postfix_str(label)
        stage()

    trial_runs = [
        TrialRun(
            trial=t,
            ramp=r,
            F_o=float(subject_muscle(dataset, t, params["mh"].muscle).F_o),
            mid=_sample(t, r.mid),
            after=_sample(t, r.stim_off),
            F={m: simulated[m][t.id][0] for m in MODEL_ORDER},
            F_ref={m: simulated[m][t.id][1] for m in MODEL_ORDER},
        )
        for t, r in trials
    ]
    table = error_table(trial_runs, DEFAULT_SETS)
    by_velocity = velocity_table(trial_runs)
    fig3 = {m: runs[m]["fig3"] for m in MODEL_ORDER}
    fig4 = {m: runs[m]["fig4"] for m in ("mh", "ed")}
    amp = {m: runs[m]["amp"] for m in ("mh", "ed")}
    fig5a = {m: runs[m]["fig5a"]["-35 mm/s, long after-period"] for m in ("mh", "ed")}
    fig5b = {m: runs[m]["fig5b"] for m in MODEL_ORDER}
    findings = [
        finding_1(fig5b["h"], F_o["h"]),
        finding_2(fig3, F_o),
        finding_3(amp, F_o),
        finding_4(fig4),
        finding_5(fig5a, params),
        finding_6(fig3["ed"]),
        finding_7(fig3, F_o["ed"]),
    ]
    subject, fig2 = fig2_runs(trial_runs)
    figures = {
        "fig2.png": figure_2(fig2, subject),
        "fig3.png": figure_3(fig3, trial_runs),
        "fig4.png": figure_4(fig4, amp),
        "fig5a.png": figure_5a(fig5a, params["ed"]),
        "fig5b.png": figure_5b(fig5b, F_o["h"]),
    }
    ctx = _Context(
        command=command,
        data=data,
        dt=dt,
        params_names=dict(DEFAULT_SETS),
        trials=len(trial_runs),
        subjects=sorted({str(r.trial.subject) for r in trial_runs}),
    )
    note = _data_note(dataset)
    markdown = _markdown(ctx, note, table, by_velocity, findings, subject, fig2)
    return Report(markdown, figures, table, by_velocity, findings, dt, data, note)


def _error_rows(table: Sequence[ErrorRow]) -> list[list[str]]:
    return [
        [
            LABEL[r.model],
            f"`{r.params}`",
            str(r.trials),
            f"{r.mid_mean_N:.3f}",
            f"{r.mid_max_N:.3f}",
            f"{r.mid_mean_pct:.2f}",
            f"{r.mid_max_pct:.2f}",
            f"{r.after_mean_N:.3f}",
            f"{r.after_max_N:.3f}",
            f"{r.after_mean_pct:.2f}",
            f"{r.after_max_pct:.2f}",
        ]
        for r in table
    ]


ERROR_HEADER = (
    "model",
    "parameter set",
    "trials",
    "mid-ramp mean (N)",
    "mid-ramp max (N)",
    "mid-ramp mean (% F_o)",
    "mid-ramp max (% F_o)",
    "after-period mean (N)",
    "after-period max (N)",
    "after-period mean (% F_o)",
    "after-period max (% F_o)",
)


def error_table_text(table: Sequence[ErrorRow]) -> str:
    """The Sect. 4.1 table as Markdown (the rows ``muscle-jax reproduce`` prints)."""
    return _table(ERROR_HEADER, _error_rows(table))


def _markdown(
    ctx: _Context,
    note: str,
    table: Sequence[ErrorRow],
    by_velocity: Sequence[dict[str, float]],
    findings: Sequence[Finding],
    subject: str | None,
    fig2: Sequence[TrialRun],
) -> str:
    by_number = {f.number: f for f in findings}

    def shown(*numbers: int) -> str:
        return _findings_text([by_number[n] for n in numbers])

    held = sum(f.holds for f in findings)
    summary = _table(
        ("finding", "what the paper found", "figure", "this run"),
        [[str(f.number), f.claim, f.figure, f.verdict] for f in findings],
    )
    velocity_header = ["ramp velocity (mm/s)", "trials"]
    velocity_header += [f"{LABEL[m]} mid-ramp (N)" for m in MODEL_ORDER]
    velocity_header += [f"{LABEL[m]} after-period (N)" for m in MODEL_ORDER]
    velocity_rows = [
        [f"{row['velocity_mm_s']:+g}", f"{row['trials']:g}"]
        + [f"{row[f'{m}_mid_N']:.3f}" for m in MODEL_ORDER]
        + [f"{row[f'{m}_after_N']:.3f}" for m in MODEL_ORDER]
        for row in by_velocity
    ]
    if subject is None:
        fig2_text = (
            "The dataset has no subject with trials at both Fig. 2 ramps ("
            + _ramp_list("fig2")
            + "), so this figure is empty."
        )
    else:
        fig2_text = (
            f"Virtual muscle {subject} (one muscle, not a mean): trials "
            + ", ".join(f"`{r.trial.id}`" for r in fig2)
            + ". Grey points: the reference data; solid lines: the models; dashed: each model's "
            "purely isometric contraction at the ramp's final length with the same stimulation "
            "(the dataset holds no isometric trial at that length). Dotted verticals: ramp start, "
            "ramp end, end of stimulation. "
        )
    sections = [
        "# Ettema & Meijer's figures, regenerated",
        f"Made by `{ctx.command}` (the output folder and `--force` change nothing in it), "
        f"dt = {ctx.dt:g} s. Units: s, mm, N, mm/s; shortening is negative; `F_o` is the "
        "maximal isometric force (11.5 N for the default rat GM elements).",
        "Figures 3A, 4 and 5 and the seven findings are the models' own behaviour: each model "
        "with its default parameter set on the rat GM elements of Table 3, driven by the paper's "
        "protocols (`muscle_jax.paper_ramps`). Figures 2 and 3B and the Sect. 4.1 table compare "
        f"the models with the dataset `{ctx.data}`: each of its {ctx.trials} isokinetic trials "
        "simulated from its recorded MTC length and stimulation, with its subject's element "
        "constants and the model's default history constants.",
        f"> {note}",
        f"## The seven findings ({held} of {len(findings)} hold)",
        "Each is checked on this run's numbers by the criteria of `tests/test_findings.py`, and "
        "stated in full beside the figure that shows it.",
        summary,
        "## Fig. 2: force traces at -27 and +8 mm/s",
        "![Fig. 2](fig2.png)",
        f"*Fig. 2.* {fig2_text}{ctx.data_inputs()}",
        "Fig. 2 shows the force falling during shortening and rising during stretch, and each "
        "history model's after-period force staying off its isometric reference; whether H's "
        "returns to it is checked over a longer after-period in Fig. 5B (finding 1).",
        "## Fig. 3: force against ramp velocity",
        "![Fig. 3](fig3.png)",
        "*Fig. 3.* Left: MTC force at mid-ramp; right: force just before stimulation ends, with "
        "each model's purely isometric force at the same final length and time (dashed). "
        "(A) "
        + ctx.model_inputs('the ramps `paper_ramps("fig3")` (' + _ramp_list("fig3") + ")")
        + " (B) Points: the reference data, each trial (grey) and the mean ± SD over the muscles "
        f"(black); lines: each model's mean over the same trials. {ctx.data_inputs()}",
        shown(2, 6, 7),
        "## Fig. 4: equal distance at two speeds",
        "![Fig. 4](fig4.png)",
        "*Fig. 4.* (A, B) 4 mm of shortening in 0.1 s and in 0.2 s, MH and ED; grey: the "
        "isometric contraction at the final length, stimulated as long; dots: the forces just "
        "before stimulation ends. (C), not in the paper: depression after shortening at "
        f"{AMPLITUDE_RAMPS['shortening'][0]:g} mm/s and enhancement after stretch at "
        f"{AMPLITUDE_RAMPS['stretch'][0]:+g} mm/s against ramp amplitude, 50 ms after-period. "
        + ctx.model_inputs(
            'the ramps `paper_ramps("fig4")` (' + _ramp_list("fig4") + ") and, for (C), "
            "`muscle_jax.report.amplitude_ramps()`"
        ),
        shown(4, 3),
        "## Fig. 5A: a long isometric after-period",
        "![Fig. 5A](fig5a.png)",
        "*Fig. 5A.* (A) force traces of MH and ED, dashed: isometric at the final length; (B) "
        "force minus isometric reference, and ED's permanent term `F_o Q D ΔX_D` (dotted). "
        + ctx.model_inputs('the ramp `paper_ramps("fig5a")` (' + _ramp_list("fig5a") + ")"),
        shown(5),
        "## Fig. 5B: shortening and stretch, 600 ms after-period",
        "![Fig. 5B](fig5b.png)",
        "*Fig. 5B.* Force minus the isometric reference for H, MH and ED; grey band: ±1 % `F_o`, "
        "from 150 ms after the ramp to the end of stimulation. "
        + ctx.model_inputs('the ramps `paper_ramps("fig5b")` (' + _ramp_list("fig5b") + ")"),
        shown(1),
        "## Errors against the reference data, after Sect. 4.1",
        "Absolute difference between simulated and recorded force, |F_model - F_data|, at "
        "mid-ramp and just before stimulation ends (single samples), over the dataset's "
        f"{ctx.trials} isokinetic trials; % `F_o` with each trial's own `F_o`. "
        + ctx.data_inputs(),
        error_table_text(table),
        "Mean absolute error per ramp velocity (N):",
        _table(velocity_header, velocity_rows),
    ]
    return "\n\n".join(sections) + "\n"

"""The paper's seven findings (model spec §7), each a computed statement on this run's numbers:
:class:`Finding`, :func:`finding_1` ... :func:`finding_7`, with their criteria as named constants
(as ``tests/test_findings.py`` states them), Finding 3's ramps (:func:`amplitude_ramps`) and ED's
permanent term (:func:`permanent_term`).

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from muscle_jax.models import Params
from muscle_jax.paper.runs import LABEL, RampRun
from muscle_jax.protocols import Ramp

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


def amplitude_effect(
    runs: dict[str, RampRun], velocity: float, amplitudes: Sequence[float]
) -> list[float]:
    """The history effect after each ramp of ``velocity`` (mm/s) and the given ``amplitudes``
    (mm): ``|F_after - F_isometric_after|`` (N), the depression or enhancement of Fig. 4C."""
    effect = []
    for a in amplitudes:
        row = runs[_amplitude_name(velocity, a)].row
        effect.append(abs(row.force_after_N - row.force_isometric_after_N))
    return effect


def finding_3(amp: dict[str, dict[str, RampRun]], F_o: dict[str, float]) -> Finding:
    """MH and ED: at one velocity, depression grows with the amplitude of shortening and
    enhancement with the amplitude of stretch, by more than 0.5 % ``F_o`` per step."""
    parts: list[str] = []
    values: dict[str, float] = {}
    holds = True
    for model in ("mh", "ed"):
        for kind, (velocity, amplitudes) in AMPLITUDE_RAMPS.items():
            effect = amplitude_effect(amp[model], velocity, amplitudes)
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

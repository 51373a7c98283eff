"""The paper's seven findings (model spec §7), each a computed statement on this run's numbers:
:class:`Finding`, :func:`finding_1` ... :func:`finding_7`, with their criteria as named constants
(as ``tests/test_findings.py`` states them), Finding 3's ramps (:func:`amplitude_ramps`) and ED's
permanent term (:func:`permanent_term`).

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from muscle_jax.elements import force_velocity, optimum_mtc_length, pee_force, see_length
from muscle_jax.models import Params
from muscle_jax.paper.runs import LABEL, RampRun
from muscle_jax.protocols import Ramp

#: Finding 3 (no figure of the paper): at one velocity (mm/s), ramps of several amplitudes (mm).
AMPLITUDE_RAMPS = {"shortening": (-27.0, (1.0, 2.0, 3.0)), "stretch": (8.0, (0.4, 0.8, 1.2))}

# Criteria of the findings, as tests/test_findings.py states them (fractions of F_o, times in s).
#: Finding 1, the paper's claim (model spec §7: "force returns to the isometric force at the new
#: length (the paper: within about 50 ms) and stays there"): from 50 ms after the ramp to the end
#: of stimulation, H's force is within 1 % F_o of its isometric reference. H_SETTLE_S: from when
#: Fig. 5B's band is drawn, 150 ms, the part of the claim that holds with these elements.
H_RETURN_S, H_SETTLE_S, H_SETTLED = 0.05, 0.15, 0.01
#: Finding 2: depression and enhancement larger than 3 % F_o.
HISTORY_MIN = 0.03
#: Finding 3: each step up in amplitude grows the effect by more than 0.5 % F_o.
AMPLITUDE_STEP_MIN = 0.005
#: Finding 5: MH's depression at the end of the after-period is under 25 % of its value 50 ms
#: after the ramp; ED's is beyond 2 % F_o, decays over the last 300 ms at under 25 % of MH's
#: |T_co|, and equals the permanent term ``F_o Q D dX_D`` within 10 %.
EARLY_S, TRANSIENT_FRACTION = 0.05, 0.25
PERMANENT_MIN, PERMANENT_WINDOW_S, PERMANENT_RATE_FRACTION, D_TOLERANCE = 0.02, 0.3, 0.25, 0.1
#: Finding 6: ED's isokinetic force (with the CE at l_oce) rises with velocity, lies below the
#: isometric force at l_oce at every shortening velocity and above it at every stretch; below
#: 30 % of it at the fastest shortening, above 110 % at the fastest stretch.
FV_SHORTENING_MAX, FV_STRETCH_MIN = 0.3, 1.1
#: Finding 7, with the paper's onset (model spec §4: "overestimates depression at high shortening
#: speeds (the paper: beyond 30 mm/s)"): at every shortening faster than 30 mm/s ED's isokinetic
#: force is below MH's by more than 5 % F_o, at every slower one not; after the fastest, ED's
#: after-period depression is more than twice MH's, after the slowest under 1.25 times.
ED_ONSET_MM_S, ED_MID_GAP, ED_FAST_RATIO, ED_SLOW_RATIO = 30.0, 0.05, 2.0, 1.25


@dataclass(frozen=True)
class Finding:
    """One of the paper's findings (model spec §7), checked on this run's numbers.

    Attributes:
      number: 1-7, as in the spec.  claim: what the paper found.  figure: where it shows.
      evidence: the numbers of this run, in words.  holds: whether the claim holds for them.
      values: the numbers (N unless the key says otherwise).
      reason: where it does not hold, why (what this run's constants make of the claim).
    """

    number: int
    claim: str
    figure: str
    evidence: str
    holds: bool
    values: dict[str, float]
    reason: str = ""

    @property
    def verdict(self) -> str:
        """A check mark, or "not reproduced"."""
        return "✓ holds" if self.holds else "✗ not reproduced"


def _signed(values: Sequence[tuple[float, float]]) -> str:
    """``"-1.69 N (-60 mm/s), ..."`` from ``(velocity, force)`` pairs."""
    return ", ".join(f"{f:+.2f} N ({v:+g} mm/s)" for v, f in values)


def return_time_constants(params: Params) -> dict[str, float]:
    """H's time constant of return to isometric after a ramp (s), after shortening (``"co"``) and
    after stretch (``"ec"``): the CE's force-velocity slope at zero velocity against the SEE's
    stiffness at ``F_o``, ``tau = (F_o dF_v/dv_ce) / (dF_see/dl_see)``, from Eqs 1 and 4 (fully
    active CE at ``l_oce``; the PEE, on the MTC length, does not take part). The force gap to
    isometric after a ramp closes as ``exp(-t / tau)``."""
    m = params.muscle
    stiffness = float(m.see_u * m.see_s * (float(see_length(m, m.F_o)) - m.l_osee) ** (m.see_u - 1))
    out = {}
    for branch, sign in (("co", -1.0), ("ec", 1.0)):
        _, slope = jax.jvp(
            lambda v: force_velocity(m, v),
            (jnp.asarray(m.v_tau + sign * 1e-9),),
            (jnp.asarray(1.0),),
        )
        out[branch] = float(m.F_o * slope / m.l_oce) / stiffness
    return out


def finding_1(h: dict[str, RampRun], params: Params) -> Finding:
    """H has no history: from 50 ms after the ramp (the paper's "within about 50 ms") to the end
    of stimulation its force is within 1 % ``F_o`` of the isometric reference (Fig. 5B ramps,
    600 ms after-period). Where it is not, the reason is H's return time constant
    (:func:`return_time_constants`)."""
    F_o = float(params.muscle.F_o)
    parts: list[str] = []
    values: dict[str, float] = {}
    holds = True
    for name, run in h.items():
        diff = run.difference
        r = run.ramp
        at_end = abs(diff[run.index(r.end)])
        late = np.abs(diff[run.index(r.end + H_RETURN_S) : run.index(r.stim_off) + 1])
        outside = np.nonzero(
            np.abs(diff[run.index(r.end) : run.index(r.stim_off) + 1]) >= H_SETTLED * F_o
        )[0]
        returned = (float(outside[-1] + 1) if len(outside) else 0.0) * float(
            run.trace.time[1] - run.trace.time[0]
        )
        settled = float(
            np.max(np.abs(diff[run.index(r.end + H_SETTLE_S) : run.index(r.stim_off) + 1]))
        )
        holds = holds and float(np.max(late)) < H_SETTLED * F_o
        v = f"{r.velocity:+g} mm/s"
        values |= {
            f"{v} at ramp end": at_end,
            f"{v} 50 ms later": abs(diff[run.index(r.end + H_RETURN_S)]),
            f"{v} largest from 50 ms on": float(np.max(late)),
            f"{v} within 1 % F_o from (s after the ramp)": returned,
            f"{v} settled max": settled,
        }
        parts.append(
            f"{name}: |F - F_iso| {at_end:.3f} N at ramp end, at most {np.max(late):.3f} N "
            f"({100 * np.max(late) / F_o:.1f} % F_o) from 50 ms after it, within "
            f"{100 * H_SETTLED:g} % F_o from {1000 * returned:.0f} ms after the ramp on "
            f"(at most {settled:.4f} N from 150 ms on)"
        )
    tau = return_time_constants(params)
    values |= {"return time constant after shortening (s)": tau["co"]}
    values |= {"return time constant after stretch (s)": tau["ec"]}
    reason = (
        "H's force returns to isometric as the CE slides along its force-velocity curve against "
        "the SEE: the gap closes as exp(-t/tau) with tau = F_o (dF_v/dv_ce) / (dF_see/dl_see), "
        f"{1000 * tau['co']:.0f} ms after shortening and {1000 * tau['ec']:.0f} ms after stretch "
        "with these elements (Eqs 1 and 4), so 50 ms leave "
        f"{100 * np.exp(-H_RETURN_S / tau['co']):.0f} % and "
        f"{100 * np.exp(-H_RETURN_S / tau['ec']):.0f} % of the gap. Activation does not enter (Q "
        "is 1 throughout the after-period). The paper does not publish its element constants; "
        "docs/reproduce.md shows which constants within the specification's ranges would return "
        "within 50 ms."
    )
    return Finding(
        1,
        "H has no history: after a ramp, force returns to the isometric force at the new length "
        "(within about 50 ms) and stays there.",
        "Fig. 5B",
        "; ".join(parts)
        + f". Criterion: within {100 * H_SETTLED:g} % F_o ({H_SETTLED * F_o:.3f} N) from "
        f"{1000 * H_RETURN_S:g} ms after the ramp to the end of stimulation.",
        holds,
        values,
        "" if holds else reason,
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


def isometric_at_optimum(params: Params) -> float:
    """The isometric MTC force with the CE at ``l_oce`` (N): ``F_o`` (Table 3's maximal isometric
    force, the CE's at optimum length) plus the PEE's force at the optimum MTC length (Eq 2), the
    reference of the paper's force-velocity curve."""
    m = params.muscle
    return float(m.F_o + pee_force(m, optimum_mtc_length(m)))


def finding_6(ed: dict[str, RampRun], params: Params) -> Finding:
    """ED has no force-velocity curve, yet its isokinetic force (with the CE at ``l_oce``) rises
    with velocity, below the isometric force at ``l_oce`` in shortening and above it in
    stretch."""
    runs = sorted(ed.values(), key=lambda r: r.ramp.velocity)
    velocity = np.array([r.ramp.velocity for r in runs])
    force = np.array([r.force_at_optimum for r in runs])
    iso = isometric_at_optimum(params)
    rising = bool(np.all(np.diff(force) > 0))
    sides = bool(np.all(np.where(velocity < 0, force < iso, force > iso)))
    low, high = force[0] / iso, force[-1] / iso
    holds = rising and sides and low < FV_SHORTENING_MAX and high > FV_STRETCH_MIN
    return Finding(
        6,
        "ED has no force-velocity curve, yet its isokinetic forces trace one.",
        "Fig. 3A (left)",
        "ED force with the CE at l_oce "
        + ("rises" if rising else "does not rise")
        + " with velocity: "
        + ", ".join(f"{f:.2f} N ({v:+g} mm/s)" for v, f in zip(velocity, force, strict=True))
        + f"; against the isometric force at l_oce, {iso:.2f} N, it is "
        + ("below in every shortening and above in every stretch" if sides else "not on both sides")
        + f", {100 * low:.0f} % of it at {velocity[0]:+g} mm/s (criterion under "
        f"{100 * FV_SHORTENING_MAX:g} %), {100 * high:.0f} % at {velocity[-1]:+g} mm/s (criterion "
        f"over {100 * FV_STRETCH_MIN:g} %).",
        holds,
        {f"ed at l_oce {v:+g} mm/s": float(f) for v, f in zip(velocity, force, strict=True)}
        | {
            "isometric at l_oce": iso,
            "fastest shortening / isometric": float(low),
            "fastest stretch / isometric": float(high),
        },
    )


def finding_7(fig3: dict[str, dict[str, RampRun]], F_o: float) -> Finding:
    """ED overestimates depression at high shortening velocity: beyond 30 mm/s (the paper's
    onset) its isokinetic force lies below MH's, the paper's model that follows the data there,
    and at slower shortening it does not; its after-period depression is far larger after the
    fastest shortening and close to MH's after the slowest."""
    ed = {r.ramp.velocity: r for r in fig3["ed"].values()}
    mh = {r.ramp.velocity: r for r in fig3["mh"].values()}
    shortening = sorted(v for v in ed if v < 0)
    fast, slow = shortening[0], shortening[-1]
    gap = {v: mh[v].force_at_optimum - ed[v].force_at_optimum for v in shortening}
    beyond = all(gap[v] > ED_MID_GAP * F_o for v in shortening if abs(v) > ED_ONSET_MM_S)
    within = all(gap[v] <= ED_MID_GAP * F_o for v in shortening if abs(v) < ED_ONSET_MM_S)
    dep = {
        (m, v): _depression(runs[v]) for m, runs in (("ed", ed), ("mh", mh)) for v in (fast, slow)
    }
    holds = (
        beyond
        and within
        and dep["ed", fast] > ED_FAST_RATIO * dep["mh", fast]
        and dep["ed", slow] < ED_SLOW_RATIO * dep["mh", slow]
    )
    return Finding(
        7,
        "ED overestimates depression at high shortening velocity (the paper: beyond 30 mm/s).",
        "Fig. 3A",
        "MH's minus ED's force with the CE at l_oce: "
        + _signed([(v, gap[v]) for v in shortening])
        + f" (criterion over {100 * ED_MID_GAP:g} % F_o, {ED_MID_GAP * F_o:.2f} N, beyond "
        f"{ED_ONSET_MM_S:g} mm/s and not below it: "
        + ("met" if beyond and within else "not met")
        + f"); after {fast:g} mm/s ED's after-period depression {dep['ed', fast]:.2f} N is "
        f"{dep['ed', fast] / dep['mh', fast]:.1f} times MH's {dep['mh', fast]:.2f} N (criterion "
        f"over {ED_FAST_RATIO:g}); after {slow:g} mm/s, {dep['ed', slow]:.2f} N is "
        f"{dep['ed', slow] / dep['mh', slow]:.2f} times MH's {dep['mh', slow]:.2f} N (criterion "
        f"under {ED_SLOW_RATIO:g}).",
        bool(holds),
        {f"gap MH - ED at l_oce {v:g} mm/s": float(gap[v]) for v in shortening}
        | {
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

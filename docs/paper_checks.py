"""Two measurements behind docs/model.md and docs/reproduce.md, printed as tables.

``python docs/paper_checks.py clamp``: MH's shortening effect weighting clamped at ``v_tau``
(docs/model.md, choice 8) against Eq 7 read literally, on the paper's protocols (Figs 3, 4, 5A,
5B): the largest force difference and the RMS difference while stimulated, and the protocols whose
force balance goes unsolved without the clamp. The literal Eq 7 is run by handing the model an
infinite ``v_tau`` for the clamp only (``min(v, inf) = v``); the processes are still split at the
set's ``v_tau``.

``python docs/paper_checks.py h-return``: H's force 50 ms after a ramp (-35 and +8 mm/s, 600 ms
after-period) with the rat GM elements and with element constants moved within the model
specification's ranges, one cause at a time (activation, SEE compliance, Hill curve, eccentric
slope): finding 1's "within about 50 ms".

``python docs/paper_checks.py ed-recovery``: ED's force minus its isometric reference over the
200 ms after Fig. 5A's ramp, with ``ed_default`` and with the amplitudes it had when fitted
without the positivity constraint (:data:`UNCONSTRAINED`): how often it falls again after rising
(the bump of a kernel that changes sign) and by how much in all (the overshoot, N).

Units: s, mm, N, mm/s.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

import muscle_jax as mj
import muscle_jax.models.modified_hill as mh_model
from muscle_jax.protocols import SAMPLE_DT

PROTOCOLS = ("fig3", "fig4", "fig5a", "fig5b")
#: ED's amplitudes and xi_ec from the paper recipe without the positivity constraint (the earlier
#: ed_default, ``F_o``/``l_oce``).
UNCONSTRAINED = {"A": 0.944462, "B": -48.233991, "C": 296.508041, "D": 0.154782, "xi_ec": 2.552033}


def _mh_forces() -> dict[str, tuple[mj.Ramp, np.ndarray, int]]:
    params = mj.load_params(None, model="mh")
    out = {}
    for fig in PROTOCOLS:
        ramps = mj.paper_ramps(fig)
        res = mj.isokinetic_sweep("mh", params, list(ramps.values()))
        status = np.asarray(res.traces.status).max(axis=1)
        for i, (name, ramp) in enumerate(ramps.items()):
            out[f"{fig} {name}"] = (ramp, np.asarray(res.traces.F[i]), int(status[i]))
    return out


def clamp() -> None:
    """Print the clamp's effect (see the module docstring)."""
    clamped = _mh_forces()
    held, force = mh_model.mh_held, mh_model.mh_force
    jax.clear_caches()  # the compiled MH step holds the clamped functions
    mh_model.mh_held = lambda c, h, v_ef, v_tau, dt: held(c, h, v_ef, jnp.inf, dt)
    mh_model.mh_force = lambda c, h, Q, l_ce_hat, v_tau: force(c, h, Q, l_ce_hat, jnp.inf)
    try:
        literal = _mh_forces()
    finally:
        mh_model.mh_held, mh_model.mh_force = held, force
        jax.clear_caches()
    print("| protocol | largest difference while stimulated (N) | largest after (N) | solved |")
    print("| --- | --- | --- | --- |")
    squares = []
    for name, (ramp, f_clamped, _) in clamped.items():
        _, f_literal, status = literal[name]
        off = round(ramp.stim_off / SAMPLE_DT) + 1
        diff = np.abs(f_clamped - f_literal)
        squares.append(diff[:off] ** 2)
        solved = "yes" if status == 0 else f"no (status {status})"
        print(f"| {name} | {diff[:off].max():.4f} | {diff[off:].max():.4f} | {solved} |")
    rms = float(np.sqrt(np.mean(np.concatenate(squares))))
    print(f"RMS difference while stimulated, all protocols: {rms:.4f} N")


def h_return() -> None:
    """Print H's return to isometric under element constants within the spec's ranges."""
    base = mj.load_params(None, model="h")
    m = base.muscle
    stiff = float(m.F_o / (0.04 * m.l_osee) ** 2)
    flat = {"fv_k": 0.4, "fv_vmax": 12.0}
    # Eccentric slope (c_ec - 1) / b_ec equal to the concentric (1 + k) / (k v_max) at c_ec 1.8.
    equal_slopes = {"fv_c_ec": 1.8, "fv_b_ec": 0.8 * 0.4 * 12.0 / 1.4}
    cases = {
        "rat_gm (SEE 5 % at F_o, k 0.3, v_max 10, eccentric slope twice the concentric)": {},
        "activation rise 5 ms": {"tau_rise": 0.005},
        "activation decay 20 ms": {"tau_decay": 0.02},
        "SEE 4 % at F_o": {"see_s": stiff},
        "k 0.4, v_max 12 l_oce/s": flat,
        "SEE 4 %, k 0.4, v_max 12": {"see_s": stiff} | flat,
        "SEE 4 %, k 0.4, v_max 12, c_ec 1.8, eccentric slope = concentric": {"see_s": stiff}
        | flat
        | equal_slopes,
    }
    ramps = [mj.Ramp(-35.0, after=0.6), mj.Ramp(8.0, after=0.6)]
    print(
        "| elements | ramp | gap to isometric at ramp end (N) | 50 ms later (N) | within 1 % F_o "
        "from |"
    )
    print("| --- | --- | --- | --- | --- |")
    for label, change in cases.items():
        params = base._replace(muscle=m._replace(**change))
        res = mj.isokinetic_sweep("h", params, ramps)
        for i, r in enumerate(ramps):
            diff = np.abs(np.asarray(res.traces.F[i] - res.references.F[i]))
            end, off = round(r.end / SAMPLE_DT), round(r.stim_off / SAMPLE_DT)
            outside = np.nonzero(diff[end : off + 1] >= 0.01 * m.F_o)[0]
            within_ms = (outside[-1] + 1 if len(outside) else 0) * 1000 * SAMPLE_DT
            print(
                f"| {label} | {r.velocity:+g} mm/s | {diff[end]:.2f} | "
                f"{diff[end + round(0.05 / SAMPLE_DT)]:.3f} | {within_ms:.0f} ms |"
            )


def ed_recovery() -> None:
    """Print ED's recovery after Fig. 5A's ramp (see the module docstring)."""
    constrained = mj.load_params(None, model="ed")
    sets = {
        "ed_default": constrained,
        "unconstrained fit": constrained._replace(
            history=constrained.history._replace(**UNCONSTRAINED)
        ),
    }
    (ramp,) = mj.paper_ramps("fig5a").values()
    end = round(ramp.end / SAMPLE_DT)
    print("| set | 1 ms steps with the gap falling | largest fall (N) | at (ms) | overshoot (N) |")
    print("| --- | --- | --- | --- | --- |")
    for name, params in sets.items():
        res = mj.isokinetic_sweep("ed", params, [ramp])
        gap = np.asarray(res.traces.F[0] - res.references.F[0])[end : end + 201]
        step = np.diff(gap)
        falls = int(np.sum(step < 0))
        worst = float(-step.min()) if falls else 0.0
        at = int(np.argmin(step)) + 1 if falls else 0
        overshoot = float(np.max(np.maximum.accumulate(gap) - gap))
        print(f"| {name} | {falls} | {worst:.4f} | {at} | {overshoot:.3f} |")


if __name__ == "__main__":
    commands = {"clamp": clamp, "h-return": h_return, "ed-recovery": ed_recovery}
    if len(sys.argv) != 2 or sys.argv[1] not in commands:
        sys.exit(f"usage: python docs/paper_checks.py {{{','.join(commands)}}}")
    commands[sys.argv[1]]()

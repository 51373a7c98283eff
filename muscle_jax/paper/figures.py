"""The paper's figures, redrawn (matplotlib, Agg): :func:`figure_2` (force traces of a virtual
muscle), :func:`figure_3` (force against ramp velocity), :func:`figure_4` (equal distance at two
speeds, amplitude at one), :func:`figure_5a` (a long after-period) and :func:`figure_5b`
(shortening and stretch, 600 ms after-period).

Units: s, mm, N, mm/s; shortening negative.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from muscle_jax.models import Params
from muscle_jax.paper.findings import (
    AMPLITUDE_RAMPS,
    H_RETURN_S,
    H_SETTLED,
    _depression,
    amplitude_effect,
    permanent_term,
)
from muscle_jax.paper.runs import LABEL, MODEL_ORDER, RampRun, TrialRun
from muscle_jax.paper.tables import _by_velocity
from muscle_jax.protocols import Ramp

#: The models' line colours.
COLOR = {"h": "C0", "mh": "C3", "ed": "C2"}
#: The figures the report holds, by file name.
FIGURES = ("fig2.png", "fig3.png", "fig4.png", "fig5a.png", "fig5b.png")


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
    """(A) force with the CE at ``l_oce`` during the ramp and force before stimulation ends
    against ramp velocity for the default parameter sets; (B) the same for the dataset (read when
    the recorded CE reached ``l_oce``, :attr:`TrialRun.t_opt`): each trial (grey), the mean over
    muscles (black, SD bars) and each model's mean over the same trials (lines)."""
    fig = _figure(11.0, 8.0)
    (a_mid, a_after), (b_mid, b_after) = fig.subplots(2, 2)
    fig.suptitle("Fig. 3: isokinetic contractions")
    for model in MODEL_ORDER:
        ramp_runs = sorted(defaults[model].values(), key=lambda r: r.ramp.velocity)
        rows = [r.row for r in ramp_runs]
        v = [r.velocity_mm_s for r in rows]
        style = {"color": COLOR[model], "marker": "o", "markersize": 3.5}
        a_mid.plot(v, [r.force_at_optimum for r in ramp_runs], label=LABEL[model], **style)
        a_after.plot(v, [r.force_after_N for r in rows], label=LABEL[model], **style)
        a_after.plot(
            v,
            [r.force_isometric_after_N for r in rows],
            "--",
            color=COLOR[model],
            linewidth=0.8,
            label=f"{LABEL[model]} isometric at final length",
        )
    a_mid.set_title("(A) default parameter sets: force with the CE at l_oce", fontsize="medium")
    a_after.set_title(
        "(A) default parameter sets: force before stimulation ends", fontsize="medium"
    )

    groups = _by_velocity(runs)
    velocities = list(groups)
    readers: dict[str, Callable[[TrialRun, np.ndarray], float]] = {
        "optimum": lambda r, force: r.at_optimum(force),
        "after": lambda r, force: float(force[r.after]),
    }
    for ax, attr in ((b_mid, "optimum"), (b_after, "after")):
        read = readers[attr]
        for velocity, group in groups.items():
            data = [read(r, r.force) for r in group]
            ax.plot([velocity] * len(data), data, ".", color="0.65", markersize=4)
        data_mean = [np.mean([read(r, r.force) for r in g]) for g in groups.values()]
        data_sd = [np.std([read(r, r.force) for r in g]) for g in groups.values()]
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
            mean = [np.mean([read(r, r.F[model]) for r in g]) for g in groups.values()]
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
    b_mid.set_title("(B) against the reference data: force with the CE at l_oce", fontsize="medium")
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
            effect = amplitude_effect(amp[model], velocity, amplitudes)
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
    MH and ED; the grey band is finding 1's ±1 % ``F_o`` from 50 ms after the ramp on."""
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
            [ramp.end + H_RETURN_S, ramp.stim_off],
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

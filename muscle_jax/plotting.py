"""Figures of a simulated contraction and of an isokinetic sweep (matplotlib, Agg canvas).

Figures are built as :class:`matplotlib.figure.Figure` objects with their own Agg canvas, never
through ``pyplot``, so nothing is registered in global figure state and no display is needed.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from muscle_jax.files import atomic_open
from muscle_jax.simulate import Trace
from muscle_jax.sweep import SweepRow


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_trace(trace: Trace, *, title: str) -> Figure:
    """Three stacked panels of one (unbatched) trace against time (s).

    (a) MTC length ``l_m`` (left axis) and CE length ``l_ce`` (right axis), mm;
    (b) stimulation and active state ``Q`` (dimensionless);
    (c) total MTC force ``F``, ``F_see``, ``F_pee`` and the history force ``F_history``, N.
    """
    t = np.asarray(trace.time, dtype=float)
    fig = _figure(7.0, 8.0)
    ax_len, ax_act, ax_force = fig.subplots(3, 1, sharex=True)
    fig.suptitle(title)

    ax_len.plot(t, np.asarray(trace.l_m), color="C0", label="MTC length $l_m$")
    ax_len.set_ylabel("MTC length $l_m$ (mm)", color="C0")
    ax_ce = ax_len.twinx()
    ax_ce.plot(t, np.asarray(trace.l_ce), color="C1", label="CE length $l_{ce}$")
    ax_ce.set_ylabel("CE length $l_{ce}$ (mm)", color="C1")
    lines = ax_len.get_lines() + ax_ce.get_lines()
    ax_len.legend(lines, [line.get_label() for line in lines], loc="best", fontsize="small")
    ax_len.set_title("(a) lengths", loc="left", fontsize="medium")

    ax_act.plot(
        t, np.asarray(trace.stimulation), color="C2", drawstyle="steps-post", label="stimulation"
    )
    ax_act.plot(t, np.asarray(trace.Q), color="C3", label="active state $Q$")
    ax_act.set_ylabel("stimulation, $Q$ (dimensionless)")
    ax_act.set_ylim(-0.05, 1.05)
    ax_act.legend(loc="best", fontsize="small")
    ax_act.set_title("(b) activation", loc="left", fontsize="medium")

    for field, label, style in (
        ("F", "total $F$", "-"),
        ("F_see", "$F_{see}$", "--"),
        ("F_pee", "$F_{pee}$", ":"),
        ("F_history", "$F_{history}$", "-."),
    ):
        ax_force.plot(t, np.asarray(getattr(trace, field)), style, label=label)
    ax_force.set_ylabel("force (N)")
    ax_force.set_xlabel("time (s)")
    ax_force.legend(loc="best", fontsize="small")
    ax_force.set_title("(c) forces", loc="left", fontsize="medium")
    return fig


def plot_sweep(rows: Iterable[SweepRow], *, model: str) -> Figure:
    """The two panels of the paper's Fig. 3 for an isokinetic sweep of ``model``.

    Left: MTC force at mid-ramp (N) against ramp velocity (mm/s). Right: force at the end of the
    isometric after-period (N) against ramp velocity, with the isometric reference force at the
    same time and final length.
    """
    ordered = sorted(rows, key=lambda r: r.velocity_mm_s)
    v = np.array([r.velocity_mm_s for r in ordered], dtype=float)
    fig = _figure(10.0, 4.0)
    ax_mid, ax_after = fig.subplots(1, 2)
    fig.suptitle(f"{model.upper()} model: isokinetic contractions")

    ax_mid.plot(v, [r.force_mid_ramp_N for r in ordered], "o-", label="mid-ramp")
    ax_mid.set_title("force at mid-ramp", fontsize="medium")

    ax_after.plot(v, [r.force_after_N for r in ordered], "o-", label="after the ramp")
    ax_after.plot(
        v,
        [r.force_isometric_after_N for r in ordered],
        "s--",
        color="0.4",
        label="isometric reference",
    )
    ax_after.set_title("force at the end of the after-period", fontsize="medium")

    for ax in (ax_mid, ax_after):
        ax.axvline(0.0, color="0.8", linewidth=0.8, zorder=0)
        ax.set_xlabel("MTC velocity (mm/s)")
        ax.set_ylabel("force (N)")
        ax.legend(loc="best", fontsize="small")
    return fig


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` to ``path`` as PNG, atomically (:func:`muscle_jax.files.atomic_open`)."""
    with atomic_open(path, binary=True) as fh:
        fig.savefig(fh, format="png", dpi=120)
    return Path(path)


def plot_fit(ids, time, measured, fitted, *, title: str, label: str = "fitted") -> Figure:
    """Measured and fitted (or predicted: ``label``) force of every trial, one panel each, with
    the residual below it.

    ``time``, ``measured`` and ``fitted`` map each trial id to its samples (s, N, N).
    """
    ids = list(ids)
    n = len(ids)
    cols = int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / cols))
    fig = _figure(2.6 * cols, 2.9 * rows)
    fig.suptitle(title)
    grid = fig.add_gridspec(2 * rows, cols, height_ratios=[3, 1] * rows)
    for i, trial_id in enumerate(ids):
        r, c = divmod(i, cols)
        ax = fig.add_subplot(grid[2 * r, c])
        ax_res = fig.add_subplot(grid[2 * r + 1, c], sharex=ax)
        t = np.asarray(time[trial_id])
        f_meas = np.asarray(measured[trial_id])
        f_fit = np.asarray(fitted[trial_id])
        ax.plot(t, f_meas, color="0.5", linewidth=0.8, label="measured")
        ax.plot(t, f_fit, color="C3", linewidth=1.0, label=label)
        ax.set_title(trial_id, fontsize="small")
        ax.tick_params(labelbottom=False, labelsize="x-small")
        ax_res.plot(t, f_fit - f_meas, color="C0", linewidth=0.6)
        ax_res.axhline(0.0, color="0.7", linewidth=0.6)
        ax_res.tick_params(labelsize="x-small")
        if c == 0:
            ax.set_ylabel("force (N)", fontsize="small")
            ax_res.set_ylabel("residual (N)", fontsize="x-small")
        if r == rows - 1 or i + cols >= n:
            ax_res.set_xlabel("time (s)", fontsize="small")
        if i == 0:
            ax.legend(fontsize="x-small", loc="best")
    return fig


def plot_design(
    labels, time, length, stimulation, gains, names, stderr, reference_stderr, *, title: str
) -> Figure:
    """An experiment design: (a) each chosen protocol's MTC length (mm) over time (s), each in a
    band of its own excursion, the bands 1 mm apart, stimulated stretches drawn thick; (b) the
    criterion's increase as each trial was added; (c) the predicted standard errors of the
    design and of the reference design, relative to the reference's (log scale).

    ``time``, ``length`` and ``stimulation`` are lists of arrays, one per trial in ``labels``;
    ``stderr`` and ``reference_stderr`` map ``names`` to standard errors (the latter may be
    empty)."""
    fig = _figure(11.0, 1.0 + 0.45 * max(len(labels), 6))
    fig.suptitle(title)
    grid = fig.add_gridspec(2, 2, width_ratios=[2, 1])
    ax = fig.add_subplot(grid[:, 0])
    top = 0.0
    for i, (t, l_m, s) in enumerate(zip(time, length, stimulation, strict=True)):
        l_m = np.asarray(l_m)
        y = l_m - np.max(l_m) + top
        top -= float(np.ptp(l_m)) + 1.0
        ax.plot(t, y, color="0.6", linewidth=0.8)
        ax.plot(t, np.where(np.asarray(s) > 0, y, np.nan), color="C3", linewidth=1.6)
        ax.text(
            float(np.asarray(t)[-1]), float(y[-1]), f" {labels[i]}", fontsize="x-small", va="center"
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("MTC length (mm), each trial in its own band, 1 mm apart")
    ax.set_yticks([])
    ax.set_title("(a) chosen protocols (red: stimulated)", fontsize="small")
    ax_gain = fig.add_subplot(grid[0, 1])
    ax_gain.bar(np.arange(1, len(gains) + 1), gains, color="C0")
    ax_gain.set_xlabel("trial (order added)")
    ax_gain.set_ylabel("criterion increase")
    ax_gain.set_title("(b) information each trial adds", fontsize="small")
    ax_se = fig.add_subplot(grid[1, 1])
    x = np.arange(len(names))
    ref = np.array([reference_stderr.get(n, np.nan) for n in names], float)
    base = np.where(np.isfinite(ref) & (ref > 0), ref, 1.0)
    ax_se.bar(
        x - 0.2,
        [stderr[n] / b for n, b in zip(names, base, strict=True)],
        0.4,
        color="C2",
        label="chosen",
    )
    if reference_stderr:
        ax_se.bar(x + 0.2, ref / base, 0.4, color="0.6", label="reference")
    ax_se.set_yscale("log")
    ax_se.set_xticks(x, names, fontsize="small")
    ax_se.set_ylabel("SE / reference SE")
    ax_se.set_title("(c) predicted standard errors", fontsize="small")
    ax_se.legend(fontsize="x-small")
    return fig

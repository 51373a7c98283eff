"""Work-loop plots in the force-length plane, and twitch or tetanus force traces with their
timing marked (matplotlib, Agg canvas, never ``pyplot``, so nothing enters global figure state
and no display is needed)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from muscle_jax.analysis.timing import IsometricTiming
from muscle_jax.analysis.workloop import WorkLoop


def plot_workloop(loop: WorkLoop, *, title: str) -> Figure:
    """Force (N) against length (mm) over each selected cycle of ``loop``, one closed line per
    cycle from its opening to its closing boundary sample, labelled with its index and net work
    (mJ), with a dot at its start. With length on the x axis a loop run anticlockwise does
    positive work (the muscle's force is higher while it shortens)."""
    fig = Figure(figsize=(6.0, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for cycle in loop.cycles:
        length = loop.length_mm[cycle.start : cycle.stop + 1]
        force = loop.force_N[cycle.start : cycle.stop + 1]
        (line,) = ax.plot(
            length, force, label=f"cycle {cycle.index}: W = {cycle.work_J * 1e3:.4g} mJ"
        )
        ax.plot(length[:1], force[:1], "o", color=line.get_color(), markersize=4)
    ax.set_xlabel("length (mm)")
    ax.set_ylabel("force (N)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize="small", title=f"cycles {loop.definition!r}")
    return fig


def plot_workloop_overlay(
    measured: WorkLoop,
    predicted: WorkLoop,
    *,
    title: str,
    labels: tuple[str, str] = ("measured", "predicted"),
) -> Figure:
    """Two analyses of one work loop overlaid in the force-length plane: per selected cycle, the
    ``measured`` loop as a solid line and the ``predicted`` one dashed in the same colour, each
    labelled with its net work (mJ). The cycles are paired by index (both analyses were made on
    the same length, so they have the same cycles)."""
    fig = Figure(figsize=(6.0, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for m, p in zip(measured.cycles, predicted.cycles, strict=True):
        (line,) = ax.plot(
            measured.length_mm[m.start : m.stop + 1],
            measured.force_N[m.start : m.stop + 1],
            label=f"cycle {m.index} {labels[0]}: W = {m.work_J * 1e3:.4g} mJ",
        )
        ax.plot(
            predicted.length_mm[p.start : p.stop + 1],
            predicted.force_N[p.start : p.stop + 1],
            "--",
            color=line.get_color(),
            label=f"cycle {p.index} {labels[1]}: W = {p.work_J * 1e3:.4g} mJ",
        )
    ax.set_xlabel("length (mm)")
    ax.set_ylabel("force (N)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize="small", title=f"cycles {measured.definition!r}")
    return fig


def plot_timing(
    time_s: np.ndarray, force_N: np.ndarray, timing: IsometricTiming, *, title: str
) -> Figure:
    """The force trace (N against ms) of a twitch or tetanus with its timing marked: the
    stimulation onset, the peak and each rising and relaxing set point, as dots labelled with
    their time (ms)."""
    fig = Figure(figsize=(7.0, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    t_ms = np.asarray(time_s, dtype=float) * 1e3
    ax.plot(t_ms, force_N, color="0.3", linewidth=1.0, label="force")
    marks = [
        ("stimulation", timing.time_stim_s, timing.force_stim_N),
        ("peak", timing.time_peak_s, timing.force_peak_N),
    ]
    marks += [(f"rising {p.percent:g} %", p.time_s, p.force_N) for p in timing.rising]
    marks += [(f"relaxing {p.percent:g} %", p.time_s, p.force_N) for p in timing.relaxing]
    for name, t, force in marks:
        ax.plot([t * 1e3], [force], "o", markersize=5, label=f"{name}: {t * 1e3:.1f} ms")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("force (N)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize="small")
    return fig

"""Work-loop plots in the force-length plane (matplotlib, Agg canvas, never ``pyplot``, so
nothing enters global figure state and no display is needed)."""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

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

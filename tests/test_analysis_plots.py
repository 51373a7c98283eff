"""The plots of muscle_jax.analysis.plots: the work-loop plot, one closed line per selected
cycle, drawn from the cycle's own samples, labelled with its work; the timing plot, the force
trace with a mark at each timing point."""

from __future__ import annotations

import io

import numpy as np

from muscle_jax.analysis.plots import plot_timing, plot_workloop
from muscle_jax.analysis.timing import isometric_timing
from muscle_jax.analysis.workloop import analyze_workloop


def test_plot_draws_each_selected_cycle_as_its_loop():
    n, fs = 200, 10_000.0
    i = np.arange(6 * n + 1)
    theta = 2 * np.pi * i / n
    length, force = 1.5 * np.sin(theta), 2.0 - np.cos(theta)
    loop = analyze_workloop(i / fs, length, force, cycle_frequency_Hz=fs / n, cycles=[2, 4])
    fig = plot_workloop(loop, title="test loop")
    ax = fig.axes[0]
    lines = [line for line in ax.get_lines() if line.get_linestyle() != "None"]
    assert len(lines) == 2
    for line, cycle in zip(lines, loop.cycles, strict=True):
        x, y = line.get_data()
        np.testing.assert_array_equal(x, length[cycle.start : cycle.stop + 1])
        np.testing.assert_array_equal(y, force[cycle.start : cycle.stop + 1])
        np.testing.assert_allclose([x[-1], y[-1]], [x[0], y[0]], atol=1e-12)
        assert line.get_label() == f"cycle {cycle.index}: W = {cycle.work_J * 1e3:.4g} mJ"
    assert cycle.work_J > 0
    assert ax.get_xlabel() == "length (mm)" and ax.get_ylabel() == "force (N)"
    png = io.BytesIO()
    fig.savefig(png, format="png")
    assert png.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"


def test_timing_plot_marks_each_point_on_the_force_trace():
    """A hand-made twitch: every mark sits on the trace at its point's sample (ms, N)."""
    fs = 1000.0
    t = np.arange(300) / fs
    force = 0.2 + np.where(t >= 0.1, (t - 0.1) * 50 * np.exp(-(t - 0.1) / 0.02), 0.0)
    stim = (np.abs(t - 0.1) < 0.5e-3).astype(float)
    timing = isometric_timing(t, force, stim)
    fig = plot_timing(t, force, timing, title="twitch")
    ax = fig.axes[0]
    trace, *marks = ax.get_lines()
    np.testing.assert_array_equal(trace.get_xdata(), t * 1e3)
    np.testing.assert_array_equal(trace.get_ydata(), force)
    points = [timing.stim_sample, timing.peak_sample]
    points += [p.sample for p in (*timing.rising, *timing.relaxing)]
    assert len(marks) == len(points) == 6
    for mark, k in zip(marks, points, strict=True):
        assert mark.get_xdata()[0] == t[k] * 1e3 and mark.get_ydata()[0] == force[k]
        assert mark.get_label().endswith(f": {t[k] * 1e3:.1f} ms")
    assert ax.get_xlabel() == "time (ms)" and ax.get_ylabel() == "force (N)"

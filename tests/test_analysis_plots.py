"""The work-loop plot (muscle_jax.analysis.plots): one closed line per selected cycle, drawn from
the cycle's own samples, labelled with its work."""

from __future__ import annotations

import io

import numpy as np

from muscle_jax.analysis.plots import plot_workloop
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

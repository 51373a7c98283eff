"""The work-loop analysis on a simulated work loop (the H model driven by a sinusoidal MTC
length), against what physics requires of it: a passive muscle, whose elastic elements return
what they store and whose CE at its floor activation ``Q_min`` can only absorb, does no positive
work over a cycle; a muscle stimulated while it shortens does positive work, one stimulated
while it lengthens negative work (Josephson 1985)."""

from __future__ import annotations

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.analysis.workloop import analyze_workloop
from muscle_jax.elements import optimum_mtc_length

FREQUENCY_HZ, AMPLITUDE_MM, FS, CYCLES = 4.0, 1.0, 1000.0, 4


@pytest.fixture(scope="module")
def loops():
    """Work loops of the default H muscle around its optimum MTC length: passive, and
    stimulated for a quarter cycle from 20 % (shortening starts at 25 %) or from 70 % of each
    cycle (lengthening starts at 75 %). One compiled simulation serves all three."""
    params = mj.load_params(None, model="h")
    t = np.arange(int(CYCLES * FS / FREQUENCY_HZ) + 1) / FS
    length = optimum_mtc_length(params.muscle) + AMPLITUDE_MM * np.sin(2 * np.pi * FREQUENCY_HZ * t)

    def stimulated_from(fraction):
        return (((FREQUENCY_HZ * t - fraction) % 1.0) < 0.25).astype(float)

    out = {}
    for name, stim in (
        ("passive", np.zeros_like(t)),
        ("shortening", stimulated_from(0.2)),
        ("lengthening", stimulated_from(0.7)),
    ):
        trace = mj.simulate("h", params, mj.make_protocol(t, length, stim))
        out[name] = analyze_workloop(
            t, length, np.asarray(trace.F), cycle_frequency_Hz=FREQUENCY_HZ
        )
    return out


def test_cycles_of_the_simulated_loop(loops):
    """An absolute MTC length of about 46.5 mm: all three L0-to-L0 cycles, whole ones of 250
    samples apart from the last (which ends at the last peak)."""
    for loop in loops.values():
        assert loop.total_cycles == CYCLES - 1
        np.testing.assert_array_equal(np.diff(loop.boundaries)[:-1], FS / FREQUENCY_HZ)


def _whole_cycles(loop):
    """The work of the cycles that close (L0 to L0): all but the last."""
    return [c.work_J for c in loop.cycles[:-1]]


def test_passive_muscle_does_no_positive_work(loops):
    assert all(w < 0 for w in _whole_cycles(loops["passive"]))


def test_stimulation_phase_decides_the_sign_of_the_work(loops):
    shortening = _whole_cycles(loops["shortening"])
    lengthening = _whole_cycles(loops["lengthening"])
    passive = _whole_cycles(loops["passive"])
    assert all(w > 0 for w in shortening)
    assert all(w < 0 for w in lengthening)
    # Both far beyond the passive loss: activation, not viscosity, sets them.
    assert min(shortening) > 50 * abs(min(passive))
    assert max(lengthening) < 50 * min(passive)

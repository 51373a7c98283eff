"""The matched-accuracy study (benchmarks/matched.py): which tolerance it matches and which scheme
it sets against it, on stand-in solvers whose error is known."""

import importlib
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
F_O = 100.0


@pytest.fixture(scope="module")
def matched():
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(BENCHMARKS))
        yield importlib.import_module("matched")


def _offset_solver(calls):
    """A solver whose force is the reference plus ``1000 tol`` N everywhere: ``100 tol`` % of
    ``F_O`` off at tolerance ``tol``, in every sample."""

    def run(tolerance, protocols):
        calls.append((tolerance, len(protocols)))
        return [np.sin(np.asarray(p.time)) + 1000.0 * tolerance for p in protocols]

    return run


def test_the_loosest_tolerance_within_the_documented_accuracy_is_matched(matched):
    calls = []
    every = [p for group in matched.accuracy_protocols().values() for _, p in group]
    rows = matched._rows(_offset_solver(calls), (1e-2, 1e-3, 1e-4, 1e-5), 1e-9, F_O, 0.0, every)
    errors = [r["max_error_pct_Fo"] for r in rows["rows"]]
    np.testing.assert_allclose(errors, [1000.0 * (t - 1e-9) for t in (1e-2, 1e-3, 1e-4, 1e-5)])
    # 0.1 % at 1e-4 is the first within 0.15 %; 1 % at 1e-3 is not.
    assert rows["matched"]["tolerance"] == 1e-4
    assert rows["reference_change_pct_Fo"] == pytest.approx(1000.0 * 9e-9)
    # Errors over every protocol given, timings over the 8 timing ramps alone.
    assert (1e-4, len(every)) in calls
    assert (1e-4, len(matched.accuracy_protocols()["ramps"])) in calls


def test_no_tolerance_within_the_accuracy_matches_none(matched):
    every = [p for _, p in matched.accuracy_protocols()["ramps"]]
    rows = matched._rows(_offset_solver([]), (1e-2, 1e-3), 1e-9, F_O, 0.0, every)
    assert rows["matched"] is None


def test_the_cheapest_scheme_that_reaches_the_accuracy_is_set_against_the_baseline(matched):
    forward = {
        "h": {
            "backward_euler": {"dt_s": 1e-4, "seconds": 0.05},
            "sdirk2": {"dt_s": 1e-3, "seconds": 0.02},
        },
        "ed": {"backward_euler": None, "sdirk2": {"dt_s": 1e-3, "seconds": 0.03}},
        "mh": {"backward_euler": None, "sdirk2": None},
    }
    assert matched.cheapest(forward, "h")["scheme"] == "sdirk2"
    assert matched.cheapest(forward, "ed") == {"scheme": "sdirk2", "dt_s": 1e-3, "seconds": 0.03}
    assert matched.cheapest(forward, "mh") is None

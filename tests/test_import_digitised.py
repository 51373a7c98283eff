"""Digitised and irregularly sampled traces (``muscle_jax.importers.digitised``, ``resample``).

The resampling is checked against ``np.interp`` evaluated on a grid built here point by point
(an independent construction), and a property test checks that a uniformly sampled trace
resampled at its own step comes back unchanged. The three WebPlotDigitizer layouts are written
from one set of points and must read alike; every refusal is checked against its message.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from muscle_jax.datasets import write_dataset
from muscle_jax.errors import DataImportError
from muscle_jax.importers.digitised import import_digitised, read_curves
from muscle_jax.importers.long_csv import import_long
from muscle_jax.importers.mapping import parse_mapping
from muscle_jax.importers.resample import resample

MAPPING = parse_mapping(
    {
        "format": "muscle-jax-import/1",
        "muscle": "rat medial gastrocnemius",
        "provenance": "synthetic digitised curves",
        "length_offset_mm": 40.0,
        "stimulation": {"on_s": 0.1, "off_s": 0.6},
    },
    "m.json",
    require_trials=False,
)


def _irregular(n: int, seed: int, t0: float = 0.0, span: float = 1.0):
    """``n`` points at random increasing times over ``span`` s from ``t0`` and smooth values."""
    rng = np.random.default_rng(seed)
    t = t0 + np.sort(np.r_[0.0, rng.uniform(0, span, n - 2), span])
    return t, 2.0 + np.sin(3 * t) + 0.1 * t


def _independent_grid(start: float, end: float, dt: float) -> list[float]:
    grid, k = [], 0
    while start + k * dt <= end + 1e-9 * dt:
        grid.append(start + k * dt)
        k += 1
    return grid


def test_resampling_is_linear_interpolation_over_the_common_span():
    tf, f = _irregular(37, 1, t0=0.013, span=0.9)
    tl, ln = _irregular(23, 2, t0=0.0, span=0.8)
    dt = 0.01
    grid, values = resample({"force": (tf, f), "length": (tl, ln)}, dt, "here")
    expected = _independent_grid(max(tf[0], tl[0]), min(tf[-1], tl[-1]), dt)
    np.testing.assert_allclose(grid, expected, rtol=0, atol=1e-12)
    assert grid[0] >= max(tf[0], tl[0]) and grid[-1] <= min(tf[-1], tl[-1])
    np.testing.assert_allclose(values["force"], np.interp(expected, tf, f), rtol=1e-12)
    np.testing.assert_allclose(values["length"], np.interp(expected, tl, ln), rtol=1e-12)


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    n=st.integers(2, 400),
    dt=st.floats(1e-4, 0.1),
    t0=st.floats(-10.0, 10.0),
    seed=st.integers(0, 2**16),
)
def test_a_uniform_trace_resampled_at_its_own_step_comes_back_unchanged(n, dt, t0, seed):
    t = t0 + dt * np.arange(n)
    y = np.random.default_rng(seed).normal(size=n)
    grid, values = resample({"y": (t, y)}, dt, "here")
    assert len(grid) == n
    np.testing.assert_allclose(grid, t, rtol=0, atol=1e-9 * max(1.0, abs(t0)))
    np.testing.assert_allclose(values["y"], y, rtol=0, atol=1e-9)


def _s(value) -> str:
    """A number as the shortest text that reads back as the same float."""
    return repr(float(value))


def _write_rows(path: Path, rows) -> Path:
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return path


POINTS = {
    "F7 (N)": _irregular(12, 3, span=0.7),
    "L7 (mm)": (np.array([0.0, 0.2, 0.45, 0.7]), np.array([0.0, 1.0, 2.5, 3.0])),
}


def _layout(tmp_path: Path, layout: str) -> Path:
    names = list(POINTS)
    if layout == "curve-x-y":
        rows = [["curve", "x", "y"]]
        rows += [[name, _s(x), _s(y)] for name in names for x, y in zip(*POINTS[name], strict=True)]
    else:
        n = max(len(t) for t, _ in POINTS.values())
        cell = lambda name, k, i: _s(POINTS[name][i][k]) if k < len(POINTS[name][0]) else ""  # noqa: E731
        body = [[cell(name, k, i) for name in names for i in (0, 1)] for k in range(n)]
        if layout == "pairs-two-rows":
            rows = [[names[0], "", names[1], ""], ["X", "Y", "X", "Y"], *body]
        elif layout == "blocks":
            rows = []
            for name in names:
                rows += [
                    ["x", name],
                    *[[_s(a), _s(b)] for a, b in zip(*POINTS[name], strict=True)],
                    [],
                ]
        else:
            rows = [["Time (s)", names[0], "x", names[1]], *body]
    return _write_rows(tmp_path / f"{layout}.csv", rows)


@pytest.mark.parametrize("layout", ["curve-x-y", "pairs-two-rows", "pairs-one-row", "blocks"])
def test_each_webplotdigitizer_layout_reads_the_same_curves(tmp_path, layout):
    curves = {c.name: c for c in read_curves(_layout(tmp_path, layout))}
    assert sorted(curves) == sorted(POINTS)
    for name, (t, y) in POINTS.items():
        np.testing.assert_array_equal(curves[name].t, t)
        np.testing.assert_array_equal(curves[name].y, y)
    assert curves["F7 (N)"].quantity == "force" and curves["L7 (mm)"].label == "7"


def test_digitised_import_is_refused_without_a_step_and_resampled_with_one(tmp_path):
    path = _layout(tmp_path, "pairs-two-rows")
    with pytest.raises(DataImportError) as info:
        import_digitised([path], MAPPING)
    t = POINTS["F7 (N)"][0]
    steps = np.diff(t)
    i = int(np.flatnonzero(np.abs(steps - steps[0]) > 1e-6 * steps[0])[0])
    assert str(info.value) == (
        f"{path}: rows {i + 3}-{i + 4}, column 1 (x of 'F7 (N)'): not uniformly sampled: step "
        f"{steps[i]:.6g} s, the first step is {steps[0]:.6g} s (give a resampling step, "
        "--resample DT in s, to resample it)"
    )
    dataset, report = import_digitised([path], MAPPING, resample_dt=0.005)
    (trial,) = dataset.trials
    grid = _independent_grid(0.0, 0.7, 0.005)
    np.testing.assert_allclose(np.asarray(trial.protocol.time), grid, atol=1e-12)
    np.testing.assert_allclose(trial.force, np.interp(grid, *POINTS["F7 (N)"]), rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(trial.protocol.l_m), 40.0 + np.interp(grid, *POINTS["L7 (mm)"]), rtol=1e-12
    )
    folder = write_dataset(dataset, tmp_path / "out")
    manifest = json.loads((folder / "manifest.json").read_text())
    (entry,) = manifest["trials"]
    resampling = entry["protocol"]["resampling"]
    assert resampling.pop("span_s") == pytest.approx([0.0, 0.7], abs=1e-12)
    assert resampling == {
        "method": "linear",
        "step_s": 0.005,
        "source_samples": {"force": 12, "length": 4},
    }
    assert "resampled at 0.005 s" in report.lines()[0]


def test_force_and_length_in_separate_files_and_a_long_file_resampled(tmp_path):
    (tf, f), (tl, ln) = POINTS["F7 (N)"], POINTS["L7 (mm)"]
    _write_rows(
        tmp_path / "force.csv",
        [["x", "F7 (mN)"], *[[_s(a), _s(1e3 * b)] for a, b in zip(tf, f, strict=True)]],
    )
    _write_rows(
        tmp_path / "length.csv",
        [
            ["curve", "t (ms)", "y"],
            *[["L7 (mm)", _s(1e3 * a), _s(b)] for a, b in zip(tl, ln, strict=True)],
        ],
    )
    dataset, _ = import_digitised([tmp_path], MAPPING, resample_dt=0.01)
    grid = _independent_grid(0.0, 0.7, 0.01)
    np.testing.assert_allclose(dataset.trials[0].force, np.interp(grid, tf, f), rtol=1e-9)
    assert dataset.trials[0].info["source"]["files"] == {
        "force": "force.csv",
        "length": "length.csv",
    }
    long = tmp_path / "long" / "iso.csv"
    long.parent.mkdir()
    _write_rows(
        long,
        [
            ["Time (s)", "Length (mm)", "Force (N)"],
            *[[_s(a), "0", _s(b)] for a, b in zip(tf, f, strict=True)],
        ],
    )
    with pytest.raises(DataImportError, match="not uniformly sampled"):
        import_long([long], MAPPING)
    dataset, _ = import_long([long], MAPPING, resample_dt=0.01)
    np.testing.assert_allclose(dataset.trials[0].force, np.interp(grid, tf, f), rtol=1e-12)
    assert dataset.trials[0].info["resampling"]["source_samples"] == {"force": 12, "length": 12}


BAD = {
    "no-unit": (
        [["x", "F7"], ["0", "1"], ["1", "2"]],
        "row 1, column 2: curve 'F7': no unit in the name (use 'N' or 'mN')",
    ),
    "not-a-trial-curve": (
        [["x", "Curve1"], ["0", "1"], ["1", "2"]],
        "row 1, column 2: curve 'Curve1' is not a force or length curve of a trial (name it like "
        "'F51 (N)' or 'L51 (mm)' in the digitiser)",
    ),
    "odd-columns": (
        [["x", "F7 (N)", "x"], ["0", "1", "0"]],
        "row 1: 3 named columns; a digitised file holds pairs of columns (x, then the curve), or "
        "the columns 'curve,x,y'",
    ),
    "backwards": (
        [
            ["x", "F7 (N)", "x", "L7 (mm)"],
            ["0", "1", "0", "0"],
            ["0.2", "2", "0.1", "1"],
            ["0.1", "3", "0.2", "2"],
        ],
        "row 4, column 1 (x of 'F7 (N)'): time 0.1 s is before 0.2 s (row 3); the samples must be "
        "in increasing time",
    ),
    "no-length-curve": (
        [["x", "F7 (N)"], ["0", "1"], ["1", "2"]],
        "trial 7 has a force curve ('F7 (N)') but no length curve in the files",
    ),
    "half-a-point": (
        [["x", "F7 (N)", "x", "L7 (mm)"], ["0", "1", "0", "0"], ["0.2", "", "0.1", "1"]],
        "row 3, column 2: curve 'F7 (N)' has no y beside its x",
    ),
    "one-point": (
        [["x", "F7 (N)", "x", "L7 (mm)"], ["0", "1", "0", "0"]],
        "curve 'F7 (N)': 1 sample: a trial needs at least 2 (a sample interval)",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_digitised_files_are_refused_with_one_line(tmp_path, case):
    rows, message = BAD[case]
    path = _write_rows(tmp_path / "d.csv", rows)
    with pytest.raises(DataImportError) as info:
        import_digitised([path], MAPPING, resample_dt=0.01)
    assert str(info.value) == f"{path}: {message}"


def test_a_curve_given_twice_is_refused(tmp_path):
    a = _write_rows(tmp_path / "a.csv", [["x", "F7 (N)"], ["0", "1"], ["1", "2"]])
    b = _write_rows(tmp_path / "b.csv", [["x", "f7 (mN)"], ["0", "1"], ["1", "2"]])
    with pytest.raises(DataImportError) as info:
        import_digitised([a, b], MAPPING, resample_dt=0.01)
    assert str(info.value) == (
        f"{b}: curve 'f7 (mN)' gives the force of trial 7, as curve 'F7 (N)' of {a} does"
    )


KIRSCH = next(
    (
        p / "shared" / "data" / "external" / "kirsch_boskov_rymer_1994"
        for p in Path(__file__).resolve().parents
        if (p / "shared" / "data" / "external" / "kirsch_boskov_rymer_1994").is_dir()
    ),
    None,
)


@pytest.mark.skipif(KIRSCH is None, reason="../shared/data/external is not beside the project")
def test_a_real_webplotdigitizer_export_is_read_block_by_block(tmp_path):
    """Kirsch, Boskov & Rymer (1994) Fig. 9A: three curves, each block ``x,CurveN`` then its
    points, blocks separated by a blank line. Its curves are stiffness against force, no trial's
    force or length, so the import names the first curve it cannot place; renamed (as a user
    renames datasets in the digitiser), each block reads as the points the csv module finds."""
    path = KIRSCH / "Fig9A.csv"
    with pytest.raises(DataImportError) as info:
        read_curves(path)
    assert str(info.value) == (
        f"{path}: row 1, column 2: curve 'Curve1' is not a force or length curve of a trial "
        "(name it like 'F51 (N)' or 'L51 (mm)' in the digitiser)"
    )
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    blocks: list[list[list[float]]] = []
    for r in rows:
        if r[:1] == ["x"]:
            blocks.append([])
            r[1] = f"F{len(blocks)} (N)"
        elif r and r[0].strip():
            blocks[-1].append([float(v) for v in r])
    assert len(blocks) == 3
    curves = read_curves(_write_rows(tmp_path / "renamed.csv", rows))
    assert [c.name for c in curves] == ["F1 (N)", "F2 (N)", "F3 (N)"]
    for curve, block in zip(curves, blocks, strict=True):
        np.testing.assert_array_equal(np.c_[curve.t, curve.y], np.array(block))


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    layout=st.sampled_from(["curve-x-y", "pairs-two-rows", "pairs-one-row", "blocks"]),
    edits=st.lists(
        st.tuples(
            st.integers(0, 20),
            st.integers(0, 4),
            st.sampled_from(
                [
                    "",
                    "x",
                    "X",
                    "y",
                    "nan",
                    "inf",
                    "-1e400",
                    "1e308",
                    "0",
                    "-5",
                    "F7 (kN)",
                    "L8 (mm)",
                    "curve",
                ]
            ),
        ),
        max_size=4,
    ),
    cut=st.integers(0, 2000),
)
def test_a_mutated_digitised_file_imports_or_raises_data_import_error(layout, edits, cut):
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = _layout(Path(tmp), layout)
        rows = [line.split(",") for line in path.read_text().splitlines()]
        for r, c, value in edits:
            if r < len(rows) and c < len(rows[r]):
                rows[r][c] = value
        text = "\n".join(",".join(r) for r in rows)
        path.write_text(text[: cut if cut < len(text) else None])
        try:
            dataset, _ = import_digitised([path], MAPPING, resample_dt=0.01)
        except DataImportError as exc:
            assert "\n" not in str(exc)
        else:
            assert all(np.all(np.isfinite(t.force)) for t in dataset.trials)

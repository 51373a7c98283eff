"""Units and physical plausibility of loaded columns (``muscle_jax.plausibility``).

- A dataset trial CSV and a wide export whose column holds another unit than its name says
  (millimetres labelled metres, newtons labelled millinewtons, milliseconds labelled seconds) are
  refused, naming the file, the column and the unit the values look like.
- Property: every time, length and force column of a small valid dataset, and of a small export,
  multiplied by a random unit factor (1e-3, 1 or 1e3): every column with a factor other than 1 is
  named in the refusal, no other column is, and with every factor 1 it loads.
- The scale of a muscle: from its subject, the built-in set its name names, or any muscle.

No simulation: tiny CSVs, each loaded in milliseconds.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from muscle_jax import plausibility
from muscle_jax.importers.mapping import parse_mapping
from muscle_jax.importers.wide import import_wide

#: Rat GM of the built-in set: l_oce + l_osee and F_o.
RAT_MTC_MM = 14.2 + 30.8
RAT_F_O = 11.5
FACTORS = st.sampled_from([1e-3, 1.0, 1e3])
PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)


def _dataset(root: Path, header: str, rows: list[tuple], *, subjects=None, muscle=None) -> Path:
    """A one-trial dataset folder (trial ``t1`` of subject ``m1`` when ``subjects`` given)."""
    root.mkdir(parents=True)
    trial = {"id": "t1", "file": "t1.csv", "protocol": {"kind": "isometric"}}
    if subjects:
        trial["subject"] = "m1"
    doc = {
        "format": "muscle-jax-dataset/1",
        "muscle": muscle or "rat medial gastrocnemius",
        "provenance": "test",
        "synthetic": True,
        "subjects": subjects or {},
        "trials": [trial],
    }
    (root / "manifest.json").write_text(json.dumps(doc))
    lines = [header] + [",".join(repr(float(x)) for x in r) for r in rows]
    (root / "t1.csv").write_text("\n".join(lines) + "\n")
    return root


def _rows(n=6, dt=1e-3, l_m=46.0, peak=6.0):
    """``n`` samples: stimulation from the second, force rising to ``peak`` N."""
    return [(k * dt, l_m + 0.1 * k, 1.0 if k else 0.0, peak * k / (n - 1) + 0.1) for k in range(n)]


def _refused(root) -> str:
    with pytest.raises(mj.DatasetError) as info:
        mj.load_dataset(root)
    return str(info.value)


# --- regression: the unit mix-ups of issue #11 -------------------------------------------------


def test_metres_column_holding_millimetres_is_refused(tmp_path):
    root = _dataset(tmp_path / "ds", "time_s,l_m_m,stimulation,force_N", _rows(l_m=45.0))
    message = _refused(root)
    assert message.startswith(f"{root / 't1.csv'}: column 2 'l_m_m': values 45 to 45.5, read as")
    assert "this muscle's MTC is about 0.045 m" in message
    assert message.endswith("the values look like millimetres")


def test_millinewton_column_holding_newtons_is_refused(tmp_path):
    root = _dataset(tmp_path / "ds", "time_s,l_m_mm,stimulation,force_mN", _rows(peak=6.0))
    message = _refused(root)
    assert "column 4 'force_mN': peak 6.1 mN, read as millinewtons 0.0061 N" in message
    assert "F_o is about 11.5 N (the built-in set 'rat_gm')" in message
    assert message.endswith("the values look like newtons")


def test_seconds_column_holding_milliseconds_is_refused(tmp_path):
    """A 1 kHz recording whose time column in ms is labelled s: a 1 s sample interval."""
    rows = [(1e3 * t, *rest) for t, *rest in _rows()]
    root = _dataset(tmp_path / "ds", "time_s,l_m_mm,stimulation,force_N", rows)
    message = _refused(root)
    assert "column 1 'time_s': read as seconds, a sample interval of 1 s (1 Hz)" in message
    assert message.endswith("the values look like milliseconds")


def test_subject_constants_set_the_scale(tmp_path):
    """A subject three times the rat GM's size: 40 mm is then too short by more than 5x."""
    subjects = {"m1": {"l_oce": 3 * 14.2, "l_osee": 3 * 30.8 + 100.0}}
    root = _dataset(
        tmp_path / "ds", "time_s,l_m_mm,stimulation,force_N", _rows(l_m=40.0), subjects=subjects
    )
    message = _refused(root)
    assert (
        "this muscle's MTC is about 235 mm (l_oce + l_osee: subject 'm1', on the built-in"
        in message
    )
    root = _dataset(
        tmp_path / "ok", "time_s,l_m_mm,stimulation,force_N", _rows(l_m=50.0), subjects=subjects
    )
    assert mj.load_dataset(root).trials[0].protocol.l_m[0] == 50.0


def test_passive_trial_has_no_lower_force_bound(tmp_path):
    rows = [(t, l_m, 0.0, 1e-4) for t, l_m, _, _ in _rows()]
    root = _dataset(tmp_path / "ds", "time_s,l_m_mm,stimulation,force_N", rows)
    assert mj.load_dataset(root).trials[0].force[0] == 1e-4
    rows = [(t, l_m, 1.0, 1e-4) for t, l_m, _, _ in _rows()]
    root = _dataset(tmp_path / "stim", "time_s,l_m_mm,stimulation,force_N", rows)
    assert "a stimulated trial's peak is at least F_o/200" in _refused(root)


def _export(path: Path, header: list[str], columns: list[np.ndarray]) -> Path:
    lines = [",".join(header)] + [
        ",".join(repr(float(c[k])) for c in columns) for k in range(len(columns[0]))
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def _mapping(offset_mm: float, muscle="rat medial gastrocnemius", on_s=0.02, off_s=0.06):
    return parse_mapping(
        {
            "format": "muscle-jax-import/1",
            "muscle": muscle,
            "provenance": "test",
            "length_offset_mm": offset_mm,
            "stimulation": {"on_s": on_s, "off_s": off_s},
            "trials": [
                {"trial": "1", "id": "a", "role": "isometric"},
                {"trial": "2", "id": "b", "role": "stretch"},
            ],
        }
    )


N_EXPORT = 80


def _export_columns(dt=1e-3, l_1=46.0, l_2=44.0, peak=8.0):
    """Time, and force and length of two trials (the length absolute: the mapping's offset 0)."""
    t = np.arange(N_EXPORT) * dt
    active = (np.arange(N_EXPORT) >= 20) & (np.arange(N_EXPORT) < 60)
    f = 0.1 + peak * active
    return [t, f, np.full(N_EXPORT, l_1), 0.8 * f, l_2 + 0.01 * np.arange(N_EXPORT)]


HEADER = ["Time (s)", "F1 (N)", "L1 (mm)", "F2 (N)", "L2 (mm)"]


def test_import_of_a_metres_column_holding_millimetres_is_refused(tmp_path):
    """Herzog & Leonard's length change (0 to 9 mm) labelled metres: a 9 m stretch."""
    cols = _export_columns()
    cols[4] = np.linspace(0.0, 9.0, N_EXPORT)
    path = _export(tmp_path / "e.csv", [*HEADER[:4], "L2 (m)"], cols)
    with pytest.raises(mj.DataImportError) as info:
        import_wide(path, _mapping(40.0))
    message = str(info.value)
    assert message.startswith(
        f"{path}: column 5 'L2 (m)': values 0 to 9, read as metres an MTC of 0.04 m "
        "(length_offset_mm) plus those: 0.04 to 9.04 m, where this muscle's MTC is about 0.045 m"
    )
    assert message.endswith("the values look like millimetres")
    assert "'L1 (mm)'" not in message and "'F1 (N)'" not in message


# --- property: a unit factor on any column is refused, naming that column ----------------------


@PROPERTY
@given(
    factors=st.tuples(FACTORS, FACTORS, FACTORS),
    dt=st.sampled_from([1e-4, 1e-3, 1e-2]),
    l_m=st.floats(20.0, 90.0),
    peak=st.floats(1.0, 40.0),
)
def test_unit_factor_on_a_dataset_column_is_refused_naming_it(factors, dt, l_m, peak):
    names = ["column 1 'time_s'", "column 2 'l_m_mm'", "column 4 'force_N'"]
    rows = [
        (t * factors[0], x * factors[1], s, f * factors[2])
        for t, x, s, f in _rows(8, dt, l_m, peak)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        root = _dataset(Path(tmp) / "ds", "time_s,l_m_mm,stimulation,force_N", rows)
        if factors == (1.0, 1.0, 1.0):
            trial = mj.load_dataset(root).trials[0]
            np.testing.assert_allclose(trial.protocol.l_m[0], l_m)
            return
        message = _refused(root)
    for name, factor in zip(names, factors, strict=True):
        assert (name in message) == (factor != 1.0), message


@PROPERTY
@given(
    factors=st.tuples(FACTORS, FACTORS, FACTORS, FACTORS, FACTORS),
    l_1=st.floats(20.0, 90.0),
    peak=st.floats(1.0, 40.0),
)
def test_unit_factor_on_an_export_column_is_refused_naming_it(factors, l_1, peak):
    """The export's length columns hold the MTC length itself (length_offset_mm 0): a length
    change from a reference length, off by 1e-3, moves the MTC by less than the check sees."""
    columns = [c * f for c, f in zip(_export_columns(l_1=l_1, peak=peak), factors, strict=True)]
    with tempfile.TemporaryDirectory() as tmp:
        path = _export(Path(tmp) / "e.csv", HEADER, columns)
        if set(factors) == {1.0}:
            dataset, _ = import_wide(path, _mapping(0.0))
            np.testing.assert_allclose(dataset.trials[0].protocol.l_m, l_1)
            return
        with pytest.raises(mj.DataImportError) as info:
            import_wide(path, _mapping(0.0))
    message = str(info.value)
    names = ["'Time (s)'", "column 2 'F1 (N)'", "column 3 'L1 (mm)'", "column 4 'F2 (N)'"]
    for name, factor in zip([*names, "column 5 'L2 (mm)'"], factors, strict=True):
        assert (name in message) == (factor != 1.0), message


# --- the scale of a muscle ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("muscle", "overrides", "l_mtc", "F_o"),
    [
        ("rat medial gastrocnemius", None, RAT_MTC_MM, RAT_F_O),
        ("Rat  Medial Gastrocnemius, left", None, RAT_MTC_MM, RAT_F_O),
        ("cat soleus (right)", None, 38.0 + 60.0, 22.0),
        ("cat_soleus", {"F_o": 30.0}, 38.0 + 60.0, 30.0),
        ("frog sartorius", {"l_oce": 20.0, "l_osee": 5.0, "F_o": 1.0}, 25.0, 1.0),
    ],
)
def test_muscle_scale_from_subject_and_named_set(muscle, overrides, l_mtc, F_o):
    scale = plausibility.muscle_scale(muscle, overrides, "m1")
    assert scale.l_mtc == pytest.approx((l_mtc, l_mtc))
    assert scale.F_o == pytest.approx((F_o, F_o))


def test_unknown_muscle_takes_the_span_of_all_muscles():
    scale = plausibility.muscle_scale("cat soleusoid", {"F_o": 3.0})
    assert scale.l_mtc == plausibility.ANY_MUSCLE["l_mtc"]
    assert scale.F_o == (3.0, 3.0)
    assert "names no built-in parameter set" in plausibility.muscle_scale("frog").source


@pytest.mark.parametrize(
    ("dt", "duration_s", "plausible"),
    [
        (2.01e-5, 0.1, True),
        (1.99e-5, 0.1, False),
        (0.0499, 1.0, True),
        (0.0501, 1.0, False),
        (0.01, 599.9, True),
        (0.01, 600.1, False),
    ],
)
def test_time_band_edges(dt, duration_s, plausible):
    t = np.arange(round(duration_s / dt) + 1) * dt
    assert (plausibility.time_problem(t, column="t", factor=1.0) is None) == plausible

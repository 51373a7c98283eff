"""Parameter sets: the built-in sets, the published values, saving and loading, and bad files."""

import json

import numpy as np
import pytest

import muscle_jax as mj
from muscle_jax.elements import Muscle
from muscle_jax.models.hill import HillConstants
from muscle_jax.params import params_to_values

#: The model each built-in set is loaded for.
BUILTIN_MODELS = {
    "cat_soleus": "h",
    "rat_gm": "h",
    "mh_table1": "mh",
    "ed_table2": "ed",
    "ed_default": "ed",
    "ed_provisional": "ed",
}


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


def _mh_values():
    return params_to_values(mj.load_params("mh_table1"))


def _mh_file(tmp_path, name="set.json", **overrides):
    """A self-contained MH file with some values replaced."""
    values = {**_mh_values(), **overrides}
    return _write(tmp_path / name, {"model": "mh", "values": values})


def test_builtin_names_are_the_shipped_sets():
    assert mj.builtin_names() == sorted(BUILTIN_MODELS)


@pytest.mark.parametrize("name", sorted(BUILTIN_MODELS))
def test_every_builtin_set_loads_for_its_model(name):
    model = BUILTIN_MODELS[name]
    p = mj.load_params(name, model=model)
    assert isinstance(p.muscle, Muscle)
    assert isinstance(p.history, mj.MODELS[model].constants)
    assert len(p.history) == len(mj.MODELS[model].constants._fields)


def test_sets_with_a_model_load_without_naming_it():
    assert isinstance(mj.load_params("mh_table1").history, mj.MODELS["mh"].constants)
    assert isinstance(mj.load_params("ed_table2").history, mj.MODELS["ed"].constants)


def test_element_only_set_needs_a_model():
    with pytest.raises(mj.ParameterError, match="names no model"):
        mj.load_params("rat_gm")


def test_table1_values_as_published():
    h = mj.load_params("mh_table1").history
    assert h.T_ec == -6.23
    assert h.T_co == -2.00
    assert h.f_ec == 24.00
    assert h.h_ec == 4.671
    assert h.f_co == 1.854
    assert h.h_co == 1.401
    assert h.g_ec_ef == 0.12
    assert h.g_co_ef == 0.410
    assert h.g_co_in == 0.288


def test_table2_values_as_published():
    h = mj.load_params("ed_table2").history
    assert (h.a, h.b, h.c) == (-5.47, -137.6, -526.5)
    assert (h.A, h.B, h.C, h.D) == (0.67, -1.56, 5.1, 250.0)
    assert (h.xi_co, h.xi_ec) == (1.0, 7.0)


def test_ed_default_keeps_table2_decay_rates():
    h = mj.load_params("ed_default").history
    assert (h.a, h.b, h.c) == (-5.47, -137.6, -526.5)


def test_ed_default_kernel_is_positive_and_falling_at_every_delay():
    """The Eq 8 kernel of the default set, summed term by term on delays from 1 us to 10 s: a
    length step's effect on force fades without changing sign (the fit keeps A-D positive)."""
    h = mj.load_params("ed_default").history
    tau = np.concatenate([[0.0], np.logspace(-6, 1, 2000)])
    terms = [(h.A, h.a), (h.B, h.b), (h.C, h.c)]
    K = h.D + sum(amp * np.exp(rate * tau) for amp, rate in terms)
    assert np.all(K > 0)
    assert np.all(np.diff(K) <= 0)
    assert min(h.A, h.B, h.C, h.D) >= 0


def test_table3_morphometrics_as_published():
    m = mj.load_params("rat_gm", model="h").muscle
    assert m.F_o == 11.5
    assert m.l_oce == 14.2
    assert m.l_osee == 30.8


def test_model_sets_inherit_rat_gm_elements():
    rat = mj.load_params("rat_gm", model="h").muscle
    assert mj.load_params("mh_table1").muscle == rat
    assert mj.load_params("ed_table2").muscle == rat


@pytest.mark.parametrize("name", ["mh_table1", "ed_table2", "ed_default"])
def test_save_then_load_round_trip(name, tmp_path):
    model = BUILTIN_MODELS[name]
    p = mj.load_params(name)
    path = mj.save_params(p, tmp_path / "out.json", model=model, description="round trip")
    assert path == tmp_path / "out.json"
    back = mj.load_params(path, model=model)
    assert params_to_values(back) == params_to_values(p)
    assert back == p
    # Loading without naming the model takes it from the file.
    assert mj.load_params(path) == p


def test_saved_file_is_self_contained(tmp_path):
    p = mj.load_params("mh_table1")
    path = mj.save_params(p, tmp_path / "out.json", model="mh", provenance={"by": "test"})
    doc = json.loads(path.read_text())
    assert "base" not in doc
    assert doc["model"] == "mh"
    assert doc["name"] == "out"
    assert doc["provenance"] == {"by": "test"}
    fields = (*Muscle._fields, *mj.MODELS["mh"].constants._fields)
    assert sorted(doc["values"]) == sorted(fields)
    assert doc["values"]["F_o"] == 11.5
    assert doc["values"]["T_ec"] == -6.23
    assert not list(tmp_path.glob("*.tmp"))


def test_base_inherits_and_overrides(tmp_path):
    path = _write(
        tmp_path / "child.json",
        {"base": "mh_table1", "values": {"T_ec": -3.0, "F_o": 12.0}},
    )
    p = mj.load_params(path)
    parent = mj.load_params("mh_table1")
    assert isinstance(p.history, mj.MODELS["mh"].constants)  # model inherited from the base
    assert p.history.T_ec == -3.0
    assert p.muscle.F_o == 12.0
    assert p.history._replace(T_ec=parent.history.T_ec) == parent.history
    assert p.muscle._replace(F_o=parent.muscle.F_o) == parent.muscle


def test_base_chain_of_files(tmp_path):
    middle = _write(tmp_path / "middle.json", {"base": "ed_table2", "values": {"D": 1.0}})
    top = _write(tmp_path / "top.json", {"base": str(middle), "values": {"A": 2.0}})
    h = mj.load_params(top).history
    assert (h.A, h.D, h.B) == (2.0, 1.0, -1.56)


# --- errors ------------------------------------------------------------------------------------


def test_unknown_key(tmp_path):
    path = _mh_file(tmp_path, T_xx=1.0)
    with pytest.raises(mj.ParameterError, match=r"unknown key.*T_xx"):
        mj.load_params(path)


def test_missing_key(tmp_path):
    values = _mh_values()
    del values["h_co"]
    path = _write(tmp_path / "set.json", {"model": "mh", "values": values})
    with pytest.raises(mj.ParameterError, match=r"missing key.*h_co"):
        mj.load_params(path)


def test_missing_element_key(tmp_path):
    values = _mh_values()
    del values["l_osee"]
    path = _write(tmp_path / "set.json", {"model": "mh", "values": values})
    with pytest.raises(mj.ParameterError, match="l_osee"):
        mj.load_params(path)


def test_non_numeric_value(tmp_path):
    path = _mh_file(tmp_path, f_ec="abc")
    with pytest.raises(mj.ParameterError, match="'f_ec' must be a number") as info:
        mj.load_params(path)
    assert str(path) in str(info.value)


def test_boolean_value(tmp_path):
    path = _mh_file(tmp_path, x_offset=True)
    with pytest.raises(mj.ParameterError, match="'x_offset' must be a number"):
        mj.load_params(path)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_value(literal, tmp_path):
    text = json.dumps({"model": "mh", "values": {**_mh_values(), "h_ec": 0.0}})
    text = text.replace('"h_ec": 0.0', f'"h_ec": {literal}')
    assert literal in text
    path = tmp_path / "set.json"
    path.write_text(text)
    with pytest.raises(mj.ParameterError, match="'h_ec' must be finite"):
        mj.load_params(path)


@pytest.mark.parametrize("key", ["T_ec", "T_co"])
def test_positive_mh_decay_rate(key, tmp_path):
    path = _mh_file(tmp_path, **{key: 1.0})
    with pytest.raises(mj.ParameterError, match=f"'{key}' is a decay rate"):
        mj.load_params(path)


def test_zero_decay_rate(tmp_path):
    path = _mh_file(tmp_path, T_ec=0.0)
    with pytest.raises(mj.ParameterError, match="'T_ec' is a decay rate"):
        mj.load_params(path)


def test_positive_ed_decay_rate(tmp_path):
    path = _write(tmp_path / "ed.json", {"base": "ed_table2", "values": {"a": 0.5}})
    with pytest.raises(mj.ParameterError, match="'a' is a decay rate"):
        mj.load_params(path)


def test_negative_max_force(tmp_path):
    path = _mh_file(tmp_path, F_o=-11.5)
    with pytest.raises(mj.ParameterError, match="'F_o' must be > 0"):
        mj.load_params(path)


@pytest.mark.parametrize("value", [1.0, 0.5])
def test_eccentric_asymptote_not_above_one(value, tmp_path):
    path = _mh_file(tmp_path, fv_c_ec=value)
    with pytest.raises(mj.ParameterError, match="fv_c_ec"):
        mj.load_params(path)


@pytest.mark.parametrize("value", [1.0, 1.5, -0.1])
def test_q_min_outside_unit_interval(value, tmp_path):
    path = _mh_file(tmp_path, Q_min=value)
    with pytest.raises(mj.ParameterError, match="Q_min"):
        mj.load_params(path)


@pytest.mark.parametrize("name, value", [("p_ec", 1.2), ("p_co", -0.1)])
def test_permanent_fraction_outside_unit_interval(name, value, tmp_path):
    with pytest.raises(mj.ParameterError, match=f"'{name}' is a fraction and must lie in"):
        mj.load_params(_mh_file(tmp_path, **{name: value}))


def test_q_min_zero_is_allowed(tmp_path):
    assert mj.load_params(_mh_file(tmp_path, Q_min=0.0)).muscle.Q_min == 0.0


def test_binary_file_that_is_not_utf8(tmp_path):
    path = tmp_path / "garbage.json"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe\x80garbage")
    with pytest.raises(mj.ParameterError, match="not a text file") as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


def test_binary_file_that_is_not_json(tmp_path):
    path = tmp_path / "garbage.json"
    path.write_bytes(b"\x00\x01\x02\x03garbage\x7f")
    with pytest.raises(mj.ParameterError, match="not valid JSON") as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.json"
    path.write_bytes(b"")
    with pytest.raises(mj.ParameterError, match="not valid JSON") as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


@pytest.mark.parametrize("doc", [{"model": "mh"}, {"values": [1, 2]}, [1, 2], "values"])
def test_json_without_values_object(doc, tmp_path):
    path = _write(tmp_path / "novalues.json", doc)
    with pytest.raises(mj.ParameterError, match="'values' object") as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "absent.json"
    with pytest.raises(mj.ParameterError, match="cannot read") as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


def test_unknown_builtin_name():
    with pytest.raises(mj.ParameterError, match="unknown parameter set 'mh_table9'"):
        mj.load_params("mh_table9", model="mh")


def test_model_mismatch():
    with pytest.raises(mj.ParameterError, match="model 'mh', not 'ed'"):
        mj.load_params("mh_table1", model="ed")
    with pytest.raises(mj.ParameterError, match="model 'ed', not 'mh'"):
        mj.load_params("ed_default", model="mh")


def test_model_mismatch_of_a_saved_file(tmp_path):
    path = mj.save_params(mj.load_params("mh_table1"), tmp_path / "mh.json", model="mh")
    with pytest.raises(mj.ParameterError, match="model 'mh', not 'ed'") as info:
        mj.load_params(path, model="ed")
    assert str(path) in str(info.value)


def test_base_chain_loop(tmp_path):
    first, second = tmp_path / "first.json", tmp_path / "second.json"
    _write(first, {"model": "mh", "base": str(second), "values": {}})
    _write(second, {"model": "mh", "base": str(first), "values": {}})
    with pytest.raises(mj.ParameterError, match="loops back") as info:
        mj.load_params(first)
    assert str(first) in str(info.value)


def test_base_naming_itself(tmp_path):
    path = tmp_path / "self.json"
    _write(path, {"model": "mh", "base": str(path), "values": {}})
    with pytest.raises(mj.ParameterError, match="loops back"):
        mj.load_params(path)


def test_unknown_model_name():
    with pytest.raises(mj.ParameterError, match="unknown model 'hill'"):
        mj.load_params("rat_gm", model="hill")
    with pytest.raises(mj.ParameterError, match="unknown model 'xyz'"):
        mj.load_params(None, model="xyz")


def test_unknown_model_name_on_save(tmp_path):
    with pytest.raises(mj.ParameterError, match="unknown model 'xyz'"):
        mj.save_params(mj.load_params("mh_table1"), tmp_path / "out.json", model="xyz")
    assert not (tmp_path / "out.json").exists()


def test_no_set_and_no_model():
    with pytest.raises(mj.ParameterError, match="name a parameter set or a model"):
        mj.load_params(None)


# --- defaults and the H model ------------------------------------------------------------------


def test_default_sets(default_params):
    assert default_params["h"] == mj.load_params("rat_gm", model="h")
    assert default_params["mh"] == mj.load_params("mh_table1")
    assert default_params["ed"] == mj.load_params("ed_default")


@pytest.mark.parametrize("name", ["mh_table1", "ed_table2", "ed_default"])
def test_any_set_can_serve_the_h_model(name):
    p = mj.load_params(name, model="h")
    assert p.history == HillConstants()
    assert p.muscle == mj.load_params(name).muscle


def test_relative_base_is_found_beside_the_file(tmp_path, monkeypatch):
    folder = tmp_path / "sets"
    folder.mkdir()
    (folder / "parent.json").write_text(json.dumps({"base": "mh_table1", "values": {"T_ec": -3.0}}))
    (folder / "child.json").write_text(
        json.dumps({"base": "parent.json", "values": {"T_co": -1.5}})
    )
    monkeypatch.chdir(tmp_path)
    p = mj.load_params(folder / "child.json", model="mh")
    assert (p.history.T_ec, p.history.T_co) == (-3.0, -1.5)


def test_enormous_file_is_refused_before_reading(tmp_path):
    path = tmp_path / "huge.json"
    with path.open("wb") as fh:
        fh.truncate(mj.params.MAX_FILE_BYTES + 1)
    with pytest.raises(
        mj.ParameterError, match="larger than the 1000000 bytes a parameter file"
    ) as info:
        mj.load_params(path, model="mh")
    assert str(path) in str(info.value)


@pytest.mark.parametrize("model", ["mh", "ed"])
def test_element_set_serves_history_models_with_default_history(model, tmp_path):
    """An element-only set, or an H fit's saved file, gives MH and ED their default history
    constants and its own element constants."""
    default = mj.load_params(None, model=model)
    h = mj.load_params("rat_gm", model="h")
    h = h._replace(muscle=h.muscle._replace(F_o=17.25))
    path = mj.save_params(h, tmp_path / "h.json", model="h")
    for source in ("rat_gm", path):
        p = mj.load_params(source, model=model)
        assert p.history == default.history
    assert mj.load_params(path, model=model).muscle == h.muscle

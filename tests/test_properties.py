"""Property-based tests (hypothesis).

- Random isokinetic contractions of every model, with constants drawn within
  ``muscle_jax.params.TESTED_RANGES``, give finite traces, a non-negative SEE force, an active state
  in ``[Q_min, 1]`` and a finite gradient of the summed force with respect to every constant.
- The dataset loader, the parameter file loader and ``make_protocol``, given mutated input, return
  a valid object or raise their own error (DatasetError, ParameterError, ProtocolError), never any
  other exception.

Every test is derandomized (``derandomize=True``: reproducible) and bounded: every protocol is
0.4 s at 1 kHz, so the simulator compiles once per model.

``test_edge_case_gets_its_own_error`` keeps, one input each, the cases these fuzz tests found
escaping as other exceptions (integers beyond the float range, JSON integer literals over 4300
digits, file names with NUL bytes, lone surrogates or over-long names, time steps below or beyond
any usable sample interval), now refused with the loaders' own errors.
"""

from __future__ import annotations

import functools
import json
import math
import shutil
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import currently_in_test_context, event, given, settings
from hypothesis import strategies as st

import muscle_jax as mj
from muscle_jax.elements import Muscle, optimum_mtc_length
from muscle_jax.params import TESTED_RANGES, params_document, with_values

#: Recording of every random protocol (s) and contractions simulated together per example.
T_END = 0.4
BATCH = 4


# --- random contractions -----------------------------------------------------------------------


def _names(model: str) -> list[str]:
    """The constants of ``model`` that have a tested range."""
    fields = (*Muscle._fields, *mj.MODELS[model].constants._fields)
    return [name for name in fields if name in TESTED_RANGES]


def _constants(model: str):
    """Values for every constant of ``model`` with a tested range, each within that range."""
    return st.fixed_dictionaries({name: st.floats(*TESTED_RANGES[name]) for name in _names(model)})


@st.composite
def _ramps(draw) -> mj.Ramp:
    """An isokinetic ramp that, with its after-period, ends by :data:`T_END`."""
    velocity = draw(st.one_of(st.floats(-100.0, -0.5), st.floats(0.5, 50.0)))
    options = {
        "start": draw(st.floats(0.06, 0.15)),
        "after": draw(st.floats(0.0, 0.1)),
        "stim_on": draw(st.floats(0.0, 0.05)),
        "relaxation": 0.0,  # the padding to T_END is the relaxation
    }
    longest = min(6.0, 0.15 * abs(velocity))  # amplitudes whose ramp takes at most 0.15 s
    if longest >= 0.1 and draw(st.booleans()):
        return mj.Ramp.of(velocity, amplitude=draw(st.floats(0.1, longest)), **options)
    return mj.Ramp.of(velocity, duration=draw(st.floats(0.02, 0.15)), **options)


@st.composite
def _contractions(draw, model: str) -> tuple[mj.Params, mj.Protocol]:
    """A batch of :data:`BATCH` random parameter sets and protocols, stacked."""
    base = mj.load_params(None, model=model)
    sets, protocols = [], []
    for _ in range(BATCH):
        params = with_values(base, draw(_constants(model)))
        mid = float(optimum_mtc_length(params.muscle)) + draw(st.floats(-5.0, 5.0))
        protocols.append(mj.isokinetic(draw(_ramps()), l_m_mid=mid, t_end=T_END))
        sets.append(params)
    stacked = jax.tree_util.tree_map(lambda *xs: np.asarray(xs, dtype=np.float64), *sets)
    return stacked, mj.stack(protocols)


@functools.cache
def _force_and_gradient(model: str):
    """``(sum of F, trace), d(sum of F)/d params`` of a batch, compiled once per model."""

    def total_force(params, protocols):
        trace = mj.sweep(model, params, protocols, over="both")
        return jnp.sum(trace.F), trace

    return jax.jit(jax.value_and_grad(total_force, has_aux=True))


def _leaves(tree) -> dict[str, np.ndarray]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in flat}


@pytest.mark.parametrize("model", ["h", "mh", "ed"])
@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_random_contractions_are_finite_and_differentiable(model, data):
    params, protocols = data.draw(_contractions(model))
    (total, trace), grads = _force_and_gradient(model)(params, protocols)
    assert np.isfinite(float(total))
    for name, values in _leaves(trace).items():
        assert np.all(np.isfinite(values)), f"trace{name} not finite"
    assert np.all(np.asarray(trace.F_see) >= 0.0), float(np.min(trace.F_see))
    np.testing.assert_allclose(trace.F, np.asarray(trace.F_see) + np.asarray(trace.F_pee))
    q, q_min = np.asarray(trace.Q), np.asarray(params.muscle.Q_min)[:, None]
    assert np.all(q >= q_min - 1e-12) and np.all(q <= 1.0 + 1e-12)
    # Stimulated contractions do activate (the property is not met by a trace stuck at rest).
    assert np.all(q.max(axis=1) > q_min[:, 0] + 0.1)
    for name, values in _leaves(grads).items():
        assert values.shape == (BATCH,), name
        assert np.all(np.isfinite(values)), f"d sum(F) / d params{name} not finite: {values}"


# --- value pools for the fuzz tests ------------------------------------------------------------

#: Text any path can hold: no NUL, no lone surrogate, short.
_PLAIN_TEXT = st.text(
    st.characters(exclude_characters="\x00", exclude_categories=["Cs"]), max_size=30
)
#: Wrong values that mean something to the loaders.
_TELLING = st.sampled_from(
    [
        *("", ".", "..", "/", "../t1.csv", "/etc/passwd", "C:/t1.csv", "a\\b.csv"),
        *("sub/../../t1.csv", "t1.csv", "t2.csv", "manifest.json", "t1", "s1", "m7"),
        *("isokinetic", "muscle-jax-dataset/1", "muscle-jax-dataset/2", "h", "mh", "ed", "hill"),
        *("mh_table1", "rat_gm", "missing.json", "p.json"),
        *(-1, 0, 1, -0.0, 0.5, 1e-320, 1e308, -1e308, 2**63, -(2**63)),
        *(math.nan, math.inf, -math.inf, True, False, None, [], {}),
        {"kind": "isokinetic"},
        {"F_o": 12.0},
    ]
)
_PLAIN_SCALARS = st.one_of(
    _TELLING, st.none(), st.booleans(), st.integers(-(2**64), 2**64), st.floats(), _PLAIN_TEXT
)
#: Snippets spliced into a file's bytes.
_PLAIN_SNIPPETS = st.one_of(
    st.binary(max_size=12),
    st.sampled_from([b"", b",", b'"', b"\n", b"{", b"}", b"[", b"]", b"null", b"NaN", b"1e999"]),
    _PLAIN_TEXT.map(lambda s: s.encode("utf-8")),
)
#: Integers that no float holds (``json`` reads them as Python ints).
_BEYOND_FLOAT = st.sampled_from([10**400, -(10**400), 2**1024])
#: Strings no path can hold: a NUL, a lone surrogate, or longer than a file system allows.
_UNREPRESENTABLE = st.one_of(
    st.sampled_from(["a\x00.csv", "\x00.json", "\ud800.csv", "\ud800.json", "a" * 300]),
    st.tuples(
        _PLAIN_TEXT, st.sampled_from(["\x00", "\ud800"]), st.sampled_from([".csv", ".json"])
    ).map("".join),
)


class _Literal(str):
    """JSON text written in place of a value: an integer literal json.dumps refuses to write."""


#: What replaces a manifest's or parameter file's own numbers (``number`` leaves) or strings, by
#: pool.
_NUMBERS = st.one_of(st.floats(), st.integers(-(2**64), 2**64))
LEAF_POOLS = {
    "numbers": ("number", _NUMBERS),
    "strings": ("string", st.one_of(_PLAIN_TEXT, _TELLING)),
    "numbers-beyond-float": ("number", st.one_of(_NUMBERS, _BEYOND_FLOAT)),
    "unrepresentable-strings": ("string", st.one_of(_PLAIN_TEXT, _UNREPRESENTABLE)),
    "long-integer-literals": ("number", st.integers(4301, 6000).map(lambda n: _Literal("9" * n))),
}


#: Settings of the fuzz tests.
FUZZ = settings(max_examples=150, deadline=None, derandomize=True)


def _json_values(scalars):
    """Any JSON document built from ``scalars``."""
    return st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(_PLAIN_TEXT, inner, max_size=3),
        max_leaves=6,
    )


def _paths(node, prefix=()):
    """Every path (tuple of keys and indices) into a JSON document, the document's own first."""
    yield prefix
    if isinstance(node, dict):
        children = list(node.items())
    elif isinstance(node, list):
        children = list(enumerate(node))
    else:
        children = []
    for key, child in children:
        yield from _paths(child, (*prefix, key))


def _get(doc, path):
    for key in path:
        doc = doc[key]
    return doc


def _edit_json(data, doc, values, new_keys):
    """``doc`` after one random edit: a value replaced by a JSON value built from ``values``, a
    key or item dropped, a key added (one of ``new_keys`` or any text) or renamed."""
    path = data.draw(st.sampled_from(list(_paths(doc))), label="path")
    node = _get(doc, path)
    kinds = (
        ["set", "set"] + (["drop"] if path else []) + (["add"] if isinstance(node, dict) else [])
    )
    kinds += ["rename"] if path and isinstance(path[-1], str) else []
    kind = data.draw(st.sampled_from(kinds), label="edit")
    value = data.draw(_json_values(values), label="value")
    if not path and kind == "set":
        return value
    parent = _get(doc, path[:-1]) if path else None
    if kind == "set":
        parent[path[-1]] = value
    elif kind == "drop":
        del parent[path[-1]]
    elif kind == "add":
        node[data.draw(st.one_of(new_keys, _PLAIN_TEXT), label="key")] = value
    else:
        parent[data.draw(st.one_of(new_keys, _PLAIN_TEXT), label="name")] = parent.pop(path[-1])
    return doc


def _splice(data, raw: bytes, snippets) -> bytes:
    """``raw`` with a random slice (up to 40 bytes) replaced by a snippet."""
    start = data.draw(st.integers(0, len(raw)), label="start")
    stop = data.draw(st.integers(start, min(len(raw), start + 40)), label="stop")
    return raw[:start] + data.draw(snippets, label="snippet") + raw[stop:]


def _mutated_json(data, doc, new_keys) -> bytes:
    """The bytes of a mutated JSON file: random bytes (one example in ten), or ``doc`` after one
    to three JSON edits and, in three examples of ten, byte splices."""
    how = data.draw(st.integers(0, 9), label="how")
    if how == 0:
        return data.draw(st.binary(max_size=300), label="bytes")
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        doc = _edit_json(data, doc, _PLAIN_SCALARS, new_keys)
    raw = json.dumps(doc).encode("ascii")  # NaN and inf as JavaScript literals, which json reads
    for _ in range(data.draw(st.integers(1, 2), label="splices") if how >= 7 else 0):
        raw = _splice(data, raw, _PLAIN_SNIPPETS)
    return raw


def _with_leaves_replaced(data, doc, pool: str) -> bytes:
    """The bytes of ``doc`` with one to three of its numbers or strings (as ``pool`` says)
    replaced by values of ``pool``."""
    kind, values = LEAF_POOLS[pool]
    types = (int, float) if kind == "number" else (str,)
    paths = [
        path
        for path in _paths(doc)
        if isinstance(_get(doc, path), types) and not isinstance(_get(doc, path), bool)
    ]
    chosen = data.draw(st.lists(st.sampled_from(paths), min_size=1, max_size=3, unique=True))
    literals = {}
    for path in chosen:
        value = data.draw(values, label="value")
        if isinstance(value, _Literal):
            literals[json.dumps(f"literal {len(literals)}")] = value
            value = f"literal {len(literals) - 1}"
        _get(doc, path[:-1])[path[-1]] = value
    text = json.dumps(doc)
    for token, literal in literals.items():
        text = text.replace(token, literal)
    return text.encode("ascii")


def _leaf_cases():
    """The pools of ``LEAF_POOLS`` as ``pytest.param``."""
    return [pytest.param(pool, id=pool) for pool in LEAF_POOLS]


#: numpy's warnings for the time steps of huge values that overflow (the steps are checked).
IGNORE_OVERFLOW = pytest.mark.filterwarnings(
    "ignore:overflow encountered:RuntimeWarning", "ignore:invalid value encountered:RuntimeWarning"
)


def _event(outcome: str) -> None:
    """Count ``outcome`` in hypothesis's statistics (``--hypothesis-show-statistics``)."""
    if currently_in_test_context():
        event(outcome)


# --- the dataset loader ------------------------------------------------------------------------

_MANIFEST_KEYS = st.sampled_from(
    [
        *("format", "muscle", "provenance", "synthetic", "subjects", "trials", "temperature_C"),
        *("generator", "id", "file", "protocol", "subject", "role", "kind", "F_o", "F_max", "s1"),
    ]
)
_CELLS = st.one_of(
    st.sampled_from(
        [
            *("", " ", "x", "heavy", "nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400"),
            *("1e308", "-1e308", "1e-320", "0", "-0", "1", "-1", "0.5", "1.5", '"1"', "0x10"),
            *("9" * 5000, "0.001", "0.002", "46.5"),
        ]
    ),
    st.floats().map(repr),
    st.integers().map(str),
    _PLAIN_TEXT,
)


def _trial(tid: str, subject: str | None, velocity: float, role: str | None = None) -> mj.Trial:
    """A 21-sample trial: a short ramp at 1 kHz and a made-up force."""
    ramp = mj.Ramp(velocity, duration=0.01, start=0.005, stim_on=0.0, after=0.005, relaxation=0.0)
    protocol = mj.isokinetic(ramp)
    force = np.linspace(0.1, 5.0, len(protocol.time))
    info = {"kind": "isokinetic", "velocity_mm_s": velocity}
    return mj.Trial(tid, subject, protocol, force, info if role is None else {**info, "role": role})


@pytest.fixture(scope="module")
def dataset_folder(tmp_path_factory):
    """A valid two-trial dataset written by ``write_dataset``."""
    dataset = mj.Dataset(
        muscle="rat medial gastrocnemius",
        temperature_C=30.0,
        provenance="property tests",
        synthetic=True,
        subjects={"s1": {"F_o": 12.0, "l_oce": 14.5}},
        trials=(_trial("t1", "s1", -27.0, role="isokinetic"), _trial("t2", None, 8.0)),
        generator={"by": "test_properties"},
    )
    return mj.write_dataset(dataset, tmp_path_factory.mktemp("fuzz") / "base")


def _check_protocol(p) -> None:
    """What every protocol ``make_protocol`` returns satisfies (its docstring)."""
    assert isinstance(p, mj.Protocol)
    for a in (p.time, p.l_m, p.stimulation):
        assert a.ndim == 1 and a.shape == p.time.shape and np.all(np.isfinite(a))
    assert len(p.time) >= 2
    assert np.all(np.diff(p.time) > 0)
    assert np.all((p.stimulation >= 0) & (p.stimulation <= 1))
    assert np.all(p.l_m > 0)
    assert 0 < p.sample_dt < math.inf, p.sample_dt
    steps = np.diff(p.time)
    assert np.all(np.abs(steps - p.sample_dt) <= 1e-5 * p.sample_dt), (p.sample_dt, steps)


def _load_dataset_or_its_error(root: Path) -> None:
    """``load_dataset(root)`` returns a dataset as documented, or raises DatasetError naming the
    folder."""
    try:
        dataset = mj.load_dataset(root)
    except mj.DatasetError as exc:
        assert str(exc).startswith(str(root)), exc
        _event("refused")
        return
    _event("accepted")
    assert isinstance(dataset, mj.Dataset)
    assert dataset.trials and len({t.id for t in dataset.trials}) == len(dataset.trials)
    for trial in dataset.trials:
        _check_protocol(trial.protocol)
        assert trial.force.shape == trial.protocol.time.shape
        assert np.all(np.isfinite(trial.force))
        assert trial.subject is None or trial.subject in dataset.subjects
        assert isinstance(trial.info.get("kind"), str)


def _load_mutated(folder: Path, name: str, raw: bytes) -> None:
    """Load a copy of the dataset in ``folder`` with file ``name`` replaced by ``raw``."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        shutil.copytree(folder, root)
        (root / name).write_bytes(raw)
        _load_dataset_or_its_error(root)


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


@FUZZ
@given(data=st.data())
def test_mutated_manifest_loads_or_raises_dataset_error(dataset_folder, data):
    raw = _mutated_json(data, _manifest(dataset_folder), _MANIFEST_KEYS)
    _load_mutated(dataset_folder, "manifest.json", raw)


@pytest.mark.parametrize(
    "pool",
    _leaf_cases(),
)
@FUZZ
@given(data=st.data())
def test_manifest_values_replaced_load_or_raise_dataset_error(dataset_folder, pool, data):
    raw = _with_leaves_replaced(data, _manifest(dataset_folder), pool)
    _load_mutated(dataset_folder, "manifest.json", raw)


def _edit_csv(data, raw: bytes) -> bytes:
    """``raw`` (a trial CSV) after one random edit of a cell, a row or its bytes."""
    lines = raw.split(b"\n")
    row = data.draw(st.integers(0, len(lines) - 1), label="row")
    other = data.draw(st.integers(0, len(lines) - 1), label="other row")
    cells = lines[row].split(b",")
    column = data.draw(st.integers(0, len(cells) - 1), label="column")
    kind = data.draw(
        st.sampled_from(["cell", "cell", "extra", "missing", "row", "truncate", "bytes"]),
        label="edit",
    )
    if kind == "truncate":
        return raw[: data.draw(st.integers(0, len(raw)), label="length")]
    if kind == "bytes":
        return _splice(data, raw, _PLAIN_SNIPPETS)
    if kind == "cell":
        cells[column] = data.draw(_CELLS, label="cell").encode("utf-8")
    elif kind == "extra":
        cells.append(data.draw(_CELLS, label="cell").encode("utf-8"))
    elif kind == "missing":
        cells.pop()
    lines[row] = b",".join(cells)
    if kind == "row":
        what = data.draw(st.sampled_from(["drop", "twice", "blank", "swap"]), label="row edit")
        if what == "drop":
            del lines[row]
        elif what == "twice":
            lines.insert(row, lines[row])
        elif what == "blank":
            lines.insert(row, b"")
        else:
            lines[row], lines[other] = lines[other], lines[row]
    return b"\n".join(lines)


@FUZZ
@given(data=st.data())
def test_mutated_trial_csv_loads_or_raises_dataset_error(dataset_folder, data):
    name = data.draw(st.sampled_from(["t1.csv", "t2.csv"]), label="file")
    raw = (dataset_folder / name).read_bytes()
    if data.draw(st.integers(0, 9), label="how") == 0:
        raw = data.draw(st.binary(max_size=300), label="bytes")
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        raw = _edit_csv(data, raw)
    _load_mutated(dataset_folder, name, raw)


# --- the parameter file loader -----------------------------------------------------------------

_PARAMS_KEYS = st.sampled_from(
    [
        *("name", "model", "base", "description", "values", "units", "sources", "provenance"),
        *TESTED_RANGES,
        *("x_offset", "v_tau", "T_xx"),
    ]
)


def _load_params_or_its_error(path: Path) -> None:
    """``load_params(path, model="mh")`` returns a valid MH parameter set or raises
    ParameterError."""
    try:
        loaded = mj.load_params(path, model="mh")
    except mj.ParameterError:
        _event("refused")
        return
    _event("accepted")
    assert isinstance(loaded, mj.Params)
    assert isinstance(loaded.history, mj.MODELS["mh"].constants)
    for name, value in {**loaded.muscle._asdict(), **loaded.history._asdict()}.items():
        assert isinstance(value, float) and math.isfinite(value), (name, value)
    assert loaded.history.T_ec < 0 and loaded.history.T_co < 0
    assert loaded.muscle.F_o > 0 and loaded.muscle.fv_c_ec > 1 and 0 <= loaded.muscle.Q_min < 1


def _parameter_file() -> dict:
    return json.loads(params_document(mj.load_params(None, model="mh"), name="p", model="mh"))


def _load_params_from(raw: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.json"
        path.write_bytes(raw)
        _load_params_or_its_error(path)


@FUZZ
@given(data=st.data())
def test_mutated_parameter_file_loads_or_raises_parameter_error(data):
    doc = _parameter_file()
    if data.draw(st.booleans(), label="with a base?"):
        doc["base"] = data.draw(st.sampled_from(["mh_table1", "rat_gm", "ed_default"]))
    _load_params_from(_mutated_json(data, doc, _PARAMS_KEYS))


@pytest.mark.parametrize(
    "pool",
    _leaf_cases(),
)
@FUZZ
@given(data=st.data())
def test_parameter_file_values_replaced_load_or_raise_parameter_error(pool, data):
    _load_params_from(_with_leaves_replaced(data, {**_parameter_file(), "base": "mh_table1"}, pool))


# --- make_protocol -----------------------------------------------------------------------------

_ODD_FLOATS = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1.5, 1e300, -1e-300])
_NOT_ARRAYS = st.sampled_from([None, "abc", "01", 5.0, [], [[1.0, 2.0], [3.0]], {}, [["a"]]])


@st.composite
def _traces(draw, beyond_float: bool = False):
    """``(time, l_m, stimulation)``: a uniform grid at a usable rate (1 us to 1 s), broken in up
    to three ways (NaN or inf, unsorted, repeated or jittered samples, mismatched lengths), or
    with a trace that is no vector, as arrays or lists. ``beyond_float``: ``l_m`` a list ending in
    an integer no float holds."""
    n = draw(st.integers(0, 12))
    dt = draw(st.floats(1e-6, 1.0))
    arrays = [
        draw(st.floats(-10.0, 10.0)) + dt * np.arange(n),
        np.asarray(draw(st.lists(st.floats(1.0, 100.0), min_size=n, max_size=n))),
        np.asarray(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))),
    ]
    for _ in range(draw(st.integers(0, 3))):
        i = draw(st.integers(0, 2))
        a = arrays[i].copy()
        k, j = (draw(st.integers(0, max(len(a) - 1, 0))) for _ in range(2))
        kind = draw(st.sampled_from(["odd", "swap", "reverse", "repeat", "jitter", "drop", "add"]))
        if len(a) == 0 or kind == "add":
            a = np.append(a, draw(st.floats(-1.0, 100.0) | _ODD_FLOATS))
        elif kind == "odd":
            a[k] = draw(_ODD_FLOATS)
        elif kind == "swap":
            a[[k, j]] = a[[j, k]]
        elif kind == "reverse":
            a = a[::-1]
        elif kind == "repeat":
            a[k] = a[j]
        elif kind == "jitter":
            a[k] += dt * draw(st.floats(-0.5, 0.5))
        else:
            a = a[:-1]
        arrays[i] = a
    traces: list = [a.tolist() for a in arrays] if draw(st.booleans()) else list(arrays)
    if draw(st.integers(0, 9)) == 0:
        traces[draw(st.integers(0, 2))] = draw(_NOT_ARRAYS)
    if beyond_float:
        traces[1] = [*np.asarray(arrays[1]).tolist(), draw(_BEYOND_FLOAT)]
    return traces


@st.composite
def _valid_looking_traces(draw):
    """Increasing times, positive lengths and stimulation in [0, 1], at any magnitude: a uniform
    grid with a step from 1e-320 to 1e300 s, or sorted floats."""
    n = draw(st.integers(2, 6))
    if draw(st.booleans()):
        step = 10.0 ** draw(st.floats(-320.0, 300.0))
        time = (draw(st.floats(-10.0, 10.0) | st.just(0.0)) + step * np.arange(n)).tolist()
    else:
        finite = st.floats(allow_nan=False, allow_infinity=False)
        time = sorted(draw(st.lists(finite, min_size=n, max_size=n, unique=True)))
    l_m = draw(st.lists(st.floats(5e-324, 1e308), min_size=n, max_size=n))
    stim = draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))
    return [time, l_m, stim]


def _make_protocol_or_its_error(time, l_m, stim) -> None:
    """``make_protocol`` returns a protocol as documented, holding the traces given, or raises
    ProtocolError."""
    try:
        protocol = mj.make_protocol(time, l_m, stim)
    except mj.ProtocolError:
        _event("refused")
        return
    _event("accepted")
    _check_protocol(protocol)
    np.testing.assert_array_equal(protocol.time, np.asarray(time, dtype=float))
    np.testing.assert_array_equal(protocol.l_m, np.asarray(l_m, dtype=float))
    np.testing.assert_array_equal(protocol.stimulation, np.asarray(stim, dtype=float))


@IGNORE_OVERFLOW
@FUZZ
@given(traces=_traces())
def test_make_protocol_returns_a_protocol_or_raises_protocol_error(traces):
    _make_protocol_or_its_error(*traces)


@FUZZ
@given(traces=_traces(beyond_float=True))
def test_make_protocol_with_an_integer_beyond_float(traces):
    _make_protocol_or_its_error(*traces)


@IGNORE_OVERFLOW
@FUZZ
@given(traces=_valid_looking_traces())
def test_make_protocol_at_any_magnitude(traces):
    _make_protocol_or_its_error(*traces)


# --- inputs that once escaped as other exceptions, one each ----------------------------------

_HEADER = "time_s,l_m_mm,stimulation,force_N\n"


def _manifest_with(folder: Path, path: tuple, value) -> bytes:
    doc = json.loads((folder / "manifest.json").read_text())
    _get(doc, path[:-1])[path[-1]] = value
    return json.dumps(doc).encode("ascii")


def _params_with(key: str, value) -> bytes:
    doc = json.loads(params_document(mj.load_params(None, model="mh"), name="p", model="mh"))
    if key == "base":
        doc["base"] = value
    else:
        doc["values"][key] = value
    return json.dumps(doc).encode("ascii")


def _on_dataset(name: str, make):
    return lambda folder, tmp: _load_mutated(folder, name, make(folder))


def _on_params(raw: bytes):
    def check(folder, tmp):
        (tmp / "p.json").write_bytes(raw)
        _load_params_or_its_error(tmp / "p.json")

    return check


def _on_protocol(*traces):
    return lambda folder, tmp: _make_protocol_or_its_error(*traces)


EDGE_CASES = {
    "dataset-temperature-beyond-float": _on_dataset(
        "manifest.json", lambda f: _manifest_with(f, ("temperature_C",), 10**400)
    ),
    "dataset-subject-constant-beyond-float": _on_dataset(
        "manifest.json", lambda f: _manifest_with(f, ("subjects", "s1", "F_o"), 10**400)
    ),
    "dataset-file-with-nul": _on_dataset(
        "manifest.json", lambda f: _manifest_with(f, ("trials", 0, "file"), "a\x00.csv")
    ),
    "dataset-file-with-lone-surrogate": _on_dataset(
        "manifest.json", lambda f: _manifest_with(f, ("trials", 0, "file"), "\ud800.csv")
    ),
    "dataset-file-name-too-long": _on_dataset(
        "manifest.json", lambda f: _manifest_with(f, ("trials", 0, "file"), "a" * 300)
    ),
    "dataset-long-integer-literal": _on_dataset(
        "manifest.json",
        lambda f: _manifest_with(f, ("temperature_C",), 30.0).replace(b"30.0", b"9" * 5000),
    ),
    "dataset-time-steps-overflow": _on_dataset(
        "t1.csv", lambda f: (_HEADER + "-1e308,46,0,0\n1e308,46,0,0\n").encode()
    ),
    "dataset-time-steps-below-resolution": _on_dataset(
        "t1.csv", lambda f: (_HEADER + "0,46,0,0\n1e-13,46,0,0\n5e-13,46,0,0\n").encode()
    ),
    "params-value-beyond-float": _on_params(_params_with("F_o", 10**400)),
    "params-base-with-nul": _on_params(_params_with("base", "\x00.json")),
    "params-base-with-lone-surrogate": _on_params(_params_with("base", "\ud800.json")),
    "params-base-name-too-long": _on_params(_params_with("base", "a" * 300)),
    "params-long-integer-literal": _on_params(
        _params_with("F_o", 11.5).replace(b"11.5", b"9" * 5000)
    ),
    "protocol-integer-beyond-float": _on_protocol([0.0, 0.001], [45.0, 10**400], [0.0, 0.0]),
    "protocol-time-steps-overflow": _on_protocol([-1e308, 1e308], [45.0, 45.0], [0.0, 0.0]),
    "protocol-time-steps-below-resolution": _on_protocol(
        [0.0, 1e-13, 2e-13], [45.0] * 3, [0.0] * 3
    ),
    "protocol-non-uniform-steps-below-resolution": _on_protocol(
        [0.0, 1e-13, 5e-13], [45.0] * 3, [0.0] * 3
    ),
}


@pytest.mark.parametrize("check", list(EDGE_CASES.values()), ids=list(EDGE_CASES))
@IGNORE_OVERFLOW
def test_edge_case_gets_its_own_error(check, dataset_folder, tmp_path):
    check(dataset_folder, tmp_path)

"""Named parameter sets: load and save them by name or path, with their units and sources.

A parameter file is JSON::

    {"name": ..., "model": "h" | "mh" | "ed" (absent for element-only sets),
     "base": "<another set whose values this one starts from>",
     "description": ..., "values": {name: number}, "units": {name: unit},
     "sources": {name: where the value comes from}, "provenance": {...}}

``values`` of a file override those of its ``base`` (a built-in name, or a path relative to the
file). The built-in sets live in
``muscle_jax/parameter_sets/``: ``rat_gm`` (elements, Table 3), ``mh_table1`` (MH, Table 1),
``ed_table2`` (ED, Table 2 verbatim), ``ed_default`` (ED amplitudes giving physiological
forces; see its file for how they were chosen) and ``cat_soleus`` (elements of the cat soleus of
Herzog & Leonard's recordings, starting values for fitting).
"""

from __future__ import annotations

import json
import math
import os
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import numpy as np

from muscle_jax.elements import Muscle
from muscle_jax.errors import ParameterError
from muscle_jax.files import display_path, read_input_bytes, write_text_atomic
from muscle_jax.models import MODELS, Model, Params

#: The largest parameter file read (bytes): a parameter set is a few kB.
MAX_FILE_BYTES = 1_000_000

#: The parameter set each model starts from when none is named.
DEFAULT_SETS = {"h": "rat_gm", "mh": "mh_table1", "ed": "ed_default"}

#: Constants that must be negative (decay rates), positive, or non-negative, by name.
NEGATIVE = frozenset({"T_ec", "T_co", "a", "b", "c"})
POSITIVE = frozenset(
    {"F_o", "l_oce", "l_osee", "see_s", "see_u", "fv_k", "fv_vmax", "fv_b_ec", "tau_rise"}
    | {"tau_decay"}
)
NON_NEGATIVE = frozenset({"pee_p", "xi_co", "xi_ec"})
#: Constants that are fractions, in ``[0, 1]``: MH's permanent fractions.
FRACTION = frozenset({"p_ec", "p_co"})

#: The range of each constant over which the models are tested (property-based tests draw
#: parameter sets from it: every model gives finite forces, a non-negative SEE force and finite
#: gradients). Values outside are accepted, but untested. Units as in the parameter files.
TESTED_RANGES: dict[str, tuple[float, float]] = {
    "F_o": (5.0, 20.0),
    "l_oce": (10.0, 20.0),
    "l_osee": (25.0, 40.0),
    "see_s": (2.5, 10.0),
    "see_u": (1.5, 2.5),
    "pee_p": (0.0, 5e-11),
    "pee_r": (0.3, 0.6),
    "fi_c2": (-5.0, -2.0),
    "fv_k": (0.15, 0.5),
    "fv_vmax": (5.0, 15.0),
    "fv_c_ec": (1.3, 1.9),
    "fv_b_ec": (0.2, 2.0),
    "tau_rise": (0.005, 0.03),
    "tau_decay": (0.015, 0.08),
    "Q_min": (0.001, 0.02),
    "f_ec": (0.0, 40.0),
    "h_ec": (0.0, 8.0),
    "f_co": (0.0, 4.0),
    "h_co": (0.0, 3.0),
    "g_ec_ef": (0.0, 0.6),
    "g_ec_in": (0.0, 0.6),
    "g_co_ef": (0.0, 0.6),
    "g_co_in": (0.0, 0.6),
    "T_ec": (-20.0, -1.0),
    "T_co": (-10.0, -0.5),
    "p_ec": (0.0, 1.0),
    "p_co": (0.0, 1.0),
    "A": (0.0, 3.0),
    "B": (-60.0, 40.0),
    "C": (0.0, 400.0),
    "D": (0.0, 1.0),
    "a": (-10.0, -2.0),
    "b": (-250.0, -60.0),
    "c": (-800.0, -300.0),
    "xi_co": (0.5, 2.0),
    "xi_ec": (1.0, 8.0),
}


#: The physical range of each constant that has one (units as in the parameter files), with what
#: bounds it: values outside describe no muscle and are refused (:func:`load_params`,
#: :func:`check_params`). Far wider than :data:`TESTED_RANGES`. ``see_s`` is bounded through the
#: strain it gives the SEE at ``F_o`` (:data:`SEE_STRAIN_AT_F_O`).
PHYSICAL_RANGES: dict[str, tuple[float, float, str, str]] = {
    "F_o": (1e-3, 1e5, "N", "from a fibre bundle to the largest muscles"),
    "l_oce": (0.1, 1000.0, "mm", "from a fibre bundle to the longest fibres"),
    "l_osee": (0.01, 1000.0, "mm", "from a fibre bundle to the longest tendons"),
    "see_u": (1.0, 4.0, "", "a tendon stiffens with stretch, at most as the 4th power"),
    "fv_vmax": (0.1, 100.0, "l_oce/s", "from the slowest to the fastest fibres"),
    "tau_rise": (1e-4, 10.0, "s", "activation rises within 0.1 ms to 10 s"),
    "tau_decay": (1e-4, 10.0, "s", "activation decays within 0.1 ms to 10 s"),
}
#: The SEE strain at ``F_o``, ``(F_o / see_s)**(1 / see_u) / l_osee`` (Eq 1), that bounds
#: ``see_s``: a tendon stretches by about 2-10 % of its slack length at ``F_o``; 0.01 % (3 um
#: for a 30 mm tendon) is a rigid rod, on which the implicit CE step no longer solves its force
#: balance at the default ``dt`` (docs/numerics.md, "Solver status"), and 100 % is no tendon.
SEE_STRAIN_AT_F_O = (1e-4, 1.0)


def _out_of_range(name: str, value, where: str) -> None:
    """Raise :class:`ParameterError` where ``value`` (a number or an array) leaves the physical
    range of ``name`` (:data:`PHYSICAL_RANGES`)."""
    if name not in PHYSICAL_RANGES:
        return
    lo, hi, unit, why = PHYSICAL_RANGES[name]
    a = np.asarray(value, dtype=float)
    outside = (a < lo) | (a > hi)
    if np.any(outside):
        bad = float(a[outside].flat[0])
        unit = f" {unit}" if unit else ""
        raise ParameterError(
            f"{where}: key {name!r} = {bad:g}{unit} is outside its physical range "
            f"[{lo:g}, {hi:g}]{unit} ({why})"
        )


def _see_out_of_range(F_o, see_s, see_u, l_osee, where: str) -> None:
    """Raise :class:`ParameterError` where ``see_s`` gives an SEE strain at ``F_o`` outside
    :data:`SEE_STRAIN_AT_F_O` (arrays broadcast)."""
    F_o, see_s, see_u, l_osee = np.broadcast_arrays(
        *(np.asarray(x, float) for x in (F_o, see_s, see_u, l_osee))
    )
    e_lo, e_hi = SEE_STRAIN_AT_F_O
    s_lo, s_hi = F_o / (e_hi * l_osee) ** see_u, F_o / (e_lo * l_osee) ** see_u
    outside = (see_s < s_lo) | (see_s > s_hi)
    if np.any(outside):
        i = np.flatnonzero(outside)[0]
        s, u, lo, hi = (float(x.flat[i]) for x in (see_s, see_u, s_lo, s_hi))
        strain = (float(F_o.flat[i]) / s) ** (1.0 / u) / float(l_osee.flat[i])
        raise ParameterError(
            f"{where}: key 'see_s' = {s:g} N/mm^{u:g} is outside its physical range "
            f"[{lo:.3g}, {hi:.3g}] N/mm^{u:g} for F_o = {float(F_o.flat[i]):g} N and l_osee = "
            f"{float(l_osee.flat[i]):g} mm: it stretches the SEE by {100 * strain:.3g} % of "
            f"l_osee at F_o, a tendon by {100 * e_lo:g} % to {100 * e_hi:g} %"
        )


def builtin_names() -> list[str]:
    """Names of the parameter sets shipped with muscle_jax."""
    folder = resources.files("muscle_jax") / "parameter_sets"
    return sorted(p.name[: -len(".json")] for p in folder.iterdir() if p.name.endswith(".json"))


def _read(source: str | os.PathLike) -> tuple[dict[str, Any], str, Path | None]:
    """The JSON document of a set given by built-in name or path, where it was read from (for
    messages), and the file's path (``None`` for a built-in set)."""
    path = Path(source)
    try:
        is_file = path.suffix == ".json" or path.exists()
    except (OSError, ValueError) as exc:  # NUL bytes, unencodable or over-long names
        raise ParameterError(f"{str(source)!r} is not a usable file name ({exc})") from None
    if is_file:
        where = display_path(path)
        raw = read_input_bytes(
            path, what="parameter file", limit=MAX_FILE_BYTES, error=ParameterError
        )
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ParameterError(f"{where}: not a text file (not UTF-8)") from None
    else:
        name = str(source)
        if name not in builtin_names():
            raise ParameterError(
                f"unknown parameter set {name!r}: not a file, and not one of {builtin_names()}"
            )
        where = f"built-in set {name!r}"
        text = (resources.files("muscle_jax") / "parameter_sets" / f"{name}.json").read_text()
    try:
        doc = json.loads(text)
    except ValueError as exc:  # invalid JSON, or an integer literal longer than Python converts
        raise ParameterError(f"{where}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("values"), dict):
        raise ParameterError(f"{where}: a parameter file needs an object with a 'values' object")
    return doc, where, path if is_file else None


def _values(source: str | os.PathLike, seen: tuple[str, ...] = ()) -> tuple[dict, str | None, str]:
    """All values of a set, its base's first; the set's model; where it was read from."""
    doc, where, path = _read(source)
    if where in seen:
        raise ParameterError(f"{where}: 'base' chain loops back on itself")
    values: dict[str, Any] = {}
    model = doc.get("model")
    if "base" in doc:
        base = doc["base"]
        if not isinstance(base, str):
            raise ParameterError(f"{where}: 'base' must name a parameter set or a file")
        if path is not None and base not in builtin_names():
            base = str(path.parent / base)  # a relative base is beside the file naming it
        values, base_model, _ = _values(base, (*seen, where))
        model = model or base_model
    values.update(doc["values"])
    return values, model, where


def params_provenance(source: str | os.PathLike) -> dict[str, Any]:
    """The ``provenance`` object of a set's own file or built-in set (``{}`` where it has none),
    for instance the ``dt_s`` and ``trials`` that ``muscle-jax fit`` records in its
    ``params.json``."""
    provenance = _read(source)[0].get("provenance")
    return provenance if isinstance(provenance, dict) else {}


def parameter_files(source: str | os.PathLike) -> list[Path]:
    """The files a set given by name or path is read from: the file and each file its ``base``
    chain names (none for a built-in set). Call it on a set that loads (:func:`load_params`)."""
    files: list[Path] = []
    while True:
        doc, _, path = _read(source)
        if path is None or path in files:
            return files
        files.append(path)
        base = doc.get("base")
        if not isinstance(base, str) or base in builtin_names():
            return files
        source = path.parent / base


def _check(name: str, value: Any, where: str) -> float:
    """A finite number with the sign its name requires."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"{where}: key {name!r} must be a number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:
        raise ParameterError(f"{where}: key {name!r} is too large for a number: {value}") from None
    if not math.isfinite(value):
        raise ParameterError(f"{where}: key {name!r} must be finite, got {value}")
    if name in NEGATIVE and value >= 0:
        raise ParameterError(f"{where}: key {name!r} is a decay rate and must be < 0, got {value}")
    if name in POSITIVE and value <= 0:
        raise ParameterError(f"{where}: key {name!r} must be > 0, got {value}")
    if name in NON_NEGATIVE and value < 0:
        raise ParameterError(f"{where}: key {name!r} must be >= 0, got {value}")
    if name in FRACTION and not 0.0 <= value <= 1.0:
        raise ParameterError(f"{where}: key {name!r} is a fraction and must lie in [0, 1]")
    _out_of_range(name, value, where)
    return value


def params_from_values(model: Model, values: dict[str, Any], where: str = "parameters") -> Params:
    """A model's :class:`~muscle_jax.models.Params` from a flat ``{name: value}`` mapping.

    Every element constant and every history constant of the model must be given, and nothing
    else.
    """
    fields = (*Muscle._fields, *model.constants._fields)
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ParameterError(f"{where}: unknown key(s) {unknown} for model {model.name!r}")
    missing = [f for f in fields if f not in values]
    if missing:
        raise ParameterError(f"{where}: missing key(s) {missing} for model {model.name!r}")
    checked = {f: _check(f, values[f], where) for f in fields}
    if checked["fv_c_ec"] <= 1.0:
        raise ParameterError(f"{where}: key 'fv_c_ec' (eccentric asymptote) must be > 1")
    if not 0.0 <= checked["Q_min"] < 1.0:
        raise ParameterError(f"{where}: key 'Q_min' must lie in [0, 1)")
    _see_out_of_range(checked["F_o"], checked["see_s"], checked["see_u"], checked["l_osee"], where)
    muscle = Muscle(**{f: checked[f] for f in Muscle._fields})
    history = model.constants(**{f: checked[f] for f in model.constants._fields})
    return Params(muscle, history)


def check_params(model: Model, params: Any, where: str = "parameters") -> None:
    """Raise :class:`ParameterError` unless ``params`` is a valid parameter set of ``model``:
    the right structure, and every value (scalar or batch array) finite with the sign its name
    requires and inside its physical range (:data:`PHYSICAL_RANGES`). Traced values (inside
    ``jit``, ``grad`` or ``vmap``) cannot be inspected and are let through; the public entry
    points call this before tracing."""
    if not isinstance(params, Params) or not isinstance(params.muscle, Muscle):
        raise ParameterError(f"{where}: expected muscle_jax Params, got {type(params).__name__}")
    if not isinstance(params.history, model.constants):
        raise ParameterError(
            f"{where}: history constants {type(params.history).__name__} do not belong to model "
            f"{model.name!r} ({model.constants.__name__} expected)"
        )
    values = {**params.muscle._asdict(), **params.history._asdict()}
    for name, value in values.items():
        if isinstance(value, jax.core.Tracer):
            continue
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError(f"{where}: {name!r} is not numeric ({value!r})") from None
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{where}: {name!r} must be finite, got {value}")
        if name in NEGATIVE and np.any(a >= 0):
            raise ParameterError(f"{where}: {name!r} is a decay rate and must be < 0, got {value}")
        if name in POSITIVE and np.any(a <= 0):
            raise ParameterError(f"{where}: {name!r} must be > 0, got {value}")
        if name in NON_NEGATIVE and np.any(a < 0):
            raise ParameterError(f"{where}: {name!r} must be >= 0, got {value}")
        if name in FRACTION and np.any((a < 0) | (a > 1)):
            raise ParameterError(f"{where}: {name!r} is a fraction and must lie in [0, 1]")
        if name == "fv_c_ec" and np.any(a <= 1):
            raise ParameterError(f"{where}: 'fv_c_ec' (eccentric asymptote) must be > 1")
        if name == "Q_min" and np.any((a < 0) | (a >= 1)):
            raise ParameterError(f"{where}: 'Q_min' must lie in [0, 1)")
        _out_of_range(name, a, where)
    F_o, see_s, see_u, l_osee = (values[k] for k in ("F_o", "see_s", "see_u", "l_osee"))
    if not any(isinstance(x, jax.core.Tracer) for x in (F_o, see_s, see_u, l_osee)):
        _see_out_of_range(F_o, see_s, see_u, l_osee, where)


def with_values(params: Params, values: dict[str, Any]) -> Params:
    """``params`` with the named constants (element or history, by name) replaced."""
    muscle = {k: v for k, v in values.items() if k in Muscle._fields}
    history = {k: v for k, v in values.items() if k in params.history._fields}
    unknown = sorted(set(values) - set(muscle) - set(history))
    if unknown:
        raise ParameterError(f"unknown constant(s) {unknown}")
    return Params(params.muscle._replace(**muscle), params.history._replace(**history))


def params_to_values(params: Params) -> dict[str, float]:
    """The flat ``{name: value}`` mapping of a parameter set (element constants first)."""
    return {
        **{k: float(v) for k, v in params.muscle._asdict().items()},
        **{k: float(v) for k, v in params.history._asdict().items()},
    }


def load_params(source: str | os.PathLike | None = None, *, model: str | None = None) -> Params:
    """Load a parameter set by built-in name or from a JSON file.

    Args:
      source: a built-in name (:func:`builtin_names`) or a path. ``None`` takes the model's
        default set (:data:`DEFAULT_SETS`).
      model: ``"h"``, ``"mh"`` or ``"ed"``. Needed for element-only sets (``rat_gm``); otherwise
        it must agree with the file's own ``model``, except that any set can serve the H model
        (its history constants are then ignored), and an element-only or H set (``cat_soleus``, or
        the ``params.json`` of an H fit) serves MH and ED with the history constants of the
        model's default set (:data:`DEFAULT_SETS`) filled in: the element constants are shared
        by all three models.
    """
    if source is None:
        if model is None:
            raise ParameterError("name a parameter set or a model")
        source = DEFAULT_SETS[_model(model).name]
    values, file_model, where = _values(source)
    name = model or file_model
    if name is None:
        raise ParameterError(f"{where}: the set names no model; say which (model=...)")
    target = _model(name)
    if file_model not in (None, "h", target.name) and target.name != "h":
        raise ParameterError(f"{where}: a set for model {file_model!r}, not {target.name!r}")
    if target.name == "h":
        values = {k: v for k, v in values.items() if k in Muscle._fields}
    elif file_model in (None, "h"):
        defaults, _, _ = _values(DEFAULT_SETS[target.name])
        fields = (*Muscle._fields, *target.constants._fields)
        history = {k: defaults[k] for k in target.constants._fields}
        values = {**history, **{k: v for k, v in values.items() if k in fields}}
    return params_from_values(target, values, where)


def _model(name: str) -> Model:
    if name not in MODELS:
        raise ParameterError(f"unknown model {name!r}; choose one of {sorted(MODELS)}")
    return MODELS[name]


def save_params(
    params: Params,
    path: str | os.PathLike,
    *,
    model: str,
    description: str = "",
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Write a self-contained parameter file (all values, no base) that :func:`load_params` reads.

    The file is written to a temporary name beside ``path`` and renamed into place, so a failure
    never leaves a partial file.
    """
    path = Path(path)
    text = params_document(
        params, name=path.stem, model=model, description=description, provenance=provenance
    )
    write_text_atomic(path, text)
    return path


def params_document(
    params: Params,
    *,
    name: str,
    model: str,
    description: str = "",
    provenance: dict[str, Any] | None = None,
) -> str:
    """The JSON text of a self-contained parameter file (what :func:`save_params` writes)."""
    doc: dict[str, Any] = {
        "name": name,
        "model": _model(model).name,
        "description": description,
        "values": params_to_values(params),
    }
    if provenance:
        doc["provenance"] = provenance
    return json.dumps(doc, indent=2) + "\n"

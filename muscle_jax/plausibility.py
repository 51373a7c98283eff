"""Physical plausibility of recorded columns: a value in the wrong unit is refused, with the unit
it looks like.

A column whose name gives the wrong unit (millimetres labelled metres, newtons labelled
millinewtons, milliseconds labelled seconds) converts to values off by a factor of 1000 or
1000000, and would load as a 45 m muscle or a 1000 s trial. The dataset loader
(:mod:`muscle_jax.datasets`) and the importer (:mod:`muscle_jax.importers`) check every trial's
time, MTC length and force against the scale of its muscle, and refuse a column that lies outside
generous bands around it (a factor of 5 for length, 20 for force), naming the unit that would put
it inside. The scale of a muscle (:func:`muscle_scale`) comes from its subject's element
constants, else from the built-in parameter set its name names (:data:`MUSCLES`), else from the
span of all muscles (:data:`ANY_MUSCLE`). The bands, and what each check can and cannot see, are
in ``docs/datasets.md``.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from muscle_jax.params import load_params

#: Units a column may really hold, per quantity: the factor to the unit used inside muscle_jax
#: (s, mm, N), and the unit's name in messages.
UNITS: dict[str, dict[str, tuple[float, str]]] = {
    "time": {"µs": (1e-6, "microseconds"), "ms": (1e-3, "milliseconds"), "s": (1.0, "seconds")},
    "length": {"µm": (1e-3, "micrometres"), "mm": (1.0, "millimetres"), "m": (1e3, "metres")},
    "force": {"µN": (1e-6, "micronewtons"), "mN": (1e-3, "millinewtons"), "N": (1.0, "newtons")},
}
#: Sample interval of a recording (s): 20 Hz to 50 kHz. The active state rises in 5-15 ms
#: (model spec, section 2), so a slower recording cannot show a contraction; muscle force and
#: length are recorded at 100 Hz (Herzog & Leonard 2002) to 10 kHz. A recording at 100 Hz to
#: 10 kHz whose time column is off by a factor of 1000 falls outside either way.
SAMPLE_INTERVAL_S = (2e-5, 0.05)
#: Longest trial (s): no contraction protocol runs for 10 minutes.
MAX_DURATION_S = 600.0
#: The MTC length of every sample lies within this factor of the muscle's ``l_oce + l_osee``
#: (an MTC is stretched or shortened by far less than 5 times its length).
LENGTH_FACTOR = 5.0
#: A trial's peak force is at most this many ``F_o`` (the eccentric asymptote is 1.5-1.8 F_o) ...
MAX_FORCE_F_O = 20.0
#: ... and, for a stimulated trial, at least this fraction of ``F_o`` (a twitch at a length far
#: from optimum still gives a few per cent). Passive trials have no lower bound.
MIN_STIMULATED_FORCE_F_O = 1 / 200
#: Muscle names (lower case, one space between words) and the built-in parameter set whose
#: element constants give their scale; a dataset's or mapping's ``muscle`` names one when it
#: starts with the name, or is the set's own name (``cat_soleus``).
MUSCLES: dict[str, str] = {
    "rat medial gastrocnemius": "rat_gm",
    "rat gm": "rat_gm",
    "cat soleus": "cat_soleus",
}
#: The span of ``l_oce + l_osee`` (mm) and ``F_o`` (N) of all muscles, for a muscle that neither
#: its subject nor its name describes: from a mouse's toe muscles to a human's leg.
ANY_MUSCLE = {"l_mtc": (5.0, 500.0), "F_o": (0.1, 5000.0)}


@dataclass(frozen=True)
class Scale:
    """The expected scale of one muscle's recordings.

    Attributes:
      l_mtc: the lowest and highest ``l_oce + l_osee`` the muscle may have (mm); equal for a
        known muscle.
      F_o: the same for its maximal isometric force (N).
      source: where the scale comes from, for messages.
    """

    l_mtc: tuple[float, float]
    F_o: tuple[float, float]
    source: str


#: The element constants that set a muscle's scale.
_SCALE_CONSTANTS = ("F_o", "l_oce", "l_osee")


@functools.cache
def _set_constants(name: str) -> tuple[tuple[str, float], ...]:
    """``F_o``, ``l_oce`` and ``l_osee`` of a built-in parameter set, by name."""
    muscle = load_params(name, model="h").muscle
    return tuple((k, float(getattr(muscle, k))) for k in _SCALE_CONSTANTS)


def named_set(muscle: str) -> str | None:
    """The built-in parameter set that a muscle's name names (:data:`MUSCLES`), or ``None``."""
    name = " ".join(muscle.lower().replace("_", " ").split())
    for key, set_name in MUSCLES.items():
        if re.match(rf"{re.escape(key)}\b", name):
            return set_name
    return None


def muscle_scale(
    muscle: str, overrides: Mapping[str, float] | None = None, subject: str | None = None
) -> Scale:
    """The scale of ``muscle`` (a dataset's or mapping's ``muscle`` text) with the element
    constants ``overrides`` of its ``subject`` (``F_o``, ``l_oce``, ``l_osee`` are used): each
    constant from the subject, else from the built-in set the name names (:data:`MUSCLES`), else
    the span of :data:`ANY_MUSCLE`."""
    set_name = named_set(muscle)
    known = dict(_set_constants(set_name)) if set_name else {}
    own = {k: float(v) for k, v in (overrides or {}).items() if k in _SCALE_CONSTANTS}
    known.update(own)
    if "l_oce" in known and "l_osee" in known:
        l_mtc = (known["l_oce"] + known["l_osee"],) * 2
    else:
        l_mtc = ANY_MUSCLE["l_mtc"]
    F_o = (known["F_o"],) * 2 if "F_o" in known else ANY_MUSCLE["F_o"]
    sources = [f"subject {subject!r}"] if own else []
    sources += [f"the built-in set {set_name!r}"] if set_name else []
    source = ", on ".join(sources) or f"{muscle!r} names no built-in parameter set"
    return Scale(l_mtc, F_o, source)


def _g(x: float) -> str:
    """``x`` to 3 significant digits, without an exponent from 0.0001 to a million."""
    if x == 0 or not 1e-4 <= abs(x) < 1e6:
        return f"{x:.3g}"
    return np.format_float_positional(x, precision=3, unique=False, fractional=False, trim="-")


def _span(values: np.ndarray) -> str:
    lo, hi = float(np.min(values)), float(np.max(values))
    return _g(lo) if _g(lo) == _g(hi) else f"{_g(lo)} to {_g(hi)}"


def _unit(quantity: str, factor: float) -> str:
    """The unit of ``quantity`` whose factor is ``factor``."""
    return next(u for u, (f, _) in UNITS[quantity].items() if math.isclose(f, factor))


def _likely(quantity: str, label: str, fits, expected: float, measure) -> str:
    """``": the values look like <unit>"`` for the unit other than ``label`` whose reading
    ``fits``, nearest to ``expected`` by ``measure``; or advice to check the unit."""
    labelled = UNITS[quantity][label][0]
    candidates = [
        (abs(math.log(measure(f / labelled) / expected)), name)
        for u, (f, name) in UNITS[quantity].items()
        if u != label and fits(f / labelled)
    ]
    if not candidates:
        return ": check the column's unit"
    return f": the values look like {min(candidates)[1]}"


def time_problem(time: np.ndarray, *, column: str, factor: float) -> str | None:
    """Why a time column (converted to s with ``factor``, its unit's factor) is implausible:
    its sample interval outside :data:`SAMPLE_INTERVAL_S` or the trial longer than
    :data:`MAX_DURATION_S`; ``None`` if neither."""
    time = np.asarray(time, dtype=float)
    if time.size < 2:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        dt = float(np.median(np.diff(time)))
        duration = float(time[-1] - time[0])
    if not (math.isfinite(duration) and dt > 0):
        return None  # steps that overflow or do not advance: the caller's own checks refuse them
    lo, hi = SAMPLE_INTERVAL_S

    def fits(scale: float) -> bool:
        return lo <= dt * scale <= hi and duration * scale <= MAX_DURATION_S

    if fits(1.0):
        return None
    label = _unit("time", factor)
    name = UNITS["time"][label][1]
    return (
        f"{column}: read as {name}, a sample interval of {_g(dt)} s ({_g(1 / dt)} Hz) and a "
        f"trial {_g(duration)} s long, where a muscle is recorded at {_g(1 / hi)} Hz to "
        f"{_g(1 / lo / 1e3)} kHz for at most {_g(MAX_DURATION_S)} s"
        + _likely("time", label, fits, math.sqrt(lo * hi), lambda s: dt * s)
    )


def length_problem(
    change: np.ndarray,
    scale: Scale,
    *,
    column: str,
    factor: float,
    offset_mm: float = 0.0,
) -> str | None:
    """Why a length column is implausible: some MTC length ``offset_mm + change`` (mm, ``change``
    converted with ``factor``, its unit's factor) outside :data:`LENGTH_FACTOR` times the
    muscle's ``l_oce + l_osee``; ``None`` if none. The importer's columns hold the change from a
    reference length, the MTC length at ``offset_mm``; a dataset's hold the MTC length itself."""
    change = np.asarray(change, dtype=float)
    lo, hi = scale.l_mtc[0] / LENGTH_FACTOR, scale.l_mtc[1] * LENGTH_FACTOR

    def fits(s: float) -> bool:
        with np.errstate(over="ignore"):  # a huge value read in a smaller unit: out of band
            l_m = offset_mm + change * s
        return bool(np.all((l_m >= lo) & (l_m <= hi)))

    if change.size == 0 or fits(1.0):
        return None
    label = _unit("length", factor)
    name = UNITS["length"][label][1]
    shown = f"values {_span(change / factor)}, read as {name} an MTC of "
    if offset_mm:
        shown += f"{_g(offset_mm / factor)} {label} (length_offset_mm) plus those: "
    shown += f"{_span((offset_mm + change) / factor)} {label}"
    if scale.l_mtc[0] == scale.l_mtc[1]:
        expected = (
            f"this muscle's MTC is about {_g(scale.l_mtc[0] / factor)} {label} "
            f"(l_oce + l_osee: {scale.source})"
        )
    else:
        expected = (
            f"any muscle's MTC is {_g(lo / factor)} to {_g(hi / factor)} {label} ({scale.source})"
        )
    return f"{column}: {shown}, where {expected}" + _likely(
        "length",
        label,
        fits,
        math.sqrt(scale.l_mtc[0] * scale.l_mtc[1]),
        lambda s: float(np.max(np.abs(offset_mm + change * s))),
    )


def force_problem(
    force: np.ndarray, scale: Scale, *, column: str, factor: float, stimulated: bool
) -> str | None:
    """Why a force column (converted to N with ``factor``, its unit's factor) is implausible: its
    peak ``max |F|`` above :data:`MAX_FORCE_F_O` ``F_o``, or, for a ``stimulated`` trial, below
    :data:`MIN_STIMULATED_FORCE_F_O` ``F_o``; ``None`` if neither."""
    force = np.asarray(force, dtype=float)
    if force.size == 0:
        return None
    peak = float(np.max(np.abs(force)))
    lo, hi = scale.F_o[0] * MIN_STIMULATED_FORCE_F_O, scale.F_o[1] * MAX_FORCE_F_O

    def fits(s: float) -> bool:
        return peak * s <= hi and (not stimulated or peak * s >= lo)

    if fits(1.0):
        return None
    label = _unit("force", factor)
    name = UNITS["force"][label][1]
    if scale.F_o[0] == scale.F_o[1]:
        muscle = f"this muscle's F_o is about {_g(scale.F_o[0])} N ({scale.source})"
    else:
        muscle = f"any muscle's F_o is {_g(scale.F_o[0])} to {_g(scale.F_o[1])} N ({scale.source})"
    bound = (
        f"a trial's peak is at most {_g(MAX_FORCE_F_O)} F_o"
        if peak > hi
        else f"a stimulated trial's peak is at least F_o/{_g(1 / MIN_STIMULATED_FORCE_F_O)}"
    )
    return (
        f"{column}: peak {_g(peak / factor)} {label}, read as {name} {_g(peak)} N, where "
        f"{muscle} and {bound}"
        + _likely("force", label, fits, math.sqrt(scale.F_o[0] * scale.F_o[1]), lambda s: peak * s)
    )


class Column(NamedTuple):
    """One column of a trial, for :func:`check_columns`.

    Attributes:
      values: the column's values converted to s, mm or N.
      name: how messages name it (``"column 2 'l_m_mm'"``).
      factor: the factor its unit was converted with (1000 for ``m``).
    """

    values: np.ndarray
    name: str
    factor: float


def check_columns(
    where: str,
    error: type[Exception],
    trials: Iterable[tuple[Scale | None, dict[str, Column], bool]],
    *,
    offset_mm: float = 0.0,
) -> None:
    """Raise ``error`` naming ``where`` and every implausible column of ``trials``, one line.

    Each trial is ``(scale, columns, stimulated)``: its muscle's :class:`Scale` (``None`` checks
    only the time), its ``"time"``, ``"length"`` and ``"force"`` columns (each optional), and
    whether it was stimulated. ``offset_mm`` is the MTC length at a length column's 0 (the
    importer's ``length_offset_mm``)."""
    found = []
    for scale, columns, stimulated in trials:
        if "time" in columns:
            c = columns["time"]
            found.append(time_problem(c.values, column=c.name, factor=c.factor))
        if scale is not None and "length" in columns:
            c = columns["length"]
            found.append(
                length_problem(c.values, scale, column=c.name, factor=c.factor, offset_mm=offset_mm)
            )
        if scale is not None and "force" in columns:
            c = columns["force"]
            found.append(
                force_problem(
                    c.values, scale, column=c.name, factor=c.factor, stimulated=stimulated
                )
            )
    if any(found):
        raise error(f"{where}: " + "; ".join(p for p in found if p))

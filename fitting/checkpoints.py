"""Fit checkpoints: the optimisation loop's state after every step, and the fingerprint of the
fit that wrote it, so that ``resume`` continues only the same fit.

The fingerprint is a JSON object of named components; a checkpoint whose fingerprint differs in
any component is refused with the components (and the constants or options) that differ:

- ``model``: the history model's name;
- ``constants``: every leaf of the :class:`~muscle_jax.models.Params` pytree, fixed or free, by
  name (``repr`` of its value), and each trial's element constants where its subject overrides
  the set's, as ``name[trial id]``;
- ``data``: SHA-256 of the batches' trial ids and the bytes, dtype and shape of every array they
  hold (times, lengths, stimulation, forces, masks, weights, force scales) and the sample step;
  the stimulation is the one the model is driven by, so a trial of recorded pulses converted
  with another ``excitation_s`` gives another digest (:func:`muscle_jax.datasets.model_protocol`);
- ``options``: optimiser, learning rate, step cap, number of starts, tolerances, patience,
  ``dt``, seed, the free names and their transforms (kinds, scales), and a digest of the start
  points;
- ``code``: the muscle-jax version and a SHA-256 of the source of the ``muscle_jax`` and
  ``fitting`` packages (computed once per process).
"""

from __future__ import annotations

import functools
import hashlib
import json
import zipfile
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import muscle_jax
from fitting.loss import TrialBatch
from fitting.transforms import Transform
from muscle_jax.errors import MuscleJaxError
from muscle_jax.files import atomic_open
from muscle_jax.models import Params

#: The components of a fingerprint, in the order a refusal names them.
COMPONENTS = ("model", "constants", "data", "options", "code")


class CheckpointError(MuscleJaxError):
    """A fit checkpoint is unreadable, or belongs to a different fit than the one resumed."""


class Loop(NamedTuple):
    """Everything the optimisation loop carries from step to step (and a checkpoint holds)."""

    n: int
    Z: np.ndarray
    f: np.ndarray
    g: np.ndarray
    done: np.ndarray
    quiet: np.ndarray
    failed: np.ndarray
    history: list[float]
    state: Any


@functools.cache
def code_version() -> str:
    """``"<version> <sha256>"``: the installed muscle-jax version and a digest of every ``.py``
    file of the ``muscle_jax`` and ``fitting`` packages (relative path and bytes)."""
    import fitting

    try:
        version = metadata.version("muscle-jax")
    except metadata.PackageNotFoundError:
        version = "unknown"
    h = hashlib.sha256()
    for package in (muscle_jax, fitting):
        root = Path(str(package.__file__)).parent
        for source in sorted(root.rglob("*.py")):
            h.update(f"{package.__name__}/{source.relative_to(root).as_posix()}\n".encode())
            h.update(source.read_bytes())
    return f"{version} {h.hexdigest()}"


def _value(leaf) -> str:
    """A leaf's value as text that tells every float apart (``repr`` round-trips; NaN equals
    NaN)."""
    return repr(np.asarray(leaf, dtype=float).tolist())


def _array_digest(h, leaf) -> None:
    a = np.ascontiguousarray(np.asarray(leaf))
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def constants_component(params: Params, batches: Sequence[TrialBatch]) -> dict[str, str]:
    """Every leaf of ``params`` by name, and ``name[trial id]`` for each trial's element constant
    that differs from ``params``' (a subject override)."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        out[jax.tree_util.keystr(path, simple=True, separator=".")] = _value(leaf)
    base = params.muscle._asdict()
    for b in batches:
        for name, column in b.muscles._asdict().items():
            column = np.asarray(column, dtype=float)
            for i, trial_id in enumerate(b.ids):
                if _value(column[i]) != _value(base[name]):
                    out[f"muscle.{name}[{trial_id}]"] = _value(column[i])
    return out


def data_component(batches: Sequence[TrialBatch]) -> str:
    """SHA-256 of the batches' trial ids, sample steps and array leaves (element constants
    excepted: they are part of ``constants``)."""
    h = hashlib.sha256()
    for b in batches:
        h.update(json.dumps([b.ids, b.protocols.sample_dt]).encode())
        for leaf in jax.tree_util.tree_leaves((b.protocols, b.force, b.mask, b.weights, b.scale)):
            _array_digest(h, leaf)
    return h.hexdigest()


def fingerprint(
    model: str,
    params: Params,
    batches: Sequence[TrialBatch],
    transform: Transform,
    Z0: np.ndarray,
    options: Mapping[str, Any],
) -> dict[str, Any]:
    """The named components of everything that determines a fit's result (module docstring).
    ``options`` holds the optimiser's settings (JSON-able values)."""
    h = hashlib.sha256()
    _array_digest(h, np.asarray(Z0, dtype=float))
    return {
        "model": model,
        "constants": constants_component(params, batches),
        "data": data_component(batches),
        "options": {
            **{k: repr(v) for k, v in options.items()},
            "free": repr(transform.names),
            "transforms": repr((transform.kinds, transform.scales)),
            "start points": h.hexdigest(),
        },
        "code": code_version(),
    }


def differences(stored: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """What differs between two fingerprints, one phrase per component, naming the constants
    and options whose values differ."""
    out = []
    for component in COMPONENTS:
        old, new = stored.get(component), current[component]
        if old == new:
            continue
        if isinstance(old, dict) and isinstance(new, dict):
            names = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
            out.append(f"{component} differ ({', '.join(names)})")
        elif component == "code":
            out.append(f"code differs ({old} then, {new} now)")
        else:
            out.append(f"{component} differ{'s' if component == 'model' else ''}")
    return out


def save_checkpoint(path: Path, loop: Loop, fp: Mapping[str, Any]) -> None:
    """Write ``loop`` and the fingerprint ``fp`` to ``path`` (atomically: ``.npz`` data)."""
    leaves = jax.tree_util.tree_leaves(loop.state)
    arrays: dict[str, Any] = {f"state_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    arrays |= {
        "fingerprint": np.asarray(json.dumps(fp, sort_keys=True)),
        "n": np.asarray(loop.n),
        "Z": loop.Z,
        "f": loop.f,
        "g": loop.g,
        "done": loop.done,
        "quiet": loop.quiet,
        "failed": loop.failed,
        "history": np.asarray(loop.history, dtype=float),
    }
    with atomic_open(path, binary=True) as fh:
        np.savez(fh, **arrays)


def load_checkpoint(path: Path, template_state, fp: Mapping[str, Any]) -> Loop:
    """The loop state in ``path``, if its fingerprint equals ``fp``; raises
    :class:`CheckpointError` naming what differs, or saying that the file is no checkpoint."""
    unusable = CheckpointError(
        f"{path}: not a usable fit checkpoint (empty, truncated or not written by a fit); run "
        "without --resume to start afresh"
    )
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = json.loads(str(data["fingerprint"]))
            if not isinstance(stored, dict):
                raise unusable
            changed = differences(stored, fp)
            if changed:
                raise CheckpointError(
                    f"{path}: the checkpoint belongs to a different fit: {'; '.join(changed)}; "
                    "run without --resume to start afresh"
                )
            leaves, treedef = jax.tree_util.tree_flatten(template_state)
            saved = [np.asarray(data[f"state_{i}"]) for i in range(len(leaves))]
            if any(s.shape != np.shape(t) for s, t in zip(saved, leaves, strict=True)):
                raise unusable
            return Loop(
                n=int(data["n"]),
                Z=np.asarray(data["Z"]),
                f=np.asarray(data["f"]),
                g=np.asarray(data["g"]),
                done=np.asarray(data["done"]),
                quiet=np.asarray(data["quiet"]),
                failed=np.asarray(data["failed"]),
                history=[float(x) for x in data["history"]],
                state=jax.tree_util.tree_unflatten(treedef, [jnp.asarray(s) for s in saved]),
            )
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, EOFError, TypeError, zipfile.BadZipFile):
        raise unusable from None

"""Batches split across devices: a one-axis :class:`jax.sharding.Mesh` named ``"batch"``.

:func:`muscle_jax.sweep` and the fitting loss (``fitting.loss``, ``fitting.fit``) take
``mesh=``: the batch of contractions is padded to a multiple of the mesh's device count (the last
contraction repeated), laid out along the mesh's ``"batch"`` axis (``NamedSharding`` with
``PartitionSpec("batch")``; unbatched arguments are replicated), simulated, and the padding is
dropped from the results. Every contraction is independent, so each device simulates its share
and only the loss's sums cross devices. On several hosts the mesh spans every process's devices
(``jax.distributed``; docs/scaling.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from muscle_jax.errors import MuscleJaxError

#: The mesh axis along which batches are split.
BATCH_AXIS = "batch"


def batch_mesh(devices: Sequence[jax.Device] | int | None = None) -> Mesh:
    """A one-axis mesh named ``"batch"`` over ``devices``: a list of devices, the first ``n`` of
    ``jax.devices()``, or all of them (``None``; on several hosts, every process's devices)."""
    if devices is None:
        devices = jax.devices()
    elif isinstance(devices, int):
        available = jax.devices()
        if not 1 <= devices <= len(available):
            raise MuscleJaxError(
                f"asked for {devices} devices; {len(available)} are available "
                f"({available[0].platform})"
            )
        devices = available[:devices]
    return Mesh(np.asarray(list(devices)), (BATCH_AXIS,))


def check_mesh(mesh: Mesh) -> int:
    """The number of devices along ``mesh``'s ``"batch"`` axis; a clear error for anything else."""
    if not isinstance(mesh, Mesh):
        raise MuscleJaxError(f"mesh must be a jax.sharding.Mesh, got {type(mesh).__name__}")
    if BATCH_AXIS not in mesh.axis_names:
        raise MuscleJaxError(
            f"the mesh has axes {list(mesh.axis_names)}, none named {BATCH_AXIS!r}: the batch is "
            f"split along an axis named {BATCH_AXIS!r} (muscle_jax.batch_mesh(), or "
            f"jax.sharding.Mesh(devices, ({BATCH_AXIS!r},)))"
        )
    return int(mesh.shape[BATCH_AXIS])


def pad_batch(tree: Any, n: int, size: int) -> Any:
    """Every leaf of ``tree`` (leading axis ``n``) padded to ``size`` by repeating its last row."""
    if size == n:
        return tree
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(jnp.asarray(x)[-1:], size - n, axis=0)]), tree
    )


def place(tree: Any, mesh: Mesh, *, batched: bool) -> Any:
    """``tree`` laid out on ``mesh``: split along its leading axis (``batched``) or replicated.

    Concrete values are placed with ``jax.device_put`` (on several hosts each process passes the
    same value); traced ones get a ``lax.with_sharding_constraint``.
    """
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS) if batched else PartitionSpec())

    def one(x):
        if isinstance(x, jax.core.Tracer):
            return lax.with_sharding_constraint(x, sharding)
        return jax.device_put(x, sharding)

    return jax.tree_util.tree_map(one, tree)


def gather(x) -> np.ndarray:
    """A NumPy copy of ``x`` on this process, gathered from every host if ``x`` spans several."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)

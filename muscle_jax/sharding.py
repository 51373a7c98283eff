"""Batches split across devices: a one-axis :class:`jax.sharding.Mesh` named ``"batch"``.

:func:`muscle_jax.sweep` and the fitting loss (``fitting.loss``, ``fitting.fit``) take
``mesh=``: the batch of contractions is padded to a multiple of the mesh's device count (the last
contraction repeated), laid out along the mesh's ``"batch"`` axis (``NamedSharding`` with
``PartitionSpec("batch")``; unbatched arguments are replicated), simulated, and the padding is
dropped from the results. Every contraction is independent, so each device simulates its share
on its own (``jax.shard_map``): nothing crosses devices inside the simulation, not even the
Newton loop's test whether the whole batch has converged (``numerics.batch_any``), which then
asks only the device's share; only the loss's sums cross devices. On several hosts the mesh spans
every process's devices (``jax.distributed``; docs/scaling.md).

On a CPU, JAX runs one device, which shares the cores only inside its larger kernels. One CPU
device per core (:func:`use_cpu_cores`) and a mesh over them run every core's share as a program
of its own: 1024 isokinetic contractions took 0.4-0.6 times as long on 2 cores (docs/scaling.md,
"Every core of a CPU").
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from muscle_jax.errors import MuscleJaxError

#: The mesh axis along which batches are split.
BATCH_AXIS = "batch"


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the system has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def use_cpu_cores(n: int | None = None) -> int:
    """Run JAX's CPU backend as ``n`` devices (default :func:`available_cores`): one per core, so
    that a batch split across them with :func:`batch_mesh` runs on every core. Returns ``n``.

    JAX fixes its devices when it starts its backends, at the first computation: call this right
    after the imports. Asking again for the number JAX already has is allowed; any other number
    raises :class:`~muscle_jax.errors.MuscleJaxError`. Only the CPU backend is affected: on a GPU
    machine ``jax.devices()`` stays the GPUs.
    """
    n = available_cores() if n is None else n
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise MuscleJaxError(f"the number of CPU devices must be a positive integer, got {n!r}")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        have = len(jax.devices("cpu"))
        if have != n:
            raise MuscleJaxError(
                f"JAX has already started with {have} CPU device(s); call "
                f"muscle_jax.use_cpu_cores({n}) before the first JAX computation, right after "
                "the imports"
            ) from None
    return n


#: Contractions per device below which the command leaves a batch on one device: on 2 CPU cores,
#: splitting 16 isokinetic contractions (0.35 s) across them took 1.0-1.6 times as long as one
#: device, 64 took 0.2-0.7 times as long and 1024 0.4-0.6 times (docs/scaling.md, "Every core").
MIN_CONTRACTIONS_PER_DEVICE = 32


def split_mesh(batch: int) -> Mesh | None:
    """A mesh over every device for a batch of ``batch`` contractions, or None (one device) where
    JAX has one device or the batch would give each fewer than
    :data:`MIN_CONTRACTIONS_PER_DEVICE`: the ``muscle-jax`` command's choice."""
    devices = len(jax.devices())
    if devices < 2 or batch < MIN_CONTRACTIONS_PER_DEVICE * devices:
        return None
    return batch_mesh()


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


def sharded_vmap(fn: Callable, in_axes: tuple, mesh: Mesh, *args) -> Any:
    """``jax.vmap(fn, in_axes)(*args)`` with the batch split along ``mesh``'s ``"batch"`` axis.

    The batched arguments (``in_axes`` 0) are padded to a multiple of the axis's device count by
    repeating their last row, each device maps ``fn`` over its rows (``jax.shard_map``; unbatched
    arguments, ``in_axes`` None, are replicated), and the padding is dropped from the results,
    whose leaves all have the batch as their leading axis.

    The mapped call is compiled once per ``(fn, in_axes, mesh)`` and argument shapes: pass the
    same ``fn`` object from call to call (:func:`muscle_jax.sweep` keeps one per set of options).
    Called outside ``jit``, a ``shard_map`` would otherwise run ``fn``'s operations one by one,
    compiling each of them on every call.
    """
    devices = check_mesh(mesh)
    batched = [a for a, axis in zip(args, in_axes, strict=True) if axis == 0]
    n = jax.tree_util.tree_leaves(batched[0])[0].shape[0]
    size = -(-n // devices) * devices
    placed = [
        place(pad_batch(a, n, size), mesh, batched=True)
        if axis == 0
        else place(a, mesh, batched=False)
        for a, axis in zip(args, in_axes, strict=True)
    ]
    out = _mapped(fn, tuple(in_axes), mesh, *placed)
    return out if size == n else jax.tree_util.tree_map(lambda x: x[:n], out)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _mapped(fn: Callable, in_axes: tuple, mesh: Mesh, *args) -> Any:
    """``fn`` mapped over each device's rows of the batch (:func:`sharded_vmap`)."""
    specs = tuple(PartitionSpec(BATCH_AXIS) if axis == 0 else PartitionSpec() for axis in in_axes)
    local = jax.shard_map(
        jax.vmap(fn, in_axes=in_axes),
        mesh=mesh,
        in_specs=specs,
        out_specs=PartitionSpec(BATCH_AXIS),
        # Every output is split along the batch, so there is no replication to check; the check
        # would also refuse the scans' carries, which start from constants (invariant) and become
        # the device's own (varying).
        check_vma=False,
    )
    return local(*args)


def gather(x) -> np.ndarray:
    """A NumPy copy of ``x`` on this process, gathered from every host if ``x`` spans several."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)

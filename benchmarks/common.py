"""What the benchmarks share: the machine and versions they report, timing, and the isokinetic
protocols they time (the paper's 0.35 s ramps at velocities spread over the range of its data)."""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import jax
import numpy as np

import muscle_jax as mj
from muscle_jax.files import write_text_atomic
from muscle_jax.simulate import DEFAULT_DT

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("h", "mh", "ed")
#: The batch at which muscle_jax's throughput is compared with the baselines.
COMPARE_BATCH = 1024
#: Velocities of the isokinetic batches (mm/s) are spread evenly over this range.
VELOCITY_RANGE = (-60.0, 8.0)
#: Contractions in the gradient batch and in the SciPy and OpenSim timing sets.
GRADIENT_BATCH = 16
BASELINE_CONTRACTIONS = 8
#: A finer step for checking that muscle_jax converges to the SciPy solution (s).
FINE_DT = 2.5e-5


def log(message: str) -> None:
    """Progress on stderr, so that stdout holds only the tables or the JSON."""
    print(message, file=sys.stderr, flush=True)


# --- timing ------------------------------------------------------------------------------------


class CompileClock:
    """Seconds JAX spends tracing, lowering and compiling, summed from its monitoring events."""

    EVENTS = frozenset(
        {
            "/jax/core/compile/jaxpr_trace_duration",
            "/jax/core/compile/jaxpr_to_mlir_module_duration",
            "/jax/core/compile/backend_compile_duration",
        }
    )

    def __init__(self):
        self.seconds = 0.0
        jax.monitoring.register_event_duration_secs_listener(self._record)

    def _record(self, event: str, duration: float, **_: Any) -> None:
        if event in self.EVENTS:
            self.seconds += duration


def compile_aot(fn: Callable, *args) -> tuple[Callable, float]:
    """``jax.jit(fn)`` lowered and compiled for ``args``: the executable and the seconds it took."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def repeat(fn: Callable[[], Any], budget_s: float, min_repeats: int = 3) -> dict:
    """Call ``fn`` (blocking on its result) at least ``min_repeats`` times and until ``budget_s``
    seconds are spent; the minimum and median seconds of one call."""
    times: list[float] = []
    while len(times) < min_repeats or sum(times) < budget_s:
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return {"min_s": min(times), "median_s": statistics.median(times), "repeats": len(times)}


def repeat_interleaved(fns: dict[str, Callable[[], Any]], budget_s: float, min_repeats: int = 3):
    """:func:`repeat` of several functions in turn, one call of each per round, at least
    ``min_repeats`` rounds and until ``budget_s`` seconds per function are spent: a change of
    the machine's speed during the measurement then reaches every function alike. Per name, the
    minimum and median seconds of one call."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    while (
        min(len(t) for t in times.values()) < min_repeats
        or min(sum(t) for t in times.values()) < budget_s
    ):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t0)
    return {
        name: {"min_s": min(t), "median_s": statistics.median(t), "repeats": len(t)}
        for name, t in times.items()
    }


def emit_json(document: dict, out: Path | None) -> None:
    """``document`` as JSON on stdout, and written atomically to ``out`` where given."""
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    if out is not None:
        write_text_atomic(out, text)
    sys.stdout.write(text)


# --- protocols ---------------------------------------------------------------------------------


def spread_velocities(n: int) -> np.ndarray:
    """``n`` ramp velocities (mm/s) spread evenly over :data:`VELOCITY_RANGE`; -27 mm/s for one."""
    return np.linspace(*VELOCITY_RANGE, n) if n > 1 else np.array([-27.0])


def isokinetic_protocols(n: int) -> list[mj.Protocol]:
    """The paper's isokinetic protocol (0.35 s, 1 kHz) at ``n`` spread velocities."""
    return [mj.isokinetic(mj.Ramp(float(v))) for v in spread_velocities(n)]


def ce_steps(protocol: mj.Protocol) -> int:
    """CE steps of one contraction at the default ``dt``."""
    return (len(protocol.time) - 1) * round(protocol.sample_dt / DEFAULT_DT)


def machine() -> dict:
    """Platform, CPU count and processor of this machine, and JAX's device."""
    processor = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                processor = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "processor": processor,
        "jax_device": str(jax.devices()[0]),
        "jax_devices": len(jax.devices()),
    }


def versions() -> dict:
    """Versions of Python and of the packages the benchmarks use (``None``: not installed)."""
    out = {"python": platform.python_version()}
    for name in ("jax", "jaxlib", "numpy", "scipy", "optax", "optimistix", "opensim", "muscle-jax"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def accuracy_protocols() -> dict[str, list[tuple[str, mj.Protocol]]]:
    """Protocols on which the baseline's force is compared, grouped by length (each group one
    batch): the timing ramps and the Fig. 5B ramps with a 600 ms after-period."""
    timing = [
        (f"{v:+g} mm/s", p)
        for v, p in zip(
            spread_velocities(BASELINE_CONTRACTIONS),
            isokinetic_protocols(BASELINE_CONTRACTIONS),
            strict=True,
        )
    ]
    fig5b = [(f"fig5b {k}", mj.isokinetic(r)) for k, r in mj.paper_ramps("fig5b").items()]
    return {"ramps": timing, "fig5b": fig5b}

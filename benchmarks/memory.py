"""Memory and cost of the gradient with and without rematerialised chunks of the scan.

    python benchmarks/memory.py [--quick] [--json] [--out FILE]

Three measurements, each of the fitting loss ``fitting.weighted_loss`` and its gradient with
respect to each model's default free constants (as in ``run.py``):

- ``long``: value and gradient over 64 contractions of 10 s at dt = 0.1 ms (100,000 CE steps
  each), with ``remat_steps = 0`` (the plain scan) and the default: the compiled executable's
  ``memory_analysis()`` (temporary, argument and output buffers) and, for each, the peak resident
  memory of a fresh process that compiles and runs it (``resource.getrusage``), with the wall time
  of one call.
- ``chunk_memory``: the temporary buffers of that gradient (MH) for several ``remat_steps``.
- ``grad_over_forward``: on the paper's isokinetic protocol (0.35 s, 3500 CE steps) at batches
  16, 256 and 1024 (``--quick``: 16 and 256), value and gradient over the loss value alone, for
  several ``remat_steps``, all compiled first and then timed in interleaved rounds in one process
  (the minimum over rounds), so that a change of load on the machine affects every variant
  alike.

Prints a table (``--json``: the JSON document) and writes the JSON atomically to ``FILE``
(default ``benchmarks/memory.json``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import resource
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import common
import jax
import jax.numpy as jnp
import numpy as np
import run as bench

import fitting
import muscle_jax as mj
from muscle_jax.datasets import Dataset
from muscle_jax.files import write_text_atomic
from muscle_jax.params import params_to_values
from muscle_jax.simulate import REMAT_STEPS

ROOT = Path(__file__).resolve().parents[1]
MODELS = common.MODELS
#: The long-contraction batch: 64 contractions of 10 s.
LONG_BATCH = 64
LONG_DURATION_S = 10.0
#: ``remat_steps`` compared (0: the plain scan): for memory, and for time.
CHUNKS = (0, 10, 20, 50, 100, 200, 500)
CHUNKS_TIMED = (0, 10, 20, 50, 100, 200)
CHUNKS_QUICK = (0, 20, 100)
#: Batches of the gradient cost and the interleaved rounds timed at each.
ROUNDS = {16: 15, 256: 7, 1024: 5}
ROUNDS_QUICK = {16: 7, 256: 3}
MB = 1e6


def log(message: str) -> None:
    """Progress on stderr."""
    print(message, file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1e3 / MB


def long_dataset(model: str, params: mj.Params) -> Dataset:
    """64 isokinetic ramps held for 10 s (ramp, then a 9.7 s isometric after-period), 'measured'
    as the model's own force plus :data:`run.NOISE_N` of seeded noise."""
    after = LONG_DURATION_S - 0.3
    velocities = np.linspace(*common.VELOCITY_RANGE, LONG_BATCH)
    protocols = [mj.isokinetic(mj.Ramp(float(v), after=after)) for v in velocities]
    return bench.simulated_dataset(model, params, protocols, "long", "10 s contractions")


def _loss(model, params, remat_steps, values, batches):
    """``fitting.weighted_loss`` (N²), ``sum w (F_sim - F_meas)**2 / s**2 / sum w``, simulated
    with ``remat_steps``."""
    total = sum(jnp.sum(b.weights) for b in batches)
    squares = []
    for b in batches:
        p = fitting.loss.batch_params(params, b, values)
        force = mj.sweep(model, p, b.protocols, over="both", remat_steps=remat_steps).F
        squares.append(jnp.sum(b.weights * ((force - b.force) / b.scale[:, None]) ** 2))
    return sum(squares) / total


def memory_of(compiled) -> dict:
    """The buffers XLA allocates for one call of ``compiled`` (MB)."""
    m = compiled.memory_analysis()
    out = {
        "temp_MB": m.temp_size_in_bytes / MB,
        "argument_MB": m.argument_size_in_bytes / MB,
        "output_MB": m.output_size_in_bytes / MB,
        "alias_MB": m.alias_size_in_bytes / MB,
        "generated_code_MB": m.generated_code_size_in_bytes / MB,
    }
    out["total_MB"] = out["temp_MB"] + out["argument_MB"] + out["output_MB"] - out["alias_MB"]
    return out


def long_child(model: str, remat_steps: int) -> dict:
    """In this (fresh) process: compile and run the long value and gradient once; its buffers,
    the peak resident memory before and after, and the wall time."""
    params = mj.load_params(None, model=model)
    batches = fitting.make_batches(long_dataset(model, params), params)
    values = {n: params_to_values(params)[n] for n in bench.FREE[model]}
    rss_setup = peak_rss_mb()
    loss = partial(_loss, model, params, remat_steps)
    compiled, compile_s = common.compile_aot(jax.value_and_grad(loss), values, batches)
    rss_compiled = peak_rss_mb()
    t0 = time.perf_counter()
    value, grad = jax.block_until_ready(compiled(values, batches))
    seconds = time.perf_counter() - t0
    return {
        "model": model,
        "remat_steps": remat_steps,
        "contractions": LONG_BATCH,
        "ce_steps_each": common.ce_steps(long_protocol()),
        "memory_analysis": memory_of(compiled),
        "peak_rss_MB": {
            "after_setup": rss_setup,
            "after_compile": rss_compiled,
            "after_run": peak_rss_mb(),
        },
        "compile_s": compile_s,
        "value_and_grad_s": seconds,
        "loss": float(value),
        "grad": {k: float(v) for k, v in grad.items()},
    }


def long_protocol() -> mj.Protocol:
    """One of the long contractions (for its step count)."""
    return mj.isokinetic(mj.Ramp(-27.0, after=LONG_DURATION_S - 0.3))


def bench_long() -> dict:
    """:func:`long_child` for every model, plain and chunked, each in its own process."""
    out: dict = {m: {} for m in MODELS}
    for model in MODELS:
        for remat_steps in (0, REMAT_STEPS):
            done = subprocess.run(
                [sys.executable, __file__, "--child", model, str(remat_steps)],
                capture_output=True,
                text=True,
                check=True,
            )
            result = json.loads(done.stdout.strip().splitlines()[-1])
            out[model][str(remat_steps)] = result
            log(
                f"long {model} remat_steps {remat_steps}: "
                f"{result['memory_analysis']['total_MB']:.0f} MB buffers, peak RSS "
                f"{result['peak_rss_MB']['after_run']:.0f} MB, {result['value_and_grad_s']:.1f} s"
            )
    for model in MODELS:
        plain, chunked = out[model]["0"], out[model][str(REMAT_STEPS)]
        out[model]["grad_max_relative_difference"] = max(
            abs(chunked["grad"][k] - plain["grad"][k]) / abs(plain["grad"][k])
            for k in plain["grad"]
        )
    return out


def bench_chunk_memory(chunks) -> dict:
    """Temporary buffers of the long MH gradient (compiled, not run) for each ``remat_steps``."""
    model = "mh"
    params = mj.load_params(None, model=model)
    batches = fitting.make_batches(long_dataset(model, params), params)
    values = {n: params_to_values(params)[n] for n in bench.FREE[model]}
    out = {}
    for remat_steps in chunks:
        loss = partial(_loss, model, params, remat_steps)
        compiled, _ = common.compile_aot(jax.value_and_grad(loss), values, batches)
        out[str(remat_steps)] = memory_of(compiled)["temp_MB"]
        log(f"chunk memory mh remat_steps {remat_steps}: {out[str(remat_steps)]:.1f} MB temp")
    return out


def bench_ratio(batch: int, chunks, rounds: int) -> dict:
    """Value and gradient over the loss value, per model and ``remat_steps``, timed in
    interleaved rounds."""
    dataset = bench.gradient_dataset(batch)
    out: dict = {"batch": batch, "rounds": rounds, "models": {}}
    for model in MODELS:
        params = mj.load_params(None, model=model)
        batches = fitting.make_batches(dataset, params)
        values = {n: params_to_values(params)[n] for n in bench.FREE[model]}
        calls = {}
        for remat_steps in sorted({0, REMAT_STEPS}):
            loss = partial(_loss, model, params, remat_steps)
            calls[f"forward_{remat_steps}"] = common.compile_aot(loss, values, batches)[0]
        for remat_steps in chunks:
            loss = partial(_loss, model, params, remat_steps)
            compiled, _ = common.compile_aot(jax.value_and_grad(loss), values, batches)
            calls[f"value_and_grad_{remat_steps}"] = compiled
        times: dict[str, list[float]] = {k: [] for k in calls}
        for _ in range(rounds):
            for name, compiled in calls.items():
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(values, batches))
                times[name].append(time.perf_counter() - t0)
        best = {k: min(v) for k, v in times.items()}
        forward = best[f"forward_{REMAT_STEPS}"]
        out["models"][model] = {
            "forward_s": forward,
            "min_s": best,
            "median_s": {k: statistics.median(v) for k, v in times.items()},
            "grad_over_forward": {
                str(k): best[f"value_and_grad_{k}"] / (best["forward_0"] if k == 0 else forward)
                for k in chunks
            },
        }
        log(f"ratio {model}: {out['models'][model]['grad_over_forward']}")
    return out


def tables(results: dict) -> str:
    """Markdown tables of the results."""
    lines = [
        f"Value and gradient over {LONG_BATCH} contractions of {LONG_DURATION_S:g} s at "
        f"dt 0.1 ms ({results['long']['h']['0']['ce_steps_each']:,} CE steps each)",
        "",
        "| model | remat_steps | XLA buffers: temp / total (MB) | peak RSS (MB) | "
        "compile (s) | value and gradient (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for model in MODELS:
        for key in ("0", str(REMAT_STEPS)):
            r = results["long"][model][key]
            m = r["memory_analysis"]
            lines.append(
                f"| {model} | {key} | {m['temp_MB']:,.0f} / {m['total_MB']:,.0f} | "
                f"{r['peak_rss_MB']['after_run']:,.0f} | {r['compile_s']:.1f} | "
                f"{r['value_and_grad_s']:.2f} |"
            )
    lines += [
        "",
        "Temporary buffers of the MH gradient above, by remat_steps",
        "",
        "| remat_steps | " + " | ".join(results["chunk_memory"]) + " |",
        "| --- |" + " --- |" * len(results["chunk_memory"]),
        "| temp (MB) | " + " | ".join(f"{v:,.1f}" for v in results["chunk_memory"].values()) + " |",
    ]
    ratios = results["grad_over_forward"]
    first = next(iter(ratios.values()))
    chunks = list(next(iter(first["models"].values()))["grad_over_forward"])
    lines += [
        "",
        "Value and gradient / loss value, isokinetic 0.35 s (minimum of interleaved rounds)",
        "",
        "| model | batch | forward (s) | " + " | ".join(f"remat_steps {k}" for k in chunks) + " |",
        "| --- | --- | --- |" + " --- |" * len(chunks),
    ]
    for model in MODELS:
        for batch, ratio in ratios.items():
            r = ratio["models"][model]
            lines.append(
                f"| {model} | {batch} | {r['forward_s']:.4f} | "
                + " | ".join(f"{r['grad_over_forward'][k]:.2f}" for k in chunks)
                + " |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="batches 16 and 256, fewer chunk sizes and rounds"
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of the tables")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "memory.json")
    parser.add_argument(
        "--child", nargs=2, metavar=("MODEL", "REMAT_STEPS"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.child:
        print(json.dumps(long_child(args.child[0], int(args.child[1]))))
        return
    t0 = time.perf_counter()
    rounds = ROUNDS_QUICK if args.quick else ROUNDS
    timed = CHUNKS_QUICK if args.quick else CHUNKS_TIMED
    results = {
        "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M"),
        "quick": args.quick,
        "machine": common.machine(),
        "versions": common.versions(),
        "default_remat_steps": REMAT_STEPS,
        "long": bench_long(),
        "chunk_memory": bench_chunk_memory(CHUNKS_QUICK if args.quick else CHUNKS),
        "grad_over_forward": {str(b): bench_ratio(b, timed, n) for b, n in rounds.items()},
    }
    results["seconds"] = time.perf_counter() - t0
    document = json.dumps(results, indent=2, allow_nan=False) + "\n"
    write_text_atomic(args.out, document)
    sys.stdout.write(document if args.json else tables(results) + "\n")


if __name__ == "__main__":
    main()

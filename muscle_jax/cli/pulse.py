"""The pulse protocols of ``simulate`` and ``sweep`` (``--protocol workloop|twitch|tetanus``):
their options, the checks that each option belongs to the protocol chosen, and the commands'
runs for them (:mod:`muscle_jax.pulse_protocols`).

``simulate`` writes ``trace.csv`` and ``trace.png`` (the loop plot of
:func:`muscle_jax.analysis.plots.plot_workloop` for a work loop, the force trace with its timing
of :func:`~muscle_jax.analysis.plots.plot_timing` for a twitch or tetanus); ``sweep --protocol
workloop --over NAME=V1,V2,...`` simulates the loops in one vmapped call and writes
``sweep.csv`` (one row per loop and cycle) and ``sweep.png`` (net work per cycle against the
swept value).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from muscle_jax import budget
from muscle_jax.analysis.plots import plot_timing, plot_workloop
from muscle_jax.analysis.timing import DEFAULT_RELAXING, isometric_timing
from muscle_jax.cli.options import UsageError, check_request, finite_tree, mesh, shown
from muscle_jax.cli.output import claim_out, command_inputs, require_solved
from muscle_jax.elements import optimum_mtc_length
from muscle_jax.files import write_text_atomic
from muscle_jax.io import FLOAT_FORMAT, write_trace_csv
from muscle_jax.plotting import save_figure
from muscle_jax.protocols import SAMPLE_DT, STIM_ON, Protocol
from muscle_jax.pulse_protocols import (
    PULSE_WIDTH_MS,
    RELAXATION_S,
    WAVEFORMS,
    WorkLoop,
    analyze_simulated,
    tetanus,
    tetanus_pulses,
    twitch,
    work_loop,
    workloop_sweep,
)
from muscle_jax.simulate import simulate
from muscle_jax.status import solver_status

#: The protocols of ``simulate`` and of ``sweep``.
SIMULATE_PROTOCOLS = ("ramp", "workloop", "twitch", "tetanus")
SWEEP_PROTOCOLS = ("ramp", "workloop")
#: Defaults of a tetanus from the command line: the paper's 100 Hz for 0.2 s.
TETANUS_RATE_HZ = 100.0
TETANUS_DURATION_S = 0.2
#: ``--over`` names: the work-loop field each sets, its parser and its column in sweep.csv.
OVER: dict[str, tuple[str, Callable[[str], float | int], str]] = {
    "phase": ("phase", float, "phase_cycle"),
    "frequency": ("frequency_Hz", float, "frequency_Hz"),
    "pulses": ("pulses_per_cycle", int, "pulses_per_cycle"),
}

_LOOP = WorkLoop()
#: The work-loop options: ``(flag, WorkLoop field, type, metavar, help)``.
WORKLOOP_OPTIONS = (
    ("--frequency", "frequency_Hz", float, "HZ", "work-loop cycle frequency (Hz; default %s)"),
    (
        "--loop-amplitude",
        "amplitude_mm",
        float,
        "MM",
        "work-loop length amplitude, zero to peak: half the peak-to-peak excursion, as DMC's "
        "Sine Wave amplitude (mm; default %s)",
    ),
    ("--cycles", "cycles", int, "N", "number of work-loop length cycles (default %s)"),
    (
        "--lengthening-fraction",
        "lengthening_fraction",
        float,
        "F",
        "fraction of a sawtooth cycle spent lengthening, in (0, 1) (default %s: a triangle)",
    ),
    (
        "--phase",
        "phase",
        float,
        "F",
        "stimulation phase: the first pulse's onset as a fraction of the cycle in [0, 1), the "
        "cycle starting at the mean length going into lengthening (default %s)",
    ),
    ("--pulses", "pulses_per_cycle", int, "N", "pulses per work-loop cycle (default %s)"),
)
#: Which protocols each new option belongs to (``--waveform``, ``--pulse-rate`` and
#: ``--pulse-width`` besides the work-loop fields).
BELONGS = {flag: ("workloop",) for flag, *_ in WORKLOOP_OPTIONS} | {
    "--waveform": ("workloop",),
    "--pulse-rate": ("workloop", "tetanus"),
    "--pulse-width": ("workloop", "twitch", "tetanus"),
    "--length": ("twitch", "tetanus"),
    "--train-duration": ("tetanus",),
    "--over": ("workloop",),
}
#: The ramp's options (those of ``add_ramp_options`` that only a ramp uses).
RAMP_ONLY = ("--velocity", "--velocities", "--amplitude", "--duration", "--after")


def add_pulse_options(parser: argparse.ArgumentParser, protocols: tuple[str, ...]) -> None:
    """``--protocol`` and the options of the pulse protocols among ``protocols``."""
    parser.add_argument(
        "--protocol",
        choices=protocols,
        default="ramp",
        help="what drives the muscle (default %(default)s; docs/protocols.md)",
    )
    for flag, field, kind, metavar, text in WORKLOOP_OPTIONS:
        parser.add_argument(flag, type=kind, metavar=metavar, help=text % getattr(_LOOP, field))
    parser.add_argument(
        "--waveform",
        choices=WAVEFORMS,
        help=f"work-loop length waveform (default {_LOOP.waveform})",
    )
    parser.add_argument(
        "--pulse-rate",
        type=float,
        metavar="HZ",
        help=f"pulse rate within a train (Hz; default {_LOOP.pulse_rate_Hz:g} for a work loop, "
        f"{TETANUS_RATE_HZ:g} for a tetanus)",
    )
    parser.add_argument(
        "--pulse-width",
        type=float,
        metavar="MS",
        help=f"width of each pulse (ms; default {_LOOP.pulse_width_ms:g} for a work loop, "
        f"{PULSE_WIDTH_MS:g} for a twitch or tetanus)",
    )
    if "twitch" in protocols:
        parser.add_argument(
            "--length",
            type=float,
            metavar="MM",
            help="MTC length of a twitch or tetanus (mm; default the muscle's optimum MTC length)",
        )
        parser.add_argument(
            "--train-duration",
            type=float,
            metavar="S",
            help=f"duration of a tetanus's pulse train (s; default {TETANUS_DURATION_S:g})",
        )
    else:
        parser.add_argument(
            "--over",
            metavar="NAME=V1,V2,...",
            help="the work-loop setting swept, one simulation each: phase=0,0.25,0.5 (fraction "
            "of a cycle), frequency=2,4,8 (Hz) or pulses=1,2,4 (pulses per cycle)",
        )


def given(args: argparse.Namespace, flag: str) -> bool:
    """Whether ``flag`` is on the command line (``--flag V`` or ``--flag=V``)."""
    return any(token == flag or token.startswith(flag + "=") for token in args.argv)


def check_options(args: argparse.Namespace) -> None:
    """Refuse (:class:`UsageError`, one line) an option that is not for ``--protocol``."""
    protocol = args.protocol
    for flag, protocols in BELONGS.items():
        if given(args, flag) and protocol not in protocols:
            raise UsageError(
                f"{flag}: for --protocol {' or '.join(protocols)}, not --protocol {protocol}"
            )
    if protocol != "ramp":
        for flag in RAMP_ONLY:
            if given(args, flag):
                raise UsageError(f"{flag}: a ramp option, not for --protocol {protocol}")
    if given(args, "--lengthening-fraction") and args.waveform != "sawtooth":
        raise UsageError("--lengthening-fraction: only for --waveform sawtooth")


def loop_from(args: argparse.Namespace) -> WorkLoop:
    """The :class:`WorkLoop` of the command's options (defaults where none is given)."""
    changes = {
        field: getattr(args, flag[2:].replace("-", "_"))
        for flag, field, *_ in WORKLOOP_OPTIONS
        if getattr(args, flag[2:].replace("-", "_")) is not None
    }
    for name, field in (
        ("waveform", "waveform"),
        ("pulse_rate", "pulse_rate_Hz"),
        ("pulse_width", "pulse_width_ms"),
    ):
        if getattr(args, name) is not None:
            changes[field] = getattr(args, name)
    return dataclasses.replace(_LOOP, **changes)


def loop_json(loop: WorkLoop, l_m_mean: float) -> dict:
    """A work loop's settings as a JSON object (its mean MTC length resolved)."""
    return dataclasses.asdict(loop) | {"l_m_mean": l_m_mean}


def _title(args: argparse.Namespace, params_name: str, what: str) -> str:
    return f"{args.model.upper()} model ({shown(params_name)}): {what}"


def _check_budget(args, contractions: int, t_end: float, what: str) -> None:
    samples = contractions * budget.sample_count(t_end, SAMPLE_DT)
    request = budget.estimate(
        what, contractions=contractions, samples=samples, sample_dt=SAMPLE_DT, dt=args.dt
    )
    check_request(args, request)


def _protocol_of(args: argparse.Namespace, muscle) -> tuple[Protocol, dict, WorkLoop | None]:
    """The protocol of ``simulate --protocol workloop|twitch|tetanus``, its settings (for the
    JSON document) and its work loop (None for a twitch or tetanus), after the budget check."""
    if args.protocol == "workloop":
        loop = loop_from(args)
        _check_budget(args, 1, loop.t_end, "simulate work loop")
        protocol = work_loop(loop, muscle=muscle)
        return protocol, loop_json(loop, float(protocol.l_m[0])), loop
    width = PULSE_WIDTH_MS if args.pulse_width is None else args.pulse_width
    length = float(optimum_mtc_length(muscle)) if args.length is None else args.length
    settings = {"kind": args.protocol, "l_m_mm": length, "pulse_width_ms": width}
    if args.protocol == "twitch":
        _check_budget(args, 1, STIM_ON + RELAXATION_S, "simulate twitch")
        return twitch(length, pulse_width_ms=width, muscle=muscle), settings, None
    rate = TETANUS_RATE_HZ if args.pulse_rate is None else args.pulse_rate
    duration = TETANUS_DURATION_S if args.train_duration is None else args.train_duration
    settings |= {"pulse_rate_Hz": rate, "train_duration_s": duration}
    tetanus_pulses(rate, duration)
    _check_budget(args, 1, STIM_ON + duration + RELAXATION_S, "simulate tetanus")
    return tetanus(length, rate, duration, pulse_width_ms=width, muscle=muscle), settings, None


def _loop_result(loop: WorkLoop, protocol: Protocol, trace, mean_mm: float, title: str):
    """The loop plot, the cycles for JSON and the summary lines of a simulated work loop."""
    analysis = analyze_simulated(loop, protocol, trace.F)
    cycles = [
        {"index": c.index, "work_J": c.work_J, "net_power_W": c.net_power_W}
        for c in analysis.cycles
    ]
    lines = [
        f"work loop: {loop.waveform}, {loop.frequency_Hz:g} Hz, {loop.amplitude_mm:g} mm zero to "
        f"peak about {mean_mm:.4g} mm, {loop.cycles} cycles; {loop.pulses_per_cycle} pulse(s) "
        f"of {loop.pulse_width_ms:g} ms at {loop.pulse_rate_Hz:g} Hz from phase {loop.phase:g}",
        f"{'cycle':>5}  {'work (mJ)':>12}  {'net power (mW)':>15}",
    ]
    lines += [
        f"{c.index:>5}  {c.work_J * 1e3:12.5f}  {c.net_power_W * 1e3:15.4f}"
        for c in analysis.cycles
    ]
    return plot_workloop(analysis, title=title), {"cycles": cycles}, lines


def _timing_result(kind: str, trace, length_mm: float, title: str):
    """The timing plot, the timing for JSON and the summary lines of a twitch or tetanus (no
    relaxing points for a tetanus, as workloopR)."""
    relaxing = DEFAULT_RELAXING if kind == "twitch" else ()
    timing = isometric_timing(trace.time, trace.F, trace.stimulation, relaxing=relaxing)
    values = timing.as_dict()
    lines = [f"{kind} at MTC length {length_mm:.4g} mm"]
    lines += [
        f"{key:<24} {value:10.4f} {'s' if key.endswith('_s') else 'N'}"
        for key, value in values.items()
    ]
    figure = plot_timing(trace.time, trace.F, timing, title=title)
    return figure, {"timing": values}, lines


def simulate_pulses(args: argparse.Namespace, params, params_name: str, out, names) -> int:
    """``simulate --protocol workloop|twitch|tetanus``: trace.csv and trace.png, the cycles'
    work and net power or the timing on stdout (``--json``: one object)."""
    check_options(args)
    protocol, settings, loop = _protocol_of(args, params.muscle)
    target = claim_out(args, out, names, command_inputs(args))
    trace = jax.tree_util.tree_map(
        np.asarray, simulate(args.model, params, protocol, dt=args.dt, scheme=args.scheme)
    )
    require_solved(solver_status(trace, [args.protocol]))
    if loop is not None:
        what = f"{loop.waveform} work loop, {loop.frequency_Hz:g} Hz, phase {loop.phase:g}"
        title = _title(args, params_name, what)
        figure, result, lines = _loop_result(loop, protocol, trace, settings["l_m_mean"], title)
    else:
        title = _title(args, params_name, f"{args.protocol} at {settings['l_m_mm']:.4g} mm")
        figure, result, lines = _timing_result(args.protocol, trace, settings["l_m_mm"], title)
    csv_name, png_name = names
    files = target.write(
        {
            csv_name: lambda path: write_trace_csv(trace, path),
            png_name: lambda path: save_figure(figure, path),
        }
    )
    if args.json:
        doc = {"model": args.model, "params": str(params_name), "dt_s": args.dt}
        doc |= {"protocol": settings} | result | {"files": [str(f) for f in files]}
        print(json.dumps(finite_tree(doc)))
        return 0
    print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
    print("\n".join(lines))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def parse_over(text: str | None) -> tuple[str, list[float | int]]:
    """``--over NAME=V1,V2,...`` as the swept name and its values."""
    if text is None:
        raise UsageError("--over: give the setting swept, e.g. --over phase=0,0.25,0.5")
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or name not in OVER:
        raise UsageError(
            f"--over {text!r}: expected NAME=V1,V2,... with NAME one of {', '.join(OVER)}"
        )
    _, kind, _ = OVER[name]
    parsed: list[float | int] = []
    for item in values.split(","):
        try:
            parsed.append(kind(item.strip()))
        except ValueError:
            raise UsageError(
                f"--over {name}: {item.strip()!r} is not a {'whole ' if kind is int else ''}number"
            ) from None
    return name, parsed


def sweep_workloops(args: argparse.Namespace, params, params_name: str, out, names) -> int:
    """``sweep --protocol workloop --over NAME=V1,V2,...``."""
    check_options(args)
    name, values = parse_over(args.over)
    field, _, column = OVER[name]
    flag = next(f for f, fld, *_ in WORKLOOP_OPTIONS if fld == field)
    if given(args, flag):
        raise UsageError(f"{flag}: swept by --over {name}; give one or the other")
    base = loop_from(args)
    changes: list[dict[str, Any]] = [{field: value} for value in values]
    loops = [dataclasses.replace(base, **change) for change in changes]
    _check_budget(
        args,
        len(loops),
        max(loop.t_end for loop in loops),
        f"sweep of {len(loops):,} work loops",
    )
    target = claim_out(args, out, names, command_inputs(args))
    result = workloop_sweep(
        args.model, params, loops, dt=args.dt, mesh=mesh(args, len(loops)), scheme=args.scheme
    )
    require_solved(result.status)
    rows = [
        {column: v, "cycle": c.index, "work_J": c.work_J, "net_power_W": c.net_power_W}
        for v, analysis in zip(values, result.analyses, strict=True)
        for c in analysis.cycles
    ]
    csv_name, png_name = names
    figure = plot_work_against(
        rows, column, title=_title(args, params_name, f"work loops by {name}")
    )
    files = target.write(
        {
            csv_name: lambda path: write_text_atomic(path, _rows_csv(rows)),
            png_name: lambda path: save_figure(figure, path),
        }
    )
    if args.json:
        doc = {
            "model": args.model,
            "params": str(params_name),
            "dt_s": args.dt,
            "over": name,
            "protocol": loop_json(base, float(result.protocols[0].l_m[0])),
            "rows": rows,
            "files": [str(f) for f in files],
        }
        print(json.dumps(finite_tree(doc)))
        return 0
    print(f"{args.model.upper()} model, parameters {params_name}, dt {args.dt:g} s")
    print(f"work loops swept over {name} (the other settings as docs/protocols.md gives them)")
    print(f"{column:>16}  {'cycle':>5}  {'work (mJ)':>12}  {'net power (mW)':>15}")
    for r in rows:
        print(
            f"{r[column]:16g}  {r['cycle']:>5}  {r['work_J'] * 1e3:12.5f}  "
            f"{r['net_power_W'] * 1e3:15.4f}"
        )
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def _rows_csv(rows: list[dict]) -> str:
    header = list(rows[0])
    lines = [",".join(header)]
    for r in rows:
        lines.append(",".join(str(r[k]) if k == "cycle" else FLOAT_FORMAT % r[k] for k in header))
    return "\n".join(lines) + "\n"


def plot_work_against(rows: list[dict], column: str, *, title: str) -> Figure:
    """Net work per cycle (mJ) against the swept value: one line per cycle index and the mean
    over the cycles (the work-versus-phase curve of Josephson 1985 for ``phase_cycle``)."""
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    values = sorted({r[column] for r in rows})
    for k in sorted({r["cycle"] for r in rows}):
        x = [r[column] for r in rows if r["cycle"] == k]
        y = [r["work_J"] * 1e3 for r in rows if r["cycle"] == k]
        ax.plot(x, y, "o-", linewidth=0.8, markersize=3, alpha=0.6, label=f"cycle {k}")
    mean = [np.mean([r["work_J"] for r in rows if r[column] == v]) * 1e3 for v in values]
    ax.plot(values, mean, "k-", linewidth=2.0, label="mean over cycles")
    ax.axhline(0.0, color="0.6", linewidth=0.8)
    ax.set_xlabel(column)
    ax.set_ylabel("net work per cycle (mJ)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize="small")
    return fig

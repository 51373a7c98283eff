"""``muscle-jax simulate|sweep --protocol workloop|twitch|tetanus``, run in-process through
:func:`muscle_jax.cli.main` on short protocols (5 Hz loops of 2 cycles: 601 samples at dt 1 ms),
each command once per module; the results checked against explicit sums over the trace the
command wrote."""

from __future__ import annotations

import contextlib
import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from muscle_jax import cli
from muscle_jax.cli.pulse import BELONGS, RAMP_ONLY

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LOOP = ["--model", "h", "--frequency", "5", "--cycles", "2", "--dt", "0.001"]


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as fh:
        header, *rows = list(csv.reader(fh))
    table = np.array(rows, dtype=float)
    return {name: table[:, i] for i, name in enumerate(header)}


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("wl") / "out"
    status, stdout, stderr = run(
        [
            "simulate",
            "--protocol",
            "workloop",
            *LOOP,
            "--phase",
            "0.25",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert status == 0, stderr
    return out, json.loads(stdout)


def test_simulate_workloop_writes_its_trace_loop_plot_and_cycle_work(loop_run):
    """The work of each cycle is the explicit trapezoidal sum of the written trace over the
    protocol's cycles (samples 100-300 and 300-500: 0.1 s rest, then 200 samples a cycle)."""
    out, doc = loop_run
    trace = read_csv(out / "trace.csv")
    assert len(trace["time_s"]) == 601
    assert (out / "trace.png").read_bytes()[:8] == PNG_MAGIC
    assert doc["protocol"]["frequency_Hz"] == 5.0 and doc["protocol"]["phase"] == 0.25
    assert doc["protocol"]["l_m_mean"] == pytest.approx(trace["l_m_mm"][0])
    length_m, force = trace["l_m_mm"] * 1e-3, trace["F_N"]
    for cycle, (b0, b1) in zip(doc["cycles"], [(100, 300), (300, 500)], strict=True):
        work = -sum(
            0.5 * (force[i] + force[i + 1]) * (length_m[i + 1] - length_m[i]) for i in range(b0, b1)
        )
        # trace.csv holds 10 significant digits.
        assert cycle["work_J"] == pytest.approx(work, rel=1e-7)
        assert cycle["net_power_W"] == pytest.approx(5.0 * cycle["work_J"])
        assert cycle["work_J"] > 0
    assert doc["files"] == [str(out / "trace.csv"), str(out / "trace.png")]


@pytest.fixture(scope="module")
def phase_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sw") / "out"
    status, stdout, stderr = run(
        [
            "sweep",
            "--protocol",
            "workloop",
            *LOOP,
            "--over=phase=0.25,0.75",
            f"--out={out}",
            "--json",
        ]
    )
    assert status == 0, stderr
    return out, json.loads(stdout)


def test_sweep_over_phase_equals_the_separate_simulation(loop_run, phase_sweep):
    """The vmapped sweep's phase-0.25 rows are the cycles ``simulate`` gave alone; the phase
    0.75 loop (stimulated while lengthening) does negative work."""
    _, alone = loop_run
    out, doc = phase_sweep
    rows = doc["rows"]
    assert [(r["phase_cycle"], r["cycle"]) for r in rows] == [
        (0.25, 1),
        (0.25, 2),
        (0.75, 1),
        (0.75, 2),
    ]
    for row, cycle in zip(rows[:2], alone["cycles"], strict=True):
        assert row["work_J"] == pytest.approx(cycle["work_J"], rel=1e-10)
        assert row["net_power_W"] == pytest.approx(cycle["net_power_W"], rel=1e-10)
    assert all(r["work_J"] < 0 for r in rows[2:])
    table = read_csv(out / "sweep.csv")
    assert list(table) == ["phase_cycle", "cycle", "work_J", "net_power_W"]
    np.testing.assert_allclose(table["work_J"], [r["work_J"] for r in rows], rtol=1e-9)
    assert (out / "sweep.png").read_bytes()[:8] == PNG_MAGIC


def test_sweep_over_frequency_pads_the_shorter_loop(tmp_path, phase_sweep):
    """5 and 10 Hz loops of 2 cycles and 0.5 mm (601 and 401 samples) in one batch: each gets
    its two cycles, stimulated as shortening starts: positive work."""
    status, stdout, stderr = run(
        "sweep --protocol workloop --model h --cycles 2 --dt 0.001 --loop-amplitude 0.5 "
        f"--phase 0.25 --over frequency=5,10 --out {tmp_path / 'f'}".split()
    )
    assert status == 0, stderr
    lines = stdout.splitlines()
    assert lines[1].startswith("work loops swept over frequency")
    rows = [line.split() for line in lines[3:7]]
    assert [(float(r[0]), int(r[1])) for r in rows] == [(5, 1), (5, 2), (10, 1), (10, 2)]
    assert all(float(r[2]) > 0 for r in rows)
    assert lines[-1].startswith("wrote ")


def test_simulate_twitch_reports_the_timing_of_its_trace(tmp_path):
    status, stdout, stderr = run(
        f"simulate --protocol twitch --model h --dt 0.0002 --json --out {tmp_path / 'tw'}".split()
    )
    assert status == 0, stderr
    doc = json.loads(stdout)
    trace = read_csv(tmp_path / "tw" / "trace.csv")
    stim = int(np.argmax(trace["stimulation"] > 0))
    peak = stim + int(np.argmax(trace["F_N"][stim:]))
    timing = doc["timing"]
    assert timing["time_stim_s"] == pytest.approx(trace["time_s"][stim]) == pytest.approx(0.05)
    assert timing["time_peak_s"] == pytest.approx(trace["time_s"][peak])
    assert timing["force_peak_N"] == pytest.approx(trace["F_N"][peak], rel=1e-9)
    assert {"time_relaxing_50_s", "time_rising_90_s"} <= set(timing)
    # One pulse opens the gate for T_e = 10 ms: ten samples.
    assert trace["stimulation"].sum() == 10


def test_simulate_tetanus_prints_its_timing(tmp_path):
    """A 20 Hz tetanus of 0.3 s: 6 pulses, each opening the gate for T_e = 10 ms."""
    status, stdout, stderr = run(
        "simulate --protocol tetanus --model h --dt 0.0002 --pulse-rate 20 "
        f"--train-duration 0.3 --out {tmp_path / 'te'}".split()
    )
    assert status == 0, stderr
    lines = stdout.splitlines()
    assert lines[1].startswith("tetanus at MTC length")
    peak = next(line for line in lines if line.startswith("force_peak_N"))
    assert not any("relaxing" in line for line in lines)
    trace = read_csv(tmp_path / "te" / "trace.csv")
    assert float(peak.split()[1]) == pytest.approx(trace["F_N"].max(), abs=1e-4)
    onsets = np.flatnonzero(np.diff(np.concatenate([[0.0], trace["stimulation"]])) > 0)
    np.testing.assert_array_equal(onsets, 50 + 50 * np.arange(6))
    assert trace["stimulation"].sum() == 6 * 10


def test_an_unsolved_pulse_protocol_writes_nothing(tmp_path):
    """A 10 Hz loop of 1 mm at dt 1 ms with a tendon at the stiff end of its physical range
    (``see_s`` = 1.2e6 N/mm^2): the force balance is not solved where the loop starts
    (t = 0.101 s); ``require_solved`` refuses it before anything is written."""
    params = tmp_path / "stiff.json"
    params.write_text(json.dumps({"base": "rat_gm", "values": {"see_s": 1.2e6}}))
    out = tmp_path / "wl"
    status, stdout, stderr = run(
        "simulate --protocol workloop --model h --dt 0.001 --frequency 10 --cycles 2 "
        f"--phase 0.25 --params {params} --out {out}".split()
    )
    assert status == 2 and stdout == ""
    assert stderr.startswith(
        "muscle-jax: error: nothing written: workloop: the CE-SEE force balance is not solved"
    )
    assert len(stderr.splitlines()) == 1
    assert not out.exists()


BAD = [
    (
        ["simulate", "--protocol", "workloop", "--train-duration", "0.1"],
        "--train-duration: for --protocol tetanus, not --protocol workloop",
    ),
    (
        ["simulate", "--protocol", "twitch", "--phase", "0.2"],
        "--phase: for --protocol workloop, not --protocol twitch",
    ),
    (["simulate", "--frequency", "4"], "--frequency: for --protocol workloop, not --protocol ramp"),
    (
        ["simulate", "--protocol", "workloop", "--velocity", "-27"],
        "--velocity: a ramp option, not for --protocol workloop",
    ),
    (
        ["simulate", "--protocol", "workloop", "--lengthening-fraction", "0.3"],
        "--lengthening-fraction: only for --waveform sawtooth",
    ),
    (
        ["simulate", "--protocol", "workloop", "--frequency", "0"],
        "work loop frequency_Hz must be a finite number > 0 Hz, got 0.0",
    ),
    (
        ["simulate", "--protocol", "workloop", "--frequency", "200", "--pulses", "1"],
        "work loop frequency_Hz 200: a cycle spans 5 samples of 0.001 s; at least 8 are needed",
    ),
    (
        ["simulate", "--protocol", "tetanus", "--pulse-rate", "10", "--train-duration", "0.05"],
        "a tetanus of 0.05 s at 10 Hz holds no pulse (rate_Hz x duration_s must be at least 1)",
    ),
    (["sweep", "--protocol", "workloop"], "--over: give the setting swept, e.g."),
    (
        ["sweep", "--protocol", "workloop", "--over", "speed=1,2"],
        "--over 'speed=1,2': expected NAME=V1,V2,... with NAME one of phase, frequency, pulses",
    ),
    (
        ["sweep", "--protocol", "workloop", "--over", "pulses=1,2.5"],
        "--over pulses: '2.5' is not a whole number",
    ),
    (
        ["sweep", "--protocol", "workloop", "--over", "phase=0.2", "--phase", "0.3"],
        "--phase: swept by --over phase; give one or the other",
    ),
    (["sweep", "--over", "phase=0,0.5"], "--over: for --protocol workloop, not --protocol ramp"),
    (
        ["sweep", "--protocol", "workloop", "--over", "phase=0,1"],
        "work loop phase must be < 1 (fraction of a cycle), got 1.0",
    ),
    (
        ["simulate", "--protocol", "workloop", "--cycles", "1000", "--max-steps", "1000000"],
        "simulate work loop: 250,201 samples x 10 CE steps per sample = 2,502,010 CE steps, "
        "over the limit of 1,000,000; raise it with --max-steps N",
    ),
]


@pytest.mark.parametrize(("argv", "message"), BAD)
def test_bad_options_exit_2_with_one_line_and_write_nothing(tmp_path, argv, message):
    out = tmp_path / "out"
    status, stdout, stderr = run([*argv, "--model", "h", "--out", str(out)])
    assert status == 2 and stdout == ""
    assert stderr.splitlines() == [stderr.rstrip("\n")]
    assert stderr.startswith(f"muscle-jax: error: {message}")
    assert not out.exists()


SIMULATE_FLAGS = {
    "--frequency": "5",
    "--loop-amplitude": "1",
    "--cycles": "2",
    "--phase": "0.1",
    "--pulses": "2",
    "--waveform": "sine",
    "--pulse-rate": "200",
    "--pulse-width": "0.2",
    "--length": "46",
    "--train-duration": "0.1",
    "--velocity": "-27",
    "--amplitude": "2",
    "--duration": "0.1",
    "--after": "0.05",
}


@settings(derandomize=True, max_examples=40, deadline=None)
@given(
    protocol=st.sampled_from(["ramp", "workloop", "twitch", "tetanus"]),
    flags=st.lists(st.sampled_from(sorted(SIMULATE_FLAGS)), unique=True, max_size=4),
)
def test_every_option_is_refused_outside_its_protocol(tmp_path_factory, protocol, flags):
    """Any mix of options: refused in one line naming an option that is not for the protocol
    when there is one; otherwise past the option checks, stopped here by ``--max-steps 1``."""
    out = tmp_path_factory.mktemp("fuzz") / "out"
    argv = [
        "simulate",
        "--model",
        "h",
        "--protocol",
        protocol,
        "--max-steps",
        "1",
        "--out",
        str(out),
    ]
    for flag in flags:
        argv += [flag, SIMULATE_FLAGS[flag]]
    status, stdout, stderr = run(argv)
    wrong = [
        f
        for f in flags
        if (f in BELONGS and protocol not in BELONGS[f]) or (f in RAMP_ONLY and protocol != "ramp")
    ]
    assert status == 2 and stdout == "" and len(stderr.splitlines()) == 1
    if wrong:
        assert any(stderr.startswith(f"muscle-jax: error: {f}: ") for f in wrong), stderr
    elif {"--amplitude", "--duration"} <= set(flags):
        assert "give the ramp's duration or its amplitude, not both" in stderr
    else:
        assert "over the limit of 1; raise it with --max-steps N" in stderr, stderr
    assert not out.exists()

"""``muscle-jax`` refuses requests that would eat the machine and never ends in a traceback.

- Requests past the resource limits (``--dt 1e-9``, ``--after 1e6``, 60,000 velocities, a 1e9 s
  smoothing window, ``--dt 1e-300``): refused at once, exit 2, one line naming the estimate, the
  limit and the flag, nothing written and no protocol built.
- Every command that takes ``--dt`` refuses 1e-300, 0, negative, NaN, inf and a step that does
  not divide the sample interval in one line.
- Exit statuses: 1 only where writing an output failed; an input that cannot be read, and
  anything unexpected, is 2 with one line. ``HOME`` unset, non-UTF-8 path arguments and empty
  or negative argument values end in one line or a result, never a traceback.
- A hypothesis fuzz test over hostile ramp arguments: refused in one line with exit 2 before any
  protocol is built, or handed to the simulator within the limits.
"""

from __future__ import annotations

import contextlib
import io
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import muscle_jax.cli.fit as cli_fit
import muscle_jax.cli.simulate as cli_simulate
import muscle_jax.cli.sweep as cli_sweep
from muscle_jax import budget
from muscle_jax.cli import COMMANDS, main
from muscle_jax.compilation_cache import CACHE_DIR_ENV, NO_CACHE_ENV
from muscle_jax.errors import MuscleJaxError

ROOT = Path(__file__).resolve().parents[1]
RAT_GM = ROOT / "data" / "rat_gm"
HL = next(
    (
        p / "shared" / "data" / "external" / "herzog_leonard_2002"
        for p in (ROOT.parent, ROOT.parents[1])
        if (p / "shared" / "data" / "external" / "herzog_leonard_2002").is_dir()
    ),
    ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002",
)
#: How long a refusal may take (s): no simulation, no protocol of the request's size.
QUICK_S = 10.0


def run(argv, capsys):
    """``main(argv)``: exit status, stdout and the lines on stderr."""
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err.strip().splitlines()


def _refused(argv, capsys, out: Path, expected: str) -> None:
    """``argv`` exits 2 with the one line ``expected``, leaving nothing at or beside ``out``."""
    status, stdout, lines = run(argv, capsys)
    assert status == 2 and stdout == ""
    assert lines == [f"muscle-jax: error: {expected}"]
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}*"))


@pytest.fixture
def no_protocols(monkeypatch):
    """Building a ramp's protocol fails the test: a refusal must come before."""

    def fail(*args, **kwargs):
        raise AssertionError("a protocol was built")

    monkeypatch.setattr(sys.modules["muscle_jax.sweep"], "isokinetic", fail)


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        pytest.param(
            ["--dt", "1e-9"],
            "simulate: 702 samples x 1,000,000 CE steps per sample = 702,000,000 CE steps, over "
            "the limit of 50,000,000; raise it with --max-steps N",
            id="dt-1e-9",
        ),
        pytest.param(
            ["--after", "1e6"],
            "simulate: 2,000,000,602 samples x 10 CE steps per sample = 20,000,006,020 CE "
            "steps, over the limit of 50,000,000; raise it with --max-steps N",
            id="after-1e6",
        ),
        pytest.param(
            ["--dt", "1e-300"],
            "simulate: 702 samples x 1.00e+297 CE steps per sample = 7.02e+299 CE steps, over "
            "the limit of 50,000,000; raise it with --max-steps N",
            id="dt-1e-300",
        ),
        pytest.param(
            ["--after", "1e308"],
            "a recording of 1e+308 s at 0.001 s has too many samples",
            id="after-1e308",
        ),
        pytest.param(
            ["--after", "100", "--max-memory", "0.001"],
            "simulate: about 0.103 GB of memory for 2 contractions of 200,602 samples in all, "
            "over the limit of 0.001 GB; raise it with --max-memory GB",
            id="memory",
        ),
    ],
)
def test_simulate_past_the_limits_is_refused_at_once(
    extra, expected, capsys, tmp_path, no_protocols
):
    out = tmp_path / "o"
    _refused(["simulate", "--model", "mh", *extra, "--out", out], capsys, out, expected)


def test_sixty_thousand_velocities_are_refused_before_any_protocol(capsys, tmp_path, no_protocols):
    out = tmp_path / "o"
    velocities = ",".join(f"{-60 + 68 * i / 59_999:.4f}" for i in range(60_000))
    _refused(
        ["sweep", "--model", "ed", "--velocities", velocities, "--out", out],
        capsys,
        out,
        "sweep of 60,000 ramps: 42,120,000 samples x 10 CE steps per sample = 421,200,000 CE "
        "steps, over the limit of 50,000,000; raise it with --max-steps N",
    )


def test_the_limits_are_raised_by_their_flags(monkeypatch, capsys, tmp_path):
    """``--max-steps`` lets ``--dt 1e-9`` through to the simulator (stopped there)."""
    reached = []

    def stop(*args, **kwargs):
        reached.append(kwargs["dt"])
        raise MuscleJaxError("stopped before simulating")

    monkeypatch.setattr(cli_simulate, "isokinetic_sweep", stop)
    argv = ["simulate", "--model", "h", "--dt", "1e-9", "--out", tmp_path / "o"]
    status, _, lines = run([*argv, "--max-steps", "1e9"], capsys)
    assert status == 2 and "invalid int value" in lines[-1] and not reached
    status, _, lines = run([*argv, "--max-steps", "702000000"], capsys)
    assert status == 2 and lines == ["muscle-jax: error: stopped before simulating"]
    assert reached == [1e-9]


@pytest.mark.skipif(not HL.is_dir(), reason=f"the Herzog & Leonard exports are not at {HL}")
def test_import_with_a_smoothing_window_longer_than_the_recording(capsys, tmp_path):
    out = tmp_path / "o"
    mapping = ROOT / "data" / "herzog_leonard_2002" / "figure7b.json"
    argv = ["import", HL / "Figure7B.csv", "--mapping", mapping, "--out", out]
    _refused(
        [*argv, "--length-smoothing", "1e9"],
        capsys,
        out,
        f"{mapping} with the command line's options: 'length_smoothing_s' is 1e+09 s, longer "
        "than the recording (13.49 s)",
    )


DT_COMMANDS = {
    "simulate": ["simulate", "--model", "h"],
    "sweep": ["sweep", "--model", "h"],
    "fit": ["fit", "--model", "mh", "--trials", "m1_ramp_-27"],
    "predict": ["predict", "--model", "mh", "--trials", "m1_ramp_-27"],
    "reproduce": ["reproduce"],
    "design": ["design", "--model", "mh"],
}
BAD_DTS = {
    "1e-300": "CE steps per sample = ",
    "1e-320": "dt = 1e-320 s is too small for the sample interval 0.001 s",
    "0": "dt must be positive and finite, got 0.0",
    "-1e-4": "dt must be positive and finite, got -0.0001",
    "nan": "dt must be positive and finite, got nan",
    "inf": "dt must be positive and finite, got inf",
    "3e-4": "dt = 0.0003 s must divide the protocol's sample interval 0.001 s",
}


@pytest.mark.parametrize("dt", BAD_DTS)
@pytest.mark.parametrize("command", DT_COMMANDS)
def test_every_command_refuses_a_dt_it_cannot_use(command, dt, capsys, tmp_path, no_protocols):
    out = tmp_path / "o"
    status, stdout, lines = run([*DT_COMMANDS[command], "--dt", dt, "--out", out], capsys)
    assert status == 2 and stdout == "" and len(lines) == 1
    assert BAD_DTS[dt] in lines[0]
    assert not out.exists()


def test_home_unset_runs_without_the_cache(monkeypatch, capsys, tmp_path):
    """No ``HOME`` and no password entry: ``Path.home()`` raised RuntimeError out of ``main``."""
    for name in (NO_CACHE_ENV, CACHE_DIR_ENV, "XDG_CACHE_HOME", "HOME"):
        monkeypatch.delenv(name, raising=False)

    def no_entry(uid):
        raise KeyError(uid)

    monkeypatch.setattr(pwd, "getpwuid", no_entry)
    status, _, lines = run(["simulate", "--model", "h", "--dt", "0", "--out", tmp_path], capsys)
    assert status == 2
    assert lines == [
        "muscle-jax: warning: no compilation cache: no home folder for the cache folder (HOME is "
        f"not set); set {CACHE_DIR_ENV}",
        "muscle-jax: error: dt must be positive and finite, got 0.0",
    ]


def test_an_input_that_cannot_be_read_is_exit_2_naming_it(monkeypatch, capsys, tmp_path):
    """An OSError from reading the dataset was reported as 'cannot write output', exit 1."""

    def unreadable(path):
        raise PermissionError(13, "Permission denied", str(Path(path) / "manifest.json"))

    monkeypatch.setattr("muscle_jax.cli.options.load_dataset", unreadable)
    out = tmp_path / "o"
    _refused(
        ["predict", "--model", "h", "--data", tmp_path / "d", "--out", out],
        capsys,
        out,
        f"cannot read input: {tmp_path / 'd' / 'manifest.json'}: Permission denied",
    )


def test_a_failed_write_is_exit_1_and_leaves_nothing(monkeypatch, capsys, tmp_path):
    def full(trace, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(cli_simulate, "write_trace_csv", full)
    out = tmp_path / "o"
    status, stdout, lines = run(["simulate", "--model", "h", "--out", out], capsys)
    assert status == 1 and stdout == "" and len(lines) == 1
    assert lines[0].startswith(f"muscle-jax: error: cannot write output: {tmp_path}/.o.")
    assert lines[0].endswith("/trace.csv: No space left on device")
    assert not out.exists() and not list(tmp_path.glob(".o*"))


@pytest.mark.parametrize(("resume", "status"), [(False, 1), (True, 2)])
def test_a_fit_whose_checkpoint_cannot_be_written_is_exit_1(
    resume, status, monkeypatch, capsys, tmp_path
):
    """Without ``--resume`` a fit's only file I/O is writing its checkpoint: exit 1. With it, the
    checkpoint is read too, and an OSError is taken for an input that cannot be read."""
    checkpoint = tmp_path / ".o.checkpoint"

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device", str(checkpoint))

    monkeypatch.setattr(cli_fit, "fit", full)
    argv = ["fit", "--model", "mh", "--trials", "m1_ramp_-27", "--out", tmp_path / "o"]
    got, stdout, lines = run([*argv, *(["--resume"] if resume else [])], capsys)
    verb = "read input" if resume else "write output"
    assert (got, stdout) == (status, "")
    assert lines == [f"muscle-jax: error: cannot {verb}: {checkpoint}: No space left on device"]
    assert not (tmp_path / "o").exists()


def test_an_unexpected_error_is_one_line_not_a_traceback(monkeypatch, capsys, tmp_path):
    def broken(*args, **kwargs):
        raise TypeError("unsupported operand")

    monkeypatch.setattr(cli_simulate, "isokinetic_sweep", broken)
    out = tmp_path / "o"
    _refused(
        ["simulate", "--model", "h", "--out", out],
        capsys,
        out,
        "unexpected TypeError: unsupported operand",
    )


def test_non_utf8_paths_reach_the_figures_and_the_terminal(capsys, tmp_path, default_params):
    """A parameter file and output folder whose names are not UTF-8: matplotlib refused the
    title (TypeError) and printing the 'wrote' line raised UnicodeEncodeError."""
    import muscle_jax as mj

    params = os.fsdecode(os.fsencode(tmp_path) + b"/p\xff.json")
    mj.save_params(default_params["h"], params, model="h")
    out = os.fsdecode(os.fsencode(tmp_path) + b"/out\xff")
    status, stdout, lines = run(
        ["simulate", "--model", "h", "--params", params, "--out", out], capsys
    )
    assert status == 0 and lines == []
    assert stdout.splitlines()[-1] == (
        f"wrote {tmp_path}/out\\udcff/trace.csv, {tmp_path}/out\\udcff/trace.png"
    )
    assert sorted(os.listdir(os.fsencode(out))) == [b"trace.csv", b"trace.png"]


def test_non_utf8_dataset_folder_for_predict(capsys, tmp_path):
    data = os.fsencode(tmp_path) + b"/rat\xff"
    shutil.copytree(os.fsencode(RAT_GM), data)
    out = tmp_path / "o"
    argv = ["predict", "--model", "h", "--data", os.fsdecode(data), "--trials", "m1_ramp_-27"]
    status, stdout, lines = run([*argv, "--out", out], capsys)
    assert status == 0 and lines == []
    assert f"on {tmp_path}/rat\\udcff (" in stdout.splitlines()[0]
    assert sorted(p.name for p in out.iterdir()) == ["predict.json", "predict.png"]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["simulate", "--model", "h", "--out", ""], "argument --out: an empty path names no"),
        (["simulate", "--model", "h", "--params", ""], "argument --params: must not be empty"),
        (["fit", "--model", "h", "--data", ""], "argument --data: an empty path names no file"),
        (["import", "", "--out", "x"], "argument PATH: an empty path names no file or folder"),
        (["fit", "--model", "h", "--seed", "-1"], "argument --seed: must be at least 0, got -1"),
        (["simulate", "--model", "h", "--max-steps", "0"], "--max-steps: must be a positive"),
        (["sweep", "--model", "h", "--max-memory", "nan"], "--max-memory: must be a positive"),
        (["sweep", "--model", "h", "--cores", "0"], "CPU devices must be a positive integer"),
        (["fit", "--model", "h", "--starts", "0"], "steps and starts must be at least 1"),
        (["fit", "--model", "h", "--steps", "-1"], "steps and starts must be at least 1"),
        (["simulate", "--model", "h", "--velocity", "1e308"], "to a non-positive length"),
        (["simulate", "--model", "h", "--amplitude", "1e308"], "has too many samples"),
        (["simulate", "--model", "h", "--duration", "-1"], "duration must be positive"),
    ],
)
def test_odd_argument_values_end_in_a_message(argv, expected, capsys, monkeypatch, tmp_path):
    """Each ends with exit 2 and its message as the last line, writing no file in the current
    folder (an empty ``--out`` was the current folder)."""
    monkeypatch.chdir(tmp_path)
    status, stdout, lines = run(argv, capsys)
    assert status == 2 and stdout == ""
    assert expected in lines[-1]
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


def test_a_hundred_thousand_cores_are_refused_in_a_fresh_process(tmp_path):
    """``--cores 100000`` in a fresh process (JAX not started) ran past 2 minutes."""
    out = tmp_path / "o"
    argv = ["sweep", "--model", "h", "--cores", "100000", "--out", str(out)]
    done = subprocess.run(
        [sys.executable, "-m", "muscle_jax.cli", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    most = max(64, len(os.sched_getaffinity(0)))
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        f"muscle-jax: error: --cores 100000: at most {most} CPU devices"
    ]
    assert not out.exists()


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help(command, capsys):
    status, stdout, lines = run(["--help"] if command is None else [command, "--help"], capsys)
    assert status == 0 and lines == [] and stdout.startswith("usage: muscle-jax")
    if command not in (None, "import", "analyze"):
        assert "--max-steps N" in stdout and "--max-memory GB" in stdout


class Reached(BaseException):
    """The fuzz test's simulator stand-in was called (not an Exception: ``main`` lets it by)."""


VALUES = st.one_of(
    st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e308", "1e-300", "", "1e6", "x"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    option=st.sampled_from(["--dt", "--after", "--amplitude", "--duration", "--velocity"]),
    value=VALUES,
    velocities=st.integers(1, 3000),
)
def test_hostile_ramp_arguments_are_refused_or_within_the_limits(option, value, velocities):
    """Each request either ends in exit 2 with its message as one line (argparse's refusals:
    after its usage lines), before any protocol is built, or reaches the simulator with ramps
    whose estimate is within the default limits."""
    calls = []

    def simulator(model, params, ramps, *, dt, **kwargs):
        calls.append(budget.check_budget(budget.ramps_budget(ramps, dt=dt)))
        raise Reached

    command = "simulate" if option == "--velocity" else "sweep"
    module = cli_simulate if command == "simulate" else cli_sweep
    err = io.StringIO()
    with tempfile.TemporaryDirectory() as folder:
        argv = [command, "--model", "h", option, value, "--out", str(Path(folder) / "o")]
        if command == "sweep":
            argv += ["--velocities", ",".join((["-27", "8", "-8"] * velocities)[:velocities])]
        original = module.isokinetic_sweep
        module.isokinetic_sweep = simulator
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                status = main(argv)
        except Reached:
            assert len(calls) == 1
            return
        finally:
            module.isokinetic_sweep = original
        assert not (Path(folder) / "o").exists()
    lines = err.getvalue().strip().splitlines()
    assert status == 2 and not calls
    if lines[-1].startswith(f"muscle-jax {command}: error: argument {option}: "):
        return
    assert len(lines) == 1 and lines[0].startswith("muscle-jax: error: ")

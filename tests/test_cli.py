"""The ``muscle-jax`` command, run in-process through :func:`muscle_jax.cli.main` so that the tests
share JAX's compiled functions; plus the CSV writers it uses."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from muscle_jax import cli
from muscle_jax.cli import simulate as simulate_command
from muscle_jax.io import write_trace_csv
from muscle_jax.simulate import Trace

TRACE_HEADER = [
    "time_s",
    "l_m_mm",
    "stimulation",
    "Q",
    "l_ce_mm",
    "v_ce_mm_s",
    "F_see_N",
    "F_pee_N",
    "F_N",
    "F_history_N",
]
ROW_FIELDS = {
    "velocity_mm_s",
    "amplitude_mm",
    "force_mid_ramp_N",
    "force_after_N",
    "force_isometric_after_N",
}
#: Samples of the default ramp's recording: 0.35 s at 1 kHz, both ends included.
DEFAULT_SAMPLES = 351
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run(argv: list[str]) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``muscle-jax argv``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with path.open(newline="") as fh:
        header, *rows = list(csv.reader(fh))
    return header, [[float(x) for x in row] for row in rows]


def is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """``muscle-jax simulate --model mh --json`` run once, in a fresh folder (default --out)."""
    work = tmp_path_factory.mktemp("simulate")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(work)
        status, stdout, stderr = run(["simulate", "--model", "mh", "--json"])
    return status, stdout, stderr, work / "out" / "simulate-mh"


def test_simulate_writes_trace_files(simulated):
    status, _, _, out = simulated
    assert status == 0
    assert sorted(p.name for p in out.iterdir()) == ["trace.csv", "trace.png"]
    header, rows = read_csv(out / "trace.csv")
    history = ["R_ec_l_oce", "R_co_l_oce", "P_ec_l_oce", "P_co_l_oce", "v_ef_l_oce_s"]
    assert header == [*TRACE_HEADER, *history]
    assert len(rows) == DEFAULT_SAMPLES
    assert {len(r) for r in rows} == {len(header)}
    time = np.array([r[0] for r in rows])
    np.testing.assert_allclose(time, np.arange(DEFAULT_SAMPLES) * 1e-3, atol=1e-12)


def test_simulate_json(simulated):
    status, stdout, _, out = simulated
    assert status == 0
    doc = json.loads(stdout)
    assert doc["model"] == "mh"
    assert doc["params"] == "mh_table1"
    assert doc["dt_s"] == pytest.approx(1e-4)
    for field in ROW_FIELDS:
        assert is_number(doc[field]), field
    assert doc["velocity_mm_s"] == -27.0
    assert doc["amplitude_mm"] == pytest.approx(2.7)
    # Shortening depresses the force after the ramp below the isometric one (paper, Fig. 3).
    assert doc["force_after_N"] < doc["force_isometric_after_N"]
    # Relative to the folder the command ran in: the default --out is out/simulate-<model>.
    assert [Path(f) for f in doc["files"]] == [
        Path("out", "simulate-mh", name) for name in ("trace.csv", "trace.png")
    ]
    assert all((out.parent.parent / f).is_file() for f in doc["files"])


def test_pngs_are_png_files(simulated, tmp_path):
    _, _, _, out = simulated
    status, _, _ = run(["sweep", "--model", "mh", "--velocities", "-27,8", "--out", str(tmp_path)])
    assert status == 0
    for path in (out / "trace.png", tmp_path / "sweep.png"):
        data = path.read_bytes()
        assert len(data) > len(PNG_MAGIC)
        assert data.startswith(PNG_MAGIC)


def test_sweep_json_and_csv(tmp_path):
    argv = ["sweep", "--model", "mh", "--velocities", "-27,8", "--out", str(tmp_path), "--json"]
    status, stdout, _ = run(argv)
    assert status == 0
    doc = json.loads(stdout)
    assert (doc["model"], doc["params"]) == ("mh", "mh_table1")
    assert is_number(doc["dt_s"])
    assert len(doc["rows"]) == 2
    for row in doc["rows"]:
        assert set(row) == ROW_FIELDS
        assert all(is_number(v) for v in row.values())
    assert [r["velocity_mm_s"] for r in doc["rows"]] == [-27.0, 8.0]
    header, rows = read_csv(tmp_path / "sweep.csv")
    assert header == [
        "velocity_mm_s",
        "amplitude_mm",
        "force_mid_ramp_N",
        "force_after_N",
        "force_isometric_after_N",
    ]
    assert len(rows) == 2
    np.testing.assert_allclose(
        rows[0], [doc["rows"][0][f] for f in header], rtol=1e-9, err_msg="CSV and JSON differ"
    )


def test_out_folder_with_results_needs_force(tmp_path):
    out = tmp_path / "results"
    base = ["sweep", "--model", "mh", "--out", str(out)]
    assert run([*base, "--velocities", "-27,8"])[0] == 0
    before = (out / "sweep.csv").read_text()

    status, stdout, stderr = run([*base, "--velocities", "-15,4"])
    assert status == 2
    assert stdout == ""
    assert stderr.startswith("muscle-jax: error:") and "--force" in stderr
    assert (out / "sweep.csv").read_text() == before

    status, stdout, _ = run([*base, "--velocities", "-15,4", "--force"])
    assert status == 0
    _, rows = read_csv(out / "sweep.csv")
    assert [r[0] for r in rows] == [-15.0, 4.0]
    assert "velocity (mm/s)" in stdout and "(N)" in stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


@pytest.mark.parametrize(
    "options",
    [
        ["simulate", "--params", "no_such_set"],
        ["sweep", "--velocities", "a,b"],
        ["simulate", "--amplitude", "2", "--duration", "0.1"],
        ["simulate", "--amplitude", "-1"],
        ["simulate", "--dt", "0.00015"],
        ["simulate", "--dt", "0"],
        ["simulate", "--after", "-0.1"],
    ],
    ids=[
        "unknown-params",
        "bad-velocities",
        "amplitude-and-duration",
        "negative-amplitude",
        "dt-not-dividing-1ms",
        "zero-dt",
        "negative-after",
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, options):
    out = tmp_path / "out"
    command, *rest = options
    status, stdout, stderr = run([command, "--model", "mh", *rest, "--out", str(out)])
    assert status == 2
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("muscle-jax: error: "), stderr
    assert "Traceback" not in stderr
    assert list(tmp_path.iterdir()) == []


def test_params_file_with_missing_key(tmp_path):
    params = tmp_path / "broken.json"
    params.write_text(json.dumps({"model": "mh", "values": {"F_o": 10.0}}))
    argv = ["simulate", "--model", "mh", "--params", str(params), "--out", str(tmp_path / "o")]
    status, stdout, stderr = run(argv)
    assert status == 2
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("muscle-jax: error: ")
    assert "missing" in lines[0] and str(params) in lines[0]
    assert not (tmp_path / "o").exists()


def test_argparse_errors_exit_2(tmp_path):
    assert run(["simulate", "--model", "xx", "--out", str(tmp_path / "o")])[0] == 2
    assert run(["simulate"])[0] == 2
    assert run([])[0] == 2


def test_version():
    status, stdout, _ = run(["--version"])
    assert status == 0
    assert stdout.startswith("muscle-jax ")


def test_interrupt_exits_130_without_output(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(simulate_command, "isokinetic_sweep", interrupted)
    status, stdout, stderr = run(["simulate", "--model", "h", "--out", str(tmp_path / "o")])
    assert status == 130
    assert stdout == "" and "interrupted" in stderr
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_partial_folder(simulated, tmp_path, monkeypatch):
    def failing(fig, path):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(simulate_command, "save_figure", failing)
    status, _, stderr = run(["simulate", "--model", "mh", "--out", str(tmp_path / "o")])
    assert status == 1
    assert stderr.startswith("muscle-jax: error: ") and len(stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_write_trace_csv_without_history(tmp_path):
    n = 5
    samples = np.linspace(0.0, 1.0, n)
    fields = {f: samples for f in Trace._fields if f != "history"}
    write_trace_csv(Trace(**fields, history=()), tmp_path / "h.csv")
    header, rows = read_csv(tmp_path / "h.csv")
    assert header == TRACE_HEADER
    assert len(rows) == n

    batched = {f: np.stack([samples, samples]) for f in fields}
    with pytest.raises(ValueError, match="one trace"):
        write_trace_csv(Trace(**batched, history=()), tmp_path / "batch.csv")

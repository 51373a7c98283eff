"""No result is lost to a second run, and no run deletes or overwrites its own inputs.

The output folder is held by one run at a time (:func:`muscle_jax.files.output_lock`): a run
that finds it held exits 2 at once, and the first run's results reach the folder whole. A run
refuses to write where that would replace one of the files it reads
(:func:`muscle_jax.files.check_inputs_kept`): an export inside a folder that ``import --force``
replaces, a ``--params`` file that is also one of the results (by path, symbolic or hard link).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from muscle_jax import cli
from muscle_jax.cli import simulate as simulate_command
from muscle_jax.cli.options import UsageError
from muscle_jax.cli.output import OutputFolder
from muscle_jax.errors import OutputError
from muscle_jax.files import check_inputs_kept, output_lock, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
HL = ROOT.parent / "shared" / "data" / "external" / "herzog_leonard_2002"
#: A short, cheap contraction for the command-line runs.
SHORT = ["--model", "h", "--duration", "0.02", "--after", "0.01"]


def test_a_second_run_into_a_held_folder_exits_2_and_the_first_result_survives(tmp_path, capfd):
    """Two ``simulate`` runs into one ``--out`` at once: the second is refused, exit 2, while the
    first is still computing; the first then writes its results, exit 0."""
    out = tmp_path / "o"
    started, release = threading.Event(), threading.Event()
    real = simulate_command.isokinetic_sweep
    calls = []

    def first_waits(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            started.set()
            assert release.wait(60)
        return real(*args, **kwargs)

    statuses = {}
    simulate_command.isokinetic_sweep = first_waits
    try:
        first = threading.Thread(
            target=lambda: statuses.setdefault(
                "first", cli.main(["simulate", *SHORT, "--out", str(out)])
            )
        )
        first.start()
        assert started.wait(60)
        statuses["second"] = cli.main(["simulate", *SHORT, "--velocity", "8", "--out", str(out)])
        release.set()
        first.join(120)
    finally:
        simulate_command.isokinetic_sweep = real
        release.set()
    err = capfd.readouterr().err
    assert statuses == {"first": 0, "second": 2}
    assert "another muscle-jax run is writing there" in err
    assert len(calls) == 1, "the refused run must not simulate"
    lines = (out / "trace.csv").read_text().splitlines()
    assert len(lines) > 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"], "no lock or staging left behind"


def test_a_folder_held_by_another_process_is_refused(tmp_path, capfd):
    """The lock holds across processes (an ``flock`` on the lock file beside the folder)."""
    out = tmp_path / "o"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from muscle_jax.files import output_lock\n"
            f"with output_lock({str(out)!r}):\n    print('held', flush=True); sys.stdin.read()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        status = cli.main(["simulate", *SHORT, "--out", str(out)])
    finally:
        holder.communicate("", timeout=60)
    err = capfd.readouterr().err
    assert status == 2
    assert err.startswith("muscle-jax: error: ") and len(err.strip().splitlines()) == 1
    assert "another muscle-jax run is writing there" in err
    assert not out.exists()


def test_lock_is_released_and_removed(tmp_path):
    out = tmp_path / "o"
    with output_lock(out), pytest.raises(OutputError, match="another muscle-jax run"):  # noqa: SIM117
        with output_lock(out):
            pass
    with output_lock(out):
        assert (tmp_path / ".o.lock").exists()
    assert list(tmp_path.iterdir()) == []


# --- the class: any interleaving of runs into one folder ------------------------------------


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 2), st.sampled_from(["start", "finish"]), st.booleans()),
        min_size=1,
        max_size=14,
    )
)
def test_interleaved_runs_never_lose_a_result(tmp_path_factory, events):
    """Three runs, each started and finished in a random order, with or without ``--force``:
    never do two hold the folder at once, every result in the folder is one that a run wrote
    whole and reported written, and a run without ``--force`` never replaces one."""
    out = tmp_path_factory.mktemp("interleave") / "o"
    names = ("a.txt", "b.txt")
    held: dict[int, tuple] = {}
    written: dict[str, str] = {}

    for run, event, force in events:
        if event == "start" and run not in held:
            lock = output_lock(out)
            try:
                lock.__enter__()
            except OutputError:
                assert held, "refused although no run held the folder"
                continue
            assert not held, "two runs hold the folder at once"
            folder = OutputFolder(out, names, force=force, inputs=[])
            try:
                folder.check()
            except UsageError:
                assert written and not force
                lock.__exit__(None, None, None)
                continue
            held[run] = (lock, folder, force)
        elif event == "finish" and run in held:
            lock, folder, force = held.pop(run)
            before = dict(written)
            text = f"run {run} {len(events)}"
            folder.write({n: (lambda p, t=text: write_text_atomic(p, t)) for n in names})
            assert force or not before
            written = dict.fromkeys(names, text)
            lock.__exit__(None, None, None)
        on_disk = {p.name: p.read_text() for p in out.glob("*")} if out.exists() else {}
        assert on_disk == written
    for lock, _, _ in held.values():
        lock.__exit__(None, None, None)


# --- inputs are never deleted or overwritten -------------------------------------------------


def test_import_force_into_the_folder_holding_the_export_keeps_the_export(tmp_path, capfd):
    """``import --out DIR --force`` where DIR holds the export: refused, the export kept."""
    folder = tmp_path / "raw"
    folder.mkdir()
    export = folder / "Figure7B.csv"
    shutil.copy(HL / "Figure7B.csv", export)
    before = export.read_bytes()
    mapping = ROOT / "data" / "herzog_leonard_2002" / "figure7b.json"
    status = cli.main(
        ["import", str(export), "--mapping", str(mapping), "--out", str(folder), "--force"]
    )
    err = capfd.readouterr().err
    assert status == 2
    assert "which this run reads as the export" in err and len(err.strip().splitlines()) == 1
    assert export.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw"]


def _params_file(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"base": "mh_table1", "values": {"T_ec": -6.0}}))
    return path


@pytest.mark.parametrize("link", ["same", "symlink", "hardlink", "base"])
def test_fit_refuses_to_overwrite_its_own_params_file(tmp_path, capfd, link):
    """``fit --params out/params.json --out out --force`` would overwrite the constants it
    starts from: refused before any fitting, whether the results' ``params.json`` is the input
    itself, a link to it, or the ``base`` the input names."""
    out = tmp_path / "out"
    source = _params_file(tmp_path / "elsewhere" / "start.json")
    if link == "same":
        given_params = _params_file(out / "params.json")
    elif link == "symlink":
        out.mkdir()
        (out / "params.json").symlink_to(source)
        given_params = source
    elif link == "hardlink":
        out.mkdir()
        os.link(source, out / "params.json")
        given_params = source
    else:
        _params_file(out / "params.json")
        given_params = tmp_path / "child.json"
        given_params.write_text(json.dumps({"base": "out/params.json", "values": {}}))
    before = (out / "params.json").read_bytes()
    status = cli.main(
        ["fit", "--model", "mh", "--params", str(given_params), "--steps", "1", "--trials",
         "m1_isometric", "--out", str(out), "--force"]
    )  # fmt: skip
    err = capfd.readouterr().err
    assert status == 2, err
    assert "which this run reads as --params" in err and len(err.strip().splitlines()) == 1
    assert (out / "params.json").read_bytes() == before
    assert not (out / "fit.json").exists()


def test_predict_into_its_dataset_folder_keeps_the_dataset(tmp_path, capfd):
    """``predict --data D --out D`` writes beside the dataset but not over it; a dataset whose
    trial file has a result's name is refused."""
    data = tmp_path / "d"
    shutil.copytree(ROOT / "data" / "rat_gm", data)
    manifest = json.loads((data / "manifest.json").read_text())
    manifest["trials"] = manifest["trials"][:1]
    trial_file = data / manifest["trials"][0]["file"]
    os.replace(trial_file, data / "predict.json")
    manifest["trials"][0]["file"] = "predict.json"
    (data / "manifest.json").write_text(json.dumps(manifest))
    before = (data / "predict.json").read_bytes()
    status = cli.main(
        ["predict", "--model", "mh", "--data", str(data), "--out", str(data), "--force"]
    )
    err = capfd.readouterr().err
    assert status == 2
    assert "which this run reads as the dataset" in err
    assert (data / "predict.json").read_bytes() == before


@settings(
    max_examples=80,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    placements=st.lists(
        st.sampled_from(["outside", "inside", "target", "symlink", "hardlink", "beside"]),
        min_size=1,
        max_size=4,
    ),
    replace=st.booleans(),
)
def test_inputs_at_risk_are_always_refused(tmp_path_factory, placements, replace):
    """Inputs laid out at random against an output folder: the check refuses exactly those a
    write would destroy (a target by path or link, or anything inside a replaced folder), and
    an input it passes survives the write unchanged."""
    root = tmp_path_factory.mktemp("layout")
    out = root / "out"
    out.mkdir()
    targets = [out / "r0.json", out / "r1.json"]
    inputs, at_risk = [], False
    for i, where in enumerate(placements):
        outside = root / f"in{i}.json"
        outside.write_text(f"input {i}")
        if where == "outside":
            path = outside
        elif where == "beside":
            path = out / f"kept{i}.json"
            path.write_text(f"input {i}")
            at_risk |= replace
        elif where == "inside":
            (out / "sub").mkdir(exist_ok=True)
            path = out / "sub" / f"in{i}.json"
            path.write_text(f"input {i}")
            at_risk |= replace
        else:
            target = targets[i % 2]
            if not target.exists():
                if where == "symlink":
                    target.symlink_to(outside)
                elif where == "hardlink":
                    os.link(outside, target)
                else:
                    target.write_text(f"input {i}")
            path = outside if where != "target" else target
            at_risk |= (target.resolve() == path.resolve()) or (
                target.exists() and os.path.samefile(target, path)
            )
        inputs.append((f"input {i}", path))
    contents = {p: p.read_bytes() for _, p in inputs}
    try:
        check_inputs_kept(targets, inputs, replaced=out if replace else None)
    except OutputError as exc:
        assert at_risk, f"refused what is safe: {exc}"
        return
    assert not at_risk, "passed a write that destroys an input"
    if replace:
        shutil.rmtree(out)
        out.mkdir()
    for t in targets:
        write_text_atomic(t, "result")
    assert {p: p.read_bytes() for _, p in inputs} == contents


def test_a_command_runs_again_into_its_default_folder_but_not_into_a_named_one(
    tmp_path, monkeypatch, capfd
):
    """``muscle-jax simulate`` twice with no ``--out`` replaces ``out/simulate-h``; with an
    explicit ``--out`` the second run is refused without ``--force``."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(["simulate", *SHORT]) == 0
    first = (tmp_path / "out" / "simulate-h" / "trace.csv").read_text()
    assert cli.main(["simulate", *SHORT, "--velocity", "8"]) == 0
    assert (tmp_path / "out" / "simulate-h" / "trace.csv").read_text() != first
    named = ["simulate", *SHORT, "--out", "named"]
    assert cli.main(named) == 0
    capfd.readouterr()
    assert cli.main([*named[:-2], "--velocity", "8", "--out", "named"]) == 2
    assert "already holds trace.csv, trace.png; use --force to overwrite" in capfd.readouterr().err

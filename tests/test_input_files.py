"""Input files that are not regular files, or cannot be read (``muscle_jax.files.open_input``).

A FIFO, ``/dev/zero``, a folder, an unreadable file (EACCES, simulated: the tests run as root)
given as a manifest, trial CSV, parameter file (a path or a ``base``), import mapping or export
is refused by the loader's own error in one line naming the file, before it is opened: opening a
FIFO would block, and ``/dev/zero`` never ends. Every load runs in a thread with a time limit, so
that a loader that blocks fails the test instead of hanging the run. A dataset folder whose name
holds bytes that are not UTF-8 loads, and its messages print as UTF-8.
"""

from __future__ import annotations

import builtins
import errno
import json
import os
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

import muscle_jax as mj
from muscle_jax import files
from muscle_jax.importers.mapping import load_mapping, parse_mapping
from muscle_jax.importers.wide import import_wide

GOOD_CSV = "time_s,l_m_mm,stimulation,force_N\n0,46.5,0,0.2\n0.001,46.5,1,0.4\n0.002,46.4,1,0.9\n"
#: Seconds a load may take before it counts as blocked.
LIMIT_S = 20.0


def _within_limit(load: Callable[[], object], fifo: Path | None = None) -> BaseException | None:
    """Run ``load`` in a thread: the exception it raised, or ``None``; fails the test if it is
    still running after :data:`LIMIT_S` (then a FIFO it blocks on is opened for writing and
    closed, which lets it go)."""
    outcome: list[BaseException | None] = []

    def run():
        try:
            load()
            outcome.append(None)
        except BaseException as exc:  # handed to the test thread
            outcome.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(LIMIT_S)
    if thread.is_alive():
        if fifo is not None:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail(f"the load still runs after {LIMIT_S} s: it blocked on a special file")
    return outcome[0]


def _refused(load, error, fifo=None) -> str:
    exc = _within_limit(load, fifo)
    assert isinstance(exc, error), repr(exc)
    message = str(exc)
    assert "\n" not in message
    return message


def _special(tmp_path: Path, kind: str, name: str) -> Path:
    """``tmp_path / name`` as a FIFO, a symlink to /dev/zero, or a folder."""
    path = tmp_path / name
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path.symlink_to("/dev/zero")
    else:
        path.mkdir()
    return path


EXPECTED = {
    "fifo": "a FIFO (named pipe), not a file",
    "dev-zero": "a character device, not a file",
    "folder": "a folder, not a file",
}
KINDS = list(EXPECTED)


def _dataset(root: Path) -> Path:
    root.mkdir()
    doc = {
        "format": "muscle-jax-dataset/1",
        "muscle": "rat medial gastrocnemius",
        "provenance": "test",
        "synthetic": True,
        "subjects": {},
        "trials": [{"id": "t1", "file": "t1.csv", "protocol": {"kind": "isometric"}}],
    }
    (root / "manifest.json").write_text(json.dumps(doc))
    (root / "t1.csv").write_text(GOOD_CSV)
    return root


@pytest.mark.parametrize("kind", KINDS)
def test_special_manifest_is_refused(tmp_path, kind):
    root = _dataset(tmp_path / "ds")
    (root / "manifest.json").unlink()
    path = _special(root, kind, "manifest.json")
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError, path)
    assert message == f"{path}: {EXPECTED[kind]}: a manifest must be a file"


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_special_trial_csv_is_refused(tmp_path, kind):
    """(A symlink to /dev/zero leads outside the dataset folder, refused as such.)"""
    root = _dataset(tmp_path / "ds")
    (root / "t1.csv").unlink()
    path = _special(root, kind, "t1.csv")
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError, path)
    assert message == f"{path}: {EXPECTED[kind]}: a trial CSV must be a file"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("as_base", [False, True], ids=["path", "base"])
def test_special_parameter_file_is_refused(tmp_path, kind, as_base):
    path = _special(tmp_path, kind, "p.json")
    source = path
    if as_base:
        source = tmp_path / "child.json"
        source.write_text(json.dumps({"base": "p.json", "values": {}}))
    message = _refused(lambda: mj.load_params(source, model="mh"), mj.ParameterError, path)
    assert message == f"{path}: {EXPECTED[kind]}: a parameter file must be a file"


@pytest.mark.parametrize("kind", KINDS)
def test_special_mapping_is_refused(tmp_path, kind):
    path = _special(tmp_path, kind, "m.json")
    message = _refused(lambda: load_mapping(path), mj.DataImportError, path)
    assert message == f"{path}: {EXPECTED[kind]}: a mapping file must be a file"


@pytest.mark.parametrize("kind", KINDS)
def test_special_export_is_refused(tmp_path, kind):
    path = _special(tmp_path, kind, "e.csv")
    mapping = parse_mapping(
        {
            "format": "muscle-jax-import/1",
            "muscle": "m",
            "provenance": "p",
            "length_offset_mm": 50.0,
            "trials": [{"trial": "1", "id": "a"}],
        }
    )
    message = _refused(lambda: import_wide(path, mapping), mj.DataImportError, path)
    assert message == f"{path}: {EXPECTED[kind]}: an export must be a file"


def _deny(monkeypatch, target: Path) -> None:
    """Opening ``target`` fails with EACCES, as for a file without read permission (which root
    could read anyway)."""

    def denied(path) -> bool:
        try:
            return Path(os.fsdecode(path)).resolve() == target.resolve()
        except (TypeError, ValueError):
            return False

    real_os_open, real_open = os.open, builtins.open

    def os_open(path, *args, **kwargs):
        if denied(path):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_os_open(path, *args, **kwargs)

    def open_(file, *args, **kwargs):
        if not isinstance(file, int) and denied(file):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(os, "open", os_open)
    monkeypatch.setattr(builtins, "open", open_)


def test_unreadable_trial_csv_is_a_dataset_error(tmp_path, monkeypatch):
    root = _dataset(tmp_path / "ds")
    _deny(monkeypatch, root / "t1.csv")
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError)
    assert message == f"{root / 't1.csv'}: cannot read trial CSV (Permission denied)"


def test_unreadable_parameter_file_is_a_parameter_error(tmp_path, monkeypatch):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"values": {}}))
    _deny(monkeypatch, path)
    message = _refused(lambda: mj.load_params(path, model="mh"), mj.ParameterError)
    assert message == f"{path}: cannot read parameter file (Permission denied)"


def test_dangling_symlink_as_manifest(tmp_path):
    root = _dataset(tmp_path / "ds")
    (root / "manifest.json").unlink()
    (root / "manifest.json").symlink_to(tmp_path / "gone.json")
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError)
    assert message == f"{root / 'manifest.json'}: cannot read manifest (No such file or directory)"


def test_non_utf8_folder_name_loads_and_its_messages_print(tmp_path):
    root = Path(os.fsdecode(os.fsencode(tmp_path) + b"/ds\xff\xfe"))
    _dataset(root)
    assert len(mj.load_dataset(root).trials) == 1
    (root / "t1.csv").write_text(GOOD_CSV.replace("0.001,46.5,1", "0.001,46.5,x"))
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError)
    message.encode("utf-8")  # no lone surrogate: prints and writes as UTF-8
    assert message.startswith(f"{tmp_path}/ds\\xff\\xfe/t1.csv: row 3, column 3 'stimulation'")


def test_input_reader_bounds_the_size(tmp_path):
    path = tmp_path / "f"
    path.write_bytes(b"x" * 11)
    kwargs = {"what": "thing", "error": mj.MuscleJaxError}
    assert files.read_input_bytes(path, limit=11, **kwargs) == b"x" * 11
    with pytest.raises(mj.MuscleJaxError, match=r"f: file is 11 bytes, larger than the 10 bytes a"):
        files.read_input_bytes(path, limit=10, **kwargs)


@pytest.mark.parametrize("which", ["mapping", "export"])
def test_cli_import_of_a_fifo_exits_2_with_one_line(tmp_path, capsys, which):
    from muscle_jax.cli import main

    export, mapping = tmp_path / "e.csv", tmp_path / "m.json"
    export.write_text("Time (s),F1 (N),L1 (mm)\n0,0.1,0\n0.001,0.2,0\n")
    mapping.write_text(
        json.dumps(
            {
                "format": "muscle-jax-import/1",
                "muscle": "m",
                "provenance": "p",
                "length_offset_mm": 50.0,
                "trials": [{"trial": "1", "id": "a", "role": "passive"}],
            }
        )
    )
    fifo = export if which == "export" else mapping
    fifo.unlink()
    os.mkfifo(fifo)
    status: list[int] = []
    argv = ["import", str(export), "--mapping", str(mapping), "--out", str(tmp_path / "o")]
    assert _within_limit(lambda: status.append(main(argv)), fifo) is None
    err = capsys.readouterr().err
    assert status == [2]
    what = "an export" if which == "export" else "a mapping file"
    assert (
        err
        == f"muscle-jax: error: {fifo}: a FIFO (named pipe), not a file: {what} must be a file\n"
    )


def test_trial_csv_symlink_leading_outside_is_named_once(tmp_path):
    """A dangling symlink to a file outside the folder: one message, not one nested in another."""
    root = _dataset(tmp_path / "ds")
    (root / "t1.csv").unlink()
    (root / "t1.csv").symlink_to(tmp_path / "gone.csv")
    message = _refused(lambda: mj.load_dataset(root), mj.DatasetError)
    where = f"{root / 'manifest.json'}: trial 1 ('t1')"
    assert message == f"{where}: file 't1.csv' leads outside the dataset folder"

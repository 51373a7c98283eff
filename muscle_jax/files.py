"""Safe file output: every result file is written to a temporary name in its folder and renamed
into place, so a failure or an interrupt leaves the previous file or none, never a partial one; an
output folder is held by one run at a time (:func:`output_lock`), and no run writes over its own
inputs (:func:`check_inputs_kept`)."""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from muscle_jax.errors import OutputError


def _default_mode() -> int:
    """The permission bits ``open()`` would give a new file under the current umask (temporary
    files are created owner-only)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, *, binary: bool = False) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            yield fh
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`atomic_open`)."""
    with atomic_open(path) as fh:
        fh.write(text)


def _lock_path(out: Path) -> Path:
    """The lock file of output folder ``out``: ``.<name>.lock`` beside it."""
    folder = Path(os.path.abspath(out))
    return folder.parent / f".{folder.name or 'root'}.lock"


@contextlib.contextmanager
def output_lock(out: str | os.PathLike) -> Iterator[None]:
    """Hold output folder ``out`` for one run: an exclusive ``flock`` on ``.<name>.lock`` beside
    it, taken without waiting and released (the file removed) when the block ends.

    A second run that asks for the same folder while the first holds it gets
    :class:`~muscle_jax.errors.OutputError` at once, so the check that a folder holds no earlier
    results and the move of the new ones into it are one step as far as other runs are concerned.
    The lock dies with its process (a killed run leaves no stale lock behind). A lock file that
    another run removed between our ``open`` and our ``flock`` is not the lock any more: the
    ``open`` is then repeated.
    """
    lock = _lock_path(Path(out))
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(
                f"{out}: another muscle-jax run is writing there (it holds {lock}); "
                "wait for it to finish or choose another output folder"
            ) from None
        try:
            held = os.fstat(fd)
            current = os.stat(lock)
        except FileNotFoundError:
            os.close(fd)
            continue
        if (held.st_dev, held.st_ino) == (current.st_dev, current.st_ino):
            break
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def _inside(path: Path, folder: Path) -> bool:
    try:
        Path(os.path.realpath(path)).relative_to(os.path.realpath(folder))
    except ValueError:
        return False
    return True


def check_inputs_kept(
    targets: Iterable[str | os.PathLike],
    inputs: Iterable[tuple[str, str | os.PathLike]],
    *,
    replaced: str | os.PathLike | None = None,
) -> None:
    """Refuse a write that would delete or overwrite one of the run's own inputs.

    Args:
      targets: the files the run will write (each replaces what is at its path).
      inputs: ``(what, path)`` of each file the run reads, e.g. ``("--params", "p.json")``.
      replaced: a folder the run replaces as a whole (``import``), or ``None``.

    An input is at risk if it is a target (by path, symbolic link or hard link: the same device
    and inode) or lies inside ``replaced``. Raises :class:`~muscle_jax.errors.OutputError` naming
    the input and how it would be lost.
    """
    written = [Path(t) for t in targets]
    ids = {i: t for t in written if (i := _identity(t)) is not None}
    for what, given in inputs:
        path = Path(given)
        if replaced is not None and _inside(path, Path(replaced)):
            raise OutputError(
                f"{replaced}: holds {path}, which this run reads as {what}; replacing the "
                "folder would delete it: choose another output folder"
            )
        identity = _identity(path)
        hit = (ids.get(identity) if identity is not None else None) or next(
            (t for t in written if os.path.realpath(t) == os.path.realpath(path)), None
        )
        if hit is not None:
            raise OutputError(
                f"{hit}: is {path}, which this run reads as {what}; writing it would overwrite an "
                "input: choose another output folder"
            )

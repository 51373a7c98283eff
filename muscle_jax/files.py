"""Files in and out.

Output is safe: every result file is written to a temporary name in its folder and renamed into
place, so a failure or an interrupt leaves the previous file or none, never a partial one; an
output folder is held by one run at a time (:func:`output_lock`), and no run writes over its own
inputs (:func:`check_inputs_kept`). Input goes through :func:`open_input` (or
:func:`read_input_bytes`): only regular files are opened, their size is bounded, and every failure
is the caller's own error class with a one-line message naming the file, printable whatever bytes
its name holds (:func:`display_path`).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, BinaryIO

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


def display_path(path: str | os.PathLike) -> str:
    """``path`` as printable text: bytes of a file name that are not UTF-8 (which Python holds as
    lone surrogates) shown as ``\\xff`` escapes, so that a message naming the path can always be
    printed or written as UTF-8."""
    text = os.fsdecode(path)
    try:
        return os.fsencode(text).decode("utf-8", "backslashreplace")
    except UnicodeError:  # a lone surrogate that no byte of a file name gives
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _kind(mode: int) -> str:
    """What a file that is not a regular file is, in words."""
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def _reason(exc: Exception) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _size_text(size: int, *, limit: bool = False) -> str:
    """A file size, or a size limit, in bytes, or in MB from 10 MB."""
    if size < 10_000_000:
        return f"{size} bytes"
    return f"{size / 1e6:g} MB" if limit else f"{size / 1e6:.1f} MB"


@contextlib.contextmanager
def open_input(
    path: str | os.PathLike, *, what: str, limit: int, error: type[Exception]
) -> Iterator[BinaryIO]:
    """Open input file ``path`` (a ``what``: "trial CSV", "parameter file", ...) for binary
    reading, or raise ``error`` with a one-line message naming it.

    Anything that is not a regular file after following symlinks (a folder, a FIFO, a device such
    as ``/dev/zero``, a socket) is refused before it is opened, since opening a FIFO blocks until
    something writes to it; so is a file larger than ``limit`` bytes. The file is then opened
    non-blocking and checked again through its descriptor, in case the name was replaced in
    between. A missing or unreadable file (``ENOENT``, ``EACCES``, a NUL byte in the name) raises
    ``error`` too, never :class:`OSError`.
    """
    where = display_path(path)
    a = _article(what)

    def check(info: os.stat_result) -> None:
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{where}: {_kind(info.st_mode)}, not a file: {a} {what} must be a file")
        if info.st_size > limit:
            raise error(
                f"{where}: file is {_size_text(info.st_size)}, larger than the "
                f"{_size_text(limit, limit=True)} {a} {what} may have"
            )

    try:
        info = os.stat(path)
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte or a lone surrogate in the name
        raise error(f"{where}: cannot read {what} ({_reason(exc)})") from None
    check(info)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as exc:
        raise error(f"{where}: cannot read {what} ({_reason(exc)})") from None
    with os.fdopen(fd, "rb") as fh:
        check(os.fstat(fd))
        os.set_blocking(fd, True)
        yield fh


def read_input_bytes(
    path: str | os.PathLike, *, what: str, limit: int, error: type[Exception]
) -> bytes:
    """The bytes of input file ``path``, checked as :func:`open_input` checks it; reading stops
    after ``limit`` bytes, so a file growing while it is read is refused too."""
    where = display_path(path)
    with open_input(path, what=what, limit=limit, error=error) as fh:
        try:
            raw = fh.read(limit + 1)
        except OSError as exc:
            raise error(f"{where}: cannot read {what} ({_reason(exc)})") from None
    if len(raw) > limit:
        raise error(
            f"{where}: file grew past the {_size_text(limit, limit=True)} {_article(what)} {what} "
            "may have while it was read"
        )
    return raw

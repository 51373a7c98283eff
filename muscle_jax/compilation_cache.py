"""JAX's persistent compilation cache: compiled simulators kept on disk, so that a second process
that simulates or fits the same shapes loads them instead of compiling them again.

The ``muscle-jax`` command turns it on (``--no-cache`` or ``MUSCLE_JAX_NO_CACHE=1`` turn it off);
library users call :func:`enable_compilation_cache` once, before their first simulation. The
cache folder is, in order: the ``path`` given, ``$MUSCLE_JAX_CACHE_DIR``,
``$XDG_CACHE_HOME/muscle-jax/jax``, ``~/.cache/muscle-jax/jax``. Entries are keyed by the
compiled program, the JAX version, the backend and the compiler flags, so a stale entry is never
loaded; the folder can be deleted at any time. Only the XLA compilation is cached: tracing and
lowering still run in every process.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax
from jax.experimental.compilation_cache import compilation_cache

#: Environment variable naming the cache folder.
CACHE_DIR_ENV = "MUSCLE_JAX_CACHE_DIR"
#: Environment variable that turns the command's cache off (any value but ``""`` or ``"0"``).
NO_CACHE_ENV = "MUSCLE_JAX_NO_CACHE"
#: Programs that took at least this long to compile (s) are cached: all of them. JAX's default,
#: 1 s, would leave out the simulator's forward kernels (0.7-1.1 s each on 2 idle CPU cores), and
#: even the eager array operations around them (about 0.05 s each) load faster than they compile.
MIN_COMPILE_TIME_S = 0.0


def default_cache_dir() -> Path:
    """The cache folder: ``$MUSCLE_JAX_CACHE_DIR``, ``$XDG_CACHE_HOME/muscle-jax/jax`` or
    ``~/.cache/muscle-jax/jax``.

    Raises :class:`NotADirectoryError` (an :class:`OSError`) where the folder is under a home
    folder that cannot be found (``HOME`` unset and no entry in the password database), so that
    callers that carry on without a cache on ``OSError`` do so here too.
    """
    try:
        if os.environ.get(CACHE_DIR_ENV):
            return Path(os.environ[CACHE_DIR_ENV]).expanduser()
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        return Path(base).expanduser() / "muscle-jax" / "jax"
    except RuntimeError:
        raise NotADirectoryError(
            f"no home folder for the cache folder (HOME is not set); set {CACHE_DIR_ENV}"
        ) from None


def cache_disabled() -> bool:
    """True when ``$MUSCLE_JAX_NO_CACHE`` is set to anything but ``""`` or ``"0"``."""
    return os.environ.get(NO_CACHE_ENV, "") not in ("", "0")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`default_cache_dir`)
    for this process, creating the folder; returns it.

    Every compiled program is written there, and any later compilation of the same program, in
    this process or another, is loaded from it. The folder is not trimmed (a sweep's entries take
    about 170 kB; delete the folder to empty it).
    """
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # The cache is set up at the first compilation; start afresh in case that has happened.
    compilation_cache.reset_cache()
    return folder

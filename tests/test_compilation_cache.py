"""The persistent compilation cache: where it lives, how it is turned off, and that a second
process loads what the first compiled (cache hits counted by JAX's own monitoring events)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from muscle_jax import cli
from muscle_jax.compilation_cache import (
    CACHE_DIR_ENV,
    NO_CACHE_ENV,
    cache_disabled,
    default_cache_dir,
)

ROOT = Path(__file__).resolve().parents[1]

#: Runs ``muscle-jax`` with the given arguments and prints, on its last line, JSON counts of the
#: compilation cache's hits and misses in that process.
RUN = textwrap.dedent(
    """
    import collections, json, sys

    import jax

    events = collections.Counter()
    jax.monitoring.register_event_listener(lambda event, **kw: events.update([event]))
    from muscle_jax.cli import main

    status = main(sys.argv[1:])
    print(json.dumps({
        "status": status,
        "hits": events["/jax/compilation_cache/cache_hits"],
        "misses": events["/jax/compilation_cache/cache_misses"],
    }))
    """
)


def test_cache_folder_order(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "mine"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "mine"
    monkeypatch.delenv(CACHE_DIR_ENV)
    assert default_cache_dir() == tmp_path / "xdg" / "muscle-jax" / "jax"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_dir() == tmp_path / "home" / ".cache" / "muscle-jax" / "jax"


@pytest.mark.parametrize(("value", "off"), [("1", True), ("yes", True), ("0", False), ("", False)])
def test_no_cache_variable(monkeypatch, value, off):
    monkeypatch.setenv(NO_CACHE_ENV, value)
    assert cache_disabled() is off


def _sweep(cache: Path, out: Path, *extra: str) -> dict:
    env = dict(os.environ, **{CACHE_DIR_ENV: str(cache)})
    env.pop(NO_CACHE_ENV, None)
    args = ["sweep", "--model", "h", "--velocities", "-27,8", "--dt", "0.0005", "--json"]
    done = subprocess.run(
        [sys.executable, "-c", RUN, *args, "--out", str(out), *extra],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    counts = json.loads(done.stdout.strip().splitlines()[-1])
    assert counts["status"] == 0
    return counts


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    cache = tmp_path / "cache"
    first = _sweep(cache, tmp_path / "a")
    entries = sorted(p.name for p in cache.iterdir())
    assert first["hits"] == 0 and first["misses"] > 0
    assert any(name.startswith("jit__simulate-") for name in entries)
    second = _sweep(cache, tmp_path / "b")
    assert second["hits"] == first["misses"] and second["misses"] == 0
    assert sorted(p.name for p in cache.iterdir()) == entries
    off = _sweep(cache, tmp_path / "c", "--no-cache")
    assert off["hits"] == off["misses"] == 0


def test_the_test_suite_keeps_the_cache_off():
    assert cache_disabled()


@pytest.mark.parametrize("command", ["simulate", "sweep", "fit"])
def test_every_command_takes_no_cache(command):
    args = cli.build_parser().parse_args([command, "--model", "h", "--no-cache"])
    assert args.no_cache is True

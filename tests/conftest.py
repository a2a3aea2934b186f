"""Shared fixtures: the shared reference folder and free loopback ports."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import REFERENCE, Proc, base_env, free_port


@pytest.fixture
def loopback_port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def reference() -> Path:
    if not REFERENCE.is_dir():
        pytest.fail(f"shared reference material missing at {REFERENCE}")
    return REFERENCE


@pytest.fixture
def procs(tmp_path):
    """Start ``smallsize`` subprocesses (``procs(args, name, env)``); killed at teardown."""
    started: list[Proc] = []

    def start(args: list[str], name: str, env: dict[str, str] | None = None) -> Proc:
        proc = Proc(args, tmp_path, f"{name}{len(started)}", env or base_env())
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.p.poll() is None:
            proc.p.kill()
            proc.p.wait()

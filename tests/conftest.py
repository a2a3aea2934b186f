"""Shared fixtures: the shared reference folder and free loopback ports."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import REFERENCE, free_port


@pytest.fixture
def loopback_port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def reference() -> Path:
    if not REFERENCE.is_dir():
        pytest.fail(f"shared reference material missing at {REFERENCE}")
    return REFERENCE

"""Shared test fixtures: where the optional CARLA data lives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

CARLA_DIR = Path(os.environ.get("PLANRL_CARLA_DIR", Path(__file__).resolve().parents[2] / "shared" / "carla"))
"""``PLANRL_CARLA_DIR`` overrides it (a checkout that is not beside ``shared``, e.g. a git worktree)."""


@pytest.fixture
def carla_dir() -> Path:
    """../shared/carla beside the checkout; tests that need it skip cleanly when it is absent."""
    if not CARLA_DIR.is_dir():
        pytest.skip(f"CARLA maps and routes not found at {CARLA_DIR}")
    return CARLA_DIR

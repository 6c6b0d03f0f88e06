"""Shared pytest fixtures: paths to the real GelSlim frames in ../shared/data/real/."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REAL_DATA = REPO_ROOT.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The folder of real GelSlim frames; tests that need it skip where it is missing."""
    if not REAL_DATA.is_dir():
        pytest.skip(f"real GelSlim frames not found at {REAL_DATA}")
    return REAL_DATA

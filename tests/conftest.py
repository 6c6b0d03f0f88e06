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


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests (the machine is small and shared); restores it."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

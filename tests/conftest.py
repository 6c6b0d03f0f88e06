"""Shared pytest fixtures: the real GelSlim frames and the paper's LaTeX source, read from
outside the project (``../shared/``; they may not be copied in), and torch's thread count; and
the grouping of tests for pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REAL_DATA_ENV = "TACTINSERT_REAL_DATA"
PAPER_TEX_ENV = "TACTINSERT_PAPER_TEX"
DEFAULT_REAL_DATA = REPO_ROOT.parent / "shared" / "data" / "real"
DEFAULT_PAPER_TEX = REPO_ROOT.parent / "shared" / "reference" / "tactile-rl-insertion.tex"


def _outside_path(env: str, default: Path) -> Path:
    value = os.environ.get(env)
    return Path(value) if value else default


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Keep each test module on one xdist worker (its module-scoped fixtures, the simulator
    scenes and rendered acquisitions, are built once), unless the module names its own
    ``xdist_group`` (the Ray tests share one, so only one Ray cluster runs at a time)."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The folder of real GelSlim frames (``gelslim3/``, ``gelslim2/``). A test that needs it
    fails where it is missing: its frames are the only real data the tracker is tested on."""
    path = _outside_path(REAL_DATA_ENV, DEFAULT_REAL_DATA)
    if not (path / "gelslim3").is_dir():
        pytest.fail(
            f"real GelSlim frames not found: {path / 'gelslim3'} is not a folder. Check out the "
            f"shared data beside the project (../shared/data/real) or set {REAL_DATA_ENV} to "
            "the folder that holds gelslim3/ and gelslim2/",
            pytrace=False,
        )
    return path


@pytest.fixture(scope="session")
def paper_tex() -> Path:
    """The paper's LaTeX source, from which Table I is checked; a test that needs it fails where
    it is missing."""
    path = _outside_path(PAPER_TEX_ENV, DEFAULT_PAPER_TEX)
    if not path.is_file():
        pytest.fail(
            f"paper source not found: {path} is not a file. Check out the shared reference "
            f"beside the project (../shared/reference/tactile-rl-insertion.tex) or set "
            f"{PAPER_TEX_ENV} to the .tex file",
            pytrace=False,
        )
    return path


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a module's tests (the machine is small and shared); restores it."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

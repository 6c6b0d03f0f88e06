"""The independent reference tracker of benches/grid_match_baseline.py (gsrobotics-style
detection, find_marker-style grid matching) against known truth on synthetic frames, so that
the agreement figures of benches/bench_reference_agreement.py compare with a tracker that
works."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benches"))

from grid_match_baseline import GridMatchTracker, detect, fit_grid  # noqa: E402
from tactinsert import _native  # noqa: E402


def test_baseline_finds_and_tracks_a_known_shift():
    """A lattice of 20 x 15 double-dot markers (32 px apart): every marker is found within
    0.5 px of its place (the centroid of a fused pair on a noisy 8-bit frame), the grid walk
    numbers them row by row, and a shift of (3.0, -2.0) px is tracked to within 0.5 px away from the border."""
    p0 = np.asarray(_native.synth_lattice())
    ref = _native.synth_frame(p0, seed=1)
    pts = detect(ref)
    d = np.linalg.norm(p0[:, None] - pts[None], axis=-1)
    assert len(pts) == len(p0) and d.min(1).max() < 0.5
    grid, row, col = fit_grid(pts)
    assert (grid.n, grid.m) == (15, 20) and (row >= 0).all()
    assert abs(grid.dx - 32.0) < 0.5 and abs(grid.dy - 32.0) < 0.5
    tracker = GridMatchTracker(ref)
    shift = np.array([3.0, -2.0])
    pos, occ = tracker.track(_native.synth_frame(p0 + shift, seed=2))
    assert occ.mean() > 0.95
    # The outer ring of markers is left out: there the wide high-pass filter (sigma 40 px)
    # sees the frame's border and the thresholded dots lose pixels on one side, which moves
    # their centroids by up to 1.5 px (the baseline's own limit, not the truth's).
    true = tracker.positions + shift
    inner = occ & np.all((true > 32) & (true < np.array([640, 480]) - 32), axis=1)
    assert inner.sum() > 0.75 * len(true)
    err = np.linalg.norm(pos[inner] - true[inner], axis=1)
    assert err.max() < 0.5, err.max()

"""Markers the frame's border cuts, through the Python API: a synthetic grid that runs off every
edge (known sub-pixel centres) is found to the edge, tracked under a shear that carries markers
out of the view and back, and each marker keeps its identity."""

from __future__ import annotations

import numpy as np

from tactinsert import _native
from tactinsert.tactile.tracking import MarkerTracker, TrackerConfig

W, H, S = 640, 480, 32.0
GAP = 8.0  # the synthetic double dots' centre distance (synth_frame's default)


def _lattice_off_edges(deg: float) -> np.ndarray:
    """A lattice through (1.37, 0.79), rotated by ``deg`` about it, two spacings past every edge."""
    k = np.arange(-3, int(max(W, H) / S) + 4)
    u, v = np.meshgrid(k * S, k * S)
    t = np.radians(deg)
    p = np.stack([u * np.cos(t) - v * np.sin(t), u * np.sin(t) + v * np.cos(t)], -1)
    p = p.reshape(-1, 2) + [1.37, 0.79]
    keep = (p > -2 * S).all(1) & (p[:, 0] < W + 2 * S) & (p[:, 1] < H + 2 * S)
    return p[keep]


def _depth(p: np.ndarray) -> np.ndarray:
    """How far the deepest dot centre of each double-dot marker lies inside the frame, px."""
    d = []
    for s in (-0.5 * GAP, 0.5 * GAP):
        x, y = p[..., 0] + s, p[..., 1]
        d.append(np.minimum.reduce([x, W - 1 - x, y, H - 1 - y]))
    return np.maximum(*d)


def test_cut_markers_tracked_to_the_edge_and_back():
    truth0 = _lattice_off_edges(1.0)
    tr = MarkerTracker.from_reference(_native.synth_frame(truth0))
    ref = tr.reference
    d = np.linalg.norm(ref.positions[:, None] - truth0[None], axis=-1)
    idx, err0 = d.argmin(1), d.min(1)
    assert ref.cut.any() and err0[ref.cut].max() <= 0.3, err0[ref.cut].max()
    assert err0[~ref.cut].max() <= 0.2
    # Every marker with a dot clearly (1 px) in view is a reference marker.
    assert set(np.flatnonzero(_depth(truth0) >= 1.0)) <= set(idx)
    # Shear: top rows right, bottom rows left by up to 0.7 spacing, then back.
    n = 16
    a = np.sin(np.pi * np.arange(1, n + 1) / n)
    u = (H / 2 - truth0[:, 1]) / (H / 2)
    truth = [truth0 + np.stack([0.7 * S * ak * u, np.zeros_like(u)], -1) for ak in a]
    frames = np.stack([_native.synth_frame(q, seed=50 + k) for k, q in enumerate(truth)])
    res = tr.track(frames)
    t = np.stack([q[idx] for q in truth])  # (F, M, 2) truth of each reference marker
    depth = _depth(t)
    err = np.linalg.norm(res.positions - t, axis=-1)
    clear_in, clear_out = depth >= 1.0, depth <= -1.0
    assert res.tracked[clear_in].all(), "a marker at least half in view is lost"
    assert not res.tracked[clear_out].any(), "a marker out of view is reported"
    assert res.truncated.dtype == bool and res.truncated.shape == res.tracked.shape
    cut = res.tracked & res.truncated
    assert cut.any() and err[cut].max() <= 0.3, err[cut].max()
    assert err[res.tracked].max() <= 0.3, err[res.tracked].max()
    # Markers that left the view came back with their own identity (the error checks above).
    left = clear_out.any(0)
    assert left.any() and res.tracked[-1][left].all()


def test_edge_markers_can_be_turned_off():
    truth0 = _lattice_off_edges(1.0)
    img = _native.synth_frame(truth0)
    on = MarkerTracker.from_reference(img)
    off = MarkerTracker.from_reference(img, TrackerConfig(edge_markers=False))
    assert not off.reference.cut.any()
    assert off.n_markers == int((~on.reference.cut).sum())
    res = off.track(img[None])
    assert not res.truncated.any()

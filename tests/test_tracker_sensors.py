"""Sensors of the GelSight family with the default settings: the reference frame alone sets dot
size, double or single dots, spacing, orientation and lens distortion (``GridEstimate``), on
synthetic frames of each kind with known truth and on the real frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tactinsert import _native
from tactinsert.tactile.tracking import GridEstimate, MarkerTracker, estimate_grid

# name: width, height, spacing, dot radius, double-dot gap (None: single), rotation deg, k1
KINDS = {
    "gelslim3_640x480": (640, 480, 32.0, 3.0, 8.0, 0.0, 0.0),
    "gelslim3_barrel": (640, 480, 30.0, 3.0, 8.0, 1.0, -0.06),
    "gelslim2_dense": (427, 320, 12.0, 2.2, None, -2.5, 0.0),
    "mini_320x240": (320, 240, 30.0, 2.5, None, 0.5, -0.03),
    "large_1280x960": (1280, 960, 60.0, 7.0, 14.0, 1.5, 0.0),
}


def _grid(w: int, h: int, s: float, deg: float, k1: float) -> np.ndarray:
    """A lattice rotated by ``deg`` about the image centre, barrel-distorted by ``k1`` (the
    GridEstimate convention), reaching past every edge."""
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    n = int(max(w, h) / s) // 2 + 3
    k = np.arange(-n, n + 1) * s + 0.31 * s
    u, v = np.meshgrid(k, k)
    t = np.radians(deg)
    q = np.stack([u * np.cos(t) - v * np.sin(t), u * np.sin(t) + v * np.cos(t)], -1).reshape(-1, 2)
    r2 = (q**2).sum(1, keepdims=True) / (c**2).sum()
    p = c + q * (1 + k1 * r2)
    keep = (p > -s).all(1) & (p[:, 0] < w + s) & (p[:, 1] < h + s)
    return p[keep]


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_defaults_estimate_each_sensor(kind: str):
    w, h, s, r, gap, deg, k1 = KINDS[kind]
    truth = _grid(w, h, s, deg, k1)
    img = _native.synth_frame(
        truth, width=w, height=h, spacing=s, dot_radius=r, double_gap=gap, seed=3
    )
    tr = MarkerTracker.from_reference(img)
    g = tr.grid_estimate
    assert isinstance(g, GridEstimate)
    assert g.double_dots == (gap is not None), g
    if gap is not None:
        assert abs(g.dot_gap - gap) < 0.1 * gap, g
    # The dot's radius at the ink threshold: the drawn radius plus part of its soft edge.
    assert r - 0.5 < g.dot_radius < r + 1.5, g
    assert abs(g.spacing - s) < 0.06 * s, g
    assert abs(g.angle_deg - deg) < 0.5, g
    # Radial distortion: k1 recovered to 0.01 (about 0.01 * half diagonal px at the corner).
    assert abs(g.radial_k1 - k1) < 0.01, g
    assert g.placed_fraction > 0.95 and g.fit_rms < 0.3, g
    # Every marker wholly in view is found at its place.
    d = np.linalg.norm(tr.reference.positions[:, None] - truth[None], axis=-1).min(1)
    assert d.max() < 0.3, d.max()
    ex = r + (gap or 0) / 2 + 1.5
    inside = (truth[:, 0] > ex) & (truth[:, 0] < w - 1 - ex)
    inside &= (truth[:, 1] > ex) & (truth[:, 1] < h - 1 - ex)
    assert tr.n_markers >= inside.sum()
    json.dumps(g.to_dict())  # JSON-ready


def test_estimate_grid_function_and_dict(real_data_dir: Path):
    import cv2

    img = cv2.imread(str(real_data_dir / "gelslim3" / "insertion_frame.jpg"))
    g = estimate_grid(np.ascontiguousarray(img[:, :, ::-1]))
    d = g.to_dict()
    assert d["image_size"] == [427, 320] and d["n_markers"] == g.n_markers
    assert json.loads(json.dumps(d)) == d
    assert "markers" in g.summary()


@pytest.mark.parametrize(
    "name", ["gelslim3/ref.jpg", "gelslim3/insertion_frame.jpg", "gelslim2/rectified.png"]
)
def test_real_frames_estimates(real_data_dir: Path, name: str):
    """Real frames: the estimate's spacing is the grid's steps', the rows run along x, and the
    fit of the grid explains the positions to well under a pixel."""
    import cv2

    img = cv2.imread(str(real_data_dir / name))
    g = estimate_grid(np.ascontiguousarray(img[:, :, ::-1]))
    assert g.placed_fraction > 0.95, g
    assert abs(g.column_step - g.spacing) < 0.15 * g.spacing, g
    assert abs(g.angle_deg) < 5 and abs(g.axes_angle_deg - 90) < 5, g
    assert g.fit_rms < 0.25 * g.spacing and g.fit_rms <= g.fit_rms_projective + 1e-6, g

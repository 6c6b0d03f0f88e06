"""Geometric capture (``tactinsert.sim.capture``) against independent geometry.

The truth here: a circle in a concentric hole fits within the gap, analytically; a rectangle's
largest yaw in its grown outline, by hand trigonometry; mirror images fit alike; and a dense
sampled containment test with numpy (the moved footprint's sampled outline against the sampled
outline of the opening, convex, as half-planes), which may differ from the exact test only
within its sampling's sag of the boundary.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tactinsert.sim import capture, objects, scenes

MM = 1e-3
G = scenes.side_gap("hole")


def _half_planes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.roll(poly, -1, axis=0) - poly
    keep = np.linalg.norm(d, axis=1) > 1e-12
    poly, d = poly[keep], d[keep]
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, poly)


def _opening_sampled(env: str, obj: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The opening as half-planes: the hole's outline sampled by ``n`` points, or the walls."""
    if env == "hole":
        return _half_planes(objects.footprint(obj, offset=G, n=n))
    return scenes.free_region(env, scenes.fixture_footprint(env, obj))


def _margin_sampled(obj: str, opening: tuple, err: np.ndarray, n: int) -> float:
    """How far (m) the moved sampled outline reaches beyond the sampled opening (<= 0: inside)."""
    x, y, th = err
    c, s = math.cos(th), math.sin(th)
    pts = objects.footprint(obj, n=n) @ np.array([[c, s], [-s, c]]) + np.array([x, y])
    nn, b = opening
    return float((pts @ nn.T - b).max())


def test_circle_capture_radius_is_half_the_clearance() -> None:
    a = np.linspace(0.0, 2 * math.pi, 37)
    for obj in ("cylinder", "small_bottle", "big_bottle"):
        for r, want in ((G - 1e-7, capture.FITS), (G + 1e-7, capture.BAND)):
            e = np.stack([r * np.cos(a), r * np.sin(a), 0.3 * np.sin(3 * a)], axis=1)
            assert (capture.classify("hole", obj, e) == want).all(), (obj, r)
        # the rim: the bottom face shrunk by chamfer + 0.5 mm against the hole widened by 0.5 mm
        rim = G + capture.rim_erosion(obj) + capture.RIM_EDGE_ROUNDING
        for r, want in ((rim - 1e-7, capture.BAND), (rim + 1e-7, capture.RIM)):
            e = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)
            assert (capture.classify("hole", obj, e) == want).all(), (obj, r)


def test_rectangle_largest_yaw_by_hand() -> None:
    # 40 x 30 mm cuboid centred in its hole: the corner (20, 15) mm rotated by t reaches the
    # top face 15 + g first: 25 sin(t + atan(15/20)) = 15 + g.
    t = math.asin((15 * MM + G) / (25 * MM)) - math.atan2(15, 20)
    e = np.array([[0, 0, t - 1e-7], [0, 0, t + 1e-7], [0, 0, -t + 1e-7], [0, 0, -t - 1e-7]])
    got = capture.classify("hole", "cuboid", e)
    assert list(got) == [capture.FITS, capture.BAND, capture.FITS, capture.BAND]
    # landing on the rim: the corner of the box shrunk by 0.5 mm, (19.5, 14.5) mm, reaches
    # 14.5 + g + 1.0 mm (the opening widened by the rim's rounding)
    r = math.hypot(19.5, 14.5) * MM
    t_rim = math.asin((14.5 * MM + G + 1.0 * MM) / r) - math.atan2(14.5, 19.5)
    e = np.array([[0, 0, t_rim - 1e-7], [0, 0, t_rim + 1e-7]])
    assert list(capture.classify("hole", "cuboid", e)) == [capture.BAND, capture.RIM]


@pytest.mark.parametrize("env", capture.CAPTURE_ENVIRONMENTS)
def test_mirror_images_classify_alike(env: str) -> None:
    rng = np.random.default_rng(3)
    e = rng.uniform(-1, 1, (300, 3)) * np.array([5 * MM, 5 * MM, math.radians(10)])
    for obj in objects.ALL_OBJECTS:
        a = capture.classify(env, obj, e)
        # the U wall is open at -x: only its y mirror is a symmetry of the slot
        mirrors = [np.array([1, -1, -1])]
        if env == "hole":
            mirrors += [np.array([-1, 1, -1]), np.array([-1, -1, 1])]
        for m in mirrors:
            assert (capture.classify(env, obj, e * m) == a).all(), (env, obj, m)


@pytest.mark.parametrize("env", capture.CAPTURE_ENVIRONMENTS)
def test_fits_agrees_with_a_sampled_containment(env: str) -> None:
    rng = np.random.default_rng(5)
    e = rng.uniform(-1, 1, (120, 3)) * np.array([3 * MM, 3 * MM, math.radians(8)])
    n = 1024
    for obj in objects.ALL_OBJECTS:
        exact = capture.fits(env, obj, e)
        opening = _opening_sampled(env, obj, n)
        for err, ok in zip(e, exact, strict=True):
            m = _margin_sampled(obj, opening, err, n)
            # 1024 samples: a chord's sag is at most 0.11 um on the catalogue's largest outline
            # (24 mm radius), on the outline and on the opening: 0.3 um in all, under 1 um
            if abs(m) > 1e-6:
                assert ok == (m <= 0.0), (env, obj, err, m)


def test_the_u_wall_is_open_toward_minus_x() -> None:
    e = np.array([[-5 * MM, 0.0, 0.0], [5 * MM, 0.0, 0.0], [-5 * MM, 5 * MM, 0.0]])
    got = capture.classify("u_wall", "cuboid", e)
    assert list(got) == [capture.FITS, capture.RIM, capture.RIM]


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="env"):
        capture.classify("line_wall", "cuboid", np.zeros(3))
    with pytest.raises(ValueError, match="errors"):
        capture.classify("hole", "cuboid", np.zeros((2, 2)))
    with pytest.raises(ValueError, match="errors"):
        capture.fits("hole", "cuboid", np.array([[np.nan, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="erode"):
        capture.fits("hole", "cylinder", np.zeros(3), erode=0.02)
    with pytest.raises(ValueError, match="unknown object"):
        capture.classify("hole", "teapot", np.zeros(3))


def test_capture_command_smoke(tmp_path: Path) -> None:
    out = tmp_path / "cap"
    cmd = [sys.executable, "-m", "tactinsert", "capture", "--errors", "3"]
    cmd += ["--objects", "cylinder", "--envs", "hole", "--out", str(out), "--no-progress"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    import json

    rep = json.loads((out / "capture.json").read_text())
    (row,) = rep["rows"]
    assert row["errors"] == 3 and row["fits"] + row["band"] + row["rim"] == 3
    assert (out / "capture.png").stat().st_size > 0 and (out / "capture.md").exists()

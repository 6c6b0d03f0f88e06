"""The object catalogue against the spec and hand geometry."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.sim import objects


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_names_and_order() -> None:
    assert objects.TRAINING_OBJECTS == ("cylinder", "hexagon", "ellipse", "cuboid")
    assert objects.NOVEL_OBJECTS == ("big_bottle", "small_bottle", "charger", "paper_box")
    assert tuple(o.name for o in objects.all_objects()) == objects.ALL_OBJECTS
    assert [o.novel for o in objects.all_objects()] == [False] * 4 + [True] * 4


@pytest.mark.parametrize(
    ("name", "width", "depth"),
    [
        ("cylinder", 35.0, 35.0),
        ("hexagon", 35.0, 35.0 / np.cos(np.pi / 6)),
        ("ellipse", 40.0, 30.0),
        ("cuboid", 40.0, 30.0),
        ("big_bottle", 45.0, 45.0),
        ("small_bottle", 30.0, 30.0),
        ("charger", 42.0, 26.0),
        ("paper_box", 45.0, 32.0),
    ],
)
def test_footprint_extents_match_the_spec(name: str, width: float, depth: float) -> None:
    spec = objects.get_object(name)
    assert spec.width == pytest.approx(width * 1e-3) and spec.depth == pytest.approx(depth * 1e-3)
    f = objects.footprint(name, n=512)
    assert f.dtype == np.float64 and f.ndim == 2 and f.shape[1] == 2
    assert np.ptp(f[:, 0]) == pytest.approx(spec.width, abs=2e-5)
    assert np.ptp(f[:, 1]) == pytest.approx(spec.depth, abs=2e-5)
    assert _area(f) > 0, "counter-clockwise"
    assert 0 < spec.grasp_height < spec.height and 0.06 <= spec.height <= 0.12


def test_average_width_is_about_35_mm() -> None:
    mean = np.mean([o.width for o in objects.all_objects()])
    assert 0.033 < mean < 0.042


def test_offset_footprint_is_the_parallel_curve() -> None:
    # Steiner: a convex outline grown by r has area A + P r + pi r^2.
    r = 0.003
    a = _area(objects.footprint("cuboid", r, n=4096))
    assert a == pytest.approx(0.04 * 0.03 + 2 * 0.07 * r + np.pi * r * r, rel=1e-4)
    a = _area(objects.footprint("cylinder", r, n=4096))
    assert a == pytest.approx(np.pi * (0.0175 + r) ** 2, rel=1e-5)


def test_charger_corners_are_rounded_with_6_mm() -> None:
    f = objects.footprint("charger", n=512)
    corner = f[(f[:, 0] > 0.015) & (f[:, 1] > 0.007)]
    assert len(corner) > 10
    np.testing.assert_allclose(
        np.hypot(corner[:, 0] - 0.015, corner[:, 1] - 0.007), 0.006, atol=1e-12
    )


@pytest.mark.parametrize("name", objects.ALL_OBJECTS)
def test_mesh_is_closed_convex_and_outward(name: str) -> None:
    v, f = objects.mesh(name)
    assert v.dtype == np.float64 and f.dtype == np.int32 and v.shape[1] == 3 and f.shape[1] == 3
    # Closed: every directed edge has its reverse exactly once.
    edges = {(int(a), int(b)) for t in f for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    assert len(edges) == 3 * len(f) and all((b, a) in edges for a, b in edges)
    # Outward and convex: every vertex lies behind every face plane.
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dist = np.einsum("fk,fvk->fv", n, v[None, :, :] - a[:, None, :])
    assert dist.max() < 1e-9
    spec = objects.get_object(name)
    assert v[:, 2].min() == 0.0 and v[:, 2].max() == pytest.approx(spec.height)


def test_big_bottle_chamfer_is_in_the_mesh() -> None:
    v, _ = objects.mesh("big_bottle")
    r = np.hypot(v[:, 0], v[:, 1])
    assert r[v[:, 2] == 0].max() == pytest.approx(0.0225 - 0.005)
    assert r[np.isclose(v[:, 2], 0.005)].max() == pytest.approx(0.0225)


def test_bad_names_and_arguments_raise() -> None:
    with pytest.raises(ValueError, match="valid names: cylinder"):
        objects.get_object("teapot")
    with pytest.raises(ValueError, match="offset"):
        objects.footprint("cuboid", -0.001)
    with pytest.raises(ValueError, match="n:"):
        objects.footprint("cuboid", 0.0, n=2)
    v, _ = objects.mesh("cuboid")
    with pytest.raises(ValueError):
        v[0, 0] = 1.0  # cached arrays are read-only

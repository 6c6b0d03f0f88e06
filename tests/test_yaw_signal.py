"""The yaw-signal study's helpers against known rotations, and its grasp signals against the
cell's mirror symmetry."""

import math

import numpy as np
import pytest

from tactinsert.analysis import yaw_signal as ys
from tactinsert.envs.insertion import InsertionEnv


def _rot(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_rigid_rotation_recovers_a_known_rotation_about_any_centre():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 600.0, (50, 2))
    centre = np.array([123.0, 456.0])
    moved = (pts - centre) @ _rot(2.5).T + centre + np.array([7.0, -3.0])
    # float64 rounding of 50 points of size 600: far below 1e-9 degrees
    assert ys.rigid_rotation_deg(pts, moved) == pytest.approx(2.5, abs=1e-9)
    assert ys.rigid_rotation_deg(pts, pts) == 0.0


def test_rigid_rotation_rejects_bad_shapes():
    with pytest.raises(ValueError, match="ref, cur"):
        ys.rigid_rotation_deg(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="ref, cur"):
        ys.rigid_rotation_deg(np.zeros((1, 2)), np.zeros((1, 2)))


def test_flow_rotation_of_a_rotation_field_about_the_image_centre():
    h, w, gh, gw = 480, 640, 6, 8
    ys_, xs_ = np.meshgrid(
        (np.arange(gh) + 0.5) * h / gh, (np.arange(gw) + 0.5) * w / gw, indexing="ij"
    )
    cells = np.stack([xs_, ys_], axis=-1)
    centre = np.array([w / 2, h / 2])
    flow = (cells - centre) @ _rot(-0.4).T + centre - cells
    assert ys.flow_rotation_deg(flow, (h, w)) == pytest.approx(-0.4, abs=1e-9)
    with pytest.raises(ValueError, match="flow"):
        ys.flow_rotation_deg(np.zeros((6, 8)), (h, w))


def test_error_grid_holds_each_yaw_alone_and_with_each_offset():
    grid = ys.error_grid((0.0, 5.0), 4.0)
    assert len(grid) == 10
    assert (0.0, 0.0, math.radians(5.0)) in grid
    assert (-0.004, 0.0, math.radians(5.0)) in grid
    assert (0.0, 0.004, 0.0) in grid


def test_mirrored_yaw_gives_mirrored_grasp_signals():
    """Mirroring the cell about the hand's xz plane maps (x, y, theta) to (x, -y, -theta) and the
    in-grasp rotations (rx, ry, rz) to (-rx, ry, -rz), the wrist Tz to -Tz; about the yz plane
    (-x, y, -theta) and (rx, -ry, -rz). The centred grasp and the cuboid are mirror-symmetric."""
    env = InsertionEnv(
        env="hole",
        objects="cuboid",
        obs_mode="ft",
        decide_by="truth",
        inserted_start="report",
        grasp=ys.CENTRED,
    )
    th = math.radians(3.0)

    def run(err):
        env.reset(seed=0, options={"error": err})
        return ys.attempt_signals(env)

    base = run((0.004, 0.0, th))
    assert base["blocked"] == 1.0
    in_y = run((0.004, 0.0, -th))
    in_x = run((-0.004, 0.0, -th))
    # the mirrored contacts are found in another order; the constraint solver converges to its
    # tolerance, far below the signals (0.02-0.7 degrees, 2 mN m)
    tol = dict(rel=1e-4, abs=1e-6)
    assert in_y["rx"] == pytest.approx(-base["rx"], **tol)
    assert in_y["ry"] == pytest.approx(base["ry"], **tol)
    assert in_y["rz"] == pytest.approx(-base["rz"], **tol)
    assert in_y["tz"] == pytest.approx(-base["tz"], **tol)
    assert in_x["rx"] == pytest.approx(base["rx"], **tol)
    assert in_x["ry"] == pytest.approx(-base["ry"], **tol)
    assert in_x["rz"] == pytest.approx(-base["rz"], **tol)
    assert abs(base["ry"]) > 0.1 and abs(base["rz"]) > 0.01


def test_main_writes_one_row_per_attempt_with_the_pads_rotations(tmp_path, monkeypatch):
    monkeypatch.setattr(ys, "error_grid", lambda: [(0.004, 0.0, 0.0)])
    out = tmp_path / "yaw.npz"
    assert ys.main(["--objects", "cuboid", "--grasps", "0", "--out", str(out)]) == 0
    cols = np.load(out)
    assert cols["object"].tolist() == ["cuboid"]
    assert cols["x_mm"][0] == pytest.approx(4.0)
    for k in ("markers_rot0", "markers_rot1", "flow_rot0", "flow_rot1", "shift_y0", "tz"):
        assert np.isfinite(cols[k]).all(), k
    # blocked 4 mm off in x without yaw: the object turns in the pads' plane (about the hand's y
    # axis), which the two pads, facing each other, see as rotations of opposite signs
    assert cols["blocked"][0] == 1.0
    assert np.sign(cols["markers_rot0"][0]) != np.sign(cols["markers_rot1"][0])

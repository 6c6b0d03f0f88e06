"""Scenes and the simulated robot: geometry of the fixtures and physics sanity of an attempt."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tactinsert.envs.attempt import apply_action, error_for_hand_pose, hand_pose_for_error
from tactinsert.sim import objects, scenes
from tactinsert.sim.robot import Grasp, MujocoRobot

ENVS = scenes.ENVIRONMENTS
OBJS = objects.ALL_OBJECTS


def _inside_box(p: np.ndarray, box: tuple) -> bool:
    (cx, cy, _), (hx, hy, _), yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    d = p - np.array([cx, cy])
    u, v = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    return abs(u) <= hx and abs(v) <= hy


@pytest.mark.parametrize("obj", OBJS)
def test_hole_is_the_grown_footprint(obj: str) -> None:
    """Points inside the grown outline are free; points 0.5 mm outside it are in the plate."""
    c = scenes.side_gap("hole")
    grown = objects.footprint(obj, offset=c, n=scenes.HOLE_SEGMENTS)
    boxes = scenes.fixture_boxes("hole", grown)
    inner = objects.footprint(obj, offset=c - 0.0003, n=64)
    outer = objects.footprint(obj, offset=c + 0.0005, n=64)
    assert not any(_inside_box(p, b) for p in inner for b in boxes)
    assert all(any(_inside_box(p, b) for b in boxes) for p in outer)


def test_side_gap_is_half_the_clearance_of_two_sided_fixtures() -> None:
    # the paper's 3 mm clearance is across the opening: 1.5 mm each side; one-sided walls 1 mm
    assert scenes.side_gap("hole") == pytest.approx(0.0015)
    assert scenes.side_gap("u_wall") == pytest.approx(0.0015)
    assert scenes.side_gap("line_wall") == scenes.side_gap("corner_wall") == pytest.approx(0.001)
    with pytest.raises(ValueError, match="env"):
        scenes.side_gap("peg")


@pytest.mark.parametrize("env", ["line_wall", "corner_wall", "u_wall"])
def test_walls_sit_at_the_clearance(env: str) -> None:
    fp = objects.footprint("cuboid")
    boxes = scenes.fixture_boxes(env, fp)
    c = scenes.side_gap(env)
    xmax, ymax, ymin = fp[:, 0].max(), fp[:, 1].max(), fp[:, 1].min()
    # +x wall's face, and the free directions
    assert _inside_box(np.array([xmax + c + 1e-4, 0.0]), boxes[0])
    assert not any(_inside_box(np.array([xmax + c - 1e-4, 0.0]), b) for b in boxes)
    assert not any(_inside_box(np.array([-0.05, 0.0]), b) for b in boxes)  # -x always open
    hits_py = any(_inside_box(np.array([0.0, ymax + c + 1e-4]), b) for b in boxes)
    hits_my = any(_inside_box(np.array([0.0, ymin - c - 1e-4]), b) for b in boxes)
    assert hits_py == (env in ("corner_wall", "u_wall"))
    assert hits_my == (env == "u_wall")
    assert len(boxes) == {"line_wall": 1, "corner_wall": 2, "u_wall": 3}[env]


@pytest.mark.parametrize("env", ENVS)
def test_every_scene_compiles(env: str) -> None:
    for obj in OBJS:
        m = mujoco.MjModel.from_xml_string(scenes.scene_xml(env, obj))
        assert m.nmocap == 1 and m.njnt == 6 and m.nsensor == 2


def test_scene_command_writes_a_loadable_scene(tmp_path: Path) -> None:
    from tactinsert.cli import main

    out = tmp_path / "scene.xml"
    assert main(["scene", "--env", "hole", "--object", "cuboid", "--out", str(out)]) == 0
    m = mujoco.MjModel.from_xml_path(str(out))
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object") >= 0
    assert main(["scene", "--env", "hole", "--object", "teapot", "--out", str(out)]) == 1


def test_bad_env_is_rejected() -> None:
    with pytest.raises(ValueError, match="line_wall"):
        scenes.scene_xml("ring", "cuboid")


@pytest.fixture(scope="module")
def robots() -> dict[str, MujocoRobot]:
    return {env: MujocoRobot(env=env) for env in ENVS}


def _attempt(
    robot: MujocoRobot, obj: str, error: tuple[float, float, float], grasp: Grasp | None = None
):
    robot.grasp(obj, grasp or Grasp())
    return robot.attempt(hand_pose_for_error(np.array(error), robot.hand_from_object_planar()))


@pytest.mark.parametrize("env", ENVS)
def test_zero_error_inserts_every_object(robots: dict[str, MujocoRobot], env: str) -> None:
    for obj in OBJS:
        rec = _attempt(robots[env], obj, (0.0, 0.0, 0.0))
        assert rec.inserted and not rec.unstable, (env, obj, rec.depth)
        assert not rec.slip_truth
        assert np.abs(rec.ft).max() < 0.05  # no contact, tared F/T stays at zero


# 5 mm toward each wall (the big bottle's 5 mm chamfer guides it in at 5 mm: tested at 9 mm)
TOWARD = {
    "line_wall": [(1, 0)],
    "corner_wall": [(1, 0), (0, 1)],
    "u_wall": [(1, 0), (0, 1), (0, -1)],
    "hole": [(1, 0), (-1, 0), (0, 1), (0, -1)],
}


@pytest.mark.parametrize("env", ENVS)
def test_error_toward_a_wall_blocks(robots: dict[str, MujocoRobot], env: str) -> None:
    for obj in OBJS:
        mag = 0.009 if obj == "big_bottle" else 0.005
        for dx, dy in TOWARD[env]:
            rec = _attempt(robots[env], obj, (dx * mag, dy * mag, 0.0))
            assert not rec.inserted and not rec.unstable, (env, obj, dx, dy, rec.depth)
            assert rec.depth < 0.002


@pytest.mark.parametrize("env", ["line_wall", "corner_wall", "u_wall"])
def test_error_away_from_the_walls_inserts(robots: dict[str, MujocoRobot], env: str) -> None:
    rec = _attempt(robots[env], "cuboid", (-0.006, 0.0, 0.0))
    assert rec.inserted
    if env == "line_wall":
        assert _attempt(robots[env], "cuboid", (0.0, 0.006, 0.0)).inserted


def test_chamfer_guides_the_big_bottle_in(robots: dict[str, MujocoRobot]) -> None:
    # 4 mm off: its 22.5 mm radius overlaps the 24 mm hole by 2.5 mm, within the 5 mm chamfer's
    # reach. The farther the start, the longer the chamfer slides on the rim and the less deep
    # the bottle gets in the 0.5 s window (4.69 mm from 3 mm off, 3.86 mm from 5 mm: short of
    # the 4 mm insertion depth with rigid contacts).
    rec = _attempt(robots["hole"], "big_bottle", (0.004, 0.0, 0.0))
    assert rec.inserted and rec.deflection[-1, 1] < -0.0003  # pushed back toward the centre


def test_rotation_blocks_the_paper_box_in_the_hole(robots: dict[str, MujocoRobot]) -> None:
    # 45 x 32 mm box in a 51 x 38 mm hole: at 10 deg its y half-extent is 19.7 mm > 19 mm
    assert not _attempt(robots["hole"], "paper_box", (0.0, 0.0, math.radians(10.0))).inserted
    assert _attempt(robots["hole"], "paper_box", (0.0, 0.0, math.radians(3.0))).inserted


@pytest.mark.parametrize("env", ["u_wall", "hole"])
def test_mirror_in_grasp_rotation_flips(robots: dict[str, MujocoRobot], env: str) -> None:
    """Flip the x error: the in-plane rotation (about the pads' normal) flips sign."""
    for obj in ("cuboid", "cylinder", "ellipse"):
        if env == "u_wall":  # open at -x: mirror across y instead (+y and -y walls)
            a = _attempt(robots[env], obj, (0.0, 0.005, 0.0)).deflection[-1]
            b = _attempt(robots[env], obj, (0.0, -0.005, 0.0)).deflection[-1]
            assert abs(a[4]) > math.radians(0.2)  # tilt between the pads (about hand x)
            assert a[4] == pytest.approx(-b[4], rel=0.05, abs=1e-4)
            continue
        # blocked at 4, 5.5 and 6 mm: the rotation's size depends on where the bottom lands on
        # the plate's edge (0.15 to 0.6 degrees with rigid contacts); the mirror flips it every
        # time. (At exactly
        # y = 0 a round bottom on the round rim balances on a ridge: at -5 mm the cylinder slides
        # off it sideways, Fy 0.9 N, and at +5 mm it does not, an unstable equilibrium that
        # rounding decides; the errors here stay clear of it.)
        turned = 0.0
        for ex in (0.004, 0.0055, 0.006):
            plus = _attempt(robots[env], obj, (ex, 0.0, 0.0)).deflection[-1]
            minus = _attempt(robots[env], obj, (-ex, 0.0, 0.0)).deflection[-1]
            assert plus[5] == pytest.approx(-minus[5], rel=0.1, abs=1e-4), (obj, ex)
            assert plus[1] == pytest.approx(-minus[1], rel=0.1, abs=1e-5), (obj, ex)
            turned = max(turned, abs(plus[5]))
        # not vacuous: ten times the mirror assertions' absolute tolerance (1e-4 rad)
        assert turned > 10 * 1e-4, obj


def test_blocked_descent_slips_at_the_grip_friction(robots: dict[str, MujocoRobot]) -> None:
    """Blocked: the object slips up in the grasp once the vertical force reaches mu * 2 * F."""
    ph = robots["hole"].physics
    for force in (6.0, 12.0):
        rec = _attempt(robots["hole"], "cuboid", (0.005, 0.005, 0.0), Grasp(force=force))
        limit = ph.grip_friction * 2 * force
        assert rec.slip_truth
        assert abs(rec.ft[-1, 2]) == pytest.approx(limit, rel=0.15)
        # gel shear at the limit: limit / k_shear (a few mm under a few newtons)
        gel_z = rec.deflection[-1, 3] - rec.deflection[-1, 0]
        assert gel_z == pytest.approx(limit / ph.k_shear, rel=0.15)


def test_timestep_is_converged(robots: dict[str, MujocoRobot]) -> None:
    fine = MujocoRobot(
        env="hole", physics=dataclasses.replace(scenes.GraspPhysics(), timestep=1.0 / 1920.0)
    )
    for err in [(0.005, 0.0, 0.0), (0.004, -0.003, 0.1)]:
        a = _attempt(robots["hole"], "ellipse", err)
        b = _attempt(fine, "ellipse", err)
        assert a.inserted == b.inserted
        assert abs(a.deflection[-1, 0] - b.deflection[-1, 0]) < 5e-4  # slip is path dependent
        assert np.abs(a.deflection[-1] - b.deflection[-1])[1:4].max() < 2e-4
        assert np.abs(a.deflection[-1] - b.deflection[-1])[4:].max() < math.radians(0.3)


def test_pad_frames_follow_the_contract(robots: dict[str, MujocoRobot]) -> None:
    """Rest pose in each pad: the object's surface is indented (z < 0 at the contact)."""
    r = robots["hole"]
    r.grasp("cuboid", Grasp(force=10.0))
    rest = r.rest_pad_poses()
    depth = objects.get_object("cuboid").depth
    # the object frame origin is depth/2 - indentation behind the gel surface, 60 mm down
    for p in range(2):
        assert rest[p, 2] == pytest.approx(
            depth / 2 - 10.0 / r.descent.gel_normal_stiffness, abs=1e-6
        )
        assert rest[p, 1] == pytest.approx(
            objects.get_object("cuboid").grasp_height, abs=1e-9
        )  # rows down
    # the pads look at the object from opposite sides: their x axes are mirrored
    assert rest[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_unstable_simulation_is_flagged() -> None:
    bad = MujocoRobot(
        env="hole",
        physics=dataclasses.replace(
            scenes.GraspPhysics(), timestep=0.05, k_normal=8e6, k_shear=3e6
        ),
    )
    rec = _attempt(bad, "cuboid", (0.005, 0.0, 0.0))
    assert rec.unstable and not rec.inserted
    assert np.isfinite(rec.pad_poses).all() and np.isfinite(rec.ft).all()


def test_action_moves_in_the_gripper_frame() -> None:
    off = (0.001, -0.0005)
    err = np.array([0.002, 0.001, math.radians(90.0)])
    new = apply_action(err, np.array([0.001, 0.0, 0.0]), off)
    # gripper x at 90 deg yaw is world +y
    assert new[:2] == pytest.approx(err[:2] + [0.0, 0.001], abs=1e-12)
    back = error_for_hand_pose(hand_pose_for_error(err, off), off)
    assert back == pytest.approx(err)
    # rotating about the hand axis swings the object's offset around it
    rot = apply_action(np.zeros(3), np.array([0.0, 0.0, math.pi]), off)
    assert rot[:2] == pytest.approx([-2 * off[0], -2 * off[1]], abs=1e-12)

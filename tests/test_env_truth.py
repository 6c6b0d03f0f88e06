"""InsertionEnv's truth and its Gymnasium semantics.

The truth: an attempt inserts only when the object entered the opening. Whether an error puts the
object's bottom outline on the fixture is computed here from the catalogue's footprint polygons
with numpy (the hole's opening is the footprint grown by ``side_gap("hole")``), independently of
the simulator. Then the start-of-episode rules: errors beyond the episode's bounds are refused,
a start whose first attempt inserts is drawn again ("redraw") or reported ("report"), and the env
behaves under Gymnasium's wrappers, vector envs and registry as a plain client expects.
"""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import tactinsert.envs.insertion  # (importing tactinsert registers tactinsert/Insertion-v0)
from tactinsert.envs.attempt import hand_pose_for_error
from tactinsert.envs.config import InsertedAtReset
from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim import objects, scenes
from tactinsert.sim.robot import DescentConfig, Grasp, GraspVariation, MujocoRobot

NO_NOISE = GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)
ROUND = ("cylinder", "big_bottle", "small_bottle")  # a yaw error moves no point of the outline
EDGE_MM = 11.0  # within the 12 mm bound
EDGE_DEG = 14.0  # within the 15 degree bound
# The grasp is compliant: under the edge's push the object shears and turns in the grasp and can
# slide in from a small overlap. An outline that lands on the plate by more than the side gap
# needs the grasp to move it by more than the clearance the hole leaves around it.
DEEP_MM = 1.5


def _half_planes(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals and offsets of a counter-clockwise convex polygon's edges."""
    d = np.roll(poly, -1, axis=0) - poly
    keep = np.linalg.norm(d, axis=1) > 1e-12
    poly, d = poly[keep], d[keep]
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, poly)


def overlap_mm(obj: str, error: tuple[float, float, float]) -> float:
    """How far (mm) the object's bottom outline at ``error`` reaches beyond the hole's opening
    (negative: it fits with that margin)."""
    x, y, th = error
    c, s = math.cos(th), math.sin(th)
    pts = objects.footprint(obj) @ np.array([[c, s], [-s, c]]) + np.array([x, y])
    opening = objects.footprint(obj, offset=scenes.side_gap("hole"), n=scenes.HOLE_SEGMENTS)
    n, b = _half_planes(opening)
    return float((pts @ n.T - b).max() * 1e3)


EDGE_ERRORS = [
    (EDGE_MM * 1e-3, 0.0, 0.0),
    (-EDGE_MM * 1e-3, 0.0, 0.0),
    (0.0, EDGE_MM * 1e-3, 0.0),
    (0.0, -EDGE_MM * 1e-3, 0.0),
]
YAW = (0.0, 0.0, math.radians(EDGE_DEG))


def _cases(obj: str) -> list[tuple[float, float, float]]:
    yawed = [YAW] if obj not in ROUND and overlap_mm(obj, YAW) > DEEP_MM else []
    return EDGE_ERRORS + yawed


def test_the_geometry_puts_every_edge_error_on_the_plate() -> None:
    """The hand computation behind the cases: 11 mm off lands 9.5 mm of the outline on the plate
    (11 mm less the 1.5 mm gap); a 14 degree yaw lands the corners of the boxes on it by more than
    the gap, the hexagon's by a fraction of a mm, and the ellipse still fits (no case for those
    two: the compliant grasp may turn the hexagon in)."""
    for obj in objects.ALL_OBJECTS:
        for err in EDGE_ERRORS:
            # the hole's round outlines (and corners) are 24-gons: 0.1 mm of chord either way
            assert 9.4 < overlap_mm(obj, err) < 9.7, (obj, err)
        assert overlap_mm(obj, (0.0, 0.0, 0.0)) < -1.0  # the gap all round, less the chords
    deep = {o for o in objects.ALL_OBJECTS if o not in ROUND and overlap_mm(o, YAW) > DEEP_MM}
    assert deep == {"cuboid", "charger", "paper_box"}
    assert 0.0 < overlap_mm("hexagon", YAW) < 1.0 and overlap_mm("ellipse", YAW) < 0.0


@pytest.fixture(scope="module")
def envs() -> dict[str, InsertionEnv]:
    return {
        "truth": InsertionEnv(
            env="hole", obs_mode="ft", decide_by="truth", grasp=NO_NOISE, inserted_start="report"
        ),
        "detector": InsertionEnv(
            env="hole",
            obs_mode="ft",
            decide_by="detector",
            grasp=NO_NOISE,
            render_all_frames=False,
            inserted_start="report",
        ),
    }


@pytest.mark.parametrize("decide_by", ["truth", "detector"])
@pytest.mark.parametrize("obj", objects.ALL_OBJECTS)
def test_edge_errors_are_blocked_and_zero_inserts(
    envs: dict[str, InsertionEnv], decide_by: str, obj: str
) -> None:
    env = envs[decide_by]
    for err in _cases(obj):
        _, info = env.reset(seed=0, options={"object": obj, "error": err})
        assert not info["success"] and info["blocked_truth"], (obj, err, decide_by)
        assert not info["done_at_reset"]
    _, info = env.reset(seed=0, options={"object": obj, "error": (0.0, 0.0, 0.0)})
    assert info["success"] and not info["blocked_truth"] and info["done_at_reset"], obj


@pytest.mark.parametrize(
    ("env_name", "err"), [("hole", (0.08, 0.0, 0.0)), ("line_wall", (0.08, 0.0, 0.0))]
)
def test_an_object_beside_the_fixture_is_not_inserted(env_name: str, err: tuple) -> None:
    """80 mm off the object misses the fixture and drops past its top, deeper than the insertion
    depth: the depth alone would call it inserted; it is outside the opening (the hole's, or the
    free side of the wall)."""
    robot = MujocoRobot(env=env_name)
    robot.grasp("cuboid", Grasp())
    rec = robot.attempt(hand_pose_for_error(np.array(err), robot.hand_from_object_planar()))
    assert not rec.unstable
    assert rec.depth >= DescentConfig().insert_depth  # it went down past the fixture top
    assert not rec.inserted


@pytest.mark.parametrize(
    "err",
    [(0.0121, 0.0, 0.0), (0.0, -0.013, 0.0), (0.0, 0.0, math.radians(15.5)), (0.08, 0.0, 0.0)],
)
def test_reset_refuses_errors_beyond_the_bounds(err: tuple) -> None:
    env = InsertionEnv(env="hole", obs_mode="ft", decide_by="truth")
    with pytest.raises(ValueError, match=r"options\['error'\].*12 mm.*15 deg"):
        env.reset(seed=0, options={"object": "cuboid", "error": err})


@pytest.mark.parametrize("field", ["xy_range", "theta_range"])
@pytest.mark.parametrize("value", [1.0, -1.0, math.nan, math.inf, "wide"])
def test_ranges_are_refused_by_name(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"{field}: expected a finite number in \[0, "):
        InsertionEnv(env="hole", obs_mode="ft", decide_by="truth", **{field: value})


def test_ranges_at_the_bounds_are_accepted() -> None:
    env = InsertionEnv(obs_mode="ft", decide_by="truth", xy_range=0.012, theta_range=0.0)
    assert env.config.xy_range == 0.012 and env.config.theta_range == 0.0


# ------------------------------------------------------------------ inserted starts
CHEAP = {"env": "hole", "objects": "cuboid", "obs_mode": "ft", "decide_by": "truth"}
TINY = {"xy_range": 0.0005, "theta_range": math.radians(0.5)}  # every start inserts
# about half the starts insert: the cuboid slides in from under about 3 mm and 6 degrees
HALF = {"xy_range": 0.003, "theta_range": math.radians(5.0)}


def test_redraw_returns_an_episode_that_is_not_over() -> None:
    report = InsertionEnv(**CHEAP, **HALF, inserted_start="report")
    redraw = InsertionEnv(**CHEAP, **HALF)
    seed = next(s for s in range(40) if report.reset(seed=s)[1]["done_at_reset"])
    _, info = redraw.reset(seed=seed)
    assert info["inserted_starts"] >= 1 and not info["done_at_reset"] and not info["success"]
    assert info["attempts"] == 1  # the episode's own attempts; the redrawn ones are not counted
    _, _, term, trunc, info = redraw.step(np.zeros(3, np.float32))
    assert info["attempts"] == 2


def test_report_returns_done_at_reset_and_step_raises() -> None:
    env = InsertionEnv(**CHEAP, **TINY, inserted_start="report")
    _, info = env.reset(seed=0)
    assert info["success"] and info["done_at_reset"] and info["inserted_starts"] == 0
    with pytest.raises(RuntimeError, match="ended at reset"):
        env.step(np.zeros(3, np.float32))


def test_redraw_of_a_given_inserting_error_raises() -> None:
    env = InsertionEnv(**CHEAP)
    with pytest.raises(InsertedAtReset, match="inserted_start='report'"):
        env.reset(seed=0, options={"error": (0.0, 0.0, 0.0)})
    assert issubclass(InsertedAtReset, RuntimeError)
    with pytest.raises(RuntimeError, match="call reset"):  # no episode was started
        env.step(np.zeros(3, np.float32))


def test_redraw_gives_up_when_every_start_inserts(monkeypatch: pytest.MonkeyPatch) -> None:
    # five attempts, not a hundred
    monkeypatch.setattr(tactinsert.envs.insertion, "MAX_START_DRAWS", 5)
    env = InsertionEnv(**CHEAP, **TINY)
    with pytest.raises(RuntimeError, match="5 starts drawn in a row.*inserted_start='report'"):
        env.reset(seed=0)


def test_inserted_start_is_checked() -> None:
    with pytest.raises(ValueError, match="inserted_start: expected one of"):
        InsertionEnv(**CHEAP, inserted_start="skip")


def test_record_episode_statistics_sees_no_empty_episode() -> None:
    """Under Gymnasium's own episode statistics every episode has at least one step, and every
    step before the end made an attempt (no action was ignored)."""
    env = gym.wrappers.RecordEpisodeStatistics(InsertionEnv(**CHEAP, **HALF))
    rng = np.random.default_rng(0)
    redrawn = 0
    for seed in range(8):
        _, info = env.reset(seed=seed)
        redrawn += info["inserted_starts"]
        assert not info["done_at_reset"]
        steps = 0
        while True:
            _, _, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 3).astype(np.float32))
            steps += 1
            if not info["failed"]:
                assert info["attempts"] == steps + 1
            if term or trunc:
                break
        assert info["episode"]["l"] == steps >= 1
    assert redrawn >= 1  # the ranges make inserting starts, and they were drawn again


def test_vector_env_matches_single_envs() -> None:
    seeds = [5, 6]
    envs = gym.make_vec("tactinsert/Insertion-v0", num_envs=2, vectorization_mode="sync", **CHEAP)
    singles = [gym.make("tactinsert/Insertion-v0", **CHEAP) for _ in seeds]
    vobs, vinfo = envs.reset(seed=seeds)
    outs = [e.reset(seed=s) for e, s in zip(singles, seeds, strict=True)]
    live = [True, True]
    rng = np.random.default_rng(1)

    def same(vobs, vinfo, outs) -> None:
        for i, (obs, info) in enumerate(outs):
            if not live[i]:
                continue
            assert np.array_equal(vobs[i], obs)  # the same code path: bit-identical
            for k, v in info.items():
                assert np.array_equal(np.asarray(vinfo[k][i]), np.asarray(v)), k

    same(vobs, vinfo, outs)
    for _ in range(3):
        acts = rng.uniform(-0.5, 0.5, (2, 3)).astype(np.float32)
        vobs, vr, vterm, vtrunc, vinfo = envs.step(acts)
        outs = []
        for i, e in enumerate(singles):
            if not live[i]:
                outs.append((None, None))
                continue
            obs, r, term, trunc, info = e.step(acts[i])
            assert (r, term, trunc) == (vr[i], vterm[i], vtrunc[i])
            outs.append((obs, info))
        same(vobs, vinfo, outs)
        live = [lv and not (vterm[i] or vtrunc[i]) for i, lv in enumerate(live)]
    envs.close()


def test_gym_make_in_a_fresh_interpreter() -> None:
    """Gymnasium 1.x loads no plugins: the "module:id" form imports tactinsert itself."""
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'tactinsert' not in sys.modules\n"
        "env = gym.make('tactinsert:tactinsert/Insertion-v0', obs_mode='ft', decide_by='truth')\n"
        "print(env.spec.max_episode_steps)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "15"


def test_time_limit_and_the_envs_truncation_agree() -> None:
    """The registered TimeLimit (15 steps) and the env's truncation after 15 attempts, the reset's
    included: a blocked episode is truncated by the env after 14 steps, before the limit."""
    env = gym.make("tactinsert/Insertion-v0", **CHEAP, grasp=NO_NOISE)
    assert env.spec.max_episode_steps == 15
    env.reset(seed=0, options={"error": (0.0, -0.005, 0.0)})
    for k in range(1, 15):
        _, _, term, trunc, info = env.step(np.zeros(3, np.float32))
        assert not term and trunc == (k == 14), k
    assert info["attempts"] == 15

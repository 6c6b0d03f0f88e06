"""InsertionEnv: the Gymnasium contract, scripted episodes computed by hand, actions, seeding.

These use ``obs_mode="ft", decide_by="truth"`` (physics only, no tactile rendering) so that every
environment x object combination runs quickly; ``tests/test_env_tactile.py`` covers the tactile
modes and the slip detector.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tactinsert  # noqa: F401  (registers tactinsert/Insertion-v0)
from tactinsert.envs.config import ACTION_SCALE, InsertedAtReset
from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim import objects, scenes
from tactinsert.sim.robot import GraspVariation

CHEAP = {"obs_mode": "ft", "decide_by": "truth"}


@pytest.mark.parametrize("env_name", scenes.ENVIRONMENTS)
def test_check_env_every_object_ft_truth(env_name: str) -> None:
    for obj in objects.ALL_OBJECTS:
        env = InsertionEnv(env=env_name, objects=obj, **CHEAP)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # Gymnasium's checker passes without a warning
            check_env(env, skip_render_check=True)
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        assert info["object"] == obj and info["env"] == env_name


def test_registered_and_made_with_kwargs() -> None:
    env = gym.make("tactinsert/Insertion-v0", env="u_wall", objects=("cuboid",), **CHEAP)
    obs, info = env.reset(seed=0)
    assert obs.shape == (32, 5) and obs.dtype == np.float32
    assert info["env"] == "u_wall" and info["attempts"] == 1
    assert env.action_space.shape == (3,)
    assert env.spec.max_episode_steps == 15
    env.close()


NO_NOISE = GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)


def _hole(**kw: object) -> InsertionEnv:
    """Hole + cuboid with a centred grasp: the object turns about its own axis (hand maths).
    Scripted starts may insert at reset: they are reported (``inserted_start="report"``)."""
    kw = {"inserted_start": "report", **kw}
    return InsertionEnv(env="hole", objects="cuboid", grasp=NO_NOISE, **CHEAP, **kw)


def test_scripted_success_reward_by_hand() -> None:
    env = _hole()
    _, info = env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    assert not info["success"] and info["blocked_truth"] and info["attempts"] == 1
    # move -5 mm in x (theta = 0, so the gripper frame is the target frame): error 0
    obs, r, term, trunc, info = env.step(np.array([-0.005 / ACTION_SCALE[0], 0.0, 0.0]))
    assert info["error"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert info["success"] and term and not trunc and info["attempts"] == 2
    assert r == pytest.approx(5.0 - 0.0 - 1.0 + 10.0)  # e: 5 -> 0, P = 1, R_s = 10


def test_scripted_failure_by_bounds() -> None:
    env = _hole()
    env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    _, r1, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0]))  # +6 mm -> 11 mm, blocked
    assert info["error"][0] == pytest.approx(0.011)
    assert r1 == pytest.approx(5.0 - 11.0 - 1.0) and not term and not trunc
    obs, r2, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0]))  # 17 mm > 12 mm: failed
    assert term and not trunc and info["failed"] and not info["success"]
    assert r2 == pytest.approx(11.0 - 17.0 - 1.0)
    assert info["attempts"] == 2  # no attempt beyond the bounds
    assert not obs.any()
    with pytest.raises(RuntimeError, match="call reset"):  # the episode is over
        env.step(np.zeros(3))
    _, info = env.reset(seed=0, options={"error": (0.0, 0.0, 0.0)})
    assert info["success"]


def test_scripted_rotation_bound() -> None:
    env = _hole()
    env.reset(seed=0, options={"error": (0.0, 0.005, math.radians(8.0))})
    _, r, term, _, info = env.step(np.array([0.0, 0.0, 0.8]))  # +8 deg -> 16 deg > 15
    assert term and info["failed"]
    assert info["error"][2] == pytest.approx(math.radians(16.0))
    e0, e1 = math.hypot(5.0, 8.0), math.hypot(5.0, 16.0)
    assert r == pytest.approx(e0 - e1 - 1.0)


def test_scripted_truncation_after_15_attempts() -> None:
    env = _hole()
    _, info = env.reset(seed=0, options={"error": (0.0, -0.005, 0.0)})
    rewards, flags = [], []
    for _ in range(14):
        _, r, term, trunc, info = env.step(np.zeros(3))
        rewards.append(r)
        flags.append((term, trunc))
    assert rewards == pytest.approx([-1.0] * 14)
    assert flags[:-1] == [(False, False)] * 13 and flags[-1] == (False, True)
    assert info["attempts"] == 15
    with pytest.raises(RuntimeError, match="episode has ended"):
        env.step(np.zeros(3))


def test_step_before_the_first_reset_says_so() -> None:
    env = _hole()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_success_at_reset_is_reported_and_the_episode_takes_no_step() -> None:
    env = _hole()
    _, info = env.reset(seed=0, options={"error": (0.0, 0.0, 0.0)})
    assert info["success"] and info["done_at_reset"] and info["attempts"] == 1
    assert info["inserted_starts"] == 0
    with pytest.raises(RuntimeError, match="ended at reset"):
        env.step(np.array([0.5, 0.5, 0.5]))
    # the default mode cannot draw a given error again
    with pytest.raises(InsertedAtReset, match="inserted_start='report'"):
        _hole(inserted_start="redraw").reset(seed=0, options={"error": (0.0, 0.0, 0.0)})


def test_actions_nan_rejected_out_of_range_clipped() -> None:
    env = _hole()
    env.reset(seed=0, options={"error": (0.002, 0.006, 0.0)})
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    _, _, _, _, info = env.step(np.array([-7.0, 0.0, 0.0]))  # clipped to -1: -6 mm
    assert info["error"][0] == pytest.approx(0.002 - 0.006)


def test_reset_samples_in_the_ranges_and_is_reproducible() -> None:
    a, b = _hole(xy_range=0.005), _hole(xy_range=0.005)
    errs = []
    for s in range(12):
        _, ia = a.reset(seed=s)
        _, ib = b.reset(seed=s)
        assert np.array_equal(ia["error"], ib["error"])
        errs.append(ia["error"])
    errs = np.array(errs)
    assert np.abs(errs[:, :2]).max() <= 0.005 and np.abs(errs[:, 2]).max() <= math.radians(10.0)
    assert len({tuple(e) for e in errs}) == 12


def test_options_switch_env_and_object_without_recompiling() -> None:
    env = InsertionEnv(
        env="line_wall", objects=objects.TRAINING_OBJECTS, inserted_start="report", **CHEAP
    )
    for e in scenes.ENVIRONMENTS:
        for o in ("cuboid", "cylinder"):
            _, info = env.reset(seed=1, options={"env": e, "object": o, "error": (0.0, 0.0, 0.0)})
            assert info["env"] == e and info["object"] == o and info["success"]
    assert env.compiled_models == 8
    for e in scenes.ENVIRONMENTS:
        env.reset(seed=2, options={"env": e, "object": "cuboid"})
    assert env.compiled_models == 8


def test_unstable_physics_ends_the_episode_with_a_flag() -> None:
    # a stiff grasp at a 50 ms step blows up at the first contact (blocked at 5 mm)
    ph = dataclasses.replace(scenes.GraspPhysics(), timestep=0.05, k_normal=8e6, k_shear=3e6)
    env = InsertionEnv(env="hole", objects="cuboid", physics=ph, inserted_start="report", **CHEAP)
    obs, info = env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    assert info["unstable"] and not info["success"] and info["done_at_reset"]
    assert np.isfinite(obs).all() and not obs.any()
    with pytest.raises(RuntimeError, match="ended at reset"):
        env.step(np.zeros(3))
    # the default mode cannot draw a given error again, and says so
    redraw = InsertionEnv(env="hole", objects="cuboid", physics=ph, **CHEAP)
    with pytest.raises(InsertedAtReset, match="blew up"):
        redraw.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})


def test_ft_observation_reads_the_contact() -> None:
    env = _hole()
    obs, _ = env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    # blocked at +x: the wall pushes the object toward -x and up; the wrist feels it
    assert obs[-1, 2] < -1.0  # Fz (tared)
    assert abs(obs[0]).max() < 0.05  # first sample is the tare
    obs, _ = env.reset(seed=0, options={"error": (0.0, 0.0, 0.0)})
    assert np.abs(obs).max() < 0.05


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs(mode: str) -> None:
    envs = gym.make_vec(
        "tactinsert/Insertion-v0",
        num_envs=2,
        vectorization_mode=mode,
        vector_kwargs={"context": "spawn"} if mode == "async" else {},
        env="hole",
        **CHEAP,
    )
    obs, info = envs.reset(seed=[5, 6])
    assert obs.shape == (2, 32, 5)
    assert info["error"].shape == (2, 3)
    obs, r, term, trunc, info = envs.step(np.zeros((2, 3), np.float32))
    assert obs.shape == (2, 32, 5) and r.shape == (2,)
    envs.close()


def test_sensor_gel_friction_is_the_grasps() -> None:
    """One gel/object interface, one friction: the sensor slips at the grasp's ratio."""
    from tactinsert.envs.config import sensor_config_for
    from tactinsert.tactile.sensor_model import SensorConfig

    ph = dataclasses.replace(scenes.GraspPhysics(), grip_friction=0.4)
    assert sensor_config_for(ph).friction == pytest.approx(0.4)
    # a config's own friction is read as a scale of the grasp's (domain randomisation)
    scaled = SensorConfig(friction=1.2 * SensorConfig().friction)
    assert sensor_config_for(ph, scaled).friction == pytest.approx(0.48)
    env = InsertionEnv(obs_mode="flow", physics=ph, render_all_frames=False)
    assert env.sensor.sim.config.friction == pytest.approx(0.4)


def _shear_bounce_mm(env: InsertionEnv, seed: int) -> float:
    """Total downward excursion (mm) of the gel's vertical shear over the 30 frames: zero for a
    shear that ramps up to the grip's friction limit and stays there."""
    env.reset(seed=seed)
    d = np.asarray(env.last_attempt.record.deflection)
    dz = np.diff(d[:, 3] - d[:, 0]) * 1000.0
    return float(-dz[dz < 0].sum())


def test_blocked_cuboid_does_not_bounce_on_the_hole_corner() -> None:
    """Seeds 360-379 (cuboid, grasp varied), blocked on the hole's edge: the gel shear ramps to
    the friction limit and stays; it never goes down by more than 1 mm summed over the press (a
    bounce: contacts lost and regained between steps, the object tapping on the rim)."""
    env = InsertionEnv(env="hole", objects="cuboid", obs_mode="ft", inserted_start="report")
    fine = np.array([_shear_bounce_mm(env, s) for s in range(360, 380)])
    assert fine.max() < 1.0, fine

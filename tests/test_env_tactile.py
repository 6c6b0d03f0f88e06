"""InsertionEnv with the tactile sensors: the flow and rgb modes, the slip detector, the mirror
symmetry of the flow, and the replay sensor on recorded (simulated and real) frames.

check_env runs on all 96 environment x object x observation-mode combinations (marked slow, about
1.5 min here); ``tests/test_env.py`` also runs it on every environment x object in the cheap ``ft``
mode decided by the truth. Most tests render only the 12 kept frames (``render_all_frames=False``);
``test_rgb_observation_is_the_downsampled_frames`` uses the full 30-frame window.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from tactinsert.envs.config import FLOW_GRID
from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim import objects, scenes
from tactinsert.sim.robot import GraspVariation
from tactinsert.tactile.sensors import ReplaySensor, TrackingPath

NO_NOISE = GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)


@pytest.fixture(scope="module")
def flow_env() -> InsertionEnv:
    """Given starts that insert at once are reported (``info["done_at_reset"]``), not refused."""
    return InsertionEnv(
        env="hole",
        obs_mode="flow",
        grasp=NO_NOISE,
        render_all_frames=False,
        keep_rgb="all",
        inserted_start="report",
    )


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["flow", "rgb", "ft"])
@pytest.mark.parametrize("obj", objects.ALL_OBJECTS)
@pytest.mark.parametrize("env_name", scenes.ENVIRONMENTS)
def test_check_env_every_env_object_and_mode(env_name: str, obj: str, mode: str) -> None:
    """All 96 combinations with the default blocked/inserted decision (the slip detector, so ft
    renders too); about 1 s each here (docs/results.md, env section)."""
    env = InsertionEnv(env=env_name, objects=obj, obs_mode=mode, render_all_frames=False)
    check_env(env, skip_render_check=True)


def test_zero_error_inserts_by_the_detector(flow_env: InsertionEnv) -> None:
    """Every object in the hole and the cuboid in every env (tests/test_scenes.py: all 32, truth)."""
    combos = [("hole", o) for o in objects.ALL_OBJECTS] + [
        (e, "cuboid") for e in scenes.ENVIRONMENTS[:3]
    ]
    for env_name, obj in combos:
        obs, info = flow_env.reset(
            seed=0, options={"env": env_name, "object": obj, "error": (0, 0, 0)}
        )
        assert info["success"] and not info["blocked"] and not info["blocked_truth"], (
            env_name,
            obj,
        )
        # no contact: no flow (the 99th percentile: the tracker can glitch in a border cell)
        assert np.percentile(np.abs(obs), 99) < 0.5, (env_name, obj)
        assert np.abs(flow_env.last_attempt.record.deflection).max() < 1e-9


@pytest.mark.parametrize("env_name", ["u_wall", "hole"])
def test_five_mm_toward_a_wall_is_blocked_by_the_detector(
    flow_env: InsertionEnv, env_name: str
) -> None:
    for obj in objects.TRAINING_OBJECTS:
        for err in [(0.005, 0.0, 0.0), (0.0, 0.005, 0.0), (0.0, -0.005, 0.0)]:
            obs, info = flow_env.reset(
                seed=0, options={"env": env_name, "object": obj, "error": err}
            )
            assert info["blocked_truth"] and info["blocked"] and not info["success"], (
                env_name,
                obj,
                err,
            )
            assert np.abs(obs).max() > 1.0  # the contact shows in the flow


def _curl(flow: np.ndarray) -> float:
    """Mean in-plane rotation of a (2, gh, gw) flow field about the grid centre (px)."""
    gh, gw = flow.shape[1:]
    yy, xx = np.mgrid[0:gh, 0:gw].astype(np.float64)
    xx -= xx.mean()
    yy -= yy.mean()
    return float(np.mean(xx * flow[1] - yy * flow[0]))


@pytest.fixture(scope="module")
def full_env() -> InsertionEnv:
    """All 30 frames rendered and tracked (the env's default), no grasp noise."""
    return InsertionEnv(env="hole", obs_mode="flow", grasp=NO_NOISE)


@pytest.mark.parametrize("obj", objects.TRAINING_OBJECTS)
def test_blocked_gel_shear_is_physical_and_tracked(full_env: InsertionEnv, obj: str) -> None:
    """5 mm toward each side: the gel slips before its surface is dragged a marker spacing (the
    grasp's friction), and the tracked flow's mean per pad is the true markers' mean."""
    asym = {}
    for err in [(0.005, 0.0, 0.0), (-0.005, 0.0, 0.0), (0.0, 0.005, 0.0), (0.0, -0.005, 0.0)]:
        _, info = full_env.reset(seed=0, options={"object": obj, "error": err})
        assert info["blocked_truth"], (obj, err)
        rd = full_env.last_attempt.reading
        truth = np.asarray(rd.markers_truth) - full_env.sensor.reference_markers_truth[None]
        spacing = min(full_env.sensor._path.spacing)
        assert np.abs(truth).max() < spacing, (obj, err)
        true_mean = truth[-1].mean(axis=1)  # (P, 2) px at the last frame
        flow_mean = np.asarray(rd.flow)[-1].mean(axis=(1, 2))
        np.testing.assert_allclose(flow_mean, true_mean, atol=1.0, err_msg=f"{obj} {err}")
        asym[err] = true_mean[0, 1] - true_mean[1, 1]
    # the y error shows as an asymmetry of the two pads' vertical shear: mirrored with y for
    # every object; large and signed like y for the cylinder (1.0 px) and the cuboid (6.3 px),
    # near zero for the hexagon (0.02 px) and 0.9 px for the ellipse (the bottom lands 3.5 mm
    # inside the plate's edge, close under the grasp: little tilt between the pads)
    assert asym[(0.0, 0.005, 0.0)] == pytest.approx(-asym[(0.0, -0.005, 0.0)], abs=0.3)
    if obj in ("cylinder", "cuboid"):
        assert asym[(0.0, 0.005, 0.0)] > 1.0, asym


def test_mirror_flow_flips_with_the_error(flow_env: InsertionEnv) -> None:
    """+x and -x errors in the hole: in-grasp rotation and the flow's rotation flip sign."""
    obs_p, _ = flow_env.reset(
        seed=0, options={"env": "hole", "object": "cuboid", "error": (0.005, 0.0, 0.0)}
    )
    rot_p = flow_env.last_attempt.record.deflection[-1, 5]
    obs_m, _ = flow_env.reset(
        seed=0, options={"env": "hole", "object": "cuboid", "error": (-0.005, 0.0, 0.0)}
    )
    rot_m = flow_env.last_attempt.record.deflection[-1, 5]
    assert rot_p == pytest.approx(-rot_m, rel=0.1) and abs(rot_p) > math.radians(0.2)
    # compare before the gel slips (kept frame 4 = frame 11 of 30, 0.19 s into the descent)
    f = 4
    for s in range(2):
        cp, cm = _curl(obs_p[f, 2 * s : 2 * s + 2]), _curl(obs_m[f, 2 * s : 2 * s + 2])
        assert np.sign(cp) == -np.sign(cm) and min(abs(cp), abs(cm)) > 1.0, (s, cp, cm)
        assert cp == pytest.approx(-cm, rel=0.25)
        # the horizontal flow mirrors, the vertical (the object pushed up: image rows) does not
        xp, xm = obs_p[f, 2 * s].mean(), obs_m[f, 2 * s].mean()
        yp, ym = obs_p[f, 2 * s + 1].mean(), obs_m[f, 2 * s + 1].mean()
        assert xp == pytest.approx(-xm, rel=0.25) and abs(xp) > 1.0
        assert yp == pytest.approx(ym, rel=0.25) and yp < -1.0


def test_rgb_observation_is_the_downsampled_frames() -> None:
    env = InsertionEnv(env="hole", objects="cuboid", obs_mode="rgb", grasp=NO_NOISE, keep_rgb="all")
    obs, _ = env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    rgb = env.last_attempt.reading.rgb
    assert rgb.shape[:2] == (30, 2)  # the whole window: 30 frames at 60 fps per sensor
    last = cv2.resize(rgb[-1, 1], (64, 48), interpolation=cv2.INTER_AREA).transpose(2, 0, 1)
    assert np.array_equal(obs[-1, 3:6], last)
    assert obs.dtype == np.uint8 and obs.shape == (12, 6, 48, 64)


def test_keep_rgb_keeps_what_is_asked_and_changes_no_observation() -> None:
    """Frames are tracked in cache and only the pixels asked for are kept: "auto" in flow mode
    keeps none (asking for an rgb observation then says why it cannot), "observed" the 12
    observed frames; the flow and rgb observations are those of keeping every frame."""
    kw = dict(env="hole", objects="cuboid", grasp=NO_NOISE, render_all_frames=False)
    opts = {"error": (0.004, 0.001, 0.0)}
    envs = {k: InsertionEnv(keep_rgb=k, **kw) for k in ("auto", "observed", "all")}
    obs = {k: e.reset(seed=3, options=opts)[0] for k, e in envs.items()}
    assert np.array_equal(obs["auto"], obs["all"]) and np.array_equal(obs["observed"], obs["all"])
    auto = envs["auto"].last_attempt
    assert auto.reading.rgb.shape[0] == 0 and len(auto.reading.rgb_frames) == 0
    with pytest.raises(ValueError, match="the reading kept no block averages"):
        envs["auto"].observation_for(auto, "rgb")
    observed, full = envs["observed"].last_attempt, envs["all"].last_attempt
    assert observed.reading.rgb.shape[0] == 12 and full.reading.rgb_frames is None
    rgb = envs["observed"].observation_for(observed, "rgb")
    assert np.array_equal(rgb, envs["all"].observation_for(full, "rgb"))
    # The sensor's block averages are OpenCV's INTER_AREA resize of the kept frames.
    frames = observed.reading.rgb
    for f, p in [(0, 0), (5, 1), (11, 0)]:
        want = cv2.resize(frames[f, p], (64, 48), interpolation=cv2.INTER_AREA)
        assert np.array_equal(observed.reading.rgb_small[f, p], want)
        assert np.array_equal(rgb[f, 3 * p : 3 * p + 3], want.transpose(2, 0, 1))
    with pytest.raises(ValueError, match="kept the pixels of frames"):
        observed.reading.rgb_at(np.array([12]))  # only the 12 read frames (0-11) are kept
    with pytest.raises(ValueError, match="keep_rgb: expected one of"):
        InsertionEnv(keep_rgb="some", **kw)


def test_an_attempt_reads_the_wrist_sensor_and_leaves_the_model_as_it_was() -> None:
    """MuJoCo evaluates the sensors only at the F/T samples; the model's flags come back."""
    import mujoco

    env = InsertionEnv(env="hole", objects="cuboid", obs_mode="ft", decide_by="truth")
    env.reset(seed=0, options={"error": (0.005, 0.0, 0.0)})
    c = env.robot._compiled("cuboid")
    assert not int(c.model.opt.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    ft = env.last_attempt.record.ft
    assert ft.shape == (120, 6) and np.isfinite(ft).all() and ft[:, 2].min() < -1.0


def test_replay_sensor_reproduces_the_simulated_flow(
    flow_env: InsertionEnv, tmp_path: Path
) -> None:
    flow_env.reset(seed=0, options={"env": "hole", "object": "cuboid", "error": (0.005, 0.0, 0.0)})
    reading = flow_env.last_attempt.reading
    ref = flow_env.sensor.reference_rgb
    for s in range(2):
        d = tmp_path / f"sensor{s}"
        d.mkdir()
        cv2.imwrite(str(d / "000_ref.png"), ref[s][:, :, ::-1])
        for i, frame in enumerate(reading.rgb[:, s]):
            cv2.imwrite(str(d / f"{i + 1:03d}.png"), frame[:, :, ::-1])
    replay = ReplaySensor.from_folders(
        [tmp_path / "sensor0", tmp_path / "sensor1"], frames_per_read=len(reading.rgb)
    )
    replay.start()
    r2 = replay.read()
    # the same tracker on the same lossless frames, read back in one chunk instead of the env's
    # own pass; the flow is float32 px of at most ~20 px: atol 1e-4 = 40 eps32 of that
    assert np.allclose(r2.flow, reading.flow, atol=1e-4)
    assert np.array_equal(r2.slip, reading.slip)


def test_replay_sensor_on_real_gelslim_frames(real_data_dir: Path, tmp_path: Path) -> None:
    src = real_data_dir / "gelslim3"
    d = tmp_path / "real"
    d.mkdir()
    shutil.copy(src / "ref.jpg", d / "0_ref.jpg")
    for name in ("sample_10.jpg", "sample_20.jpg", "sample_29.jpg"):
        shutil.copy(src / name, d / f"1_{name}")
    replay = ReplaySensor.from_folders([d], frames_per_read=3)
    reading = replay.read()
    assert reading.flow.shape == (3, 1, *FLOW_GRID, 2)
    assert np.isfinite(reading.flow).all()
    assert np.abs(reading.flow[-1]).max() > 0.5  # the ball's press moves the markers


def test_tracking_path_checks_its_input() -> None:
    with pytest.raises(ValueError, match="references"):
        TrackingPath(np.zeros((2, 10, 10), np.uint8))


def test_async_vector_env_in_flow_mode() -> None:
    import gymnasium as gym

    envs = gym.make_vec(
        "tactinsert/Insertion-v0",
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        env="u_wall",
        obs_mode="flow",
        render_all_frames=False,
    )
    obs, info = envs.reset(seed=[1, 2])
    assert obs.shape == (2, 12, 4, 24, 32) and obs.dtype == np.float32
    obs, r, term, trunc, info = envs.step(np.zeros((2, 3), np.float32))
    assert obs.shape == (2, 12, 4, 24, 32) and info["blocked"].shape == (2,)
    envs.close()

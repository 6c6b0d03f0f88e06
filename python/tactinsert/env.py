"""``InsertionEnv``: the insertion cell behind the Gymnasium API (``tactinsert/Insertion-v0``).

One ``step`` is one insertion attempt. The episode:

- ``reset`` picks an object (from ``objects`` or ``options["object"]``), samples the grasp
  variations (force, height, in-grasp pose noise), samples the initial error uniformly in
  ``[-xy_range, xy_range]^2 x [-theta_range, theta_range]`` (or takes ``options["error"]``), and
  makes the FIRST attempt at that error, as the paper's robot does; its observation is returned.
  If that first attempt already inserts, ``info["success"]`` is True at reset and the episode is
  over: a ``step`` then returns the same observation with reward 0 and ``terminated=True``
  without moving (``info["done_at_reset"]`` is True). An episode that ended in a ``step``
  (terminated or truncated) takes no more: ``step`` raises ``RuntimeError`` until ``reset``.
- ``step(action)``: ``action`` in ``[-1, 1]^3`` is scaled by ``ACTION_SCALE`` to
  ``(dx m, dy m, dtheta rad)`` in the gripper frame; out-of-range values are clipped to the box,
  a NaN/inf or wrongly shaped action raises ``ValueError``. The gripper moves, and unless the new
  error is out of bounds (then the episode terminates as a failure without an attempt, with a
  zero observation) the next attempt is made.
- Reward, termination and truncation: ``tactinsert.reward`` (success; |x| or |y| > 12 mm or
  |theta| > 15 deg; truncated after 15 attempts, the reset's attempt included).
- ``info`` (reset and every step): ``error`` (3,) float64, the true error (x m, y m, theta rad)
  AFTER the step, for the asymmetric critic; ``success``, ``attempts``, ``object``, ``env``,
  ``blocked`` (the slip detector's decision), ``blocked_truth`` (simulator), ``unstable`` (MuJoCo
  blew up: the episode then terminates, ``success`` False, zero observation), ``failed``
  (out-of-bounds termination), ``done_at_reset``.

Blocked or inserted: ``decide_by="detector"`` (default, as the paper's robot) takes marker_track's
slip detector over the contact window; ``decide_by="truth"`` takes the simulator's truth (the
object reached 4 mm below the fixture top). The detector is ``tactinsert.sensors.BlockedDetector``
(config ``blocked_detector``): strong slip evidence (45 % of the markers off the rigid fit, or the
pad's mean or its contact region pushed along the gripper's vertical axis) that persists for
0.2 s. The tracker's raw per-frame slip flag agreed with the truth on only 0.64 of hole attempts
(it fires whenever the object brushes a wall edge on its way in); the persistent decision agrees
on 0.89 (2000 probe attempts), the rest being mostly attempts where the object was stopped and
pushed up in the grasp before it slid in (docs/results.md, probe section).

The sensor's gel/object friction is the grasp's (``sensor_config_for``): the gel gives way at the
traction at which the grasp slips.
``render_all_frames=False`` renders and tracks only the 12 kept frames (2.5x faster).
``keep_rgb`` says which frames' pixels the attempt's reading keeps (``info`` never holds them):
``"auto"`` what the observation needs (in ``rgb`` mode only the 12 observed frames' 10 x 10
block averages, the pixels of ``cv2.resize(..., INTER_AREA)``, made while each frame is in
cache; none otherwise: each frame is tracked while in cache and not written out),
``"observed"`` the 12 (``observation_for(res, "rgb")`` in any mode, as the probe does), ``"all"``
every frame.

Vector envs: ``gym.make_vec("tactinsert/Insertion-v0", num_envs=N, vectorization_mode="async",
vector_kwargs={"context": "spawn"})``. Use "spawn" (or "forkserver"): forking a process whose
native thread pools are already running can deadlock the workers.

Observations (``obs_mode``), the actor's input only:

- ``flow``: (12, 4, 24, 32) float32, 12 of the 30 frames x (sensor0 dx, dy, sensor1 dx, dy) x
  the tracker's dense flow grid, pixels, clipped to +-``FLOW_LIMIT``.
- ``rgb``: (12, 6, 48, 64) uint8, the same frames x (sensor0 RGB, sensor1 RGB), area-downsampled.
- ``ft``: (32, 5) float32, 32 of the 120 wrist samples of Fx, Fy, Fz, Tx, Ty (N, N m; tared at
  the start of the descent, hand frame), clipped to +-``FT_LIMIT``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tactinsert import reward as rwd
from tactinsert import scenes
from tactinsert.attempt import (
    AttemptConfig,
    AttemptResult,
    apply_action,
    run_attempt,
    start_episode,
)
from tactinsert.robot import DescentConfig, GraspVariation, MujocoRobot

ACTION_SCALE = np.array([0.006, 0.006, math.radians(10.0)])  # (m, m, rad) per unit action
OBS_MODES = ("flow", "rgb", "ft")
KEEP_RGB = ("auto", "observed", "all")
FRAMES_KEPT = 12
FT_KEPT = 32
FLOW_GRID = (24, 32)
RGB_SIZE = (48, 64)  # rows, cols
FLOW_LIMIT = 200.0  # px
FT_LIMIT = 1000.0  # N and N m
TRAINING_OBJECTS_FALLBACK = ("cylinder", "hexagon", "ellipse", "cuboid")


def _training_objects() -> tuple[str, ...]:
    try:
        from tactinsert.objects import TRAINING_OBJECTS

        return tuple(TRAINING_OBJECTS)
    except ImportError:  # pragma: no cover - objects.py is part of the package
        return TRAINING_OBJECTS_FALLBACK


_SPACES: dict[str, spaces.Box] = {}


def _space(obs_mode: str) -> spaces.Box:
    """The (shared, read-only) Box of a mode: building a Box costs 0.2 ms, once per attempt."""
    if obs_mode not in _SPACES:
        _SPACES[obs_mode] = observation_space(obs_mode)
    return _SPACES[obs_mode]


def observation_space(obs_mode: str) -> spaces.Box:
    if obs_mode == "flow":
        return spaces.Box(-FLOW_LIMIT, FLOW_LIMIT, (FRAMES_KEPT, 4, *FLOW_GRID), np.float32)
    if obs_mode == "rgb":
        return spaces.Box(0, 255, (FRAMES_KEPT, 6, *RGB_SIZE), np.uint8)
    if obs_mode == "ft":
        return spaces.Box(-FT_LIMIT, FT_LIMIT, (FT_KEPT, 5), np.float32)
    raise ValueError(f"obs_mode: expected one of {OBS_MODES}, got {obs_mode!r}")


def rgb_block(height: int, width: int) -> int:
    """The block side that area-downsamples a frame to ``RGB_SIZE`` (0 if none does: the rgb
    observation then resizes with OpenCV)."""
    k = height // RGB_SIZE[0]
    return k if k > 0 and (height, width) == (k * RGB_SIZE[0], k * RGB_SIZE[1]) else 0


def frame_indices(n: int = 30, keep: int = FRAMES_KEPT) -> np.ndarray:
    """The paper's 30-to-12 frame subsampling (marker_track's ``subsample_indices``)."""
    try:
        from tactinsert.tracking import subsample_indices

        return np.asarray(subsample_indices(n, keep), dtype=np.int64)
    except ImportError:  # pragma: no cover
        return np.round(np.linspace(0, n - 1, keep)).astype(np.int64)


def ft_indices(n: int = 120, keep: int = FT_KEPT) -> np.ndarray:
    """Evenly spaced samples of the F/T stream, first and last included (120 -> 32)."""
    return np.round(np.linspace(0, n - 1, keep)).astype(np.int64)


def sensor_config_for(physics: scenes.GraspPhysics, config: Any = None) -> Any:
    """The sensor config the env renders with: ``config`` (default ``SensorConfig()``) with the
    gel/object friction set to the grasp's, ``physics.grip_friction`` (scaled by
    ``config.friction / SensorConfig().friction``, so domain randomisation still varies it).

    One interface, one friction: the grasp slips when the pads' traction reaches
    ``grip_friction`` x the normal force, so the gel's stuck region must give way at the same
    ratio. With the sensor's own default (1.0, against the grasp's 0.35) the gel surface was
    dragged up to 3.3 mm (85 px, 2.7 marker spacings) on a 2 mm gel by a blocked object, and the
    tracker lost the marker grid on 41 % of the pads of random hole attempts (docs/results.md,
    probe section)."""
    from tactinsert.sensor_model import SensorConfig

    default = SensorConfig()
    base = config or default
    scale = float(base.friction) / float(default.friction)
    return dataclasses.replace(base, friction=float(physics.grip_friction) * scale)


@dataclass
class EnvConfig:
    """Everything that defines an InsertionEnv; the env's kwargs override these fields."""

    env: str = "hole"
    objects: tuple[str, ...] = field(default_factory=_training_objects)
    obs_mode: str = "flow"
    xy_range: float = 0.006  # m; evaluation uses 0.005
    theta_range: float = math.radians(10.0)  # rad
    decide_by: str = "detector"  # "detector" (slip detector, the paper) or "truth"
    grasp: GraspVariation = field(default_factory=GraspVariation)
    physics: scenes.GraspPhysics = field(default_factory=scenes.GraspPhysics)
    descent: DescentConfig = field(default_factory=DescentConfig)
    reward: rwd.RewardConfig = field(default_factory=rwd.RewardConfig)
    # tactinsert.sensor_model.SensorConfig; None = defaults. Its friction is read as a scale of
    # physics.grip_friction (one gel/object friction: see sensor_config_for)
    sensor_config: Any = None
    randomize_sensor: bool = False  # a SensorConfig.randomized(rng) per seeded reset
    render_all_frames: bool = True  # False: render/track only the 12 kept frames (faster)
    # which frames' pixels a reading keeps (every frame is rendered and tracked either way):
    # "auto" what the observation needs (the 12 observed frames' block averages in rgb mode,
    # none otherwise), "observed" the 12 observed frames (observation_for(res, "rgb") in any
    # mode), "all"
    keep_rgb: str = "auto"
    tracker_config: Any = None  # tactinsert.tracking.TrackerConfig; None = its defaults
    # how the tracker's slip evidence becomes "blocked" (tactinsert.sensors.BlockedDetector)
    blocked_detector: Any = None  # None = BlockedDetector() defaults

    def __post_init__(self) -> None:
        if isinstance(self.objects, str):
            self.objects = (self.objects,)
        self.objects = tuple(self.objects)
        scenes._check_env(self.env)
        observation_space(self.obs_mode)
        AttemptConfig(self.decide_by)
        if self.keep_rgb not in KEEP_RGB:
            raise ValueError(f"keep_rgb: expected one of {KEEP_RGB}, got {self.keep_rgb!r}")
        if not self.objects:
            raise ValueError("objects: expected at least one object name")


class InsertionEnv(gym.Env):
    """Tactile peg insertion; see the module docstring for spaces, reward and info."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        env: str = "hole",
        objects: str | Sequence[str] | None = None,
        obs_mode: str = "flow",
        xy_range: float = 0.006,
        theta_range: float = math.radians(10.0),
        seed: int | None = None,
        config: EnvConfig | None = None,
        sensor: Any = None,
        robot: Any = None,
        **overrides: Any,
    ) -> None:
        base = config or EnvConfig()
        fields: dict[str, Any] = {
            "env": env,
            "obs_mode": obs_mode,
            "xy_range": xy_range,
            "theta_range": theta_range,
        }
        if objects is not None:
            fields["objects"] = (objects,) if isinstance(objects, str) else tuple(objects)
        if config is not None:  # an explicit config wins over the defaults of the kwargs
            fields = {}
        fields.update(overrides)
        self.config = dataclasses.replace(base, **fields)
        cfg = self.config
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = observation_space(cfg.obs_mode)
        self.robot = robot or MujocoRobot(env=cfg.env, physics=cfg.physics, descent=cfg.descent)
        self._own_sensor = sensor is None
        self._sensor_seed = 0 if seed is None else int(seed)
        needs_tactile = cfg.decide_by == "detector" or cfg.obs_mode != "ft"
        self._frame_idx = frame_indices(cfg.descent.n_frames, FRAMES_KEPT)
        if sensor is None and needs_tactile:
            from tactinsert.sensors import SimGelSlimPair

            sensor_cfg = sensor_config_for(cfg.physics, cfg.sensor_config)
            observed = tuple(int(i) for i in self._frame_idx)
            keep = {"all": None, "observed": observed}.get(
                cfg.keep_rgb, observed if cfg.obs_mode == "rgb" else ()
            )
            sensor = SimGelSlimPair(
                sensor_cfg,
                seed=self._sensor_seed,
                tracker_config=cfg.tracker_config,
                detector=cfg.blocked_detector,
                keep_rgb=keep,
                # the rgb observation's block averages, made while each frame is in cache
                small_factor=rgb_block(*sensor_cfg.image_size),
                keep_full=cfg.keep_rgb != "auto",
            )
        self.sensor = sensor
        kept = None if cfg.render_all_frames else tuple(int(i) for i in self._frame_idx)
        self._attempt_cfg = AttemptConfig(cfg.decide_by, kept)
        # indices of the kept frames in what the sensor returns
        self._obs_idx = self._frame_idx if kept is None else np.arange(FRAMES_KEPT)
        self._ft_idx = ft_indices(cfg.descent.n_ft, FT_KEPT)
        self._env_name = cfg.env
        self._object = cfg.objects[0]
        self.error = np.zeros(3)
        self.attempts = 0
        self._done = False
        self._done_at_reset = False
        self._reset_done = False
        self._obs: np.ndarray = np.zeros(self.observation_space.shape, self.observation_space.dtype)
        self._info: dict[str, Any] = {}
        self.last_attempt: AttemptResult | None = None
        self.last_timings: dict[str, float] = {}
        if seed is not None:
            self.reset(seed=seed)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        options = dict(options or {})
        if seed is not None and self._own_sensor and self.sensor is not None:
            sc = cfg.sensor_config
            if cfg.randomize_sensor:
                from tactinsert.sensor_model import SensorConfig

                base = sc or SensorConfig()
                sc = base.randomized(self.np_random, base)
            self.sensor.reseed(int(seed), sensor_config_for(cfg.physics, sc))
        env_name = options.get("env", self._env_name)
        if env_name != self.robot.env:
            self.robot.set_env(env_name)
        self._env_name = env_name
        obj = options.get("object")
        if obj is None:
            obj = cfg.objects[int(self.np_random.integers(len(cfg.objects)))]
        self._object = str(obj)
        grasp = cfg.grasp.sample(self.np_random)
        if "error" in options and options["error"] is not None:
            err = np.asarray(options["error"], dtype=np.float64).reshape(3)
            if not np.isfinite(err).all():
                raise ValueError(f"options['error']: expected 3 finite numbers, got {err}")
        else:
            r = np.array([cfg.xy_range, cfg.xy_range, cfg.theta_range])
            err = self.np_random.uniform(-r, r)
        t0 = time.perf_counter()
        start_episode(self.robot, self.sensor, self._object, grasp)
        start_s = time.perf_counter() - t0
        self.error = err
        self.attempts = 0
        self._done = False
        res = self._attempt()
        self.last_timings["episode_start_s"] = start_s
        success = res.inserted
        self._done = success or res.unstable
        self._done_at_reset = self._done
        self._reset_done = True
        self._info = self._make_info(res, success, failed=False)
        return self._obs.copy(), dict(self._info, error=self._info["error"].copy())

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action: expected shape (3,), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action: expected finite values in [-1, 1], got {a}")
        cfg = self.config
        if self._done_at_reset:
            info = dict(self._info, error=self.error.copy())
            return self._obs.copy(), 0.0, True, False, info
        if not self._reset_done:
            raise RuntimeError(
                "step: call reset() first (the episode's first attempt is made there)"
            )
        if self._done:
            raise RuntimeError(
                "step: the episode has ended (a step returned terminated or truncated); "
                "call reset() to start the next one"
            )
        a = np.clip(a, -1.0, 1.0)
        prev = self.error.copy()
        new = apply_action(prev, a * ACTION_SCALE, self.robot.hand_from_object_planar())
        self.error = new
        res: AttemptResult | None = None
        if rwd.out_of_bounds(new, cfg.reward):
            self._obs = np.zeros(self.observation_space.shape, self.observation_space.dtype)
            success = False
        else:
            res = self._attempt()
            success = res.inserted
        out = rwd.outcome(prev, new, success, self.attempts, cfg.reward)
        unstable = res is not None and res.unstable
        terminated = out.terminated or unstable
        truncated = out.truncated and not terminated
        self._done = terminated or truncated
        self._info = self._make_info(res, success, failed=out.failed)
        return (
            self._obs.copy(),
            float(out.reward),
            bool(terminated),
            bool(truncated),
            dict(self._info, error=self._info["error"].copy()),
        )

    # ------------------------------------------------------------------ internals
    def _attempt(self) -> AttemptResult:
        self.attempts += 1
        res = run_attempt(self.robot, self.sensor, self.error, self._attempt_cfg)
        self.last_attempt = res
        self.last_timings = {
            "physics_s": res.physics_s,
            "render_s": res.render_s,
            "track_s": res.track_s,
            # the new grasp of a reset: its reference frames and trackers (0 on a step)
            "episode_start_s": 0.0,
        }
        self._obs = self._observe(res)
        return res

    def _observe(self, res: AttemptResult) -> np.ndarray:
        return self.observation_for(res, self.config.obs_mode)

    def observation_for(self, res: AttemptResult, mode: str) -> np.ndarray:
        """The observation of an attempt in any mode (the probe compares the three)."""
        space = _space(mode)
        if res.unstable:
            return np.zeros(space.shape, space.dtype)
        if mode == "ft":
            ft = res.record.ft[self._ft_idx, :5]
            return np.clip(ft, -FT_LIMIT, FT_LIMIT).astype(np.float32)
        reading = res.reading
        if reading is None:
            raise RuntimeError(f"obs_mode {mode!r} needs a tactile sensor")
        if mode == "flow":
            flow = np.asarray(reading.flow)[self._obs_idx]  # (12, P, gh, gw, 2)
            if flow.shape[2:4] != FLOW_GRID:
                raise RuntimeError(f"tracker flow grid {flow.shape[2:4]} != {FLOW_GRID}")
            obs = flow.transpose(0, 1, 4, 2, 3).reshape(FRAMES_KEPT, 4, *FLOW_GRID)
            return np.clip(np.nan_to_num(obs), -FLOW_LIMIT, FLOW_LIMIT).astype(np.float32)
        small = reading.rgb_small
        if small is not None and small.shape[-3:-1] == RGB_SIZE:  # averaged by the sensor
            pix = reading.rgb_at(self._obs_idx, small=True)  # (12, P, 48, 64, 3)
            return np.ascontiguousarray(pix.transpose(0, 1, 4, 2, 3).reshape(space.shape))
        import cv2

        rgb = reading.rgb_at(self._obs_idx)  # (12, P, H, W, 3)
        out = np.empty(space.shape, np.uint8)
        for f in range(FRAMES_KEPT):
            for p in range(2):
                small = cv2.resize(
                    rgb[f, p], (RGB_SIZE[1], RGB_SIZE[0]), interpolation=cv2.INTER_AREA
                )
                out[f, 3 * p : 3 * p + 3] = small.transpose(2, 0, 1)
        return out

    def _make_info(self, res: AttemptResult | None, success: bool, failed: bool) -> dict[str, Any]:
        return {
            "error": self.error.astype(np.float64).copy(),
            "success": bool(success),
            "attempts": int(self.attempts),
            "object": self._object,
            "env": self._env_name,
            "blocked": bool(res.blocked) if res is not None else True,
            "blocked_truth": bool(res.blocked_truth) if res is not None else True,
            "unstable": bool(res.unstable) if res is not None else False,
            "failed": bool(failed),
            "done_at_reset": bool(self._done_at_reset),
        }

    @property
    def kept_frame_positions(self) -> np.ndarray:
        """Positions of the 12 observed frames in what the sensor returns for one attempt."""
        return self._obs_idx.copy()

    @property
    def compiled_models(self) -> int:
        """How many (env, object) MuJoCo models this env has compiled (they are cached)."""
        return int(getattr(self.robot, "compiled_models", 0))

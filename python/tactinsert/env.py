"""``InsertionEnv``: the insertion cell behind the Gymnasium API (``tactinsert/Insertion-v0``).

One ``step`` is one insertion attempt. The episode:

- ``reset`` picks an object (from ``objects`` or ``options["object"]``), samples the grasp
  variations (force, height, in-grasp pose noise), samples the initial error uniformly in
  ``[-xy_range, xy_range]^2 x [-theta_range, theta_range]`` (or takes ``options["error"]``), and
  makes the FIRST attempt at that error, as the paper's robot does; its observation is returned.
  ``options`` takes only ``env``, ``object`` and ``error`` (None: not given); an unknown key or
  name, or an error beyond the episode's bounds (below), raises ``ValueError``. ``xy_range`` and
  ``theta_range`` must lie within the bounds too (``EnvConfig`` checks them).
- A start whose first attempt ends the episode (it inserted, or the simulation blew up), by
  ``inserted_start``:

  - ``"redraw"`` (default; for plain Gymnasium clients such as SB3's Monitor or
    ``RecordEpisodeStatistics``, which expect every episode to take steps): reset draws a new
    grasp and error from the env's RNG and tries again, up to ``MAX_START_DRAWS`` starts
    (then ``RuntimeError``). ``info["inserted_starts"]`` and ``info["unstable_starts"]`` count
    the starts drawn again (each cost one attempt; ``info["attempts"]`` counts the episode's own).
    A given ``options["error"]`` cannot be drawn again: reset raises ``InsertedAtReset``.
  - ``"report"`` (the paper's protocol, used by the trainer, the evaluation and the probe: such a
    trial is a success with zero actions): reset returns it with ``info["success"]`` (when it
    inserted) and ``info["done_at_reset"]`` True; ``step`` then raises ``RuntimeError``.

  An episode that ended in a ``step`` (terminated or truncated) takes no more: ``step`` raises
  ``RuntimeError`` until ``reset``.
- ``step(action)``: ``action`` in ``[-1, 1]^3`` is scaled by ``ACTION_SCALE`` to
  ``(dx m, dy m, dtheta rad)`` in the gripper frame; out-of-range values are clipped to the box,
  an action that is not 3 finite numbers raises ``ValueError``. The gripper moves, and unless the
  new error is out of bounds (then the episode terminates as a failure without an attempt, with a
  zero observation) the next attempt is made.
- Reward, termination and truncation: ``tactinsert.reward`` (success; |x| or |y| > 12 mm or
  |theta| > 15 deg; truncated after 15 attempts, the reset's attempt included, so after 14
  steps). The registered id carries a ``TimeLimit`` of ``max_attempts`` (15) steps, which counts
  steps only and so never ends an episode before the env's own truncation; a larger
  ``RewardConfig.max_attempts`` needs ``gym.make(..., max_episode_steps=...)`` as large.
- ``info`` (reset and every step): ``error`` (3,) float64, the true error (x m, y m, theta rad)
  AFTER the step, for the asymmetric critic; ``success``, ``attempts``, ``object``, ``env``,
  ``blocked`` (the decision), ``blocked_truth`` (simulator), ``unstable`` (MuJoCo blew up: the
  episode then terminates, ``success`` False, zero observation), ``failed`` (out-of-bounds
  termination), ``done_at_reset``, ``inserted_starts``, ``unstable_starts``.

Blocked or inserted: ``decide_by="detector"`` (default, as the paper's robot) takes marker_track's
slip detector over the contact window; ``decide_by="truth"`` takes the simulator's truth. The
truth (``tactinsert.robot``): the object entered the opening, i.e. at the end of the descent its
bottom outline (the catalogue footprint, placed by the object's final 3-D pose and projected on
the table) lies within the fixture's free region (``scenes.free_region``: the hole's opening, the
footprint grown by ``side_gap("hole")``; the free side of the wall faces), and its bottom reached
``DescentConfig.insert_depth`` below the fixture top. The detector is
``tactinsert.sensors.BlockedDetector`` (config ``blocked_detector``): strong slip evidence (45 %
of the markers off the rigid fit, or the pad's mean or its contact region pushed along the
gripper's vertical axis) that persists for 0.2 s; docs/results.md (probe section) compares it
with the truth.

The sensor's gel/object friction is the grasp's (``sensor_config_for``): the gel gives way at the
traction at which the grasp slips.
``render_all_frames=False`` renders and tracks only the 12 kept frames.
``keep_rgb`` says which frames' pixels the attempt's reading keeps (``info`` never holds them):
``"auto"`` what the observation needs (in ``rgb`` mode only the 12 observed frames' 10 x 10
block averages, the pixels of ``cv2.resize(..., INTER_AREA)``, made while each frame is in
cache; none otherwise: each frame is tracked while in cache and not written out),
``"observed"`` the 12 (``observation_for(res, "rgb")`` in any mode, as the probe does), ``"all"``
every frame.

Registration: ``import tactinsert`` registers ``tactinsert/Insertion-v0``; Gymnasium 1.x loads no
plugins, so a fresh interpreter that has not imported it uses
``gym.make("tactinsert:tactinsert/Insertion-v0")`` (Gymnasium imports the module before the id).
Vector envs: ``gym.make_vec("tactinsert/Insertion-v0", num_envs=N, vectorization_mode="async",
vector_kwargs={"context": "spawn"})``. Use "spawn" (or "forkserver"): forking a process whose
native thread pools are already running can deadlock the workers.

Observations (``obs_mode``), the actor's input only:

- ``flow``: (12, 4, 24, 32) float32, 12 of the 30 frames x (sensor0 dx, dy, sensor1 dx, dy) x
  the tracker's dense flow grid, pixels, clipped to +-``FLOW_LIMIT``.
- ``rgb``: (12, 6, 48, 64) uint8, the same frames x (sensor0 RGB, sensor1 RGB), area-downsampled.
- ``ft``: (32, 5) float32, 32 of the 120 wrist samples of Fx, Fy, Fz, Tx, Ty (N, N m; tared at
  the start of the descent, hand frame), clipped to +-``FT_LIMIT``.

Gymnasium's ``check_env`` passes without warnings. Stable-Baselines3's checker accepts the action
space (float32, symmetric, [-1, 1]) and the bounded, symmetric float32 boxes, but warns about
every observation's shape: it takes only 1-D vectors and 3-D images, and these are sequences of
frames (4-D) or of F/T samples (2-D). Its default policies would flatten them or read the 12
frames as image channels; the agents here (``tactinsert.agents``) read the frame axis as time.
Flattening would change the observation's layout, so the shapes stay; an SB3 user wraps the env
in ``gymnasium.wrappers.FlattenObservation`` or gives a custom feature extractor.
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
INSERTED_START = ("redraw", "report")  # what reset does with a start whose first attempt ends it
MAX_START_DRAWS = 100  # starts that "redraw" draws in one reset before it gives up
RESET_OPTIONS = ("env", "object", "error")


class InsertedAtReset(RuntimeError):
    """``reset(options={"error": ...})`` with ``inserted_start="redraw"``: the first attempt at
    the given error already ended the episode, and a given error cannot be drawn again."""


def _training_objects() -> tuple[str, ...]:
    try:
        from tactinsert.objects import TRAINING_OBJECTS

        return tuple(TRAINING_OBJECTS)
    except ImportError:  # pragma: no cover - objects.py is part of the package
        return TRAINING_OBJECTS_FALLBACK


def _all_objects() -> tuple[str, ...]:
    from tactinsert.objects import ALL_OBJECTS

    return ALL_OBJECTS


def _action(action: Any) -> np.ndarray:
    """``action`` as a (3,) float64 array of finite numbers (ValueError naming it otherwise)."""
    try:
        a = np.asarray(action)
        if a.dtype.kind not in "iuf":
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(
            f"action: expected 3 finite numbers in [-1, 1] (shape (3,)), got {action!r}"
        ) from None
    if a.shape != (3,):
        raise ValueError(f"action: expected shape (3,), got {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"action: expected finite values in [-1, 1], got {a}")
    return a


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
    # a sampled start whose first attempt (made in reset) inserts: "redraw" draws another start
    # (plain Gymnasium clients: reset never returns an episode that is over), "report" returns
    # it with info["done_at_reset"] (the paper's protocol: a success with zero actions)
    inserted_start: str = "redraw"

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
        unknown = [o for o in self.objects if o not in _all_objects()]
        if unknown:
            raise ValueError(f"objects: expected names from {_all_objects()}, got {unknown}")
        if self.inserted_start not in INSERTED_START:
            raise ValueError(
                f"inserted_start: expected one of {INSERTED_START}, got {self.inserted_start!r}"
            )
        r = self.reward
        self.xy_range = _check_range("xy_range", self.xy_range, r.max_xy, 1e3, "mm")
        self.theta_range = _check_range(
            "theta_range", self.theta_range, r.max_theta, math.degrees(1.0), "deg"
        )


def _check_range(name: str, value: Any, bound: float, scale: float, unit: str) -> float:
    """``value`` as a float in ``[0, bound]`` (SI units; ``scale`` and ``unit`` for the message)."""
    accepted = (
        f"a finite number in [0, {bound:.6g}] ({bound * scale:.6g} {unit}, the episode's bounds)"
    )
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {accepted}, got {value!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= bound):
        raise ValueError(f"{name}: expected {accepted}, got {value!r}")
    return v


def _start_error(value: Any, cfg: rwd.RewardConfig) -> np.ndarray:
    """``options["error"]`` as a (3,) float64 error within the episode's bounds."""
    accepted = "3 finite numbers (x m, y m, theta rad)"
    try:
        err = np.asarray(value)
        if err.dtype.kind not in "iuf":
            raise TypeError
        err = err.astype(np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"options['error']: expected {accepted}, got {value!r}") from None
    if not np.isfinite(err).all():
        raise ValueError(f"options['error']: expected {accepted}, got {err}")
    if rwd.out_of_bounds(err, cfg):
        raise ValueError(
            f"options['error']: expected an error within the episode's bounds (|x|, |y| <= "
            f"{cfg.max_xy * 1e3:g} mm, |theta| <= {math.degrees(cfg.max_theta):g} deg), got "
            f"({err[0] * 1e3:g} mm, {err[1] * 1e3:g} mm, {math.degrees(err[2]):g} deg)"
        )
    return err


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
        self._inserted_starts = 0
        self._unstable_starts = 0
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
        unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
        if unknown:
            raise ValueError(f"options: unknown keys {unknown}; expected some of {RESET_OPTIONS}")
        env_name = options.get("env")
        if env_name is None:
            env_name = self._env_name
        if env_name not in scenes.ENVIRONMENTS:
            raise ValueError(
                f"options['env']: expected one of {scenes.ENVIRONMENTS}, got {env_name!r}"
            )
        obj = options.get("object")
        if obj is not None and obj not in _all_objects():
            raise ValueError(f"options['object']: expected one of {_all_objects()}, got {obj!r}")
        given = options.get("error")
        given_err = None if given is None else _start_error(given, cfg.reward)
        if seed is not None and self._own_sensor and self.sensor is not None:
            sc = cfg.sensor_config
            if cfg.randomize_sensor:
                from tactinsert.sensor_model import SensorConfig

                base = sc or SensorConfig()
                sc = base.randomized(self.np_random, base)
            self.sensor.reseed(int(seed), sensor_config_for(cfg.physics, sc))
        if env_name != self.robot.env:
            self.robot.set_env(env_name)
        self._env_name = env_name
        if obj is None:
            obj = cfg.objects[int(self.np_random.integers(len(cfg.objects)))]
        self._object = str(obj)
        r = np.array([cfg.xy_range, cfg.xy_range, cfg.theta_range])
        self._reset_done = False  # until this reset returns an episode
        self._inserted_starts = 0
        self._unstable_starts = 0
        for _ in range(MAX_START_DRAWS):
            grasp = cfg.grasp.sample(self.np_random)
            err = self.np_random.uniform(-r, r) if given_err is None else given_err
            t0 = time.perf_counter()
            start_episode(self.robot, self.sensor, self._object, grasp)
            start_s = time.perf_counter() - t0
            self.error = err
            self.attempts = 0
            res = self._attempt()
            self.last_timings["episode_start_s"] = start_s
            if not (res.inserted or res.unstable) or cfg.inserted_start == "report":
                break
            if given_err is not None:
                what = "inserted" if res.inserted else "blew up the simulation (info['unstable'])"
                raise InsertedAtReset(
                    f"reset: the first attempt at options['error'] = {tuple(given_err)} {what}, "
                    "so the episode would be over at reset, and a given error cannot be drawn "
                    "again; pass inserted_start='report' to get such episodes (info['success'] "
                    "and info['done_at_reset'] at reset)"
                )
            if res.inserted:
                self._inserted_starts += 1
            else:
                self._unstable_starts += 1
        else:
            raise RuntimeError(
                f"reset: {MAX_START_DRAWS} starts drawn in a row ended at their first attempt "
                f"({self._inserted_starts} inserted, {self._unstable_starts} unstable) with "
                f"xy_range={cfg.xy_range:g} m, theta_range={cfg.theta_range:g} rad; widen the "
                "ranges or pass inserted_start='report'"
            )
        self._done = res.inserted or res.unstable
        self._done_at_reset = self._done
        self._reset_done = True
        self._info = self._make_info(res, res.inserted, failed=False)
        return self._obs.copy(), dict(self._info, error=self._info["error"].copy())

    def step(self, action: Any):
        a = _action(action)
        cfg = self.config
        if not self._reset_done:
            raise RuntimeError(
                "step: call reset() first (the episode's first attempt is made there)"
            )
        if self._done_at_reset:
            raise RuntimeError(
                "step: the episode ended at reset (its first attempt inserted or blew up the "
                "simulation: info['done_at_reset'], inserted_start='report'); call reset() to "
                "start the next one"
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
            "inserted_starts": int(self._inserted_starts),
            "unstable_starts": int(self._unstable_starts),
        }

    @property
    def kept_frame_positions(self) -> np.ndarray:
        """Positions of the 12 observed frames in what the sensor returns for one attempt."""
        return self._obs_idx.copy()

    @property
    def compiled_models(self) -> int:
        """How many (env, object) MuJoCo models this env has compiled (they are cached)."""
        return int(getattr(self.robot, "compiled_models", 0))

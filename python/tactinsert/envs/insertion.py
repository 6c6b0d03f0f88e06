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
- Reward, termination and truncation: ``tactinsert.envs.reward`` (success; |x| or |y| > 12 mm or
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
truth (``tactinsert.sim.robot``): the object entered the opening, i.e. at the end of the descent its
bottom outline (the catalogue footprint, placed by the object's final 3-D pose and projected on
the table) lies within the fixture's free region (``scenes.free_region``: the hole's opening, the
footprint grown by ``side_gap("hole")``; the free side of the wall faces), and its bottom reached
``DescentConfig.insert_depth`` below the fixture top. The detector is
``tactinsert.tactile.detector.BlockedDetector`` (config ``blocked_detector``): strong slip
evidence (45 % of the markers off the rigid fit, or the pad's mean or its contact region pushed
along the gripper's vertical axis) that persists for 0.2 s; docs/results.md (probe section) compares it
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
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tactinsert.envs import reward as rwd
from tactinsert.envs.attempt import (
    AttemptConfig,
    AttemptResult,
    apply_action,
    run_attempt,
    start_episode,
)
from tactinsert.envs.config import (
    ACTION_SCALE,
    FLOW_GRID,
    FLOW_LIMIT,
    FRAMES_KEPT,
    FT_KEPT,
    FT_LIMIT,
    MAX_START_DRAWS,
    RESET_OPTIONS,
    RGB_SIZE,
    EnvConfig,
    InsertedAtReset,
    _space,
    frame_indices,
    ft_indices,
    observation_space,
    rgb_block,
    sensor_config_for,
)
from tactinsert.sim import scenes
from tactinsert.sim.objects import ALL_OBJECTS
from tactinsert.sim.robot import MujocoRobot
from tactinsert.tactile.sensor_model import SensorConfig
from tactinsert.tactile.sensors import SimGelSlimPair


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
        """Start an episode (object, grasp, initial error; ``options``: ``env``, ``object``,
        ``error``) and make its first attempt; return that attempt's observation and ``info``
        (the module docstring says what a start that ends the episode does)."""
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
        if obj is not None and obj not in ALL_OBJECTS:
            raise ValueError(f"options['object']: expected one of {ALL_OBJECTS}, got {obj!r}")
        given = options.get("error")
        given_err = None if given is None else _start_error(given, cfg.reward)
        if seed is not None and self._own_sensor and self.sensor is not None:
            sc = cfg.sensor_config
            if cfg.randomize_sensor:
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
        """Move the gripper by ``action`` (in [-1, 1]^3, scaled by ``ACTION_SCALE``) and make the
        next attempt; return (observation, reward, terminated, truncated, info)."""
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
        import cv2  # lazily: start-up time; only frames of another size are resized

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

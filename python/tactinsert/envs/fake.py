"""A fast synthetic stand-in for ``tactinsert/Insertion-v0``, with the same spaces and info keys.

It lets the trainer, its tests and its benchmarks run without the simulator. The pose error
evolves as the real env's does (the action moves the object by ``action * ACTION_SCALE``), the
reward and termination come from ``tactinsert.envs.reward``, and the observation is a smooth,
noisy function of the error: each axis of the error that the environment constrains (line wall:
x; corner: x, y; U: x, theta; hole: all) drives its own spatial pattern of "flow", the frames
ramp up over the contact as a press would. A success is an error within the clearance on every
constrained axis. Nothing here is physics; it is only learnable, which is what the trainer's tests
need.

``inserted_start`` is the real env's: with "redraw" (default) a sampled start that is already a
success is drawn again (``info["inserted_starts"]`` counts them; a given ``options["error"]`` that
is a success raises ``tactinsert.envs.config.InsertedAtReset``), with "report" reset returns it
with ``info["done_at_reset"]`` and ``step`` then raises ``RuntimeError``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from tactinsert.envs.config import (
    ACTION_SCALE,
    INSERTED_START,
    MAX_START_DRAWS,
    OBS_MODES,
    InsertedAtReset,
    observation_space,
)
from tactinsert.envs.reward import RewardConfig, error_norm, outcome
from tactinsert.sim.objects import TRAINING_OBJECTS
from tactinsert.sim.scenes import ENVIRONMENTS

# Which error axes (x, y, theta) each environment constrains.
CONSTRAINED = {
    "line_wall": (True, False, False),
    "corner_wall": (True, True, False),
    "u_wall": (True, False, True),
    "hole": (True, True, True),
}
OBS_SHAPES = {mode: observation_space(mode).shape for mode in OBS_MODES}


class FakeInsertionEnv(gym.Env):
    """Synthetic insertion env (see the module docstring); kwargs as the real env's."""

    metadata = {"render_modes": []}
    ACTION_SCALE = ACTION_SCALE  # the real env's: action 1 -> 6 mm, 10 deg
    TOLERANCE = np.array([0.0015, 0.0015, math.radians(3.0)])  # success region per axis

    def __init__(
        self,
        env: str = "hole",
        objects: str | tuple[str, ...] = TRAINING_OBJECTS,
        obs_mode: str = "flow",
        xy_range: float = 0.006,
        theta_range: float = math.radians(10.0),
        seed: int | None = None,
        noise: float = 0.05,
        inserted_start: str = "redraw",
    ) -> None:
        if obs_mode not in OBS_SHAPES:
            raise ValueError(f"obs_mode: expected one of {sorted(OBS_SHAPES)}, got {obs_mode!r}")
        if inserted_start not in INSERTED_START:
            raise ValueError(
                f"inserted_start: expected one of {INSERTED_START}, got {inserted_start!r}"
            )
        self.inserted_start = inserted_start
        self._inserted_starts = 0
        self.env_name = env
        self.objects = (objects,) if isinstance(objects, str) else tuple(objects)
        self.obs_mode = obs_mode
        self.xy_range, self.theta_range, self.noise = xy_range, theta_range, noise
        self.reward_cfg = RewardConfig()
        shape = OBS_SHAPES[obs_mode]
        if obs_mode == "rgb":
            self.observation_space = gym.spaces.Box(0, 255, shape, np.uint8)
        else:
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape, np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._patterns = self._make_patterns(shape)
        self._error = np.zeros(3)
        self._attempts = 0
        self._done_at_reset = False
        self._object = self.objects[0]
        self.reset(seed=seed)

    @staticmethod
    def _make_patterns(shape: tuple[int, ...]) -> np.ndarray:
        """Three fixed unit patterns (one per error axis) of one observation's shape."""
        rng = np.random.default_rng(12345)
        pats = rng.standard_normal((3, *shape)).astype(np.float32)
        ramp = np.linspace(0.2, 1.0, shape[0], dtype=np.float32).reshape(
            -1, *([1] * (len(shape) - 1))
        )
        return pats * ramp

    def _observe(self) -> np.ndarray:
        mask = np.array(CONSTRAINED[self.env_name], np.float32)
        z = (self._error / self.ACTION_SCALE).astype(np.float32) * mask
        x = np.tensordot(z, self._patterns, axes=1)
        x += self.noise * self.np_random.standard_normal(x.shape).astype(np.float32)
        if self.obs_mode == "rgb":
            return np.clip(128 + 40 * x, 0, 255).astype(np.uint8)
        return x.astype(np.float32)

    def _info(self, blocked: bool) -> dict[str, Any]:
        return {
            "error": self._error.copy(),
            "success": self._success(),
            "attempts": self._attempts,
            "object": self._object,
            "env": self.env_name,
            "blocked": blocked,
            "blocked_truth": blocked,
            "unstable": False,
            "inserted_starts": self._inserted_starts,
            "unstable_starts": 0,
        }

    def _success(self) -> bool:
        mask = np.array(CONSTRAINED[self.env_name])
        return bool(np.all(np.abs(self._error)[mask] <= self.TOLERANCE[mask]))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode as the real env does (``options``: ``env``, ``object``, ``error``),
        its first attempt included; return its observation and ``info``."""
        super().reset(seed=seed)
        options = options or {}
        if "env" in options:
            if options["env"] not in CONSTRAINED:
                raise ValueError(f"env: expected one of {ENVIRONMENTS}, got {options['env']!r}")
            self.env_name = options["env"]
        if "object" in options:
            self._object = str(options["object"])
        else:
            self._object = self.objects[int(self.np_random.integers(len(self.objects)))]
        r = np.array([self.xy_range, self.xy_range, self.theta_range])
        self._inserted_starts = 0
        for _ in range(MAX_START_DRAWS):
            if "error" in options:
                self._error = np.asarray(options["error"], np.float64).reshape(3).copy()
            else:
                self._error = self.np_random.uniform(-r, r)
            if self.inserted_start == "report" or not self._success():
                break
            if "error" in options:
                raise InsertedAtReset(
                    f"reset: options['error'] = {tuple(self._error)} is a success at the first "
                    "attempt and cannot be drawn again; pass inserted_start='report'"
                )
            self._inserted_starts += 1
        else:
            raise RuntimeError(
                f"reset: {MAX_START_DRAWS} starts drawn in a row were successes at the first "
                "attempt; widen the ranges or pass inserted_start='report'"
            )
        self._attempts = 1  # reset makes the first attempt, as the real env does
        self._done_at_reset = self._success()
        info = self._info(blocked=not self._done_at_reset)
        info["done_at_reset"] = self._done_at_reset
        return self._observe(), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the error by ``action`` (clipped to [-1, 1]^3, scaled by ``ACTION_SCALE``) and
        make the next attempt; return (observation, reward, terminated, truncated, info)."""
        a = np.clip(np.nan_to_num(np.asarray(action, np.float64).reshape(3)), -1.0, 1.0)
        if self._done_at_reset:
            raise RuntimeError(
                "step: the episode ended at reset (info['done_at_reset'], "
                "inserted_start='report'); call reset() to start the next one"
            )
        prev = self._error.copy()
        self._error = self._error + a * self.ACTION_SCALE
        self._attempts += 1
        success = self._success()
        out = outcome(prev, self._error, success, self._attempts, self.reward_cfg)
        info = self._info(blocked=not success)
        info["e"] = error_norm(self._error, self.reward_cfg)
        info["done_at_reset"] = False
        return self._observe(), out.reward, out.terminated, out.truncated, info

"""A yaw sweep for a trained actor whose observation does not tell the yaw's sign.

The actor of the paper is memoryless: one action per observation. Where the observation does not
carry the sign of the yaw error (a blocked cuboid at +7 and at -7 degrees feel alike to the
simulated GelSlims: ``docs/results.md``, session 6.3), its best yaw step is about zero, which is
what the calibration finds (the trained actors' yaw gains are 0-0.12), and a cuboid whose yaw
exceeds what the clearance allows stays blocked to the end of the episode. With the true x, y
correction, a cuboid that never turns inserts in 68.4 % of the Table I trials, one that turns 2
degrees in a random direction at every attempt in 88.0 % (``benches/yaw_ceiling.py``), but a
random walk also carries the yaw of round objects past the episode's 15 degree bound.

``YawSweep`` adds the industrial answer to an unobserved offset, a search pattern: over an
episode's attempts the yaw visits the offsets 0, +s, -s, +2s, -2s from where it started, then
again, whatever the actor does with x and y. Its turns are at most 4s (``step`` <= a quarter of
the yaw's unit action, so the pattern is never clipped by itself) and the offset never exceeds
2s, so a start within 10 degrees stays within 10 + 2s. It keeps one counter per episode, which
``reset()`` restarts (the evaluation calls it before every trial): unlike the actor it has a
memory across attempts, of its own turns only. The calibration (``Trainer.calibrate``) tries a
few steps on its episodes and keeps one only if it returns more than none; ``ActorPolicy``
applies the one a run kept (``meta["yaw_sweep_rad"]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

YAW = 2  # the action's yaw component (dx, dy, dtheta)
PATTERN = (0, 1, -1, 2, -2)  # yaw offsets from the episode's start, in steps, visited in turn


class YawSweep:
    """Adds the turn that takes the yaw to the next offset of ``PATTERN`` x ``step`` (rad).

    ``action_scale`` is the env's rad per unit yaw action (``ACTION_SCALE[2]``). ``step = 0``
    leaves actions as they are. The sum with the actor's own yaw is clipped to [-1, 1].
    """

    def __init__(self, step: float = 0.0, action_scale: float = math.radians(10.0)) -> None:
        step, action_scale = float(step), float(action_scale)
        if not (math.isfinite(action_scale) and action_scale > 0):
            raise ValueError(f"yaw sweep: action_scale must be > 0, got {action_scale}")
        top = action_scale / 4  # the largest turn of the pattern is 4 steps
        if not (math.isfinite(step) and 0.0 <= step <= top):
            raise ValueError(
                f"yaw sweep: step must be in [0, {top:.4f}] rad (a quarter of the unit action), "
                f"got {step}"
            )
        self.step = step
        self.action_scale = action_scale
        self._k = 0  # actions since the episode's start

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> YawSweep:
        """The sweep a saved policy's meta asks for (none when it names no step)."""
        step = float(meta.get("yaw_sweep_rad") or 0.0)
        if step == 0.0:
            return cls()
        scale = meta.get("action_scale")
        if scale is None:
            raise ValueError("policy meta: yaw_sweep_rad needs action_scale beside it")
        return cls(step, float(np.asarray(scale, np.float64).reshape(-1)[YAW]))

    def reset(self, seed: int | None = None) -> None:
        """A new episode: the next offsets start from where its yaw is now (``seed`` unused)."""
        self._k = 0

    def turn(self) -> float:
        """The next turn in unit actions (and one action further along the pattern)."""
        n = len(PATTERN)
        k, self._k = self._k, self._k + 1
        return (PATTERN[(k + 1) % n] - PATTERN[k % n]) * self.step / self.action_scale

    def apply(self, action: np.ndarray) -> np.ndarray:
        """``action`` with the sweep's turn added to its yaw (a new float32 array)."""
        a = np.array(action, dtype=np.float32).reshape(-1)
        if self.step > 0.0:
            a[YAW] = np.clip(a[YAW] + self.turn(), -1.0, 1.0)
        return a

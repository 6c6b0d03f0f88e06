"""Search over an episode's attempts for a trained actor: a yaw sweep and an x, y bound.

The actor of the paper is memoryless: one action per observation. Where the observation does not
carry the sign of the yaw error (a blocked cuboid at +7 and at -7 degrees feel alike to the
simulated GelSlims), its best yaw step is about zero, which is what the calibration finds, and
a cuboid whose yaw exceeds what the clearance allows stays blocked to the end of the episode.
Turning at random helps such a cuboid, but a random walk also carries the yaw of round objects
past the episode's 15 degree bound (docs/results.md, "Agents and training", has the
measurements).

``YawSweep`` adds the industrial answer to an unobserved offset, a search pattern: over an
episode's attempts the yaw visits the offsets 0, +s, -s, +2s, -2s from where it started, then
again, whatever the actor does with x and y. Its turns are at most 4s (``step`` <= a quarter of
the yaw's unit action, so the pattern is never clipped by itself) and the offset never exceeds
2s, so a start within 10 degrees stays within 10 + 2s. It keeps one counter per episode, which
``reset()`` restarts (the evaluation calls it before every trial): unlike the actor it has a
memory across attempts, of its own turns only. The calibration (``Trainer.calibrate``) tries a
few steps on its episodes and keeps one only if it returns more than none; ``ActorPolicy``
applies the one a run kept (``meta["yaw_sweep_rad"]``).

``XYBound`` keeps the hand within the box, in its start's frame, where the target can be
(``bound_radius``: the training's error range, turned by up to its yaw range): a move past it
goes toward the mirror image instead. The calibration tries it on top
of the sweep kept and keeps it if it returns more (``meta["xy_bound_m"]``). Both are our
additions, not the paper's; a run calibrated with neither is the paper's memoryless policy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from tactinsert.envs.config import ACTION_SCALE
from tactinsert.sim.transforms import rot2

# The largest sweep step (deg): the pattern's largest turn is 4 steps, one unit yaw action.
MAX_SWEEP_STEP_DEG = math.degrees(float(ACTION_SCALE[2]) / 4)

YAW = 2  # the action's yaw component (dx, dy, dtheta)
PATTERN = (0, 1, -1, 2, -2)  # yaw offsets from the episode's start, in steps, visited in turn


def _named_in_meta(meta: Mapping[str, Any], key: str) -> tuple[float, Any] | None:
    """``meta[key]`` and the ``action_scale`` it needs beside it; None where it is 0 or absent."""
    value = float(meta.get(key) or 0.0)
    if value == 0.0:
        return None
    scale = meta.get("action_scale")
    if scale is None:
        raise ValueError(f"policy meta: {key} needs action_scale beside it")
    return value, scale


class YawSweep:
    """Adds the turn that takes the yaw to the next offset of ``PATTERN`` x ``step`` (rad).

    ``action_scale`` is the env's rad per unit yaw action (``ACTION_SCALE[2]``). ``step = 0``
    leaves actions as they are. The sum with the actor's own yaw is clipped to [-1, 1].
    """

    def __init__(self, step: float = 0.0, action_scale: float = float(ACTION_SCALE[2])) -> None:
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
        named = _named_in_meta(meta, "yaw_sweep_rad")
        if named is None:
            return cls()
        step, scale = named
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


XY = slice(0, 2)  # the action's translation components (dx, dy)


def bound_radius(xy_range: float, theta_range: float) -> float:
    """Half-width (m, per axis) of the box around the hand's start, in its start's frame, that
    holds every place the target can be when errors are uniform in ``+-xy_range`` (m, per axis,
    the target's frame) and ``+-theta_range`` (rad).

    The error's square is seen from the hand turned by the yaw error, so its corners reach
    ``xy_range * (cos t + sin t)`` on each axis of the start's frame (6.95 mm for 6 mm and 10
    degrees): a box of ``xy_range`` alone would leave out targets near the square's corners.
    Not included: the object's in-grasp offset from the hand, which the yaw turns on the way
    (about 0.2 mm for a 1 mm offset and a 10 degree correction).
    """
    xy_range, theta_range = float(xy_range), float(theta_range)
    if not (math.isfinite(xy_range) and xy_range >= 0.0):
        raise ValueError(f"bound radius: xy_range must be >= 0 m, got {xy_range}")
    if not (math.isfinite(theta_range) and 0.0 <= theta_range <= math.pi / 4):
        raise ValueError(f"bound radius: theta_range must be in [0, pi/4] rad, got {theta_range}")
    return xy_range * (math.cos(theta_range) + math.sin(theta_range))


class XYBound:
    """Keeps the hand within ``radius`` (m, per axis) of where its episode started.

    The target lies within ``bound_radius(xy_range, theta_range)`` of the start on each axis of
    the start's frame (training: 6.95 mm), so a move that would take the hand past that radius
    on an axis leads away from every place the target can be: the actor reads that axis the
    wrong way there, or overshoots. Instead the hand heads for the mirror image of where it
    is, across the start, on that axis (at most ``radius`` out), as far as one action moves it
    (from the edge: back to the start): toward the side it has not looked at. A move that
    leaves the radius from the start or from the other side of it (a turned move can be longer
    than the radius on one axis) is clipped at the radius instead. Without the bound, an actor
    whose x reads the wrong way walks the object out of the episode's 12 mm bound; with a
    plain clip at ``radius`` it stays at the edge until its attempts run out; the mirror
    inserts more than either (docs/results.md, "Agents and training").

    The hand's pose is tracked from the actions themselves, in the start's frame (translations
    are in the gripper's frame, which turns with the yaw actions), so the bound needs nothing
    the policy does not know. ``radius = 0`` leaves actions as they are. ``reset()`` starts a
    new episode. Actions are clipped to [-1, 1] before they are followed, as the env does.
    """

    def __init__(self, radius: float = 0.0, action_scale: Any = ACTION_SCALE) -> None:
        radius = float(radius)
        scale = np.asarray(action_scale, np.float64).reshape(-1)
        if scale.shape != (3,) or not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"xy bound: action_scale must be 3 values > 0, got {action_scale}")
        if not (math.isfinite(radius) and radius >= 0.0):
            raise ValueError(f"xy bound: radius must be >= 0 m, got {radius}")
        self.radius = radius
        self.action_scale = scale
        self.reset()

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> XYBound:
        """The bound a saved policy's meta asks for (none when it names no radius)."""
        named = _named_in_meta(meta, "xy_bound_m")
        return cls() if named is None else cls(*named)

    def reset(self, seed: int | None = None) -> None:
        """A new episode: the hand is at its start (``seed`` unused)."""
        self.xy = np.zeros(2)  # hand position from the start, in the start's frame (m)
        self.yaw = 0.0  # hand yaw from the start (rad)
        self.mirrored = 0  # moves replaced by a mirror jump this episode

    def apply(self, action: np.ndarray) -> np.ndarray:
        """``action`` (clipped to [-1, 1]) with its translation bounded; a new float32 array."""
        a = np.clip(np.array(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        scale = self.action_scale
        if self.radius > 0.0:
            to_start = rot2(self.yaw)
            new = self.xy + to_start @ (a[XY] * scale[XY])
            past = np.abs(new) > self.radius
            if past.any():
                # toward the mirror image where the hand is already on the side it would
                # leave by; clipped at the radius where it comes from the start or across it
                outward = np.sign(self.xy) == np.sign(new)
                reach = np.where(outward, -np.minimum(np.abs(self.xy), self.radius), self.radius)
                new = np.where(past, np.sign(new) * reach, new)
                move = to_start.T @ (new - self.xy) / scale[XY]  # unit actions, gripper frame
                # shortened as a whole, not clipped per axis: the hand stays on the segment
                # between two points within the bound, so within it
                a[XY] = move / max(1.0, float(np.abs(move).max()))
                self.mirrored += 1
        out = a.astype(np.float32)
        followed = out.astype(np.float64)  # the move the env will make, to its float32
        self.xy = self.xy + rot2(self.yaw) @ (followed[XY] * scale[XY])
        self.yaw += float(followed[YAW] * scale[YAW])
        return out

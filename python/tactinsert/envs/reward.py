"""Reward, error norm and termination of the insertion task: the one place they are defined.

The paper (Dong et al. 2021, eq. 1): ``R_t = e_{t-1} - e_t - P + alpha * R_s`` where ``e`` is the
norm of the pose error, ``P`` a constant penalty per insertion attempt and ``R_s`` a bonus paid
on success (``alpha = 1`` on success, else 0). An episode terminates on success or when the
error leaves ``|x| <= 12 mm, |y| <= 12 mm, |theta| <= 15 deg``; it is truncated after 15 attempts.

The paper does not give the units of ``e``; here ``e`` is dimensionless: the Euclidean norm of
``(x / xy_unit, y / xy_unit, theta / theta_unit)``, with 1 mm and 1 degree as the units, so a
5 mm error and a 5 degree error weigh the same.

Two readings of the paper's text, kept as they are (the published reproduction was trained with
them): ``P`` is also paid on the step whose move leaves the bounds, where the env makes no
attempt (one more point of penalty on a failure that costs ``e`` growing past 12 anyway); and the
15-attempt limit is a Gymnasium truncation, not a terminal state as in the paper's list, so the
trainer bootstraps through it (the critic sees the error, not the attempt count, so the value of
the state at the limit is the value of the same error earlier in an episode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardConfig:
    """Constants of the reward and the termination (SI units; see the module docstring)."""

    xy_unit: float = 1e-3  # m: 1 mm of x or y error counts 1 in e
    theta_unit: float = math.radians(1.0)  # rad: 1 degree of theta error counts 1 in e
    penalty: float = 1.0  # P, paid on every step (an attempt, or the move out of bounds)
    success_bonus: float = 10.0  # R_s, paid on success
    max_xy: float = 0.012  # m: |x| or |y| beyond this terminates (failure)
    max_theta: float = math.radians(15.0)  # rad: |theta| beyond this terminates (failure)
    max_attempts: int = 15  # truncation after this many attempts


def error_norm(error: np.ndarray | tuple[float, float, float], cfg: RewardConfig) -> float:
    """``e``: the dimensionless norm of the pose error ``(x m, y m, theta rad)``."""
    x, y, th = (float(v) for v in np.asarray(error, dtype=np.float64).reshape(3))
    return math.sqrt((x / cfg.xy_unit) ** 2 + (y / cfg.xy_unit) ** 2 + (th / cfg.theta_unit) ** 2)


def out_of_bounds(error: np.ndarray | tuple[float, float, float], cfg: RewardConfig) -> bool:
    """True when the error is beyond the limits that end an episode as a failure."""
    x, y, th = (float(v) for v in np.asarray(error, dtype=np.float64).reshape(3))
    return abs(x) > cfg.max_xy or abs(y) > cfg.max_xy or abs(th) > cfg.max_theta


def reward(
    prev_error: np.ndarray | tuple[float, float, float],
    error: np.ndarray | tuple[float, float, float],
    success: bool,
    cfg: RewardConfig,
) -> float:
    """``R_t = e_{t-1} - e_t - P + alpha R_s`` for one attempt."""
    r = error_norm(prev_error, cfg) - error_norm(error, cfg) - cfg.penalty
    if success:
        r += cfg.success_bonus
    return float(r)


@dataclass(frozen=True)
class StepOutcome:
    """Reward and the Gymnasium flags of one step."""

    reward: float
    terminated: bool
    truncated: bool
    failed: bool  # terminated because the error left the bounds


def outcome(
    prev_error: np.ndarray | tuple[float, float, float],
    error: np.ndarray | tuple[float, float, float],
    success: bool,
    attempts: int,
    cfg: RewardConfig,
) -> StepOutcome:
    """Reward, termination and truncation after an attempt (``attempts`` counts it).

    Success wins over everything; an out-of-bounds error terminates as a failure; otherwise the
    episode is truncated once ``attempts >= max_attempts``.
    """
    failed = (not success) and out_of_bounds(error, cfg)
    terminated = bool(success or failed)
    truncated = bool((not terminated) and attempts >= cfg.max_attempts)
    return StepOutcome(reward(prev_error, error, success, cfg), terminated, truncated, failed)

"""Reward, error norm and termination against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tactinsert.envs import reward as rwd

CFG = rwd.RewardConfig()


def test_error_norm_by_hand() -> None:
    # 3 mm, 4 mm, 0 deg -> 5 (units: 1 mm, 1 deg)
    assert rwd.error_norm((0.003, 0.004, 0.0), CFG) == pytest.approx(5.0)
    # 0, 0, 12 deg -> 12
    assert rwd.error_norm((0.0, 0.0, math.radians(12.0)), CFG) == pytest.approx(12.0)
    # 1 mm, 2 mm, 2 deg -> 3
    assert rwd.error_norm((0.001, -0.002, math.radians(-2.0)), CFG) == pytest.approx(3.0)


def test_reward_formula_by_hand() -> None:
    # e goes 5 -> 3: R = 5 - 3 - P(1) = 1; success adds R_s = 10
    assert rwd.reward((0.003, 0.004, 0.0), (0.003, 0.0, 0.0), False, CFG) == pytest.approx(1.0)
    assert rwd.reward((0.003, 0.004, 0.0), (0.003, 0.0, 0.0), True, CFG) == pytest.approx(11.0)
    # worse error: 3 -> 5: R = -2 - 1 = -3
    assert rwd.reward((0.003, 0.0, 0.0), (0.003, 0.004, 0.0), False, CFG) == pytest.approx(-3.0)
    custom = rwd.RewardConfig(penalty=0.5, success_bonus=4.0)
    assert rwd.reward((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True, custom) == pytest.approx(3.5)


@pytest.mark.parametrize(
    ("error", "out"),
    [
        ((0.012, 0.0, 0.0), False),  # on the limit: still inside
        ((0.0121, 0.0, 0.0), True),
        ((0.0, -0.0121, 0.0), True),
        ((0.0, 0.0, math.radians(15.0)), False),
        ((0.0, 0.0, -math.radians(15.1)), True),
        ((0.011, -0.011, math.radians(14.0)), False),
    ],
)
def test_bounds(error: tuple[float, float, float], out: bool) -> None:
    assert rwd.out_of_bounds(error, CFG) is out


def test_outcome_flags() -> None:
    ok = rwd.outcome((0.003, 0.0, 0.0), (0.0, 0.0, 0.0), True, 2, CFG)
    assert (ok.terminated, ok.truncated, ok.failed) == (True, False, False)
    assert ok.reward == pytest.approx(3.0 - 0.0 - 1.0 + 10.0)
    fail = rwd.outcome((0.010, 0.0, 0.0), (0.013, 0.0, 0.0), False, 3, CFG)
    assert (fail.terminated, fail.truncated, fail.failed) == (True, False, True)
    assert fail.reward == pytest.approx(10.0 - 13.0 - 1.0)
    trunc = rwd.outcome((0.001, 0.0, 0.0), (0.001, 0.0, 0.0), False, 15, CFG)
    assert (trunc.terminated, trunc.truncated) == (False, True)
    assert trunc.reward == pytest.approx(-1.0)
    go_on = rwd.outcome((0.001, 0.0, 0.0), (0.001, 0.0, 0.0), False, 14, CFG)
    assert (go_on.terminated, go_on.truncated) == (False, False)
    # success on the last allowed attempt is a success, not a truncation
    last = rwd.outcome((0.001, 0.0, 0.0), (0.0, 0.0, 0.0), True, 15, CFG)
    assert (last.terminated, last.truncated) == (True, False)


def test_error_norm_rejects_wrong_size() -> None:
    with pytest.raises(ValueError):
        rwd.error_norm(np.zeros(2), CFG)

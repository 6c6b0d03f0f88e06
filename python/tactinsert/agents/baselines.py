"""Scripted reference policies: zero, random, and an oracle that acts from the true error.

They bracket any learned policy in the evaluation table: ``zero`` succeeds only where the
initial error already fits the clearance, ``random`` is the paper's data-collection policy, and
``oracle`` (which reads the true pose error from ``info``, so it is not a tactile policy) is an
upper bound that also checks the env's action convention.

A policy that sets ``wants_info = True`` is called as ``act(obs, info)`` by the evaluation loop;
one with a ``reset(seed)`` method is reset with a per-trial seed before each trial, so that
stochastic policies are reproducible and see common random numbers too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from tactinsert.envs.config import ACTION_SCALE


class ZeroPolicy:
    """Never moves: the insertion succeeds only if the initial error is within the clearance."""

    name = "zero"
    obs_mode: str | None = None  # any observation mode

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The zero action, whatever ``obs`` is."""
        return np.zeros(3, dtype=np.float32)


class RandomPolicy:
    """Uniform actions in [-1, 1]^3 (the paper's data-collection policy), seeded per trial."""

    name = "random"
    obs_mode: str | None = None

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Draw the next actions from a generator seeded with ``seed`` (None: fresh entropy)."""
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """A uniform random action in [-1, 1]^3, whatever ``obs`` is."""
        return self._rng.uniform(-1.0, 1.0, size=3).astype(np.float32)


def _default_action_scale() -> np.ndarray:
    return np.asarray(ACTION_SCALE, dtype=np.float64).reshape(3)


class OraclePolicy:
    """Moves by minus the true pose error (``info["error"]``), scaled into the action box.

    The error is the object's pose in the target frame, the action a move of the gripper in its
    own frame, whose yaw is the error's theta (``tactinsert.envs.attempt``): with
    ``frame="gripper"`` (default) the xy correction is rotated into that frame; ``frame="target"`` uses it as is.
    The object's small offset in the grasp is ignored (a residual of about theta times that
    offset, well inside the clearance). ``gain`` < 1 under-corrects; the action is clipped to
    [-1, 1], so errors beyond one action's reach take several attempts. Needs ``info``.
    """

    name = "oracle"
    obs_mode: str | None = None
    wants_info = True

    def __init__(
        self,
        action_scale: Sequence[float] | None = None,
        gain: float = 1.0,
        frame: str = "gripper",
    ) -> None:
        if frame not in ("gripper", "target"):
            raise ValueError(f"frame: expected 'gripper' or 'target', got {frame!r}")
        self._scale = (
            None if action_scale is None else np.asarray(action_scale, np.float64).reshape(3)
        )
        self.gain = float(gain)
        self.frame = frame

    @property
    def action_scale(self) -> np.ndarray:
        """The move of one unit action (m, m, rad): the one given, else the env's."""
        if self._scale is None:
            self._scale = _default_action_scale()
        return self._scale

    def act(self, obs: np.ndarray, info: Mapping[str, Any] | None = None) -> np.ndarray:
        """The action that undoes ``gain`` times the true error ``info["error"]`` (x, y, theta);
        ``obs`` is unused. ValueError without that error."""
        if info is None or "error" not in info:
            raise ValueError("OraclePolicy.act: info with the true 'error' (x, y, theta) needed")
        err = np.asarray(info["error"], dtype=np.float64).reshape(3)
        delta = -err
        if self.frame == "gripper":
            c, s = np.cos(err[2]), np.sin(err[2])
            delta[:2] = np.array([[c, s], [-s, c]]) @ delta[:2]  # R(theta)^T: into the gripper
        return np.clip(self.gain * delta / self.action_scale, -1.0, 1.0).astype(np.float32)


SCRIPTED: dict[str, type] = {"zero": ZeroPolicy, "random": RandomPolicy, "oracle": OraclePolicy}


def make_scripted(name: str) -> ZeroPolicy | RandomPolicy | OraclePolicy:
    """A scripted policy by name (``zero``, ``random``, ``oracle``); ValueError otherwise."""
    try:
        return SCRIPTED[name]()
    except KeyError:
        raise ValueError(
            f"scripted policy: expected one of {sorted(SCRIPTED)}, got {name!r}"
        ) from None

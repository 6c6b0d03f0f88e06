"""Output gains of a trained actor, measured on attempts the actor never trained on.

TD3's actor is pushed along dQ/da of each replayed sample. The asymmetric critic sees the true
error, so on an axis that the observation cannot predict (the yaw, from one attempt: probe
R^2 ~ 0) that gradient points to each sample's own yaw, and the big actor learns to reproduce
it from whatever in the frames tells the samples apart: an action that moves the robot by a
few degrees at random on new attempts (docs/results.md, "Agents and training", has the
measured spread). The same over-fitting, milder, makes its x steps too large for what one
attempt tells about x.

The remedy is the one ``agents.sl`` uses for the regression: on fresh attempts of the
deterministic policy, scale each output's pre-tanh activation by a gain g_k in [0, 1], either
the one that fits the corrective action best (``agents.sl.fitted_gains``) or, with the critic
as the judge, the one that maximises its mean value Q1(s, tanh(g * z)) (``critic_gains``,
coordinate ascent on a grid). An output that helps keeps a large gain; one that moves at
random is pulled toward "do not move". The gains multiply the output layer's rows
(``scale_output_rows``), so the calibrated policy is the same network. The trainer adopts them
only if the same episodes, run again with them, return more (``Trainer.calibrate``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from tactinsert.agents.networks import TwinCritic

_TANH_LIMIT = 1.0 - 1e-6  # actions are tanh outputs; atanh of the clip stays finite


@dataclass
class GainSearch:
    """The gains ``critic_gains`` chose and the critic's mean value before and after."""

    gains: list[float]
    q_before: float  # mean Q1 at gains 1 (the actor as trained)
    q_after: float  # mean Q1 at the chosen gains
    points: int  # attempts the search averaged over
    curves: list[list[float]]  # per output, mean Q1 along the grid at the others' final gains

    def to_dict(self) -> dict:
        """The search as a JSON-ready dict of its fields."""
        return {
            "gains": self.gains,
            "q_before": self.q_before,
            "q_after": self.q_after,
            "points": self.points,
            "curves": self.curves,
        }


@torch.no_grad()
def mean_q(critic: TwinCritic, states: np.ndarray, actions: np.ndarray, gains: np.ndarray) -> float:
    """The critic's mean Q1(state, tanh(gains * atanh(action))) over the attempts."""
    s, z = _inputs(critic, states, actions)
    return _mean_q(critic, s, z, np.asarray(gains, np.float64))


def _inputs(
    critic: TwinCritic, states: np.ndarray, actions: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    states = np.asarray(states, np.float32)
    actions = np.asarray(actions, np.float32)
    if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions):
        raise ValueError(
            f"states/actions: expected (N, S) and (N, A), got {states.shape} and {actions.shape}"
        )
    dev = next(critic.parameters()).device
    s = torch.as_tensor(states, device=dev)
    z = torch.atanh(torch.as_tensor(actions, device=dev).clamp(-_TANH_LIMIT, _TANH_LIMIT))
    return s, z


def _mean_q(critic: TwinCritic, s: torch.Tensor, z: torch.Tensor, g: np.ndarray) -> float:
    was_training = critic.training
    critic.eval()
    a = torch.tanh(z * torch.as_tensor(g, dtype=torch.float32, device=z.device))
    q = float(critic.q1_only(s, a).mean())
    critic.train(was_training)
    return q


@torch.no_grad()
def critic_gains(
    critic: TwinCritic,
    states: np.ndarray,
    actions: np.ndarray,
    grid: int = 21,
    sweeps: int = 3,
) -> GainSearch:
    """Per-output gains in [0, 1] maximising the mean of Q1(state, tanh(g * atanh(action))).

    ``states`` (N, S): the critic's input at each attempt; ``actions`` (N, A): the actor's
    deterministic actions there, in (-1, 1). Coordinate ascent over the outputs on ``grid``
    evenly spaced gains, ``sweeps`` passes; a tie keeps the larger gain (the actor as trained
    wins unless the critic prefers a smaller step). N = 0 gives gains of 1.
    """
    s, z = _inputs(critic, states, actions)
    if grid < 2 or sweeps < 1:
        raise ValueError(f"grid >= 2 and sweeps >= 1 expected, got {grid} and {sweeps}")
    dim = z.shape[1]
    if len(z) == 0:
        return GainSearch([1.0] * dim, float("nan"), float("nan"), 0, [])
    values = np.linspace(0.0, 1.0, grid)

    def mean_q(g: np.ndarray) -> float:
        return _mean_q(critic, s, z, g)

    def curve(g: np.ndarray, k: int) -> list[float]:
        out = []
        for v in values:
            trial = g.copy()
            trial[k] = v
            out.append(mean_q(trial))
        return out

    gains = np.ones(dim)
    q_before = mean_q(gains)
    for _ in range(sweeps):
        previous = gains.copy()
        for k in range(dim):
            q = np.asarray(curve(gains, k))
            gains[k] = values[np.flatnonzero(q == q.max())[-1]]
        if np.array_equal(gains, previous):
            break
    curves = [curve(gains, k) for k in range(dim)]
    return GainSearch(
        gains=[float(g) for g in gains],
        q_before=q_before,
        q_after=mean_q(gains),
        points=len(z),
        curves=curves,
    )

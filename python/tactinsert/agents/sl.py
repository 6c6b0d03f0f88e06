"""The supervised (SL) policy of the paper and the regression that bootstraps the RL actor.

The SL policy is the actor network trained with an MSE loss to regress the true pose error; it
acts as minus its prediction. To share the architecture (tanh-bounded output) with the RL actor,
the network regresses the error in action units, ``-error / ACTION_SCALE`` clipped to [-1, 1],
so its output *is* the action: ``predicted_error = -output * ACTION_SCALE``. The same fit on 300
random-policy attempts in the line-wall env bootstraps the RL actor.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class RegressionConfig:
    """Hyperparameters of the error regression (SL policy and actor bootstrap)."""

    epochs: int = 30
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def error_to_action(error: np.ndarray, action_scale: np.ndarray) -> np.ndarray:
    """The corrective action for a pose error: minus the error in action units, clipped."""
    return np.clip(-np.asarray(error, np.float64) / action_scale, -1.0, 1.0).astype(np.float32)


def action_to_error(action: np.ndarray, action_scale: np.ndarray) -> np.ndarray:
    """The pose error an SL output stands for (inverse of ``error_to_action`` inside the clip)."""
    return -np.asarray(action, np.float64) * action_scale


@torch.no_grad()
def predict(actor: nn.Module, obs: np.ndarray, batch_size: int = 64) -> np.ndarray:
    """Actor outputs for a stack of observations (N, ...), in batches."""
    dev = next(actor.parameters()).device
    outs = []
    for i in range(0, len(obs), batch_size):
        outs.append(actor(torch.as_tensor(obs[i : i + batch_size], device=dev).float()).cpu())
    return torch.cat(outs).numpy() if outs else np.zeros((0, 3), np.float32)


def regression_mse(actor: nn.Module, obs: np.ndarray, targets: np.ndarray) -> float:
    """Mean squared error of the actor's output against ``targets`` (action units)."""
    return float(np.mean((predict(actor, obs) - targets) ** 2))


def fit_regression(
    actor: nn.Module,
    obs: np.ndarray,
    targets: np.ndarray,
    config: RegressionConfig,
    rng: np.random.Generator,
) -> list[float]:
    """Train ``actor`` to output ``targets`` with MSE; returns the mean loss of each epoch."""
    if len(obs) != len(targets) or len(obs) == 0:
        raise ValueError(
            f"obs/targets: expected the same non-zero length, got {len(obs)}, {len(targets)}"
        )
    dev = next(actor.parameters()).device
    opt = torch.optim.Adam(actor.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    y_all = torch.as_tensor(targets, dtype=torch.float32)
    history = []
    actor.train()
    for _ in range(config.epochs):
        perm = rng.permutation(len(obs))
        total = 0.0
        for i in range(0, len(perm), config.batch_size):
            idx = perm[i : i + config.batch_size]
            x = torch.as_tensor(obs[idx], device=dev).float()
            loss = nn.functional.mse_loss(actor(x), y_all[idx].to(dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.item()) * len(idx)
        history.append(total / len(perm))
    return history


class SLPolicy:
    """The SL baseline: acts as minus its predicted error (the actor output, in action units)."""

    def __init__(self, actor: nn.Module, action_scale: np.ndarray | None = None) -> None:
        self.actor = actor.eval()
        self.action_scale = None if action_scale is None else np.asarray(action_scale, np.float64)
        self.meta: dict = {}

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.act_batch(np.asarray(obs)[None])[0]

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        return predict(self.actor, np.asarray(obs)).astype(np.float32)

    def predict_error(self, obs: np.ndarray) -> np.ndarray:
        """Estimated pose error (x m, y m, theta rad) for a batch of observations."""
        if self.action_scale is None:
            raise ValueError("predict_error: this policy was saved without an action scale")
        return action_to_error(self.act_batch(obs), self.action_scale)

"""The supervised (SL) policy of the paper and the regression that bootstraps the RL actor.

The SL policy is the actor network trained with an MSE loss to regress the true pose error; it
acts as minus its prediction. To share the architecture (tanh-bounded output) with the RL actor,
the network regresses the error in action units, ``-error / ACTION_SCALE`` clipped to [-1, 1],
so its output *is* the action: ``predicted_error = -output * ACTION_SCALE``. The same fit on 300
random-policy attempts in the line-wall env bootstraps the RL actor.

The fit holds back a fifth of the points (whole episodes), keeps the epoch that predicts them
best, and shrinks each output by the gain that fits them best (``RegressionConfig``): an output
the observation cannot predict (the yaw, from one attempt) is pulled toward "do not move".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from tactinsert.agents import symmetry


@dataclass
class RegressionConfig:
    """Hyperparameters of the error regression (SL policy and actor bootstrap)."""

    epochs: int = 30
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0
    # Early stopping: this fraction of the training points is held back, and the weights of the
    # epoch with the lowest MSE on it are kept (0: train on everything for ``epochs``). Without
    # it the big actor fits noise wherever the observation says nothing about the target: the
    # line-wall bootstrap and the SL policy both came out with ~3 deg of yaw action per attempt
    # that is uncorrelated with the yaw error (docs/results.md, "Agents and training").
    validation_fraction: float = 0.2
    # With a validation split: also shrink each output toward zero by the gain that fits it
    # best on the held-back points, clip(<pred, target> / <pred, pred>, 0, 1), applied to the
    # output layer's row of that output (``shrink_outputs``). An output that the observation
    # cannot predict gets a gain near 0 and stops moving the robot at random.
    shrink_outputs: bool = True

    def to_dict(self) -> dict:
        """The config as a JSON-ready dict of its fields."""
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


def validation_split(
    n: int, fraction: float, rng: np.random.Generator, groups: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(validation, training) indices of ``n`` points: about ``fraction`` of them held back at
    random, whole ``groups`` (N,) at a time when given (a group is never split)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"validation_fraction: expected in [0, 1), got {fraction}")
    n_val = int(round(fraction * n))
    if fraction > 0 and not 1 <= n_val < n:
        raise ValueError(
            f"validation_fraction {fraction} of {n} points leaves "
            f"{n_val} for validation and {n - n_val} for training; need at least one each"
        )
    if groups is None:
        order = rng.permutation(n)
        return np.sort(order[:n_val]), order[n_val:]
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise ValueError(f"groups: expected ({n},), got {groups.shape}")
    held: list[np.ndarray] = []
    count = 0
    for g in rng.permutation(np.unique(groups)) if n_val else ():
        if count >= n_val:
            break
        held.append(np.flatnonzero(groups == g))
        count += len(held[-1])
    val_idx = np.sort(np.concatenate(held)) if held else np.zeros(0, np.int64)
    fit_idx = rng.permutation(np.setdiff1d(np.arange(n), val_idx))
    if n_val and not len(fit_idx):
        raise ValueError("validation_fraction: the groups leave no point for training")
    return val_idx, fit_idx


@dataclass
class FitResult:
    """What ``fit_regression`` did: the mean training loss of each epoch and, with early
    stopping, the validation MSE of each epoch (epoch 0: before training) and the epoch kept."""

    epoch_losses: list[float]
    validation_mse: list[float] = field(default_factory=list)
    best_epoch: int | None = None
    validation_points: int = 0
    output_gains: list[float] | None = None  # per output, with ``shrink_outputs``


def fit_regression(
    actor: nn.Module,
    obs: np.ndarray,
    targets: np.ndarray,
    config: RegressionConfig,
    rng: np.random.Generator,
    groups: np.ndarray | None = None,
    symmetries: np.ndarray | None = None,
    obs_kind: str = "flow",
) -> FitResult:
    """Train ``actor`` to output ``targets`` with MSE. With ``config.validation_fraction`` > 0 a
    random part of the points is held back and the weights of the epoch with the lowest
    validation MSE are restored at the end (epoch 0, the untrained weights, included).
    ``groups`` (N,): points of one group (the attempts of one episode: same grasp, same yaw
    error) go to the same side of that split, so that validation does not reward recognising an
    episode seen in training.

    ``symmetries`` (N,): each point's symmetry bit mask (``agents.symmetry``); with it, every
    row of a training batch is put under an element of its mask (or none), drawn per row, the
    same for its observation (of ``obs_kind``) and its target (an action, which mirrors as the
    error does). Validation and the output gains see the points as they are."""
    if len(obs) != len(targets) or len(obs) == 0:
        raise ValueError(
            f"obs/targets: expected the same non-zero length, got {len(obs)}, {len(targets)}"
        )
    if symmetries is not None:
        symmetries = np.asarray(symmetries)
        if symmetries.shape != (len(obs),):
            raise ValueError(f"symmetries: expected ({len(obs)},), got {symmetries.shape}")
        symmetry.check_obs_shape(tuple(obs.shape[1:]), obs_kind)
    val_idx, fit_idx = validation_split(len(obs), config.validation_fraction, rng, groups)
    n_val = len(val_idx)
    dev = next(actor.parameters()).device
    opt = torch.optim.Adam(actor.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    result = FitResult(epoch_losses=[], validation_points=n_val)
    best_state = None

    def validate(epoch: int) -> None:
        nonlocal best_state
        mse = regression_mse(actor.eval(), obs[val_idx], targets[val_idx])
        actor.train()
        result.validation_mse.append(mse)
        if result.best_epoch is None or mse < result.validation_mse[result.best_epoch]:
            result.best_epoch = epoch
            best_state = {k: v.detach().clone() for k, v in actor.state_dict().items()}

    if n_val:
        validate(0)
    actor.train()
    for epoch in range(1, config.epochs + 1):
        perm = fit_idx[rng.permutation(len(fit_idx))]
        total = 0.0
        for i in range(0, len(perm), config.batch_size):
            idx = perm[i : i + config.batch_size]
            xb, yb = obs[idx], targets[idx]
            if symmetries is not None:
                pick = symmetry.draw(symmetries[idx], rng)
                (xb,), (yb,) = symmetry.apply_drawn(pick, obs_kind, (xb,), (yb,))
            x = torch.as_tensor(xb, device=dev).float()
            loss = nn.functional.mse_loss(actor(x), torch.as_tensor(yb, device=dev).float())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.item()) * len(idx)
        result.epoch_losses.append(total / len(perm))
        if n_val:
            validate(epoch)
    if best_state is not None:
        actor.load_state_dict(best_state)
    if config.shrink_outputs:
        if not n_val:
            raise ValueError("shrink_outputs: needs a validation split (validation_fraction > 0)")
        gains = fitted_gains(predict(actor.eval(), obs[val_idx]), targets[val_idx])
        scale_output_rows(actor, gains)
        result.output_gains = [float(g) for g in gains]
    return result


def fitted_gains(pred: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Per output (column), the factor in [0, 1] by which ``pred`` fits ``targets`` best in
    squared error: clip(<pred, target> / <pred, pred>, 0, 1)."""
    p = np.asarray(pred, np.float64)
    y = np.asarray(targets, np.float64)
    return np.clip((p * y).sum(0) / np.maximum((p**2).sum(0), 1e-12), 0.0, 1.0)


def output_layer(actor: nn.Module) -> nn.Linear:
    """The actor's last linear layer (its rows are the outputs, before the tanh)."""
    last = None
    for m in actor.modules():
        if isinstance(m, nn.Linear):
            last = m
    if last is None:
        raise ValueError("output_layer: the actor has no linear layer")
    return last


@torch.no_grad()
def scale_output_rows(actor: nn.Module, gains: np.ndarray) -> None:
    """Multiplies output k's pre-tanh activation by ``gains[k]`` (its row of weights and bias):
    for the small outputs it is meant for, tanh(g z) ~ g tanh(z)."""
    layer = output_layer(actor)
    g = torch.as_tensor(np.asarray(gains, dtype=np.float32), device=layer.weight.device)
    if g.shape != (layer.out_features,):
        raise ValueError(f"gains: expected ({layer.out_features},), got {tuple(g.shape)}")
    layer.weight.mul_(g[:, None])
    if layer.bias is not None:
        layer.bias.mul_(g)


class SLPolicy:
    """The SL baseline: acts as minus its predicted error (the actor output, in action units)."""

    def __init__(self, actor: nn.Module, action_scale: np.ndarray | None = None) -> None:
        self.actor = actor.eval()
        self.action_scale = None if action_scale is None else np.asarray(action_scale, np.float64)
        self.meta: dict = {}

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action (float32, in [-1, 1]^3) for one observation."""
        return self.act_batch(np.asarray(obs)[None])[0]

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """The actions (float32, one row per observation) for a batch of observations."""
        return predict(self.actor, np.asarray(obs)).astype(np.float32)

    def predict_error(self, obs: np.ndarray) -> np.ndarray:
        """Estimated pose error (x m, y m, theta rad) for a batch of observations."""
        if self.action_scale is None:
            raise ValueError("predict_error: this policy was saved without an action scale")
        return action_to_error(self.act_batch(obs), self.action_scale)

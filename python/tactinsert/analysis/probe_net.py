"""The probe's learned readout: a small network from one attempt's features to the error.

The ridge and kernel readouts of ``probe`` map one object's few hundred attempts linearly (or
through a Gaussian kernel) from a flat feature vector. This one reads the same features laid out
as they were measured (``probe.feature_layout``: the flow's 6x8 cells of each kept frame, the
pooled RGB frames, the F/T stream, ...) with a convolution, is trained on the training attempts
of every object together (the physics of a rim contact is shared; the RL actor too is one
network over all objects), and with the cell's mirror images (``agents.symmetry``: a reflected
error gives the reflected flow and F/T, measured in the simulator), so that each training
attempt counts up to four times. Early stopping on the validation attempts; scored on the
probe's held-out test attempts of each object, which it never sees.

The network (``ObservationNet``): an observation (F, C, H, W) has its frames stacked as
channels: a 3x3 convolution to 32 channels, stride-2 convolutions to 64 until the map is at most
6 rows high (a second 3x3 convolution if it already is), the map flattened (where on the pad the
contact sits matters), dropout, a hidden layer of 128 and the output (x, y, theta). A stream
(T, C) is flattened into the same head. Inputs are standardised per channel (one scale for the
channel in every frame) and targets scaled per axis, on the fitting attempts; the loss is the
mean squared error of the three scaled axes.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from tactinsert.agents import symmetry

# axes whose validation R^2 picks the epoch: x and y (theta is not predictable from one
# attempt; letting it choose would pick the epoch on noise)
SELECT_AXES = (0, 1)


@dataclass(frozen=True)
class NetConfig:
    """Training of the probe's network readout."""

    epochs: int = 120
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-2
    dropout: float = 0.3
    hidden: int = 128
    seed: int = 0
    # torch threads while training (0: torch's own setting). One by default: the float sums'
    # order depends on the thread count and training amplifies it, so with one thread the
    # readout is a function of its seed on any number of cores (2 threads: 1.6x faster)
    threads: int = 1

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(
                f"NetConfig: epochs and batch_size must be >= 1, got {self.epochs}, "
                f"{self.batch_size}"
            )
        if self.threads < 0:
            raise ValueError(f"NetConfig: threads must be >= 0, got {self.threads}")
        if not (self.lr > 0 and self.weight_decay >= 0 and 0 <= self.dropout < 1):
            raise ValueError(
                f"NetConfig: expected lr > 0, weight_decay >= 0, 0 <= dropout < 1, got "
                f"{self.lr}, {self.weight_decay}, {self.dropout}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The config as a JSON-ready dict of its fields."""
        return asdict(self)


class _Standardise(nn.Module):
    """(x - mean) / std per input channel, held as buffers of the broadcast ``shape``."""

    def __init__(self, mean: np.ndarray, std: np.ndarray, shape: tuple[int, ...]) -> None:
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32).reshape(shape))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32).reshape(shape))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x.float() - self.mean) / self.std


def channel_stats(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (at least 1e-6) per channel C of observations (N, F, C, H, W) or (N, T, C),
    over everything else: one scale for a channel in every frame, so that the small flow of the
    early frames is not blown up to the size of the last one's."""
    x = np.asarray(obs, dtype=np.float64)
    if x.ndim == 5:
        axes: tuple[int, ...] = (0, 1, 3, 4)
    elif x.ndim == 3:
        axes = (0, 1)
    else:
        raise ValueError(
            f"probe_net: expected observations (N, F, C, H, W) or (N, T, C), got {x.shape}"
        )
    return x.mean(axis=axes), np.maximum(x.std(axis=axes), 1e-6)


class ObservationNet(nn.Module):
    """The readout network of one observation shape (see the module's docstring)."""

    def __init__(
        self, obs_shape: tuple[int, ...], mean: np.ndarray, std: np.ndarray, cfg: NetConfig
    ) -> None:
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        if len(obs_shape) == 4:
            f, c, h, w = obs_shape
            self.norm = _Standardise(mean, std, (1, 1, -1, 1, 1))
            layers: list[nn.Module] = [nn.Conv2d(f * c, 32, 3, padding=1), nn.ReLU()]
            cin = 32
            while h > 6:
                layers += [nn.Conv2d(cin, 64, 3, stride=2, padding=1), nn.ReLU()]
                cin, h, w = 64, (h + 1) // 2, (w + 1) // 2
            if cin == 32:
                layers += [nn.Conv2d(32, 64, 3, padding=1), nn.ReLU()]
            self.body = nn.Sequential(*layers, nn.Flatten())
            n = 64 * h * w
        elif len(obs_shape) == 2:
            self.norm = _Standardise(mean, std, (1, 1, -1))
            self.body = nn.Flatten()
            n = int(np.prod(obs_shape))
        else:
            raise ValueError(
                f"probe_net: an observation is (F, C, H, W) or (T, C), got {tuple(obs_shape)}"
            )
        self.head = nn.Sequential(
            nn.Dropout(cfg.dropout), nn.Linear(n, cfg.hidden), nn.ReLU(), nn.Linear(cfg.hidden, 3)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The three outputs (N, 3) for a batch of observations (N, *obs_shape)."""
        x = self.norm(obs)
        if len(self.obs_shape) == 4:  # the frames' channels stacked: (N, F * C, H, W)
            x = x.reshape(x.shape[0], -1, *x.shape[3:])
        return self.head(self.body(x))


def _predict(net: nn.Module, obs: np.ndarray, batch: int = 256) -> np.ndarray:
    net.eval()
    with torch.no_grad():
        out = [
            net(torch.as_tensor(obs[i : i + batch], dtype=torch.float32)).numpy()
            for i in range(0, len(obs), batch)
        ]
    return np.concatenate(out).astype(np.float64) if out else np.zeros((0, 3))


def _r2(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    ss_tot = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
    return 1.0 - ((y - p) ** 2).sum(axis=0) / np.maximum(ss_tot, 1e-30)


def fit_heldout(
    obs: np.ndarray,
    error: np.ndarray,
    fit: np.ndarray,
    val: np.ndarray,
    test: np.ndarray,
    cfg: NetConfig,
    mirror_kind: str | None = None,
    mirror_mask: int = 0,
    label: str = "",
    progress: bool = False,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Train the readout on ``obs[fit]`` -> ``error[fit]`` (with each row put under a mirror
    image drawn from ``mirror_mask``'s elements or none, for observations of ``mirror_kind``:
    ``"flow"`` or ``"ft"``; None: no mirror images), keep the epoch whose validation R^2 (mean of
    x and y) is highest, and return its predictions on ``obs[test]`` and a summary (best epoch,
    its validation R^2 per axis, seconds)."""
    obs = np.asarray(obs)
    error = np.asarray(error, dtype=np.float64)
    if obs.ndim not in (3, 5):
        raise ValueError(
            f"probe_net: an observation is (F, C, H, W) or (T, C), got {tuple(obs.shape[1:])}"
        )
    if len(obs) != len(error) or error.shape[1:] != (3,):
        raise ValueError(
            f"probe_net: expected obs (N, ...) and error (N, 3), got {obs.shape}, {error.shape}"
        )
    if len(fit) == 0 or len(val) == 0:
        raise ValueError(
            f"probe_net: need fitting and validation attempts, got {len(fit)}, {len(val)}"
        )
    if not np.isfinite(obs[np.concatenate([fit, val, test])]).all():
        raise ValueError("probe_net: observations must be finite")
    if mirror_kind is not None:
        symmetry.check_obs_shape(tuple(obs.shape[1:]), mirror_kind)
    with _torch_threads(cfg.threads):
        return _train(obs, error, (fit, val, test), cfg, mirror_kind, mirror_mask, label, progress)


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads set to ``n`` (0: left as they are), restored afterwards."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _train(
    obs: np.ndarray,
    error: np.ndarray,
    split: tuple[np.ndarray, np.ndarray, np.ndarray],
    cfg: NetConfig,
    mirror_kind: str | None,
    mirror_mask: int,
    label: str,
    progress: bool,
) -> tuple[np.ndarray, dict[str, Any]]:
    """``fit_heldout`` past its checks."""
    fit, val, test = split
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    scale = error[fit].std(axis=0)
    scale[scale < 1e-12] = 1.0
    mean, std = channel_stats(obs[fit])
    net = ObservationNet(tuple(obs.shape[1:]), mean, std, cfg)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    masks = np.full(len(fit), mirror_mask if mirror_kind is not None else 0)
    best: tuple[float, dict[str, torch.Tensor] | None, int, np.ndarray] = (
        -np.inf,
        None,
        -1,
        np.full(3, np.nan),
    )
    for epoch in range(cfg.epochs):
        net.train()
        order = rng.permutation(len(fit))
        for i in range(0, len(order), cfg.batch_size):
            rows = order[i : i + cfg.batch_size]
            xb, yb = obs[fit[rows]], error[fit[rows]]
            if mirror_kind is not None:
                pick = symmetry.draw(masks[rows], rng)
                (xb,), (yb,) = symmetry.apply_drawn(pick, mirror_kind, (xb,), (yb,))
            x = torch.as_tensor(xb, dtype=torch.float32)
            target = torch.as_tensor(yb / scale, dtype=torch.float32)
            loss = nn.functional.mse_loss(net(x), target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        val_r2 = _r2(error[val], _predict(net, obs[val]) * scale)
        score = float(val_r2[list(SELECT_AXES)].mean())
        if best[1] is None or score > best[0]:  # (a NaN score never replaces a kept epoch)
            state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            best = (score, state, epoch + 1, val_r2)
        if progress and ((epoch + 1) % 20 == 0 or epoch + 1 == cfg.epochs):
            print(
                f"probe net {label}: epoch {epoch + 1}/{cfg.epochs}, validation R^2 x "
                f"{val_r2[0]:.3f} y {val_r2[1]:.3f} ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    assert best[1] is not None
    net.load_state_dict(best[1])
    pred = _predict(net, obs[test]) * scale
    info = {
        "best_epoch": best[2],
        "validation_r2": {ax: float(v) for ax, v in zip(("x", "y", "theta"), best[3], strict=True)},
        "mirrors": mirror_kind is not None and mirror_mask != 0,
        "seconds": time.perf_counter() - t0,
    }
    return pred, info

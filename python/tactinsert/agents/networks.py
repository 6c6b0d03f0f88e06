"""Actor and critic networks of the paper, plus the plain MLPs used to check TD3 on Pendulum.

The tactile actor follows Fig. 2 of the paper: a per-frame CNN (4 conv layers, kernels 5, 3, 3, 3)
turning the frame of both sensors into 512 features, a 2-layer LSTM of 512 over the 12 frames and
an MLP of 512 and 256 units ending in a tanh-bounded 3-D action. The critic is asymmetric: a small
MLP of the true pose error (x, y, theta) and the action, twinned for clipped double Q.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ActorSpec:
    """Everything needed to rebuild an actor: its kind, input shape and size knobs.

    ``kind``: ``"tactile"`` (CNN + LSTM + MLP over (T, C, H, W) frames), ``"ft"`` (LSTM + MLP over
    (T, 5) force/torque samples) or ``"mlp"`` (a flat vector, for Pendulum).
    The defaults are the paper's sizes.
    """

    kind: str = "tactile"
    obs_shape: tuple[int, ...] = (12, 4, 24, 32)
    action_dim: int = 3
    conv_channels: tuple[int, ...] = (32, 64, 64, 64)
    conv_kernels: tuple[int, ...] = (5, 3, 3, 3)
    conv_strides: tuple[int, ...] = (2, 2, 1, 2)
    features: int = 512
    lstm_hidden: int = 512
    lstm_layers: int = 2
    mlp_hidden: tuple[int, ...] = (512, 256)
    # Initial input normalisation std (the mean starts at 0); the trainer replaces both with
    # per-channel statistics of the bootstrap data (``set_normalization``).
    input_scale: float = 1.0

    def to_dict(self) -> dict:
        """The spec as a plain dict (tuples stay tuples), the form saved in a policy file."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ActorSpec:
        """The spec ``to_dict`` wrote, with its lists (as JSON or a policy file hold them) made
        tuples again."""
        d = dict(d)
        for k in ("obs_shape", "conv_channels", "conv_kernels", "conv_strides", "mlp_hidden"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


def mlp(sizes: Sequence[int], out_act: nn.Module | None = None) -> nn.Sequential:
    """Fully connected layers with ReLU between them (and ``out_act`` after the last, if given)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class _Normalized(nn.Module):
    """Per-channel input normalisation held as buffers, so it travels with the weights."""

    channel_axis: int = -1  # axis of the channel in one observation (without the batch axis)

    def _init_norm(self, spec: ActorSpec) -> None:
        c = spec.obs_shape[self.channel_axis] if self.channel_axis is not None else 1
        self.register_buffer("obs_mean", torch.zeros(c))
        self.register_buffer("obs_std", torch.full((c,), float(spec.input_scale)))

    @torch.no_grad()
    def set_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.obs_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.obs_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))

    def _normalize(self, obs: torch.Tensor) -> torch.Tensor:
        nd = obs.dim() - 1  # dims of one observation
        ax = self.channel_axis % nd
        shape = [1] * obs.dim()
        shape[1 + ax] = -1
        return (obs.float() - self.obs_mean.view(shape)) / self.obs_std.view(shape)


def channel_stats(obs: torch.Tensor, channel_axis: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std per channel of a batch of observations (B, ...), for ``set_normalization``."""
    x = obs.float()
    ax = 1 + channel_axis % (x.dim() - 1)
    dims = [d for d in range(x.dim()) if d != ax]
    return x.mean(dim=dims), x.std(dim=dims)


class FrameCNN(nn.Module):
    """Per-frame encoder: 4 conv layers (kernels 5, 3, 3, 3) and a linear layer to ``features``.

    All frames of a batch (B x T of them) go through it as one batch of images."""

    # A class-wide switch; the update-speed bench turns it off for its baseline.
    channels_last: bool = True

    def __init__(self, spec: ActorSpec) -> None:
        super().__init__()
        c, h, w = spec.obs_shape[1:]
        layers: list[nn.Module] = []
        cin = c
        for cout, k, s in zip(
            spec.conv_channels, spec.conv_kernels, spec.conv_strides, strict=True
        ):
            layers += [nn.Conv2d(cin, cout, k, stride=s, padding=k // 2), nn.ReLU()]
            cin = cout
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            n = self.conv(torch.zeros(1, c, h, w)).numel()
        self.fc = nn.Sequential(nn.Linear(n, spec.features), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The features (N, ``features``) of a batch of frames (N, C, H, W)."""
        # channels_last lets oneDNN use its blocked NHWC kernels: about 25 % less CPU time for
        # the forward and backward of the paper's CNN on 768 frames (docs/benchmarks.md,
        # Training). Same function; float rounding differs at the 1e-7 level.
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.fc(self.conv(x).flatten(1))


class TactileActor(_Normalized):
    """CNN per frame -> LSTM over frames -> MLP -> tanh action. Input (B, T, C, H, W)."""

    channel_axis = 1

    def __init__(self, spec: ActorSpec) -> None:
        super().__init__()
        self.spec = spec
        self._init_norm(spec)
        self.cnn = FrameCNN(spec)
        self.lstm = nn.LSTM(spec.features, spec.lstm_hidden, spec.lstm_layers, batch_first=True)
        self.head = mlp([spec.lstm_hidden, *spec.mlp_hidden, spec.action_dim])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The actions (B, 3) in [-1, 1] for a batch of frame stacks (B, T, C, H, W)."""
        b, t = obs.shape[:2]
        x = self._normalize(obs)
        f = self.cnn(x.reshape(b * t, *x.shape[2:])).reshape(b, t, -1)
        out, _ = self.lstm(f)
        return torch.tanh(self.head(out[:, -1]))


class FTActor(_Normalized):
    """The paper's smaller F/T actor: an LSTM over the (32, 5) stream and an MLP. Input (B, T, 5)."""

    channel_axis = -1

    def __init__(self, spec: ActorSpec) -> None:
        super().__init__()
        self.spec = spec
        self._init_norm(spec)
        self.lstm = nn.LSTM(
            spec.obs_shape[-1], spec.lstm_hidden, spec.lstm_layers, batch_first=True
        )
        self.head = mlp([spec.lstm_hidden, *spec.mlp_hidden, spec.action_dim])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The actions (B, 3) in [-1, 1] for a batch of F/T streams (B, T, 5)."""
        out, _ = self.lstm(self._normalize(obs))
        return torch.tanh(self.head(out[:, -1]))


class MLPActor(_Normalized):
    """Flat-vector actor for Pendulum-style checks: MLP -> tanh. Input (B, D)."""

    channel_axis = -1

    def __init__(self, spec: ActorSpec) -> None:
        super().__init__()
        self.spec = spec
        self._init_norm(spec)
        n = 1
        for s in spec.obs_shape:
            n *= s
        self.net = mlp([n, *spec.mlp_hidden, spec.action_dim])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The actions in [-1, 1] for a batch of observations (B, ...), flattened to (B, D)."""
        return torch.tanh(self.net(self._normalize(obs.flatten(1))))


def build_actor(spec: ActorSpec) -> nn.Module:
    """The actor of ``spec.kind``."""
    kinds = {"tactile": TactileActor, "ft": FTActor, "mlp": MLPActor}
    if spec.kind not in kinds:
        raise ValueError(f"actor kind: expected one of {sorted(kinds)}, got {spec.kind!r}")
    return kinds[spec.kind](spec)


class TwinCritic(nn.Module):
    """Two independent MLP Q-functions of (state, action); the state is the true error (asymmetric)."""

    def __init__(self, state_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256)) -> None:
        super().__init__()
        self.q1 = mlp([state_dim + action_dim, *hidden, 1])
        self.q2 = mlp([state_dim + action_dim, *hidden, 1])

    def forward(
        self, state: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Both Q-values, each (B,), of the states (B, state_dim) and actions (B, action_dim)."""
        x = torch.cat([state, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)

    def q1_only(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The first Q-value (B,) alone, the one the actor's loss and the gain search use."""
        return self.q1(torch.cat([state, action], dim=-1)).squeeze(-1)

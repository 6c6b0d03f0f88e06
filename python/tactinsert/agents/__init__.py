"""Agents: the paper's actor and asymmetric critic, TD3, the replay buffer and the SL policy.

``load_policy(path)`` turns a saved run (its folder, ``policy.pt`` or ``checkpoint.pt``) into a
``Policy``: one observation in, one deterministic action in [-1, 1]^3 out (plus, for a run whose
calibration kept them, the turn of a yaw sweep that counts the episode's attempts and a bound
on the hand's travel from its start: ``agents.search``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from tactinsert.agents.networks import ActorSpec, TwinCritic, build_actor
from tactinsert.agents.replay import ReplayBuffer
from tactinsert.agents.search import XYBound, YawSweep
from tactinsert.agents.sl import SLPolicy
from tactinsert.agents.td3 import TD3, TD3Config

__all__ = [
    "ActorPolicy",
    "ActorSpec",
    "Policy",
    "ReplayBuffer",
    "SLPolicy",
    "TD3",
    "TD3Config",
    "TwinCritic",
    "XYBound",
    "YawSweep",
    "build_actor",
    "load_policy",
    "policy_payload",
]

POLICY_FORMAT = "tactinsert-policy-v1"


@runtime_checkable
class Policy(Protocol):
    """What the evaluation needs of an agent: a deterministic action for one observation."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action in [-1, 1]^3 (x, y, yaw) for one observation."""


class ActorPolicy:
    """A trained actor (RL or SL) as a ``Policy``; no exploration noise.

    A calibrated RL run may add a yaw sweep (``meta["yaw_sweep_rad"]`` > 0, chosen by
    ``Trainer.calibrate``; ``tactinsert.agents.search``): ``act`` then adds the sweep's turn to
    the actor's yaw, and ``reset()`` (the evaluation calls it before every trial) starts the
    sweep again. It may also bound the hand's travel from the episode's start
    (``meta["xy_bound_m"]`` > 0: ``agents.search.XYBound``), applied after the sweep.
    ``act_batch`` is always the actor alone.
    """

    def __init__(self, actor: nn.Module, meta: dict[str, Any] | None = None) -> None:
        self.actor = actor.eval()
        self.meta = dict(meta or {})
        self.sweep = YawSweep.from_meta(self.meta)
        self.bound = XYBound.from_meta(self.meta)

    def reset(self, seed: int | None = None) -> None:
        """A new episode: the yaw sweep and the travel bound start again (``seed`` unused)."""
        self.sweep.reset(seed)
        self.bound.reset(seed)

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """The actor's actions (float32, one row per observation) for a batch of observations."""
        dev = next(self.actor.parameters()).device
        x = torch.as_tensor(np.asarray(obs), device=dev).float()
        return self.actor(x).cpu().numpy().astype(np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action for one observation: the actor's, then the sweep's turn and the bound."""
        return self.bound.apply(self.sweep.apply(self.act_batch(np.asarray(obs)[None])[0]))


def policy_payload(actor: nn.Module, spec: ActorSpec, **meta: Any) -> dict[str, Any]:
    """The small, self-describing dict ``load_policy`` reads (weights on CPU)."""
    return {
        "format": POLICY_FORMAT,
        "actor_spec": spec.to_dict(),
        "actor": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "meta": meta,
    }


def actor_from_state(
    spec: ActorSpec, state: dict[str, torch.Tensor], device: str | torch.device = "cpu"
) -> nn.Module:
    """The actor of ``spec`` with the weights ``state``, built without drawing a random number.

    The module is built on the meta device (no initialisation runs) and takes the loaded
    tensors, so that loading a policy never advances torch's global generator: a training in
    the same process (``tactinsert reproduce`` evaluates the last policy in a thread beside the
    next training) draws the same numbers whenever a load happens.
    """
    with torch.device("meta"):
        actor = build_actor(spec)
    actor.load_state_dict(state, strict=True, assign=True)
    left = [n for n, t in (*actor.named_parameters(), *actor.named_buffers()) if t.is_meta]
    if left:
        raise ValueError(f"actor state: no values for {left}")
    return actor.to(device)


# The files of a run folder that hold a policy, in the order load_policy looks for them.
POLICY_FILES: tuple[str, ...] = ("policy.pt", "checkpoint.pt")


def policy_file(path: str | Path) -> Path:
    """The file that ``load_policy(path)`` reads: ``path`` itself, or the first of
    ``POLICY_FILES`` in the run folder ``path``; FileNotFoundError if there is none."""
    p = Path(path)
    if p.is_dir():
        for name in POLICY_FILES:
            if (p / name).is_file():
                return p / name
        raise FileNotFoundError(f"no {' or '.join(POLICY_FILES)} in {p}")
    if not p.is_file():
        raise FileNotFoundError(f"policy file not found: {p}")
    return p


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> ActorPolicy | SLPolicy:
    """Load a policy from a run folder (its ``policy.pt``, else ``checkpoint.pt``) or a file.

    An SL run gives an ``SLPolicy`` (it also has ``predict_error``), any other an ``ActorPolicy``.
    """
    p = policy_file(path)
    # Policies and checkpoints hold only tensors and plain Python data.
    data = torch.load(p, map_location=device, weights_only=True)
    if isinstance(data, dict) and "policy" in data:
        data = data["policy"]
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise ValueError(f"{p}: not a tactinsert policy or checkpoint")
    actor = actor_from_state(ActorSpec.from_dict(data["actor_spec"]), data["actor"], device)
    meta = dict(data.get("meta") or {})
    if meta.get("algo") == "sl":
        scale = meta.get("action_scale")
        pol = SLPolicy(actor, None if scale is None else np.asarray(scale))
        pol.meta = meta
        return pol
    return ActorPolicy(actor, meta)

"""What a training run is built from: its env, the action scale, the actor's spec, episode seeds."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from tactinsert.agents.networks import ActorSpec
from tactinsert.envs.config import ACTION_SCALE
from tactinsert.envs.fake import FakeInsertionEnv
from tactinsert.envs.reward import RewardConfig
from tactinsert.sim.scenes import GraspPhysics
from tactinsert.training.config import TrainConfig

# Offsets that keep the per-episode env seeds of the phases apart.
SEED_RL, SEED_BOOT, SEED_HELDOUT, SEED_SL, SEED_CALIB = 0, 1 << 20, 2 << 20, 3 << 20, 4 << 20


def make_env(cfg: TrainConfig, env_name: str) -> Any:
    """The env of ``cfg.env`` (simulated or fake), starting in ``env_name``."""
    e = cfg.env
    kwargs = {
        "env": env_name,
        "objects": tuple(e.objects),
        "obs_mode": e.obs_mode,
        "xy_range": e.xy_range,
        "theta_range": e.theta_range,
        "seed": cfg.seed,
        # a start whose first attempt inserts is the trial's success with zero actions (the
        # paper's protocol): reset reports it, and the episode loops skip it
        "inserted_start": "report",
        **e.kwargs,
    }
    if isinstance(kwargs.get("physics"), dict):  # a GraspPhysics read back from a saved config
        kwargs["physics"] = GraspPhysics(**kwargs["physics"])
    if e.backend == "fake":
        return FakeInsertionEnv(**kwargs)
    if e.backend == "sim":
        # the TimeLimit never cuts an episode before the env's own truncation
        # (tactinsert.envs.insertion)
        steps = (kwargs.get("reward") or RewardConfig()).max_attempts
        return gym.make(
            "tactinsert/Insertion-v0",
            max_episode_steps=steps,
            disable_env_checker=True,
            **kwargs,
        )
    raise ValueError(f"env.backend: expected 'sim' or 'fake', got {e.backend!r}")


def resolve_device(name: str) -> Any:
    """The torch device of ``run.device``: ``cpu``, ``cuda``, ``cuda:N`` or ``auto`` (the first
    GPU torch sees, else the CPU). A GPU that torch does not see is a ValueError naming
    ``run.device`` (found before any work). Under Ray, a task that asked for a GPU sees only its
    own as ``cuda:0`` (Ray sets ``CUDA_VISIBLE_DEVICES``)."""
    import torch

    text = str(name).strip().lower()
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(text)
    except RuntimeError:
        raise ValueError(f"run.device: expected cpu, cuda, cuda:N or auto, got {name!r}") from None
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0 or (dev.index is not None and dev.index >= n):
            raise ValueError(
                f"run.device: {name!r} asked for, but torch sees {n} GPU(s); use cpu or auto"
            )
    elif dev.type != "cpu":
        raise ValueError(f"run.device: expected cpu, cuda, cuda:N or auto, got {name!r}")
    return dev


def action_scale_of(env: Any) -> np.ndarray:
    """The env's ACTION_SCALE: action 1.0 in (x m, y m, theta rad)."""
    scale = getattr(env.unwrapped, "ACTION_SCALE", ACTION_SCALE)
    return np.asarray(scale, np.float64).reshape(3)


def episode_seed(seed: int, phase: int, index: int) -> int:
    """A distinct, reproducible env seed for episode ``index`` of a phase."""
    return int(np.random.SeedSequence([seed, phase + index]).generate_state(1)[0])


def actor_spec_for(cfg: TrainConfig, obs_shape: tuple[int, ...]) -> ActorSpec:
    """The actor the config's network section describes, for observations of ``obs_shape``
    (input scale 64 for rgb pixels, 1 otherwise)."""
    n = cfg.network
    return ActorSpec(
        kind=n.actor,
        obs_shape=tuple(obs_shape),
        conv_channels=tuple(n.conv_channels),
        conv_kernels=tuple(n.conv_kernels),
        conv_strides=tuple(n.conv_strides),
        features=n.features,
        lstm_hidden=n.lstm_hidden,
        lstm_layers=n.lstm_layers,
        mlp_hidden=tuple(n.mlp_hidden),
        input_scale=64.0 if cfg.env.obs_mode == "rgb" else 1.0,
    )

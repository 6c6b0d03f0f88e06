"""Checkpoints of a training run: what ``checkpoint.pt`` holds, writing it and reading it back.

Everything the loop depends on is saved at episode boundaries (written atomically): networks,
optimizers, replay buffer, RNG states (python, numpy, torch), counters, curriculum stage and the
metrics so far; ``policy.pt`` and ``calibration.json`` are written with it.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from tactinsert import atomic_io

if TYPE_CHECKING:  # annotations only: the trainer imports this module
    from tactinsert.training.trainer import Trainer

CHECKPOINT_VERSION = 1


def checkpoint(trainer: Trainer) -> dict[str, Any]:
    """Everything a resume needs, at an episode boundary: networks, optimizers, replay, RNG
    states, counters, curriculum, metrics, bootstrap and calibration results."""
    return {
        "version": CHECKPOINT_VERSION,
        "config": trainer.cfg.to_dict(),
        "policy": trainer.policy(),
        "agent": trainer.agent.state_dict(),
        "replay": trainer.replay.state_dict(),
        "curriculum": trainer.curriculum.state_dict(),
        "rng": {
            "python": random.getstate(),
            "numpy": trainer.rng.bit_generator.state,
            "torch": torch.get_rng_state(),
            # The env is reseeded from (seed, episode) at every reset; its generator's state
            # at the boundary is kept for the record only.
            "env": _env_rng_state(trainer.env),
        },
        "counters": {
            "episode": trainer.episode,
            "attempts_total": trainer.attempts_total,
            "bootstrapped": trainer.bootstrapped,
            "finished": trainer.finished,
            "seconds": dict(trainer.seconds),
            "cpu_seconds": dict(trainer.cpu_seconds),
        },
        "metrics": list(trainer.metrics),
        "bootstrap": trainer.bootstrap_result,
        "calibration": trainer.calibration,
    }


def save(trainer: Trainer) -> None:
    """Write the checkpoint, ``policy.pt`` and ``calibration.json`` together, atomically."""
    ck = checkpoint(trainer)
    with atomic_io.uninterrupted():  # the checkpoint, its policy and calibration agree
        atomic_io.write_with(trainer.out / "checkpoint.pt", lambda f: torch.save(ck, f))
        atomic_io.write_with(trainer.out / "policy.pt", lambda f: torch.save(ck["policy"], f))
        if trainer.calibration is not None:
            atomic_io.write_json(trainer.out / "calibration.json", trainer.calibration)


def restore(trainer: Trainer, ck: dict[str, Any]) -> None:
    """Put the state of checkpoint ``ck`` (``load_checkpoint``) into ``trainer``."""
    if ck.get("version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"checkpoint: expected version {CHECKPOINT_VERSION}, got {ck.get('version')}"
        )
    trainer.agent.load_state_dict(ck["agent"])
    trainer.replay.load_state_dict(ck["replay"])
    trainer.curriculum.load_state_dict(ck["curriculum"])
    rng = ck["rng"]
    random.setstate(rng["python"])
    trainer.rng.bit_generator.state = rng["numpy"]
    torch.set_rng_state(rng["torch"])
    c = ck["counters"]
    trainer.episode = int(c["episode"])
    trainer.attempts_total = int(c["attempts_total"])
    trainer.bootstrapped = bool(c["bootstrapped"])
    trainer.finished = bool(c["finished"])
    trainer.seconds = dict(c["seconds"])
    trainer.cpu_seconds = dict(c.get("cpu_seconds", {"env": 0.0, "update": 0.0}))
    trainer.metrics = list(ck["metrics"])
    trainer.bootstrap_result = ck["bootstrap"]
    trainer.calibration = ck.get("calibration")  # absent in runs from before calibration


def _env_rng_state(env: Any) -> Any:
    try:
        return env.unwrapped.np_random.bit_generator.state
    except AttributeError:
        return None


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a run's ``checkpoint.pt`` (tensors and plain Python data only: ``weights_only``)."""
    return torch.load(path, map_location="cpu", weights_only=True)


def replay_capacity(ck: dict[str, Any]) -> int:
    """The replay capacity a resumed trainer needs: a wrapped ring keeps its size (0: the
    config's)."""
    r = ck["replay"]
    return int(r["capacity"]) if r["size"] == r["capacity"] else 0

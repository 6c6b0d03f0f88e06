"""Training runs as folders: ``train`` (a new run or ``--resume``) and ``recalibrate``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import torch

from tactinsert import atomic_io
from tactinsert.training.checkpoints import load_checkpoint, replay_capacity
from tactinsert.training.config import TrainConfig, get_config
from tactinsert.training.metrics import summary
from tactinsert.training.trainer import Trainer


def train(
    config: TrainConfig | str,
    out: str | Path,
    seed: int | None = None,
    budget: int | None = None,
    resume: bool = False,
    progress: bool = True,
    on_episode: Any = None,
) -> Path:
    """Train a policy into the run folder ``out`` and return it.

    ``config``: a TrainConfig or a named config. ``seed``/``budget`` override the config's.
    ``resume``: continue from ``out/checkpoint.pt`` (its config wins; ``budget`` may raise the
    total), exactly where it stopped. ``on_episode(row, recent)``: called after each RL
    episode (``Trainer.on_episode``).
    """
    out = Path(out)
    ck = None
    if resume:
        path = out / "checkpoint.pt"
        if not path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}")
        ck = load_checkpoint(path)
        cfg = TrainConfig.from_dict(ck["config"])
        if seed is not None and seed != cfg.seed:
            raise ValueError(f"seed: the run was trained with seed {cfg.seed}, got {seed}")
    else:
        cfg = get_config(config) if isinstance(config, str) else config
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
    if budget is not None:
        if budget < 1:
            raise ValueError(f"budget: expected >= 1 attempts, got {budget}")
        cfg = dataclasses.replace(cfg, budget=int(budget))
    out.mkdir(parents=True, exist_ok=True)
    threads_before = torch.get_num_threads()
    capacity = 0 if ck is None else replay_capacity(ck)
    trainer = Trainer(cfg, out, progress=progress, replay_capacity=capacity)
    trainer.on_episode = on_episode
    if ck is not None:
        trainer.load(ck)
        if trainer.attempts_total < cfg.budget and not trainer.curriculum.done:
            trainer.finished = False
            trainer.calibration = None  # the actor trains on: its gains are chosen again
    atomic_io.write_json(out / "config.json", cfg.to_dict())
    trainer.open_writer(purge_step=trainer.attempts_total if ck is not None else None)
    try:
        with trainer.stop.installed():
            if cfg.algo == "sl":
                if not trainer.finished:
                    trainer.train_sl()
            elif cfg.algo == "td3":
                trainer.train_rl()
            else:
                raise ValueError(f"algo: expected 'td3' or 'sl', got {cfg.algo!r}")
    finally:
        trainer.close()
        torch.set_num_threads(threads_before)
    atomic_io.write_json(out / "summary.json", summary(trainer))
    return out


def recalibrate(
    run: str | Path,
    method: str | None = None,
    episodes: int | None = None,
    progress: bool = True,
    yaw_sweep_deg: tuple[float, ...] | None = None,
    xy_bound: bool | None = None,
) -> dict[str, Any]:
    """Calibrate a finished RL run again, by ``method`` and/or on ``episodes`` episodes and/or
    with the sweep steps ``yaw_sweep_deg`` (empty: no sweep; default: its config's) and/or with
    the x, y bound tried or not (``xy_bound``; default: its config's), and rewrite
    its policy.pt, checkpoint, calibration.json, config.json and summary.json. The actor as
    trained is untouched; returns the new calibration."""
    run = Path(run)
    path = run / "checkpoint.pt"
    if not path.is_file():
        raise FileNotFoundError(f"recalibrate: no checkpoint at {path}")
    ck = load_checkpoint(path)
    cfg = TrainConfig.from_dict(ck["config"])
    if cfg.algo != "td3":
        raise ValueError(f"recalibrate: {run} is an {cfg.algo!r} run; only RL runs have a critic")
    given = (
        ("method", method),
        ("episodes", episodes),
        ("yaw_sweep_deg", yaw_sweep_deg),
        ("xy_bound", xy_bound),
    )
    over = {k: v for k, v in given if v is not None}
    if "yaw_sweep_deg" in over:
        over["yaw_sweep_deg"] = tuple(float(d) for d in over["yaw_sweep_deg"])
    cal = dataclasses.replace(cfg.calibration, **over)  # validates the method
    if cal.episodes < 1:
        raise ValueError(f"recalibrate: expected episodes >= 1, got {cal.episodes}")
    cfg = dataclasses.replace(cfg, calibration=cal)
    threads_before = torch.get_num_threads()
    trainer = Trainer(cfg, run, progress=progress, replay_capacity=replay_capacity(ck))
    try:
        trainer.load(ck)
        if not trainer.finished:
            raise ValueError(
                f"recalibrate: {run} has not finished training "
                "(tactinsert train --resume finishes and calibrates it)"
            )
        trainer.calibrate()
        with atomic_io.uninterrupted():  # the run's files agree on the new calibration
            trainer.save()
            atomic_io.write_json(run / "config.json", cfg.to_dict())
            atomic_io.write_json(run / "summary.json", summary(trainer))
    finally:
        trainer.close()
        torch.set_num_threads(threads_before)
    return trainer.calibration or {}


def read_config(run: str | Path) -> TrainConfig:
    """The config the run folder ``run`` was trained with (its ``config.json``)."""
    return TrainConfig.from_dict(json.loads((Path(run) / "config.json").read_text()))

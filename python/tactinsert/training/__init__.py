"""Training: configs, curriculum and the trainer behind ``tactinsert train``."""

from __future__ import annotations

from tactinsert.training.config import TrainConfig, config_names, get_config
from tactinsert.training.trainer import (
    read_config,
    read_metrics,
    recalibrate,
    run_finished,
    train,
)

__all__ = [
    "TrainConfig",
    "config_names",
    "get_config",
    "read_config",
    "read_metrics",
    "recalibrate",
    "run_finished",
    "train",
]

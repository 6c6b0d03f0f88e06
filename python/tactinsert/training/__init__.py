"""Training: configs, curriculum and the trainer behind ``tactinsert train``."""

from __future__ import annotations

from tactinsert.training.config import TrainConfig, config_names, get_config
from tactinsert.training.metrics import read_metrics, run_finished
from tactinsert.training.runs import read_config, recalibrate, train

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

"""The tasks the executor runs: a training that picks up where an earlier try stopped.

``train_run`` is what every backend runs for one training: it starts the run, or resumes it
from its last checkpoint when the folder holds one (a worker killed mid-training and retried by
Ray, a sweep restored after its driver died, a rerun by hand), or returns at once when the run
has finished. The trainer's resume is exact (``tactinsert.training.trainer``), so a training
that was interrupted and resumed ends with the parameters of one that was not. The chunk of
evaluation trials is ``tactinsert.evaluation.chunks.run_chunk``.
"""

from __future__ import annotations

import dataclasses
import os
import socket
from pathlib import Path
from typing import Any

from tactinsert import atomic_io

# The file in a run folder that says which process on which host runs (or last ran) it.
WORKER_FILE = "worker.json"


def run_is_done(run: Path) -> bool:
    """Whether the run folder holds a finished training (its summary says so and its policy
    is there)."""
    from tactinsert.training import run_finished  # lazily: torch

    return (run / "summary.json").is_file() and (run / "policy.pt").is_file() and run_finished(run)


def train_run(
    config: Any,
    out: str | Path,
    seed: int | None = None,
    budget: int | None = None,
    progress: bool = False,
    device: str | None = None,
    on_episode: Any = None,
) -> str:
    """Train ``config`` (a TrainConfig or a config name) into ``out``, resuming from its
    checkpoint if it holds one; a finished run returns at once. ``device``: the torch device of
    the networks (``run.device``; None keeps the config's). Returns the run folder. Also
    writes ``out/worker.json``: the process and host running it."""
    from tactinsert.training import get_config, train  # lazily: torch

    run = Path(out)
    if run_is_done(run):
        return str(run)
    run.mkdir(parents=True, exist_ok=True)
    atomic_io.write_json(run / WORKER_FILE, {"pid": os.getpid(), "host": socket.gethostname()})
    resume = (run / "checkpoint.pt").is_file()
    cfg = None
    if not resume:
        cfg = get_config(config) if isinstance(config, str) else config
        if device is not None:
            cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, device=device))
    train(
        cfg if cfg is not None else "resumed",
        run,
        seed=seed,
        budget=budget,
        resume=resume,
        progress=progress,
        on_episode=on_episode,
    )
    return str(run)

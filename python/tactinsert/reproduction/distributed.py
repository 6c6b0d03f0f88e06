"""Table I on an executor: every training at once, each evaluation as its training ends.

``reproduce_on`` is what ``reproduce(cfg, executor=...)`` (``tactinsert reproduce --ray``)
runs: the trainings of the rows not trained yet are submitted together (each a task of one CPU,
or with ``cfg.gpus_per_training`` GPUs), the scripted rows are evaluated meanwhile, and when a
training finishes its evaluation starts, its chunks submitted to the same executor, so that a
cluster with a CPU per training finishes in about the time of the slowest training and its
evaluation. A training task resumes from its run folder's checkpoint (a retried task, a rerun
after the driver died); an evaluation resumes from its journal; the state file, the folders and
the table are those of the sequential pipeline (``tactinsert.reproduction.pipeline``), and the
table does not depend on the order (common random numbers; each training is a function of its
config and seed).
"""

from __future__ import annotations

import concurrent.futures as cf
import threading
import time
from collections.abc import Callable
from pathlib import Path

from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.evaluation.results import TRIALS_JOURNAL, EvalResult, load_result
from tactinsert.evaluation.runner import EnvFactory, evaluate, load_any
from tactinsert.execution.backends import Executor, Resources, as_completed
from tactinsert.reproduction.pipeline import (
    BOOTSTRAP,
    STATE_FILE,
    LoadFn,
    ReproduceConfig,
    ReproduceOutput,
    State,
    TrainFn,
    _evaluation_done,
    _sha_of,
    find_bootstrap_snapshot,
    finish,
)


def train_task(
    train_fn: TrainFn | None, config: str, run: str, seed: int, budget: int | None, gpus: float
) -> str:
    """One training of the reproduction, as an executor task: ``train_fn`` (default the
    trainer, ``execution.tasks.train_run``, which resumes from the run's checkpoint) into
    ``run``, on a GPU if ``gpus`` > 0. Returns the run folder."""
    path = Path(run)
    if train_fn is None:
        from tactinsert.execution.tasks import train_run

        return train_run(config, path, seed=seed, budget=budget, device="cuda" if gpus else None)
    resume = (path / "checkpoint.pt").is_file()
    return str(train_fn(config, path, seed=seed, budget=budget, resume=resume, progress=False))


def reproduce_on(
    executor: Executor,
    cfg: ReproduceConfig,
    *,
    train_fn: TrainFn | None = None,
    load_fn: LoadFn | None = None,
    env_factory: EnvFactory | None = None,
    make_plots: bool = True,
    log: Callable[[str], None] = print,
) -> ReproduceOutput:
    """Train and evaluate every row of ``cfg`` through ``executor``; see the module docstring."""
    if cfg.gpus_per_training > executor.gpus:  # such a training would wait for a GPU forever
        raise ValueError(
            f"--gpus-per-trial: {cfg.gpus_per_training:g} asked for, the {executor.kind} "
            f"executor has {executor.gpus:g} GPU(s)"
        )
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    state = State(out / STATE_FILE, cfg.settings())
    load_fn = load_fn or load_any
    ecfg = EvalConfig(objects=tuple(cfg.objects), trials=cfg.trials, seed=cfg.seed)
    res = Resources(cpus=1.0, gpus=float(cfg.gpus_per_training))
    cancel = threading.Event()

    def evaluate_row(row: str, spec: str | Path) -> EvalResult:
        edir = out / "eval" / row
        sha = _sha_of(spec)
        if _evaluation_done(edir, ecfg, sha):
            log(f"[reproduce] {row}: evaluated (skipped)")
            return load_result(edir)
        log(f"[reproduce] {row}: evaluating {cfg.trials} trials x {len(cfg.objects)} objects")
        policy, _, source = load_fn(spec)
        with state.timed("evaluate", row):
            result = evaluate(
                policy,
                ecfg,
                name=row,
                env_factory=env_factory,
                progress=False,
                source={**source, "sha256": sha if sha else source.get("sha256")},
                cancel=cancel,
                journal=edir / TRIALS_JOURNAL,
                replace_other=True,
                executor=executor,
            )
        result.write(edir)
        state.mark_evaluated(
            row, {"dir": str(edir), "wall_s": result.wall_s, "executor": executor.kind}
        )
        return result

    # (row, config, budget) of every training this reproduction needs; the bootstrap row's
    # training only where RL*'s run keeps no snapshot of its bootstrapped actor
    trainings: list[tuple[str, str, int | None]] = [
        (n, cfg.train_configs.get(n, n), cfg.budgets.get(n)) for n in cfg.policies
    ]
    runs: dict[str, Path] = {name: out / "runs" / name for name, _, _ in trainings}
    runs[BOOTSTRAP] = out / "runs" / BOOTSTRAP
    started: dict[cf.Future, tuple[str, str, int | None, float]] = {}
    evals = cf.ThreadPoolExecutor(max_workers=max(1, len(trainings) + 1 + len(cfg.scripted)))
    rows: dict[str, cf.Future] = {}

    def start(name: str, config: str, budget: int | None) -> None:
        if state.trained(name) and runs[name].is_dir():
            log(f"[reproduce] {name}: trained (skipped)")
            trained(name)
            return
        log(f"[reproduce] {name}: training {config} into {runs[name]} ({executor.kind})")
        fut = executor.submit(
            train_task,
            train_fn,
            config,
            str(runs[name]),
            cfg.seed,
            budget,
            float(cfg.gpus_per_training),
            resources=res,
            name=f"train {name}",
        )
        started[fut] = (name, config, budget, time.perf_counter())

    def trained(name: str) -> None:
        """Evaluate the row ``name`` now trained; after RL*, the bootstrap row."""
        rows[name] = evals.submit(evaluate_row, name, runs[name])
        if name == "rl_star" and cfg.bootstrap:
            boot = find_bootstrap_snapshot(runs[name])
            if boot is not None:
                rows[BOOTSTRAP] = evals.submit(evaluate_row, BOOTSTRAP, boot)
            else:  # RL*'s config stopped after one attempt, while its actor is still frozen
                start(BOOTSTRAP, cfg.train_configs.get(name, name), 1)

    try:
        for s in cfg.scripted:  # nothing to train: they run while the trainings do
            rows[s] = evals.submit(evaluate_row, s, s)
        for name, config, budget in trainings:
            start(name, config, budget)
        while started:
            fut = next(as_completed(executor, list(started), cancel))
            name, config, budget, t0 = started.pop(fut)
            fut.result()  # a training that failed (after Ray's retries) stops the reproduction
            from tactinsert.training import run_finished  # lazily: torch

            if not run_finished(runs[name]):
                raise KeyboardInterrupt(f"training of {name} stopped before its end")
            wall = time.perf_counter() - t0
            state.add_wall("train", name, wall)
            state.mark_trained(
                name, {"run": str(runs[name]), "config": config, "budget": budget, "wall_s": wall}
            )
            log(f"[reproduce] {name}: trained ({wall:.0f} s)")
            trained(name)
        order = [
            r
            for p in cfg.policies
            for r in (p, *([BOOTSTRAP] if p == "rl_star" and BOOTSTRAP in rows else []))
        ]
        results = [rows[r].result() for r in (*order, *cfg.scripted)]
    except BaseException:
        cancel.set()
        executor.cancel(list(started))
        raise
    finally:
        evals.shutdown(wait=True, cancel_futures=True)
    return finish(
        cfg, state, {n: p for n, p in runs.items() if n != BOOTSTRAP}, results, make_plots
    )

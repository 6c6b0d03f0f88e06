"""An evaluation in chunks on an executor: the chunk task, the chunking, the loop that journals.

``evaluate(workers=N)`` (a local process pool) and ``evaluate(executor=...)`` (any backend of
``tactinsert.execution``, Ray included) both come here: the remaining trials are cut into chunks
of one object (``chunk_tasks``), each chunk is a task (``run_chunk``) asking for one CPU, and
each result is appended to the trial journal as it arrives, so a driver that dies keeps every
finished chunk.
"""

from __future__ import annotations

import math
from typing import Any

from tactinsert.evaluation.protocol import EvalConfig, TrialPlan
from tactinsert.evaluation.results import TrialJournal, TrialRecord
from tactinsert.evaluation.runner import EnvFactory, Todo, _limit_torch_threads, _run_trials
from tactinsert.execution.backends import Executor, Resources, as_completed

# The env of the last evaluation chunk this process ran, by what made it: the chunks of one
# evaluation that land on the same worker process (pool or Ray) build their env once.
_CHUNK_ENV: dict[str, Any] = {}


def _chunk_env(factory: EnvFactory, obs_mode: str, cfg: EvalConfig) -> Any:
    # A module-level factory arrives as the same object in every chunk and is reused; a closure
    # or partial arrives as a new object (equal only to itself), so its env is built anew.
    key = (factory, obs_mode, cfg)
    if _CHUNK_ENV.get("key") == key:
        return _CHUNK_ENV["env"]
    old = _CHUNK_ENV.pop("env", None)
    close = getattr(old, "close", None)
    if callable(close):
        close()
    _CHUNK_ENV.clear()
    env = factory(obs_mode, cfg)
    _CHUNK_ENV.update(key=key, env=env)
    return env


def run_chunk(
    policy: Any,
    pname: str,
    cfg: EvalConfig,
    obs_mode: str,
    factory: EnvFactory,
    plan: TrialPlan,
    indices: list[int],
) -> list[TrialRecord]:
    """Run the trials ``indices`` of ``plan`` (one object) and return their records: the task
    an executor runs for a chunk of an evaluation (one torch thread; the env is reused across
    the chunks of one evaluation in a process). Every trial is a function of its own seeds and
    initial error, so a chunk gives the same records wherever and in whatever order it runs."""
    _limit_torch_threads(1)
    env = _chunk_env(factory, obs_mode, cfg)
    return list(_run_trials(env, policy, pname, plan, indices, cfg))


def chunk_tasks(
    todo: Todo, trials: int, slots: int, chunk: int = 0
) -> list[tuple[TrialPlan, list[int]]]:
    """The chunks of what remains to run: ``chunk`` trials each (0: about 4 chunks per slot
    and object of ``trials`` trials), never across objects."""
    size = chunk if chunk > 0 else max(1, math.ceil(trials / (4 * slots)))
    return [
        (plan, indices[i : i + size])
        for plan, indices in todo
        for i in range(0, len(indices), size)
    ]


def evaluate_parallel(
    policy: Any,
    pname: str,
    todo: Todo,
    cfg: EvalConfig,
    obs_mode: str,
    factory: EnvFactory,
    executor: Executor,
    chunk: int,
    bar: Any,
    cancel: Any = None,
    log: TrialJournal | None = None,
) -> list[TrialRecord]:
    """Run the remaining trials ``todo`` in chunks on ``executor`` (one CPU each), journal each
    chunk as it arrives, update the progress ``bar``; ``cancel`` (an Event) stops them."""

    tasks = chunk_tasks(todo, cfg.trials, executor.slots, chunk)
    shared = executor.share(policy)
    one_cpu = Resources(cpus=1.0)
    futures = [
        executor.submit(
            run_chunk,
            shared,
            pname,
            cfg,
            obs_mode,
            factory,
            plan,
            indices,
            resources=one_cpu,
            name=f"eval {pname} {plan.object} {indices[0]}-{indices[-1]}",
        )
        for plan, indices in tasks
    ]
    records: list[TrialRecord] = []
    try:
        for fut in as_completed(executor, futures, cancel):
            recs = fut.result()
            if log is not None:
                log.add(recs)  # each chunk is journaled as it arrives
            records.extend(recs)
            bar.update(len(recs))
            done = sum(r.success for r in records)
            bar.set_postfix_str(f"{100.0 * done / len(records):.1f}%", refresh=False)
    except BaseException:
        executor.cancel(futures)
        raise
    return records

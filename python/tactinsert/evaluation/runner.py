"""Running an evaluation: the env factory, one trial, the serial runner, policy loading.

``evaluate`` runs the trials of ``protocol.sample_trials`` for one policy, journals each trial
as it finishes (``results.TrialJournal``) and returns an ``results.EvalResult``; its parallel
runs go through ``tactinsert.evaluation.chunks``. ``load_any``
turns a policy file, a run folder or a scripted baseline's name into a policy.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from tactinsert.envs.fake import FakeInsertionEnv
from tactinsert.envs.reward import RewardConfig
from tactinsert.evaluation.protocol import INSERTED_START, EvalConfig, TrialPlan, sample_trials
from tactinsert.evaluation.results import EvalResult, ObjectResult, TrialJournal, TrialRecord

if TYPE_CHECKING:  # annotations only: the executor is imported where a parallel run needs it
    from tactinsert.execution.backends import Executor

# --------------------------------------------------------------------------- the loop
EnvFactory = Callable[[str, EvalConfig], Any]


def _protocol_kwargs(obs_mode: str, config: EvalConfig) -> dict[str, Any]:
    """The env arguments the protocol fixes (``PROTOCOL_ENV_KWARGS``), for either env."""
    return {
        "env": config.env,
        "objects": tuple(config.objects),
        "obs_mode": obs_mode,
        "xy_range": config.xy_range,
        "theta_range": config.theta_range,
        "seed": config.seed,
        "inserted_start": INSERTED_START,
    }


def make_env(obs_mode: str, config: EvalConfig) -> Any:
    """The real evaluation env: ``tactinsert/Insertion-v0`` in the protocol's env and ranges,
    truncating after the protocol's ``max_attempts``."""
    reward = config.env_kwargs.get("reward") or RewardConfig()
    kwargs = {
        **config.env_kwargs,
        "reward": dataclasses.replace(reward, max_attempts=config.max_attempts),
    }
    return gym.make(
        "tactinsert/Insertion-v0",
        **_protocol_kwargs(obs_mode, config),
        # the TimeLimit never cuts a trial before the env's own truncation
        # (tactinsert.envs.insertion)
        max_episode_steps=config.max_attempts,
        disable_env_checker=True,
        **kwargs,
    )


def make_fake_env(obs_mode: str, config: EvalConfig) -> Any:
    """The trainer's synthetic env (``tactinsert.envs.fake``) in the protocol's env: for
    tests and benchmarks of the evaluation machinery alone (a module-level, picklable factory)."""
    return FakeInsertionEnv(**_protocol_kwargs(obs_mode, config))


def policy_obs_mode(policy: Any, default: str = "flow") -> str:
    """The observation mode a policy expects (``policy.obs_mode``), else ``default``."""
    mode = getattr(policy, "obs_mode", None)
    return str(mode) if mode else default


def _act(policy: Any, obs: Any, info: Mapping[str, Any]) -> np.ndarray:
    if getattr(policy, "wants_info", False):
        a = policy.act(obs, info)
    else:
        a = policy.act(obs)
    a = np.asarray(a, dtype=np.float32).reshape(3)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"policy returned a non-finite action {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


def run_trial(
    env: Any,
    policy: Any,
    policy_name: str,
    obj: str,
    index: int,
    error: np.ndarray,
    env_seed: int,
    policy_seed: int,
    config: EvalConfig,
) -> TrialRecord:
    """Run one trial to its end and return its record (initial error as sampled)."""
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset(seed=int(policy_seed))
    obs, info = env.reset(
        seed=int(env_seed),
        options={"error": tuple(float(v) for v in error), "object": obj, "env": config.env},
    )
    ret = 0.0
    attempts = int(info.get("attempts", 0))  # the env makes the first attempt in reset
    # A start that inserted at that attempt is over (``done_at_reset``): never stepped.
    terminated = bool(
        info.get("success", False)
        or info.get("unstable", False)
        or info.get("done_at_reset", False)
    )
    truncated = False
    while not (terminated or truncated or attempts >= config.max_attempts):
        obs, reward, terminated, truncated, info = env.step(_act(policy, obs, info))
        ret += float(reward)
        attempts = int(info.get("attempts", attempts + 1))
    success = bool(info.get("success", False))
    if success:
        outcome = "success"
    elif info.get("unstable", False):
        outcome = "unstable"
    elif terminated:
        outcome = "diverged"
    else:
        outcome = "max_attempts"
    fin = np.asarray(info.get("error", (math.nan,) * 3), dtype=np.float64).reshape(3)
    truth = info.get("blocked_truth")
    inserted_truth = None if truth is None else not truth and not info.get("unstable", False)
    return TrialRecord(
        policy=policy_name,
        object=obj,
        trial=index,
        x0=float(error[0]),
        y0=float(error[1]),
        theta0=float(error[2]),
        env_seed=int(env_seed),
        success=success,
        attempts=attempts,
        outcome=outcome,
        x_final=float(fin[0]),
        y_final=float(fin[1]),
        theta_final=float(fin[2]),
        ret=ret,
        inserted_truth=inserted_truth,
    )


def evaluate(
    policy: Any,
    config: EvalConfig | None = None,
    *,
    name: str | None = None,
    env_factory: EnvFactory | None = None,
    progress: bool = True,
    source: Mapping[str, Any] | None = None,
    torch_threads: int = 1,
    workers: int = 1,
    chunk: int = 0,
    isolate: bool = False,
    cancel: Any = None,
    journal: str | Path | None = None,
    replace_other: bool = False,
    executor: Executor | None = None,
) -> EvalResult:
    """Evaluate ``policy`` under the protocol; the env comes from ``env_factory(obs_mode, cfg)``.

    ``policy`` has ``act(obs)`` (the agents' Policy), or ``act(obs, info)`` with
    ``wants_info = True`` (the oracle); a ``reset(seed)`` method is called before each trial.
    ``torch_threads``: torch's intra-op threads during the loop (restored after; 0 leaves them).
    One observation at a time gains nothing from more, and on a small machine they contend with
    the env's native threads (measured: a small actor's act() 46 ms with 2 threads under load,
    0.7 ms with 1).

    ``workers`` > 1: the trials run in that many processes (``execution.ProcessExecutor``:
    spawn context; each with one torch thread and ``RAYON_NUM_THREADS=1``, its own env, and a
    copy of the policy, which must pickle, as must ``env_factory``), in chunks of ``chunk``
    trials (0: about 4 chunks per worker and object). ``executor``: run the chunks there
    instead (``tactinsert.execution``: a Ray executor spreads them over a cluster; each chunk
    asks for one CPU). Every trial is a function of its own seeds and initial error (common
    random numbers), so the table is the same for any number of workers
    (``tests/test_evaluation.py``). ``isolate``: use the worker processes even for one worker
    (``reproduce`` runs an evaluation beside a training that way, without sharing its GIL).
    ``cancel``: a ``threading.Event``; once set, a parallel evaluation stops its workers and
    raises KeyboardInterrupt (a background evaluation must not outlive a Ctrl-C). The workers
    ignore SIGINT themselves: the parent decides.

    ``journal``: a file (``TRIALS_JOURNAL`` in the output folder) that receives each trial as it
    finishes (each chunk, in parallel), fsync'd, so that a crash or Ctrl-C keeps what ran. If it
    already holds trials of the same evaluation (policy name, protocol, source), only the
    missing trials run and the result is the one an uninterrupted run gives; if it holds
    another evaluation, ValueError before any trial runs, or with ``replace_other`` it is
    deleted and this evaluation starts afresh (a folder the caller owns, where trials of another
    checkpoint are stale). ``wall_s`` is this call's time.
    """
    cfg = config or EvalConfig()
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    pname = name or getattr(policy, "name", None) or type(policy).__name__
    obs_mode = cfg.obs_mode or policy_obs_mode(policy)
    factory = env_factory or make_env
    plans = [
        sample_trials(o, cfg.trials, cfg.seed, cfg.xy_range, cfg.theta_range) for o in cfg.objects
    ]
    src = dict(source or {})
    log = None if journal is None else TrialJournal(journal, pname, cfg, src, replace_other)
    done = {} if log is None else log.done
    todo = [(p, [i for i in range(cfg.trials) if (p.object, i) not in done]) for p in plans]
    t0 = time.perf_counter()
    bar = _progress(len(plans) * cfg.trials, f"eval {pname}", progress, initial=len(done))
    try:
        if not any(idx for _, idx in todo):
            records: list[TrialRecord] = []
        elif executor is not None:
            from tactinsert.evaluation.chunks import evaluate_parallel

            records = evaluate_parallel(
                policy, pname, todo, cfg, obs_mode, factory, executor, chunk, bar, cancel, log
            )
        elif workers > 1 or isolate:
            from tactinsert.evaluation.chunks import evaluate_parallel
            from tactinsert.execution.backends import ProcessExecutor

            with ProcessExecutor(workers) as pool:
                records = evaluate_parallel(
                    policy, pname, todo, cfg, obs_mode, factory, pool, chunk, bar, cancel, log
                )
        else:
            records = _evaluate_serial(
                policy, pname, todo, cfg, obs_mode, factory, torch_threads, bar, log
            )
    finally:
        bar.close()
        if log is not None:
            log.close()
    order = {p.object: k for k, p in enumerate(plans)}
    records = sorted([*done.values(), *records], key=lambda r: (order[r.object], r.trial))
    per_obj = [
        ObjectResult.from_trials(pname, p.object, [r for r in records if r.object == p.object])
        for p in plans
    ]
    return EvalResult(
        policy=pname,
        config=cfg,
        objects=per_obj,
        trials=records,
        source=src,
        wall_s=time.perf_counter() - t0,
    )


def _run_trials(
    env: Any,
    policy: Any,
    pname: str,
    plan: TrialPlan,
    indices: Iterable[int],
    cfg: EvalConfig,
) -> Iterable[TrialRecord]:
    for i in indices:
        yield run_trial(
            env,
            policy,
            pname,
            plan.object,
            i,
            plan.errors[i],
            int(plan.env_seeds[i]),
            int(plan.policy_seeds[i]),
            cfg,
        )


# What remains to run: each plan with the indices of its trials not run yet.
Todo = Sequence[tuple[TrialPlan, list[int]]]


def _evaluate_serial(
    policy: Any,
    pname: str,
    todo: Todo,
    cfg: EvalConfig,
    obs_mode: str,
    factory: EnvFactory,
    torch_threads: int,
    bar: Any,
    log: TrialJournal | None,
) -> list[TrialRecord]:
    restore_threads = _limit_torch_threads(torch_threads)
    env = factory(obs_mode, cfg)
    records: list[TrialRecord] = []
    try:
        for plan, indices in todo:
            ok = 0
            for n, rec in enumerate(_run_trials(env, policy, pname, plan, indices, cfg)):
                if log is not None:
                    log.add([rec])
                records.append(rec)
                ok += rec.success
                bar.update(1)
                bar.set_postfix_str(f"{plan.object} {100.0 * ok / (n + 1):.1f}%", refresh=False)
    finally:
        close = getattr(env, "close", None)
        if callable(close):
            close()
        restore_threads()
    return records


def _limit_torch_threads(n: int) -> Callable[[], None]:
    """Set torch's intra-op threads to ``n`` if torch is loaded; return the undo."""
    torch = sys.modules.get("torch")
    if n <= 0 or torch is None:
        return lambda: None
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    return lambda: torch.set_num_threads(before)


def _progress(total: int, desc: str, enabled: bool, initial: int = 0) -> Any:
    from tqdm.auto import tqdm  # lazily: only runs with a progress bar need it

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit="trial",
        disable=not enabled,
        dynamic_ncols=True,
    )


# --------------------------------------------------------------------------- loading
def file_sha256(path: str | Path) -> str:
    """The SHA-256 of the file at ``path`` as hex digits, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _run_config(path: Path) -> dict[str, Any]:
    folder = path if path.is_dir() else path.parent
    cfg = folder / "config.json"
    if cfg.is_file():
        try:
            return json.loads(cfg.read_text())
        except (OSError, json.JSONDecodeError):
            return {}
    return {}


def _find_key(d: Any, key: str) -> Any:
    if isinstance(d, dict):
        if key in d:
            return d[key]
        for v in d.values():
            found = _find_key(v, key)
            if found is not None:
                return found
    return None


def load_any(spec: str | Path) -> tuple[Any, str, dict[str, Any]]:
    """A policy from a run folder, a checkpoint file or a scripted name (``zero``, ``random``,
    ``oracle``, optionally written ``scripted:NAME``).

    Returns (policy, display name, source) where source records the path, the checkpoint's
    sha256 and the observation mode, so that a table can be traced to what produced it.
    """
    # lazily: the agents import torch, which a results-only import of this module does not need
    from tactinsert.agents.baselines import SCRIPTED, make_scripted

    s = str(spec)
    bare = s.removeprefix("scripted:")
    path = Path(s)
    if not path.exists() and bare in SCRIPTED:
        pol = make_scripted(bare)
        return pol, bare, {"scripted": bare}
    if not path.exists():
        raise FileNotFoundError(
            f"policy: {s!r} is neither a run folder, a checkpoint nor one of {sorted(SCRIPTED)}"
        )
    from tactinsert.agents import load_policy, policy_file

    pol = load_policy(path)
    ckpt = policy_file(path)
    run_cfg = _run_config(path)
    meta = getattr(pol, "meta", None)
    mode = (
        getattr(pol, "obs_mode", None)
        or (meta.get("obs_mode") if isinstance(meta, dict) else None)
        or _find_key(run_cfg, "obs_mode")
        or "flow"
    )
    if getattr(pol, "obs_mode", None) is None:
        try:
            pol.obs_mode = mode
        except AttributeError:
            pass
    name = _find_key(run_cfg, "name") or (path.name if path.is_dir() else path.parent.name)
    source = {
        "path": str(path),
        "checkpoint": str(ckpt),
        "sha256": file_sha256(ckpt),
        "obs_mode": mode,
    }
    sweep = getattr(pol, "sweep", None)
    if sweep is not None and sweep.step:  # a calibrated yaw sweep (agents.search)
        source["yaw_sweep_deg"] = round(math.degrees(sweep.step), 6)
    bound = getattr(pol, "bound", None)
    if bound is not None and bound.radius:  # a calibrated x, y bound (agents.search)
        source["xy_bound_mm"] = round(1e3 * bound.radius, 6)
    return pol, str(name), source

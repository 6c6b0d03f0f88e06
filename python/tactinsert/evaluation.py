"""The paper's evaluation protocol, with common random numbers and Wilson intervals.

Protocol (Sec. V of the paper): the hole environment; for each object, ``trials`` (250) trials
whose initial error is uniform in x, y within +-5 mm and theta within +-10 deg; a trial ends on
success, divergence (12 mm / 15 deg) or after 15 attempts. Per object we report the success
rate with a Wilson 95 % interval and the mean number of attempts over the successful trials.

Common random numbers: the initial error, the env seed and the policy seed of trial ``i`` of
object ``o`` are derived from ``(seed, o, i)`` only, never from the policy or the trial order,
so every policy faces the same trials and a rerun of the same checkpoint and seed gives the
same table.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactinsert import atomic_io, paper

TRIAL_FIELDS: tuple[str, ...] = (
    "policy",
    "object",
    "trial",
    "x0",
    "y0",
    "theta0",
    "env_seed",
    "success",
    "attempts",
    "outcome",
    "x_final",
    "y_final",
    "theta_final",
    "return",
    "inserted_truth",
)
SUMMARY_FIELDS: tuple[str, ...] = (
    "policy",
    "object",
    "novel",
    "trials",
    "successes",
    "success_rate",
    "ci_low",
    "ci_high",
    "mean_attempts",
    "diverged",
    "max_attempts",
    "unstable",
    "first_attempt",
    "confirmed",
)


# --------------------------------------------------------------------------- config and plan
# The env's arguments that ``make_env`` takes from the protocol's own fields, and one the
# protocol fixes: a sampled start that inserts at its first attempt (made in reset) is a success
# with no action, as in the paper's protocol, not drawn again.
PROTOCOL_ENV_KWARGS = frozenset(
    {"env", "objects", "obs_mode", "xy_range", "theta_range", "seed", "inserted_start"}
)
INSERTED_START = "report"
# The file of an evaluation's trials as they finish (``evaluate(journal=...)``): its first line
# says what the evaluation is, each next line is one trial.
TRIALS_JOURNAL = "trials.jsonl"


@dataclass
class EvalConfig:
    """The protocol's parameters; the defaults are the paper's."""

    objects: tuple[str, ...] = paper.TABLE_OBJECTS
    trials: int = paper.EVAL_TRIALS_PER_OBJECT
    seed: int = 0
    env: str = paper.EVAL_ENV
    xy_range: float = paper.EVAL_XY_RANGE  # m
    theta_range: float = paper.EVAL_THETA_RANGE  # rad
    max_attempts: int = paper.MAX_ATTEMPTS
    obs_mode: str | None = None  # None: the policy's own (``policy.obs_mode``), else "flow"
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.objects = tuple(self.objects)
        if not self.objects:
            raise ValueError("objects: expected at least one object name")
        if self.trials < 1:
            raise ValueError(f"trials: expected >= 1, got {self.trials}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts: expected >= 1, got {self.max_attempts}")
        check_seed(self.seed)
        own = sorted(set(self.env_kwargs) & PROTOCOL_ENV_KWARGS)
        if own:
            raise ValueError(
                f"env_kwargs: {own} are set by the protocol (EvalConfig's env, objects, "
                "xy_range, theta_range, seed, obs_mode; inserted_start is always "
                f"{INSERTED_START!r}); set those fields instead"
            )

    def protocol(self) -> dict[str, Any]:
        """What determines the trials (and so the comparability of two evaluations)."""
        d = asdict(self)
        d["objects"] = list(self.objects)
        return d


SEED_LIMIT = 2**32  # the trials' seed enters a SeedSequence as one 32-bit word


def check_seed(seed: int) -> int:
    """``seed`` if it is an integer in [0, 2**32), else ValueError (two seeds must never give
    the same trials)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed: expected an integer, got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"seed: expected 0 <= seed < 2**32, got {seed}")
    return int(seed)


def _name_key(name: str) -> int:
    """A stable 64-bit key of an object name (Python's ``hash`` is salted per process)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


@dataclass(frozen=True)
class TrialPlan:
    """The sampled trials of one object: initial errors (N, 3) and the seeds of each trial."""

    object: str
    errors: np.ndarray  # (N, 3) float64: x m, y m, theta rad
    env_seeds: np.ndarray  # (N,) int64, passed to env.reset(seed=...)
    policy_seeds: np.ndarray  # (N,) int64, passed to policy.reset(seed=...) where it has one


def sample_trials(
    object_name: str,
    trials: int,
    seed: int,
    xy_range: float = paper.EVAL_XY_RANGE,
    theta_range: float = paper.EVAL_THETA_RANGE,
) -> TrialPlan:
    """The trials of ``object_name``, a function of (seed, object name, trial index) only.

    Each trial has its own seed sequence, so the first k trials are the same whatever ``trials``
    is, and any single trial can be recomputed alone.
    """
    seed = check_seed(seed)
    key = _name_key(object_name)
    errors = np.empty((trials, 3), dtype=np.float64)
    env_seeds = np.empty(trials, dtype=np.int64)
    policy_seeds = np.empty(trials, dtype=np.int64)
    half = np.array([xy_range, xy_range, theta_range], dtype=np.float64)
    for i in range(trials):
        ss = np.random.SeedSequence([seed, key, i])
        rng = np.random.default_rng(ss)
        errors[i] = rng.uniform(-1.0, 1.0, size=3) * half
        s = ss.generate_state(2, dtype=np.uint32)
        env_seeds[i] = int(s[0]) & 0x7FFFFFFF
        policy_seeds[i] = int(s[1]) & 0x7FFFFFFF
    return TrialPlan(object_name, errors, env_seeds, policy_seeds)


# --------------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (fractions in [0, 1]).

    Unlike the normal interval it stays inside [0, 1] and is sensible at 0 % and 100 %.
    """
    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= successes <= n:
        raise ValueError(f"successes: expected 0..{n}, got {successes}")
    z = _z_two_sided(confidence)
    p = successes / n
    z2n = z * z / n
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n)) / (1.0 + z2n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends (no rounding)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def _z_two_sided(confidence: float) -> float:
    """The standard normal quantile at (1 + confidence) / 2 (1.959964 for 95 %)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected in (0, 1), got {confidence}")
    from statistics import NormalDist

    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for paired binary outcomes: ``b`` pairs where only the
    first succeeded, ``c`` where only the second did (binomial test of b against n=b+c, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


@dataclass(frozen=True)
class PairedComparison:
    """Two policies on the same trials (common random numbers), paired trial by trial."""

    n: int  # paired trials
    a_success: float  # fraction
    b_success: float
    only_a: int  # trials only the first policy inserted
    only_b: int
    p_value: float  # exact McNemar

    @property
    def difference_points(self) -> float:
        return 100.0 * (self.a_success - self.b_success)


def paired_comparison(
    a: Sequence[TrialRecord], b: Sequence[TrialRecord], objects: Iterable[str] | None = None
) -> PairedComparison:
    """Pair the trials of two evaluations by (object, trial index) and compare their successes.

    Valid because the trials are common random numbers: trial i of object o had the same initial
    error and env seed for both policies. ``objects`` restricts the comparison.
    """
    keep = None if objects is None else set(objects)
    bmap = {(t.object, t.trial): t for t in b if keep is None or t.object in keep}
    pairs = [(t, bmap[(t.object, t.trial)]) for t in a if (t.object, t.trial) in bmap]
    for ta, tb in pairs:
        if (ta.x0, ta.y0, ta.theta0) != (tb.x0, tb.y0, tb.theta0):
            raise ValueError(
                f"paired_comparison: trial {ta.trial} of {ta.object} had different initial "
                "errors; the evaluations used different seeds or ranges"
            )
    n = len(pairs)
    only_a = sum(ta.success and not tb.success for ta, tb in pairs)
    only_b = sum(tb.success and not ta.success for ta, tb in pairs)
    return PairedComparison(
        n=n,
        a_success=sum(ta.success for ta, _ in pairs) / n if n else math.nan,
        b_success=sum(tb.success for _, tb in pairs) / n if n else math.nan,
        only_a=only_a,
        only_b=only_b,
        p_value=mcnemar_exact(only_a, only_b),
    )


# --------------------------------------------------------------------------- records
@dataclass
class TrialRecord:
    """One trial, for the table and for the failure analysis."""

    policy: str
    object: str
    trial: int
    x0: float
    y0: float
    theta0: float
    env_seed: int
    success: bool
    attempts: int
    outcome: str  # "success" | "diverged" | "max_attempts" | "unstable"
    x_final: float
    y_final: float
    theta_final: float
    ret: float  # the episode return (sum of rewards)
    # The simulator's truth of the last attempt (did the object reach the insertion depth),
    # beside the success that the slip detector decided as on the real robot; None where the
    # env reports no truth.
    inserted_truth: bool | None = None

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d["return"] = d.pop("ret")
        d["success"] = int(self.success)
        d["inserted_truth"] = "" if self.inserted_truth is None else int(self.inserted_truth)
        return d


@dataclass
class ObjectResult:
    """Per-object summary: success rate (fraction) with its Wilson interval, mean attempts."""

    policy: str
    object: str
    novel: bool
    trials: int
    successes: int
    success_rate: float
    ci_low: float
    ci_high: float
    mean_attempts: float  # over successful trials; NaN if none succeeded
    diverged: int
    max_attempts: int
    unstable: int
    # Successes at the env's first attempt (made in reset, before any action). By common random
    # numbers they are the same trials for every policy: the floor any policy gets for free.
    first_attempt: int = 0
    # Successes the simulator confirms (the object really reached the insertion depth at the
    # last attempt); -1 where the trials carry no truth. The rest are the slip detector's misses.
    confirmed: int = -1

    @classmethod
    def from_trials(cls, policy: str, obj: str, records: Sequence[TrialRecord]) -> ObjectResult:
        n = len(records)
        k = sum(r.success for r in records)
        lo, hi = wilson_interval(k, n, paper.CONFIDENCE)
        att = [r.attempts for r in records if r.success]
        return cls(
            policy=policy,
            object=obj,
            novel=obj in paper.NOVEL_OBJECTS,
            trials=n,
            successes=k,
            success_rate=k / n if n else math.nan,
            ci_low=lo,
            ci_high=hi,
            mean_attempts=float(np.mean(att)) if att else math.nan,
            diverged=sum(r.outcome == "diverged" for r in records),
            max_attempts=sum(r.outcome == "max_attempts" for r in records),
            unstable=sum(r.outcome == "unstable" for r in records),
            first_attempt=sum(r.success and r.attempts == 1 for r in records),
            confirmed=(
                sum(bool(r.success and r.inserted_truth) for r in records)
                if records and all(r.inserted_truth is not None for r in records)
                else -1
            ),
        )


@dataclass
class EvalResult:
    """One policy's evaluation: per-object results, the trials, and what produced them."""

    policy: str
    config: EvalConfig
    objects: list[ObjectResult]
    trials: list[TrialRecord]
    source: dict[str, Any] = field(default_factory=dict)  # checkpoint path and sha256, ...
    wall_s: float = math.nan

    def by_object(self) -> dict[str, ObjectResult]:
        return {r.object: r for r in self.objects}

    def mean_success(self, objects: Iterable[str]) -> float:
        """Unweighted mean success rate (fraction) over ``objects`` (those evaluated)."""
        d = self.by_object()
        vals = [d[o].success_rate for o in objects if o in d]
        return float(np.mean(vals)) if vals else math.nan

    def summary(self) -> dict[str, Any]:
        """The JSON-able summary (no per-trial records); the wall time sits under ``meta``."""
        return {
            "policy": self.policy,
            "protocol": self.config.protocol(),
            "source": self.source,
            "objects": [asdict(r) for r in self.objects],
            "mean_success_training": self.mean_success(paper.TRAINING_OBJECTS),
            "mean_success_novel": self.mean_success(paper.NOVEL_OBJECTS),
            "meta": {"wall_s": self.wall_s},
        }

    def write(self, out: str | Path) -> dict[str, Path]:
        """Write trials.csv, summary.csv, summary.json and table.md atomically into ``out``.

        summary.json is written last: its presence means the evaluation is complete.
        """
        out = Path(out)
        paths = {
            "trials": out / "trials.csv",
            "summary_csv": out / "summary.csv",
            "table": out / "table.md",
            "summary": out / "summary.json",
        }
        atomic_io.write_text(
            paths["trials"], _csv_text(TRIAL_FIELDS, (t.row() for t in self.trials))
        )
        atomic_io.write_text(
            paths["summary_csv"],
            _csv_text(SUMMARY_FIELDS, (_fmt_row(asdict(r)) for r in self.objects)),
        )
        atomic_io.write_text(paths["table"], markdown_table([self]))
        atomic_io.write_json(paths["summary"], _nan_to_none(self.summary()))
        return paths


def _fmt_row(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (int(v) if isinstance(v, bool) else v) for k, v in d.items()}


def _csv_text(fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def load_result(out: str | Path) -> EvalResult:
    """Read an evaluation written by :meth:`EvalResult.write` (summary.json and trials.csv)."""
    out = Path(out)
    s = json.loads((out / "summary.json").read_text())
    proto = dict(s["protocol"])
    proto["objects"] = tuple(proto["objects"])
    cfg = EvalConfig(**proto)
    objs = [
        ObjectResult(**{k: (math.nan if v is None else v) for k, v in o.items()})
        for o in s["objects"]
    ]
    trials: list[TrialRecord] = []
    tpath = out / "trials.csv"
    if tpath.exists():
        with tpath.open(newline="") as f:
            for row in csv.DictReader(f):
                trials.append(
                    TrialRecord(
                        policy=row["policy"],
                        object=row["object"],
                        trial=int(row["trial"]),
                        x0=float(row["x0"]),
                        y0=float(row["y0"]),
                        theta0=float(row["theta0"]),
                        env_seed=int(row["env_seed"]),
                        success=bool(int(row["success"])),
                        attempts=int(row["attempts"]),
                        outcome=row["outcome"],
                        x_final=float(row["x_final"]),
                        y_final=float(row["y_final"]),
                        theta_final=float(row["theta_final"]),
                        ret=float(row["return"]),
                        inserted_truth=(
                            bool(int(row["inserted_truth"]))
                            if row.get("inserted_truth") not in (None, "")
                            else None
                        ),
                    )
                )
    if trials:  # the per-trial records are the source of truth of the summary
        objs = [
            ObjectResult.from_trials(
                s["policy"], o.object, [t for t in trials if t.object == o.object]
            )
            for o in objs
        ]
    wall = s.get("meta", {}).get("wall_s")
    return EvalResult(
        policy=s["policy"],
        config=cfg,
        objects=objs,
        trials=trials,
        source=s.get("source", {}),
        wall_s=math.nan if wall is None else float(wall),
    )


# --------------------------------------------------------------------------- the loop
EnvFactory = Callable[[str, EvalConfig], Any]


def make_env(obs_mode: str, config: EvalConfig) -> Any:
    """The real evaluation env: ``tactinsert/Insertion-v0`` in the protocol's env and ranges,
    truncating after the protocol's ``max_attempts``."""
    import dataclasses

    import gymnasium as gym

    import tactinsert.env  # noqa: F401  (registers tactinsert/Insertion-v0)
    from tactinsert.reward import RewardConfig

    reward = config.env_kwargs.get("reward") or RewardConfig()
    kwargs = {
        **config.env_kwargs,
        "reward": dataclasses.replace(reward, max_attempts=config.max_attempts),
    }
    return gym.make(
        "tactinsert/Insertion-v0",
        env=config.env,
        objects=tuple(config.objects),
        obs_mode=obs_mode,
        xy_range=config.xy_range,
        theta_range=config.theta_range,
        seed=config.seed,
        inserted_start=INSERTED_START,
        # the TimeLimit never cuts a trial before the env's own truncation (tactinsert.env)
        max_episode_steps=config.max_attempts,
        disable_env_checker=True,
        **kwargs,
    )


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
) -> EvalResult:
    """Evaluate ``policy`` under the protocol; the env comes from ``env_factory(obs_mode, cfg)``.

    ``policy`` has ``act(obs)`` (the agents' Policy), or ``act(obs, info)`` with
    ``wants_info = True`` (the oracle); a ``reset(seed)`` method is called before each trial.
    ``torch_threads``: torch's intra-op threads during the loop (restored after; 0 leaves them).
    One observation at a time gains nothing from more, and on a small machine they contend with
    the env's native threads (measured: a small actor's act() 46 ms with 2 threads under load,
    0.7 ms with 1).

    ``workers`` > 1: the trials run in that many processes (spawn context; each with one torch
    thread and ``RAYON_NUM_THREADS=1``, its own env, and a copy of the policy, which must
    pickle, as must ``env_factory``), in chunks of ``chunk`` trials (0: about 4 chunks per
    worker and object). Every trial is a function of its own seeds and initial error (common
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
        elif workers > 1 or isolate:
            records = _evaluate_parallel(
                policy, pname, todo, cfg, obs_mode, factory, workers, chunk, bar, cancel, log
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


class TrialJournal:
    """The trials of one evaluation as they finish, in an ``atomic_io.AppendLog``: a first
    line that says which evaluation it is (policy name, protocol, source), then one JSON line
    per trial. ``done`` maps (object, trial) to the records found at opening."""

    def __init__(
        self,
        path: str | Path,
        policy: str,
        cfg: EvalConfig,
        source: dict[str, Any],
        replace_other: bool = False,
    ) -> None:
        self.log = atomic_io.AppendLog(path)
        self.header = json.loads(
            json.dumps(
                {"policy": policy, "protocol": cfg.protocol(), "source": source},
                default=_plain,
            )
        )
        self.done: dict[tuple[str, int], TrialRecord] = {}
        if not self.log.lines:
            return
        problem = None
        try:
            first = json.loads(self.log.lines[0])
            records = [TrialRecord(**json.loads(line)) for line in self.log.lines[1:]]
            theirs = first.get("evaluation") if isinstance(first, dict) else None
            if theirs != self.header:
                problem = (
                    f"{self.log.path.parent} holds an evaluation with other arguments "
                    f"({_differences(theirs, self.header)})"
                )
        except (json.JSONDecodeError, TypeError) as exc:
            problem = f"{self.log.path}: not an evaluation's trials ({exc})"
        if problem is not None and replace_other:
            self.log.path.unlink()
            self.log = atomic_io.AppendLog(path)
            return
        if problem is not None:
            raise ValueError(f"{problem}; use another --out or delete it")
        self.done = {(r.object, r.trial): r for r in records}

    def add(self, records: Sequence[TrialRecord]) -> None:
        lines = [json.dumps(asdict(r)) for r in records]
        if not self.log.lines:
            lines.insert(0, json.dumps({"evaluation": self.header}, sort_keys=True))
            self.log.lines.append(lines[0])
        self.log.append(lines)

    def close(self) -> None:
        self.log.close()


def _plain(obj: Any) -> Any:
    """A JSON form of what ``json`` cannot write (numpy values, dataclasses such as a
    RewardConfig in ``env_kwargs``)."""
    import dataclasses

    if hasattr(obj, "tolist"):
        return obj.tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {type(obj).__name__: asdict(obj)}
    return str(obj)


def _differences(theirs: Any, ours: dict[str, Any]) -> str:
    """Which settings differ, e.g. ``protocol.trials 20 there, 30 here``."""
    if not isinstance(theirs, dict):
        return "unreadable settings"
    out = []
    for key in sorted(set(theirs) | set(ours)):
        a, b = theirs.get(key), ours.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [
                f"{key}.{k} {a.get(k)!r} there, {b.get(k)!r} here"
                for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k)
            ]
        elif a != b:
            out.append(f"{key} {a!r} there, {b!r} here")
    return "; ".join(out)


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


# Per-process state of an evaluation worker (set by _worker_init).
_WORKER: dict[str, Any] = {}


def _worker_init(policy: Any, pname: str, cfg: EvalConfig, obs_mode: str, factory: Any) -> None:
    import os
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # One thread per worker: the native pool starts on first use, torch is loaded by now if the
    # policy needs it (unpickling it imported torch); OMP_NUM_THREADS covers a later import.
    os.environ["RAYON_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    _limit_torch_threads(1)
    _WORKER.update(policy=policy, pname=pname, cfg=cfg, env=factory(obs_mode, cfg))


def _worker_run(task: tuple[TrialPlan, list[int]]) -> list[TrialRecord]:
    plan, indices = task
    w = _WORKER
    return list(_run_trials(w["env"], w["policy"], w["pname"], plan, indices, w["cfg"]))


def _evaluate_parallel(
    policy: Any,
    pname: str,
    todo: Todo,
    cfg: EvalConfig,
    obs_mode: str,
    factory: EnvFactory,
    workers: int,
    chunk: int,
    bar: Any,
    cancel: Any = None,
    log: TrialJournal | None = None,
) -> list[TrialRecord]:
    import multiprocessing as mp
    import os

    size = chunk if chunk > 0 else max(1, math.ceil(cfg.trials / (4 * workers)))
    tasks = [
        (plan, indices[i : i + size])
        for plan, indices in todo
        for i in range(0, len(indices), size)
    ]
    records: list[TrialRecord] = []
    ctx = mp.get_context("spawn")
    # The children inherit these at start-up (one native and one OpenMP thread each); the
    # parent's own thread pools are untouched, and its environment is restored.
    keys = ("RAYON_NUM_THREADS", "OMP_NUM_THREADS")
    before = {k: os.environ.get(k) for k in keys}
    os.environ.update(dict.fromkeys(keys, "1"))
    try:
        pool = ctx.Pool(
            min(workers, len(tasks)),
            initializer=_worker_init,
            initargs=(policy, pname, cfg, obs_mode, factory),
        )
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    with pool:  # leaving it (normally or by an exception) terminates the workers
        results = pool.imap_unordered(_worker_run, tasks)
        while True:
            try:
                recs = results.next(timeout=0.5)
            except StopIteration:
                break
            except mp.TimeoutError:
                if cancel is not None and cancel.is_set():
                    raise KeyboardInterrupt("evaluation cancelled") from None
                continue
            if log is not None:
                log.add(recs)
            records.extend(recs)
            bar.update(len(recs))
            done = sum(r.success for r in records)
            bar.set_postfix_str(f"{100.0 * done / len(records):.1f}%", refresh=False)
        pool.close()
        pool.join()
    return records


def make_fake_env(obs_mode: str, config: EvalConfig) -> Any:
    """The trainer's synthetic env (``tactinsert.training.fake_env``) in the protocol's env: for
    tests and benchmarks of the evaluation machinery alone (a module-level, picklable factory)."""
    from tactinsert.training.fake_env import FakeInsertionEnv

    return FakeInsertionEnv(
        env=config.env,
        objects=tuple(config.objects),
        obs_mode=obs_mode,
        xy_range=config.xy_range,
        theta_range=config.theta_range,
        seed=config.seed,
        inserted_start=INSERTED_START,
    )


def _limit_torch_threads(n: int) -> Callable[[], None]:
    """Set torch's intra-op threads to ``n`` if torch is loaded; return the undo."""
    import sys

    torch = sys.modules.get("torch")
    if n <= 0 or torch is None:
        return lambda: None
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    return lambda: torch.set_num_threads(before)


def _progress(total: int, desc: str, enabled: bool, initial: int = 0) -> Any:
    from tqdm.auto import tqdm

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
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _checkpoint_file(path: Path) -> Path | None:
    if path.is_file():
        return path
    for name in ("policy.pt", "best.pt", "checkpoint.pt", "last.pt"):  # load_policy's order
        if (path / name).is_file():
            return path / name
    found = sorted(path.glob("*.pt"))
    return found[0] if found else None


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
    from tactinsert.baselines import SCRIPTED, make_scripted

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
    from tactinsert.agents import load_policy

    pol = load_policy(path)
    ckpt = _checkpoint_file(path)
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
        "checkpoint": str(ckpt) if ckpt else None,
        "sha256": file_sha256(ckpt) if ckpt else None,
        "obs_mode": mode,
    }
    sweep = getattr(pol, "sweep", None)
    if sweep is not None and sweep.step:  # a calibrated yaw sweep (agents.search)
        source["yaw_sweep_deg"] = round(math.degrees(sweep.step), 6)
    bound = getattr(pol, "bound", None)
    if bound is not None and bound.radius:  # a calibrated x, y bound (agents.search)
        source["xy_bound_mm"] = round(1e3 * bound.radius, 6)
    return pol, str(name), source


# --------------------------------------------------------------------------- tables
def _cell(r: ObjectResult | None, ci: bool = True) -> str:
    if r is None:
        return "–"
    att = "–" if math.isnan(r.mean_attempts) else f"{r.mean_attempts:.2f}"
    s = f"{100 * r.success_rate:.1f}"
    if ci:
        s += f" [{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]"
    return f"{s} / {att}"


def paper_key(policy: str) -> str | None:
    """The Table I row a policy name stands for (``rl_star``, ``rl_star_quick`` -> ``rl_star``)."""
    base = policy.removesuffix("_quick")
    return base if base in paper.TABLE_I else None


def _paper_cell(policy: str, obj: str) -> str:
    key = paper_key(policy)
    row = paper.TABLE_I.get(key) if key else None
    if row is None:
        return "–"
    c = row[obj]
    return f"{c.success!r} / {c.attempts:.2f}"  # the paper's own digits (42.46, 98.0)


def _label(policy: str) -> str:
    if policy.endswith("_quick") and paper_key(policy):
        return f"{paper.POLICY_LABELS[paper_key(policy)]} (quick)"
    return paper.POLICY_LABELS.get(policy, policy)


def markdown_table(results: Sequence[EvalResult], with_paper: bool = False, ci: bool = True) -> str:
    """Our Table I as Markdown: success % [Wilson 95 % CI] / mean attempts over successes.

    With ``with_paper``, each policy of the paper gets a second row with the paper's numbers.
    Columns are the paper's objects that were evaluated, then the training and novel means.
    """
    objs = [o for o in paper.TABLE_OBJECTS if any(o in r.by_object() for r in results)]
    objs += sorted({o for r in results for o in r.by_object()} - set(objs))
    head = ["policy", "source"] if with_paper else ["policy"]
    head += [paper.OBJECT_LABELS.get(o, o) for o in objs] + ["mean train", "mean novel"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        d = r.by_object()
        cells = [_label(r.policy)] + (["ours"] if with_paper else [])
        cells += [_cell(d.get(o), ci) for o in objs]
        cells += [
            _pct(r.mean_success(paper.TRAINING_OBJECTS)),
            _pct(r.mean_success(paper.NOVEL_OBJECTS)),
        ]
        lines.append("| " + " | ".join(cells) + " |")
        key = paper_key(r.policy)
        if with_paper and key is not None:
            pc = ["", "paper"] + [
                _paper_cell(r.policy, o) if o in paper.TABLE_OBJECTS else "–" for o in objs
            ]
            pc += [
                f"{paper.paper_mean_success(key, paper.TRAINING_OBJECTS):.1f}",
                f"{paper.paper_mean_success(key, paper.NOVEL_OBJECTS):.1f}",
            ]
            lines.append("| " + " | ".join(pc) + " |")
    note = (
        "\nCells: success rate % [Wilson 95 % CI] / mean attempts over successful trials; "
        "means are unweighted over the objects.\n"
        if ci
        else "\nCells: success rate % / mean attempts over successful trials.\n"
    )
    if results:
        first = results[0]
        k = sum(o.first_attempt for o in first.objects)
        n = sum(o.trials for o in first.objects)
        if n:
            note += (
                f"Inserted at the first attempt, before any action (the same trials for every "
                f"policy, by common random numbers): {100 * k / n:.1f} % of the trials.\n"
            )
        confirmed = [
            (r, sum(o.confirmed for o in r.objects), sum(o.successes for o in r.objects))
            for r in results
            if r.objects and all(o.confirmed >= 0 for o in r.objects)
        ]
        if confirmed:
            note += (
                "Successes that the simulator confirms (the object reached the insertion depth; "
                "the rest are slip-detector misses, counted as successes as on the real robot): "
                + "; ".join(f"{_label(r.policy)} {c} of {k}" for r, c, k in confirmed)
                + ".\n"
            )
        c = results[0].config
        note += (
            f"Protocol: {c.env} env, {c.trials} trials per object, x, y uniform in "
            f"+-{1000 * c.xy_range:g} mm, theta in +-{math.degrees(c.theta_range):g} deg, at most "
            f"{c.max_attempts} attempts, seed {c.seed}.\n"
        )
    return "\n".join(lines) + "\n" + note


def _pct(v: float) -> str:
    return "–" if math.isnan(v) else f"{100 * v:.1f}"

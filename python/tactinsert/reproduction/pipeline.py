"""The reproduction of Table I: train the five policies, evaluate each, compare with the paper.

(Above ~500 lines: the sequential schedule, its resumable state and the table it ends with are
one job; the schedule on an executor is ``tactinsert.reproduction.distributed``.)

``reproduce(ReproduceConfig(...))`` is resumable: its progress lives in ``OUT/reproduce.json``
(written atomically after every step). A finished training is not run again; an interrupted
one (a run folder with a checkpoint but not marked finished) continues with ``resume=True``; an
evaluation is skipped when its ``summary.json`` exists for the same protocol and the same
checkpoint (sha256), and an interrupted one runs only the trials it had not finished. The quick
mode is the ``make demo`` job: a reduced budget that also evaluates the untrained bootstrap
policy and prints RL*'s margin over it.

Wall time only (never the table): ``workers`` evaluation processes, and ``overlap``, which
evaluates a trained policy in one background process while the next policy trains (the trainer's
updates are single-threaded and leave a core idle). The budget per stage is in docs/results.md.

Layout of ``OUT``::

    reproduce.json        state: settings, finished steps, wall times
    runs/NAME/            one training run per policy (the trainer's folder)
    eval/NAME/            trials.csv, summary.csv, summary.json, table.md per evaluated policy,
                          and trials.jsonl, its trials as they finished (what a rerun resumes)
    table_i.md|csv|json   our Table I beside the paper's
    plots/*.png           learning curves, success, attempts, failure analysis
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tactinsert import atomic_io, paper
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.evaluation.results import TRIALS_JOURNAL, EvalResult, load_result
from tactinsert.evaluation.runner import (
    EnvFactory,
    evaluate,
    file_sha256,
    load_any,
)
from tactinsert.reproduction.report import (
    BOOTSTRAP,
    bootstrap_margin,
    comparison_csv,
    comparison_markdown,
    make_all_plots,
)
from tactinsert.sim import scenes
from tactinsert.versions import software_line

STATE_FILE = "reproduce.json"


STATE_VERSION = 1


# s: how often a running step adds its wall time to the state (what a kill can lose of it)
WALL_TICK_S = 60.0


# Quick (``make demo``) budget: RL* only, its trainer's quick variant (``rl_star_quick``),
# compared with its own untrained bootstrap on the training objects. Sized to finish within 15
# minutes on the 2-core development machine (see docs/results.md for the measured wall time).
QUICK_POLICIES: tuple[str, ...] = ("rl_star",)


QUICK_TRIALS: int = 50  # per object (25 are too few to tell a 10-point margin)


# RL attempts of the quick RL*: at the trainer's own quick budget (300) RL* does not yet beat its
# bootstrap; at 1000 the margin was +7, +10 and 0 points in three runs of slightly different
# code (float rounding, the stop rule); at 2000 it was +20.5 (p < 1e-9) in 7 min 45 s under load
# (docs/results.md).
QUICK_RL_STAR_BUDGET: int = 2000


QUICK_OBJECTS: tuple[str, ...] = paper.TRAINING_OBJECTS


@dataclass
class ReproduceConfig:
    """What to train and evaluate. ``budgets[name]`` overrides a config's attempt budget."""

    out: Path = Path("runs/reproduce")
    quick: bool = False
    seed: int = 0
    policies: tuple[str, ...] = paper.POLICIES
    trials: int = paper.EVAL_TRIALS_PER_OBJECT
    objects: tuple[str, ...] = paper.TABLE_OBJECTS
    budgets: dict[str, int | None] = field(default_factory=dict)
    train_configs: dict[str, str] = field(default_factory=dict)  # row -> trainer config name
    scripted: tuple[str, ...] = ("oracle",)  # reference rows (scripted policies)
    bootstrap: bool = False  # also evaluate the untrained bootstrap of RL*
    progress: bool = True
    # Evaluation processes (``evaluate(workers=...)``); they change the wall time only, never the
    # table (common random numbers), so they are not part of ``settings``.
    workers: int = 1
    # Evaluate a trained policy in one background process while the next policy trains. The
    # trainer keeps one core busy with its single-threaded TD3 updates and leaves the other
    # mostly idle for ~60 % of its time; the evaluation fills it. Wall time only, as ``workers``.
    # Needs a picklable policy and env factory (spawn).
    overlap: bool = False
    # GPUs per training where an executor runs them (``reproduce(executor=...)``; 0: CPU).
    gpus_per_training: float = 0.0

    @classmethod
    def quick_preset(cls, out: Path | None = None, seed: int = 0) -> ReproduceConfig:
        """The reduced reproduction of ``--quick`` (the demo): fewer policies, objects and
        trials, a short RL* budget, written to ``out`` (default ``runs/demo``)."""
        return cls(
            out=out or Path("runs/demo"),
            quick=True,
            seed=seed,
            policies=QUICK_POLICIES,
            trials=QUICK_TRIALS,
            objects=QUICK_OBJECTS,
            train_configs={"rl_star": "rl_star_quick"},
            budgets={"rl_star": QUICK_RL_STAR_BUDGET},
            scripted=("oracle",),
            bootstrap=True,
        )

    def settings(self) -> dict[str, Any]:
        """What must agree for a folder to be resumed: what determines each trained run and each
        evaluation. Which rows are produced (policies, scripted, bootstrap) may change between
        invocations, so a reproduction can be grown row by row into the same folder."""
        d = asdict(self)
        for k in (
            "out",
            "progress",
            "policies",
            "scripted",
            "bootstrap",
            "workers",
            "overlap",
            "gpus_per_training",
        ):
            d.pop(k)
        d["objects"] = list(self.objects)
        # The simulator's defaults decide every number: a folder made with other physics (e.g.
        # the pyramidal friction cone) is not resumed into a mixed table.
        d["physics"] = asdict(scenes.GraspPhysics())
        return d


# ------------------------------------------------------------------------------ state
class State:
    """The reproduction's progress, saved atomically after every change."""

    def __init__(self, path: Path, settings: dict[str, Any]) -> None:
        self.path = path
        self.lock = threading.RLock()  # a background evaluation updates it beside the training
        if path.is_file():
            data = json.loads(path.read_text())
            if data.get("settings") != _jsonable(settings):
                raise ValueError(
                    f"{path.parent} holds a reproduction with other settings "
                    f"({data.get('settings')}); use another --out or delete it"
                )
            self.data = data
        else:
            self.data = {
                "version": STATE_VERSION,
                "settings": _jsonable(settings),
                "trained": {},
                "evaluated": {},
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
            self.save()

    def save(self) -> None:
        """Write the state to its file, atomically."""
        with self.lock:
            atomic_io.write_json(self.path, self.data)

    def trained(self, name: str) -> bool:
        """Whether the policy ``name`` has finished training."""
        return name in self.data["trained"]

    def mark_trained(self, name: str, info: dict[str, Any]) -> None:
        """Record that the policy ``name`` is trained, with ``info`` (its run), and save."""
        with self.lock:
            self.data["trained"][name] = info
            self.save()

    def add_wall(self, kind: str, name: str, seconds: float) -> None:
        """Accumulate wall time per step over invocations."""
        with self.lock:
            w = self.data.setdefault("wall_s", {}).setdefault(kind, {})
            w[name] = w.get(name, 0.0) + seconds
            self.save()

    @contextlib.contextmanager
    def timed(self, kind: str, name: str, every: float = WALL_TICK_S) -> Iterator[None]:
        """Count the wall time of the step inside as it runs: every ``every`` seconds and at its
        end, however it ends, so that an invocation stopped by Ctrl-C or SIGTERM counts whole
        and one killed outright (SIGKILL, a scheduler's hard stop) loses at most ``every`` seconds."""
        stop = threading.Event()
        last = time.perf_counter()

        def credit() -> None:
            nonlocal last
            now = time.perf_counter()
            self.add_wall(kind, name, now - last)
            last = now

        def tick() -> None:
            while not stop.wait(every):
                credit()

        ticker = threading.Thread(target=tick, name=f"wall {kind} {name}", daemon=True)
        ticker.start()
        try:
            yield
        finally:
            stop.set()
            ticker.join()
            credit()

    def mark_evaluated(self, name: str, info: dict[str, Any]) -> None:
        """Record that the policy ``name`` is evaluated, with ``info`` (its folder, wall time,
        workers), and save."""
        with self.lock:
            self.data["evaluated"][name] = info
            self.save()


def _jsonable(d: Any) -> Any:
    return json.loads(json.dumps(d, default=str))


# ------------------------------------------------------------------------------ defaults
TrainFn = Callable[..., Path]


LoadFn = Callable[[str | Path], tuple[Any, str, dict[str, Any]]]


def _default_train(config: str, out: Path, **kwargs: Any) -> Path:
    from tactinsert.training import train  # lazily: torch, which a resumed report may not need

    return Path(train(config, out, **kwargs))


BOOTSTRAP_SNAPSHOTS: tuple[str, ...] = ("bootstrap_policy.pt", "policy_bootstrap.pt")


def find_bootstrap_snapshot(run: Path) -> Path | None:
    """A policy file of the bootstrapped actor saved by the trainer in the run, if it keeps one
    (saves the extra bootstrap-only run)."""
    for name in BOOTSTRAP_SNAPSHOTS:
        if (run / name).is_file():
            return run / name
    return None


# ------------------------------------------------------------------------------ the job
@dataclass
class ReproduceOutput:
    """What a reproduction produced: results per row, the table and plot paths."""

    results: list[EvalResult]
    table_md: str
    paths: dict[str, Path]
    margin: dict[str, float] | None = None


def reproduce(
    cfg: ReproduceConfig,
    *,
    train_fn: TrainFn | None = None,
    load_fn: LoadFn | None = None,
    env_factory: EnvFactory | None = None,
    make_plots: bool = True,
    log: Callable[[str], None] = print,
    executor: Any = None,
) -> ReproduceOutput:
    """Train (or resume), evaluate, tabulate and plot; see the module docstring. ``executor``
    (``tactinsert.execution``): run every training and evaluation chunk there instead, all
    trainings at once and each evaluation as its training ends
    (``tactinsert.reproduction.distributed``); ``train_fn`` must then pickle."""
    if executor is not None:
        from tactinsert.reproduction.distributed import reproduce_on

        return reproduce_on(
            executor,
            cfg,
            train_fn=train_fn,
            load_fn=load_fn,
            env_factory=env_factory,
            make_plots=make_plots,
            log=log,
        )
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    state = State(out / STATE_FILE, cfg.settings())
    train_fn = train_fn or _default_train
    load_fn = load_fn or load_any
    ecfg = EvalConfig(objects=tuple(cfg.objects), trials=cfg.trials, seed=cfg.seed)

    runs: dict[str, Path] = {}
    results: list[EvalResult] = []

    def train_one(name: str, config: str, budget: int | None) -> Path:
        run = out / "runs" / name
        if state.trained(name) and run.is_dir():
            log(f"[reproduce] {name}: trained (skipped)")
            return run
        resume = (run / "checkpoint.pt").is_file()
        log(f"[reproduce] {name}: {'resuming' if resume else 'training'} {config} into {run}")
        with state.timed("train", name):  # interrupted invocations count too
            train_fn(
                config, run, seed=cfg.seed, budget=budget, resume=resume, progress=cfg.progress
            )
        from tactinsert.training import run_finished  # lazily: torch (as above)

        if not run_finished(run):  # the trainer took a Ctrl-C, saved and returned early
            raise KeyboardInterrupt(f"training of {name} stopped before its end")
        state.mark_trained(
            name,
            {
                "run": str(run),
                "config": config,
                "budget": budget,
                "resumed": resume,
                "wall_s": state.data["wall_s"]["train"][name],  # all invocations
            },
        )
        return run

    def evaluate_one(row: str, spec: str | Path, background: bool = False) -> EvalResult:
        edir = out / "eval" / row
        sha = _sha_of(spec)
        if _evaluation_done(edir, ecfg, sha):
            log(f"[reproduce] {row}: evaluated (skipped)")
            return load_result(edir)
        where = "in the background, beside the next training" if background else ""
        log(
            f"[reproduce] {row}: evaluating {cfg.trials} trials x {len(cfg.objects)} objects"
            + (f" {where}" if where else "")
        )
        policy, _, source = load_fn(spec)
        workers = 1 if background else cfg.workers
        with state.timed("evaluate", row):
            res = evaluate(
                policy,
                ecfg,
                name=row,
                env_factory=env_factory,
                progress=cfg.progress and not background,
                source={**source, "sha256": sha if sha else source.get("sha256")},
                workers=workers,
                isolate=background,
                cancel=cancel if background else None,
                journal=edir / TRIALS_JOURNAL,  # an interrupted evaluation resumes its trials
                replace_other=True,  # those of an earlier checkpoint of the row are stale
            )
        res.write(edir)
        state.mark_evaluated(
            row,
            {"dir": str(edir), "wall_s": res.wall_s, "workers": workers, "background": background},
        )
        if background:
            log(f"[reproduce] {row}: evaluated in the background ({res.wall_s:.0f} s)")
        return res

    # One background evaluation at a time, beside the foreground training (``cfg.overlap``).
    executor = ThreadPoolExecutor(max_workers=1) if cfg.overlap else None
    cancel = threading.Event()  # set on an exception (Ctrl-C): the background evaluation stops
    slots: list[EvalResult | Future] = []

    def needs_training(names: Sequence[str]) -> bool:
        return any(not state.trained(n) for n in names)

    def schedule(row: str, spec: str | Path, training_follows: bool) -> None:
        # An evaluation finished by an earlier invocation loads at once (not in the background),
        # so that the partial table written before the next training has its row.
        done = _evaluation_done(out / "eval" / row, ecfg, _sha_of(spec))
        if executor is not None and training_follows and not done:
            slots.append(executor.submit(evaluate_one, row, spec, True))
        else:
            slots.append(evaluate_one(row, spec))

    def finished() -> list[EvalResult]:
        """The evaluations done so far (for the partial table): this invocation's, in row order,
        then those of rows not reached yet that an earlier invocation finished, so that a
        resumed reproduction never writes a table with fewer rows than it had."""
        res = [
            r.result() if isinstance(r, Future) else r
            for r in slots
            if not isinstance(r, Future) or r.done()
        ]
        have = {r.policy for r in res}
        for name in cfg.policies:
            run = out / "runs" / name
            edir = out / "eval" / name
            if (
                name not in have
                and state.trained(name)
                and _evaluation_done(edir, ecfg, _sha_of(run))
            ):
                res.append(load_result(edir))
        return res

    try:
        # Train and evaluate each policy in turn (partial tables are useful during a long run).
        for k, name in enumerate(cfg.policies):
            runs[name] = train_one(name, cfg.train_configs.get(name, name), cfg.budgets.get(name))
            later = list(cfg.policies[k + 1 :])
            with_boot = name == "rl_star" and cfg.bootstrap
            # The untrained bootstrap of RL*: the snapshot the trainer keeps, else the same
            # config and seed stopped after one attempt, while the actor is still frozen, so
            # that its actor is exactly the SL-bootstrapped one the RL* run started from.
            boot = find_bootstrap_snapshot(runs[name]) if with_boot else None
            boot_run = with_boot and boot is None and not state.trained(BOOTSTRAP)
            schedule(name, runs[name], boot_run or needs_training(later))
            if with_boot:
                if boot is None:
                    boot = train_one(BOOTSTRAP, cfg.train_configs.get(name, name), 1)
                schedule(BOOTSTRAP, boot, needs_training(later))
            atomic_io.write_text(out / "table_i.md", comparison_markdown(finished(), cfg, runs))
        for s in cfg.scripted:
            schedule(s, s, False)
        results = [r.result() if isinstance(r, Future) else r for r in slots]
    except BaseException:
        cancel.set()
        raise
    finally:
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)

    return finish(cfg, state, runs, results, make_plots)


def finish(
    cfg: ReproduceConfig,
    state: State,
    runs: dict[str, Path],
    results: list[EvalResult],
    make_plots: bool = True,
) -> ReproduceOutput:
    """Write Table I (Markdown, CSV, JSON) and the plots of the evaluated ``results`` of the
    trained ``runs``; the end of every reproduction, whatever ran its steps."""
    out = Path(cfg.out)
    table_md = comparison_markdown(results, cfg, runs, wall_line(state))
    paths: dict[str, Path] = {}
    paths["table_md"] = out / "table_i.md"
    atomic_io.write_text(paths["table_md"], table_md)
    paths["table_csv"] = out / "table_i.csv"
    atomic_io.write_text(paths["table_csv"], comparison_csv(results))
    margin = bootstrap_margin(results)
    paths["table_json"] = out / "table_i.json"
    atomic_io.write_json(
        paths["table_json"],
        {
            "settings": state.data["settings"],
            "rows": {r.policy: r.summary() for r in results},
            "paper": {
                p: {o: asdict(c) for o, c in row.items()} for p, row in paper.TABLE_I.items()
            },
            "bootstrap_margin": margin,
            "trained": state.data["trained"],
        },
    )
    if make_plots:
        paths.update(make_all_plots(out, runs, results))
    return ReproduceOutput(results, table_md, paths, margin)


def wall_line(state: State) -> str:
    """The machine, the wall times of training and evaluation so far, and the software."""
    w = state.data.get("wall_s", {})
    wt, we = dict(w.get("train", {})), dict(w.get("evaluate", {}))
    for name, info in state.data["trained"].items():  # steps recorded before wall_s existed
        wt.setdefault(name, float(info.get("wall_s", 0.0)))
    for name, info in state.data["evaluated"].items():
        we.setdefault(name, float(info.get("wall_s", 0.0)))
    tr, ev = sum(wt.values()), sum(we.values())
    physics = scenes.GraspPhysics()
    return (
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, {platform.system()}; "
        f"wall time: training {tr / 60:.1f} min, evaluation {ev / 60:.1f} min "
        "(summed over every invocation, interrupted ones included; one killed outright "
        f"loses at most its last {WALL_TICK_S:.0f} s). "
        + software_line()
        + f" Physics: MuJoCo, {physics.cone} friction cone, step 1/{1 / physics.timestep:.0f} s."
    )


def _sha_of(spec: str | Path) -> str | None:
    p = Path(spec)
    if not p.exists():
        return None
    if p.is_file():
        return file_sha256(p)
    from tactinsert.agents import policy_file  # lazy: torch only once a run is read

    try:
        return file_sha256(policy_file(p))
    except FileNotFoundError:
        return None


def _evaluation_done(edir: Path, ecfg: EvalConfig, sha: str | None) -> bool:
    s = edir / "summary.json"
    if not s.is_file():
        return False
    try:
        data = json.loads(s.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return data.get("protocol") == _jsonable(ecfg.protocol()) and (
        data.get("source", {}).get("sha256") == sha
    )

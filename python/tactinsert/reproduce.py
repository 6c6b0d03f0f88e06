"""The reproduction of Table I: train the five policies, evaluate each, compare with the paper.

``reproduce(ReproduceConfig(...))`` is resumable: its progress lives in ``OUT/reproduce.json``
(written atomically after every step). A finished training is not run again; an interrupted
one (a run folder with a checkpoint but not marked finished) continues with ``resume=True``; an
evaluation is skipped when its ``summary.json`` exists for the same protocol and the same
checkpoint (sha256), and an interrupted one runs only the trials it had not finished. The quick mode is the ``make demo`` job: a reduced budget that also
evaluates the untrained bootstrap policy and prints RL*'s margin over it.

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
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tactinsert import atomic_io, paper
from tactinsert.evaluation import (
    TRIALS_JOURNAL,
    EnvFactory,
    EvalConfig,
    EvalResult,
    evaluate,
    file_sha256,
    load_any,
    load_result,
    markdown_table,
)

STATE_FILE = "reproduce.json"
STATE_VERSION = 1
# s: how often a running step adds its wall time to the state (what a kill can lose of it)
WALL_TICK_S = 60.0

# Quick (``make demo``) budget: RL* only, its trainer's quick variant (``rl_star_quick``), compared with
# its own untrained bootstrap on the training objects. Sized to finish within 15 minutes on
# the 2-core development machine (see docs/results.md for the measured wall time).
QUICK_POLICIES: tuple[str, ...] = ("rl_star",)
QUICK_TRIALS: int = 50  # per object (25 until session 2: too few to tell a 10-point margin)
# RL attempts of the quick RL*: at the trainer's own quick budget (300) RL* does not yet beat its
# bootstrap; at 1000 the margin was +7, +10 and 0 points in three runs of slightly different
# code (float rounding, the stop rule); at 2000 it was +20.5 (p < 1e-9) in 7 min 45 s under load
# (docs/results.md).
QUICK_RL_STAR_BUDGET: int = 2000
QUICK_OBJECTS: tuple[str, ...] = paper.TRAINING_OBJECTS
BOOTSTRAP = "bootstrap"  # the row of the untrained bootstrap (SL-initialised actor, before RL)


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

    @classmethod
    def quick_preset(cls, out: Path | None = None, seed: int = 0) -> ReproduceConfig:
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
        from tactinsert.scenes import GraspPhysics

        d = asdict(self)
        for k in ("out", "progress", "policies", "scripted", "bootstrap", "workers", "overlap"):
            d.pop(k)
        d["objects"] = list(self.objects)
        # The simulator's defaults decide every number: a folder made with other physics (the
        # pyramidal friction cone before session 13) is not resumed into a mixed table.
        d["physics"] = asdict(GraspPhysics())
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
        with self.lock:
            atomic_io.write_json(self.path, self.data)

    def trained(self, name: str) -> bool:
        return name in self.data["trained"]

    def mark_trained(self, name: str, info: dict[str, Any]) -> None:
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
        and one killed outright (SIGKILL, a session's end) loses at most ``every`` seconds."""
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
        with self.lock:
            self.data["evaluated"][name] = info
            self.save()


def _jsonable(d: Any) -> Any:
    return json.loads(json.dumps(d, default=str))


# ------------------------------------------------------------------------------ defaults
TrainFn = Callable[..., Path]
LoadFn = Callable[[str | Path], tuple[Any, str, dict[str, Any]]]


def _default_train(config: str, out: Path, **kwargs: Any) -> Path:
    from tactinsert.training import train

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
) -> ReproduceOutput:
    """Train (or resume), evaluate, tabulate and plot; see the module docstring."""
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
        from tactinsert.training import run_finished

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
    from concurrent.futures import Future, ThreadPoolExecutor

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
    import os
    import platform

    from tactinsert.scenes import GraspPhysics
    from tactinsert.versions import software_line

    w = state.data.get("wall_s", {})
    wt, we = dict(w.get("train", {})), dict(w.get("evaluate", {}))
    for name, info in state.data["trained"].items():  # steps recorded before wall_s existed
        wt.setdefault(name, float(info.get("wall_s", 0.0)))
    for name, info in state.data["evaluated"].items():
        we.setdefault(name, float(info.get("wall_s", 0.0)))
    tr, ev = sum(wt.values()), sum(we.values())
    physics = GraspPhysics()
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
    from tactinsert.evaluation import _checkpoint_file

    ck = _checkpoint_file(p)
    return file_sha256(ck) if ck else None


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


def bootstrap_margin(results: Sequence[EvalResult]) -> dict[str, float] | None:
    """RL*'s mean success on the training objects minus the bootstrap's (percentage points)."""
    d = {r.policy: r for r in results}
    if "rl_star" not in d or BOOTSTRAP not in d:
        return None
    from tactinsert.evaluation import paired_comparison

    a = 100 * d["rl_star"].mean_success(paper.TRAINING_OBJECTS)
    b = 100 * d[BOOTSTRAP].mean_success(paper.TRAINING_OBJECTS)
    rows = [o for o in d["rl_star"].objects if o.object in paper.TRAINING_OBJECTS]
    n = sum(o.trials for o in rows)
    first = 100 * sum(o.first_attempt for o in rows) / n if n else math.nan
    out = {"rl_star": a, "bootstrap": b, "margin_points": a - b, "first_attempt": first}
    if d["rl_star"].trials and d[BOOTSTRAP].trials:
        c = paired_comparison(d["rl_star"].trials, d[BOOTSTRAP].trials, paper.TRAINING_OBJECTS)
        out.update(paired_trials=c.n, only_rl_star=c.only_a, only_bootstrap=c.only_b)
        out["p_value"] = c.p_value
    return out


def comparison_markdown(
    results: Sequence[EvalResult],
    cfg: ReproduceConfig,
    runs: dict[str, Path] | None = None,
    wall: str | None = None,
) -> str:
    """Our Table I (with CIs) beside the paper's, and a compact table of the differences."""
    head = "# Table I: ours beside the paper's\n\n"
    configs = {n: cfg.train_configs.get(n, n) for n in cfg.policies}
    head += (
        f"Command: `tactinsert reproduce{' --quick' if cfg.quick else ''} --out {cfg.out}`; "
        f"seed {cfg.seed}; training configs {configs}; budgets "
        f"{cfg.budgets or 'those of the configs'}.\n\n"
    )
    if wall is not None:
        head += wall + "\n\n"
    body = markdown_table(list(results), with_paper=True)
    diff = ["", "Difference ours - paper, success percentage points (attempts):", ""]
    objs = [o for o in paper.TABLE_OBJECTS if o in cfg.objects]
    diff.append("| policy | " + " | ".join(paper.OBJECT_LABELS[o] for o in objs) + " |")
    diff.append("|" + "---|" * (len(objs) + 1))
    for r in results:
        if r.policy not in paper.TABLE_I:
            continue
        d = r.by_object()
        cells = []
        for o in objs:
            ours, ref = d.get(o), paper.TABLE_I[r.policy][o]
            if ours is None:
                cells.append("–")
                continue
            att = (
                "–"
                if math.isnan(ours.mean_attempts)
                else f"{ours.mean_attempts - ref.attempts:+.2f}"
            )
            cells.append(f"{100 * ours.success_rate - ref.success:+.1f} ({att})")
        diff.append(f"| {paper.POLICY_LABELS[r.policy]} | " + " | ".join(cells) + " |")
    margin = bootstrap_margin(results)
    tail = ""
    if margin is not None:
        tail = (
            f"\nLearning check: RL* {margin['rl_star']:.1f} % vs untrained bootstrap "
            f"{margin['bootstrap']:.1f} % mean success on the training objects "
            f"(margin {margin['margin_points']:+.1f} points"
            + (
                f"; paired over {margin['paired_trials']:.0f} trials: only RL* inserted "
                f"{margin['only_rl_star']:.0f}, only the bootstrap {margin['only_bootstrap']:.0f}, "
                f"McNemar p = {margin['p_value']:.3g}"
                if "p_value" in margin
                else ""
            )
            + f"). Both include the {margin['first_attempt']:.1f} % inserted at the first "
            "attempt, before any action.\n"
        )
    return head + body + "\n".join(diff) + "\n" + tail + "\n" + findings_markdown(results, runs)


def comparison_csv(results: Sequence[EvalResult]) -> str:
    """One line per (policy, object): ours with CI, and the paper's where it has the cell."""
    lines = [
        "policy,object,novel,trials,success_pct,ci_low_pct,ci_high_pct,mean_attempts,"
        "paper_success_pct,paper_attempts"
    ]
    for r in results:
        for o in r.objects:
            ref = paper.TABLE_I.get(r.policy, {}).get(o.object)
            lines.append(
                ",".join(
                    str(v)
                    for v in (
                        r.policy,
                        o.object,
                        int(o.novel),
                        o.trials,
                        round(100 * o.success_rate, 3),
                        round(100 * o.ci_low, 3),
                        round(100 * o.ci_high, 3),
                        "" if math.isnan(o.mean_attempts) else round(o.mean_attempts, 4),
                        "" if ref is None else ref.success,
                        "" if ref is None else ref.attempts,
                    )
                )
            )
    return "\n".join(lines) + "\n"


def make_all_plots(
    out: Path, runs: dict[str, Path], results: Sequence[EvalResult]
) -> dict[str, Path]:
    """Learning curves, success and attempts per object, the failure analysis per policy."""
    from tactinsert import plots

    pdir = out / "plots"
    paths: dict[str, Path] = {}
    lc = plots.plot_learning_curves(runs, pdir / "learning_curves.png")
    if lc is not None:
        paths["learning_curves"] = lc
    if results:
        paths["success"] = plots.plot_success(results, pdir / "success.png")
        paths["attempts"] = plots.plot_attempts(results, pdir / "attempts.png")
    for r in results:
        if r.trials and r.policy not in ("oracle", "zero", "random"):
            paths[f"failures_{r.policy}"] = plots.plot_failures(
                r.trials,
                pdir / f"failures_{r.policy}.png",
                title=f"{paper.POLICY_LABELS.get(r.policy, r.policy)}: outcome against the "
                "initial error",
            )
    return paths


# ------------------------------------------------------------------------------ findings
ROUND_OBJECTS: tuple[str, ...] = ("cylinder", "ellipse", "big_bottle", "small_bottle")
ROTATION_SENSITIVE: tuple[str, ...] = ("cuboid", "charger", "paper_box")


@dataclass
class Finding:
    """One of the paper's conclusions, tested on our numbers."""

    claim: str
    holds: bool | None  # None: the rows it needs were not evaluated
    evidence: str


def _pooled(r: EvalResult, objects: Sequence[str]) -> tuple[int, int]:
    rows = [o for o in r.objects if o.object in objects]
    return sum(o.successes for o in rows), sum(o.trials for o in rows)


def _pooled_ci(r: EvalResult, objects: Sequence[str]) -> str:
    from tactinsert.evaluation import wilson_interval

    k, n = _pooled(r, objects)
    if n == 0:
        return "–"
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] (n={n})"


def _attempts_or_never(n: float) -> str:
    return "never" if not math.isfinite(n) else f"{n:.0f} attempts"


def _mean_attempts(r: EvalResult, objects: Sequence[str]) -> float:
    att = [t.attempts for t in r.trials if t.success and t.object in objects]
    return sum(att) / len(att) if att else math.nan


def hole_learning(run: Path, window: int = 30, level: float = 0.8) -> dict[str, float] | None:
    """From a run's metrics.csv: the attempts spent (all stages) until the rolling success rate
    over ``window`` hole-env episodes first reached ``level``, and the final rolling rate."""
    import numpy as np

    from tactinsert.plots import read_metrics, rolling_mean

    m = run / "metrics.csv"
    if not m.is_file():
        return None
    cols = read_metrics(m)
    if "env" not in cols or "success" not in cols or "attempts_total" not in cols:
        return None
    hole = np.array([e == "hole" for e in cols["env"]])
    if not hole.any():
        return None
    succ = np.asarray(cols["success"], dtype=np.float64)[hole]
    att = np.asarray(cols["attempts_total"], dtype=np.float64)[hole]
    roll = rolling_mean(succ, window)
    full = np.arange(1, succ.size + 1) >= window
    reached = np.flatnonzero((roll >= level) & full)
    return {
        "attempts_to_level": float(att[reached[0]]) if reached.size else math.nan,
        "final_rolling_success": float(roll[-1]),
        "hole_episodes": float(succ.size),
        "attempts_total": float(np.asarray(cols["attempts_total"])[-1]),
    }


def findings(results: Sequence[EvalResult], runs: dict[str, Path] | None = None) -> list[Finding]:
    """The paper's conclusions (Sec. V) as checks on our evaluations, with the numbers.

    Comparisons between two policies are paired over the same trials (common random numbers)
    with an exact McNemar test; "holds" needs the direction of the paper and p < 0.05.
    """
    from tactinsert.evaluation import paired_comparison, wilson_interval

    d = {r.policy: r for r in results}
    allobj = (
        tuple(o for o in paper.TABLE_OBJECTS if any(o == x.object for x in results[0].objects))
        if results
        else ()
    )
    novel = tuple(o for o in paper.NOVEL_OBJECTS if o in allobj)
    out: list[Finding] = []

    def paired(a: str, b: str, objs: Sequence[str]) -> tuple[bool, str] | None:
        if a not in d or b not in d or not objs:
            return None
        c = paired_comparison(d[a].trials, d[b].trials, objs)
        if c.n == 0:
            return None
        ok = c.a_success > c.b_success and c.p_value < 0.05
        txt = (
            f"{paper.POLICY_LABELS.get(a, a)} {100 * c.a_success:.1f} % vs "
            f"{paper.POLICY_LABELS.get(b, b)} {100 * c.b_success:.1f} % over {c.n} paired trials "
            f"({c.difference_points:+.1f} points; only one inserted: {c.only_a} vs {c.only_b}, "
            f"McNemar p = {c.p_value:.3g})"
        )
        return ok, txt

    p = paired("rl_star", "sl", allobj)
    out.append(
        Finding(
            "RL* inserts more often than SL", None if p is None else p[0], "" if p is None else p[1]
        )
    )

    p = paired("rl_star", "rl_no_curriculum", allobj)
    if p is None:
        out.append(
            Finding("The curriculum gives a better policy than none at the same budget", None, "")
        )
    else:
        a1 = _mean_attempts(d["rl_star"], allobj)
        a2 = _mean_attempts(d["rl_no_curriculum"], allobj)
        speed = ""
        if runs and "rl_star" in runs and "rl_no_curriculum" in runs:
            h1, h2 = hole_learning(runs["rl_star"]), hole_learning(runs["rl_no_curriculum"])
            if h1 and h2:
                speed = (
                    f"; training: rolling success of the last 30 hole episodes "
                    f"{100 * h1['final_rolling_success']:.0f} vs "
                    f"{100 * h2['final_rolling_success']:.0f} %, 80 % first reached after "
                    f"{_attempts_or_never(h1['attempts_to_level'])} vs "
                    f"{_attempts_or_never(h2['attempts_to_level'])}, of "
                    f"{h1['attempts_total']:.0f} vs {h2['attempts_total']:.0f} attempts"
                )
        out.append(
            Finding(
                "The curriculum gives a better policy than none at the same budget "
                "(more successes, fewer attempts)",
                p[0] and a1 <= a2,
                p[1] + f"; mean attempts per success {a1:.2f} vs {a2:.2f}" + speed,
            )
        )

    p = paired("rl_star", "rl_rgb", novel)
    if p is None:
        out.append(Finding("Flow generalizes to the novel objects better than RGB", None, ""))
    else:
        drop = {
            k: 100 * (d[k].mean_success(paper.TRAINING_OBJECTS) - d[k].mean_success(novel))
            for k in ("rl_star", "rl_rgb")
        }
        out.append(
            Finding(
                "Flow generalizes to the novel objects better than RGB",
                p[0],
                "novel objects: " + p[1] + f"; drop from training to novel objects "
                f"{drop['rl_star']:.1f} (flow) vs {drop['rl_rgb']:.1f} points (RGB)",
            )
        )

    if "rl_ft" in d:
        r = d["rl_ft"]
        kr, nr = _pooled(r, ROUND_OBJECTS)
        ks, ns = _pooled(r, ROTATION_SENSITIVE)
        if nr and ns:
            lo_r, _ = wilson_interval(kr, nr)
            _, hi_s = wilson_interval(ks, ns)
            out.append(
                Finding(
                    "F/T is strong on round objects and weak on rotation-sensitive ones",
                    lo_r > hi_s,
                    f"RL F/T on round objects ({', '.join(ROUND_OBJECTS)}) "
                    f"{_pooled_ci(r, ROUND_OBJECTS)} vs rotation-sensitive "
                    f"({', '.join(ROTATION_SENSITIVE)}) {_pooled_ci(r, ROTATION_SENSITIVE)}; "
                    "holds if the 95 % intervals are disjoint (paper: 98.5 vs 56.3 %)",
                )
            )
    else:
        out.append(
            Finding("F/T is strong on round objects and weak on rotation-sensitive ones", None, "")
        )

    if "rl_star" in d and d["rl_star"].trials:
        from tactinsert.plots import failure_table

        q = failure_table(d["rl_star"].trials)
        quads = ("small_theta_small_xy", "small_theta_large_xy", "large_theta_small_xy")
        rest = [q[k] for k in quads if not math.isnan(q[k])]
        worst = q["large_theta_large_xy"]
        out.append(
            Finding(
                "RL* fails most where both the translational and the rotational initial error "
                "are large",
                None if math.isnan(worst) or not rest else bool(worst < min(rest)),
                "RL* success by quadrant of the initial error (|theta| split at 5 deg, |(x, y)| "
                "at 4.0 mm; holds if the both-large quadrant is the lowest, no test): "
                + ", ".join(
                    f"{k.replace('_', ' ')} {q[k]:.1f} % (n={q[k + '_n']:.0f})"
                    for k in (*quads, "large_theta_large_xy")
                ),
            )
        )

    if "rl_star" in d:
        r = d["rl_star"].by_object()
        lines, ok = [], True
        for o in paper.TRAINING_OBJECTS:
            if o in r:
                ref = paper.TABLE_I["rl_star"][o]
                s_ok = 100 * r[o].success_rate >= ref.success
                a_ok = not math.isnan(r[o].mean_attempts) and r[o].mean_attempts <= ref.attempts
                ok &= s_ok and a_ok
                lines.append(
                    f"{o} {100 * r[o].success_rate:.1f} % / {r[o].mean_attempts:.2f} "
                    f"(paper {ref.success} / {ref.attempts})"
                )
        if novel:
            m = 100 * d["rl_star"].mean_success(novel)
            ok &= m >= paper.RL_STAR_NOVEL_MEAN_TARGET
            lines.append(f"novel mean {m:.1f} % (target {paper.RL_STAR_NOVEL_MEAN_TARGET:g} %)")
        out.append(
            Finding(
                "RL* at or above the paper on every training object, at least 86 % on the novel "
                "objects on average, with no more attempts",
                ok if lines else None,
                "; ".join(lines),
            )
        )
    return out


def findings_markdown(results: Sequence[EvalResult], runs: dict[str, Path] | None = None) -> str:
    """The findings as a Markdown list (verdict and numbers per claim)."""
    lines = ["## The paper's findings, checked", ""]
    for f in findings(results, runs):
        verdict = {True: "holds", False: "does NOT hold", None: "not evaluated"}[f.holds]
        lines.append(f"- **{f.claim}**: {verdict}." + (f" {f.evidence}." if f.evidence else ""))
    return "\n".join(lines) + "\n"

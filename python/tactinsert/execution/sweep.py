"""Sweeps on Ray Tune: configs x seeds x overrides, each trial a training and its evaluation.

A sweep is the grid of ``SweepSpec``: every training config, every seed, every combination of
the values of each ``--set KEY=V1,V2`` and each ``--physics KEY=V1,V2``. Each Tune trial trains
its config into ``OUT/runs/KEY`` (``KEY`` a function of its grid point, so the same point
always finds its own folder), reporting the rolling success, return and attempts of the
curriculum window to Tune after every ``report_every`` episodes, then evaluates the policy with
the paper's protocol (``OUT/runs/KEY/eval``, its trials journaled) and reports the evaluation
last. ``run_trial`` is that work without Tune: the serial reference a sweep is tested against.

Faults: a trial whose worker died is restarted by Tune (``FailureConfig(max_failures)``) and its
training resumes from the run folder's last checkpoint, its evaluation from its journal; a
driver that died is resumed by running the same sweep again (``Tuner.restore`` of
``OUT/tune``): finished trials are kept, the others continue from their checkpoints. ``OUT``
must be a folder every node reaches (the default is local, for one machine; a cluster needs a
shared filesystem mounted at the same path on every node).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tactinsert import atomic_io, paper

SWEEP_FILE = "sweep.json"  # the spec of the sweep in OUT (a rerun must match it to resume)
TUNE_DIR = "tune"  # Tune's experiment folder in OUT
RESULTS_CSV = "results.csv"  # the final table, one row per trial
RESULTS_MD = "results.md"
EVAL_DIR = "eval"  # the evaluation of a trial, inside its run folder

# What each report to Tune holds during training and after the evaluation.
TRAIN_METRICS: tuple[str, ...] = ("rolling_success", "return", "attempts", "attempts_total")
EVAL_METRICS: tuple[str, ...] = ("eval_success", "eval_attempts")
TABLE_METRIC = "eval_success"  # what "best" means in the result table


def split_values(text: str) -> list[str]:
    """The values of ``V1,V2,...``, split at the commas outside brackets, so that a list-valued
    field's values are written ``[16,16],[32,32]``."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur).strip())
    return [v for v in out if v]


def parse_axes(items: Sequence[str], flag: str) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``KEY=V1,V2`` items as (key, values); ValueError naming ``flag`` for a malformed one."""
    axes = []
    for item in items:
        key, sep, text = item.partition("=")
        values = split_values(text)
        if not sep or not key.strip() or not values:
            raise ValueError(f"{flag}: expected KEY=V1,V2,..., got {item!r}")
        axes.append((key.strip(), tuple(values)))
    return tuple(axes)


def _combos(axes: tuple[tuple[str, tuple[str, ...]], ...]) -> list[str]:
    """Every combination of one value per axis, as ``KEY=V KEY=V`` (one empty one: no axes)."""
    if not axes:
        return [""]
    keys = [k for k, _ in axes]
    return [
        " ".join(f"{k}={v}" for k, v in zip(keys, vals, strict=True))
        for vals in itertools.product(*(v for _, v in axes))
    ]


@dataclass
class SweepSpec:
    """A sweep: the grid (``configs`` x ``seeds`` x ``sets`` x ``physics``) and what every
    trial shares. ``bases``: training configs given as ``TrainConfig.to_dict`` (by name) for
    names that are not named configs. ``budget``: RL attempts (None: each config's).
    ``trials``/``objects``/``eval_seed``: the evaluation protocol. ``cpus``/``gpus``: what one
    trial asks Ray for (a GPU puts its networks on it). ``asha``: stop bad trials early
    (Tune's ASHA on the rolling success; off by default). ``max_failures``: restarts of a trial
    whose worker died."""

    out: Path
    configs: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    sets: tuple[tuple[str, tuple[str, ...]], ...] = ()
    physics: tuple[tuple[str, tuple[str, ...]], ...] = ()
    fake_env: bool = False
    budget: int | None = None
    trials: int = paper.EVAL_TRIALS_PER_OBJECT
    objects: tuple[str, ...] = paper.TABLE_OBJECTS
    eval_seed: int = 0
    cpus: float = 1.0
    gpus: float = 0.0
    asha: bool = False
    report_every: int = 1
    max_failures: int = 3
    bases: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.out = Path(self.out).resolve()  # Tune runs a trial in its own working folder
        if not self.configs:
            raise ValueError("configs: expected at least one training config")
        if not self.seeds:
            raise ValueError("seeds: expected at least one seed")
        if self.trials < 1:
            raise ValueError(f"trials: expected >= 1, got {self.trials}")
        if self.report_every < 1:
            raise ValueError(f"report_every: expected >= 1, got {self.report_every}")
        if not self.cpus > 0 or self.gpus < 0:
            raise ValueError(
                f"resources: expected cpus > 0, gpus >= 0, got {self.cpus}, {self.gpus}"
            )

    def points(self) -> list[dict[str, Any]]:
        """The grid's points, in Tune's order (configs outermost)."""
        return [
            {"config": c, "seed": s, "set": st, "physics": ph}
            for c in self.configs
            for s in self.seeds
            for st in _combos(self.sets)
            for ph in _combos(self.physics)
        ]

    def common(self) -> dict[str, Any]:
        """What every trial shares (plain data: it travels to the workers)."""
        d = dataclasses.asdict(self)
        d["out"] = str(self.out)
        for k in ("configs", "seeds", "sets", "physics"):
            d.pop(k)
        d["objects"] = list(self.objects)
        return d

    def to_json(self) -> dict[str, Any]:
        """The whole spec as JSON data (``SWEEP_FILE``)."""
        return json.loads(json.dumps(dataclasses.asdict(self), default=str))


def trial_key(point: dict[str, Any]) -> str:
    """The run folder name of a grid point: config and seed, then a hash of its overrides."""
    key = f"{point['config']}_s{point['seed']}"
    extra = f"{point.get('set', '')}|{point.get('physics', '')}"
    if extra != "|":
        key += "_" + hashlib.sha256(extra.encode()).hexdigest()[:10]
    return key


def trial_config(point: dict[str, Any], common: dict[str, Any]) -> Any:
    """The TrainConfig of a grid point: its named config (or ``bases``), the ``set`` overrides,
    the fake env, the physics, the GPU device; ValueError for a refused override."""
    from tactinsert.commands import _overrides
    from tactinsert.training import get_config
    from tactinsert.training.config import TrainConfig

    name = point["config"]
    bases = common.get("bases") or {}
    cfg = TrainConfig.from_dict(bases[name]) if name in bases else get_config(name)
    sets = point.get("set", "").split()
    if sets:
        cfg = _overrides.apply_sets(cfg, sets)
        cfg = dataclasses.replace(cfg, name=f"{name}_variant")
    if common.get("fake_env"):
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, backend="fake"))
    phys = point.get("physics", "").split()
    if phys:
        if cfg.env.backend == "fake":
            raise ValueError("--physics: the fake env has no physics; drop --fake-env")
        kwargs = {**cfg.env.kwargs, "physics": _overrides.physics(phys)}
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, kwargs=kwargs))
    if float(common.get("gpus", 0.0)) > 0:
        cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, device="cuda"))
    return dataclasses.replace(cfg, seed=int(point["seed"]))


Report = Callable[[dict[str, Any]], None]


def _train_report(report: Report | None, every: int, budget: int) -> Any:
    if report is None:
        return None
    t0 = time.perf_counter()
    first: list[int] = []  # the attempts count when this invocation started reporting

    def on_episode(row: dict, recent: Sequence[dict]) -> None:
        total = int(row["attempts_total"])
        if not first:
            first.append(total)
        if int(row["episode"]) % every:
            return
        rate = (total - first[0]) / max(1e-9, time.perf_counter() - t0)  # attempts/s
        report(
            {
                "rolling_success": float(sum(r["success"] for r in recent) / len(recent)),
                "return": float(sum(r["reward"] for r in recent) / len(recent)),
                "attempts": float(sum(r["attempts"] for r in recent) / len(recent)),
                "attempts_total": int(row["attempts_total"]),
                "episode": int(row["episode"]),
                "stage": int(row["stage"]),
                # the training's time left at its current pace (its evaluation not counted)
                "train_left_min": max(0, budget - total) / rate / 60 if rate > 0 else math.nan,
            }
        )

    return on_episode


def run_trial(
    point: dict[str, Any], common: dict[str, Any], report: Report | None = None
) -> dict[str, Any]:
    """Train the grid point (resuming its run folder) and evaluate it (resuming its journal);
    return its final metrics, which are also ``report``-ed last. The work of one Tune trial,
    and the serial reference of a sweep."""
    from tactinsert.evaluation.protocol import EvalConfig
    from tactinsert.evaluation.results import TRIALS_JOURNAL
    from tactinsert.evaluation.runner import evaluate, load_any, make_env, make_fake_env
    from tactinsert.execution.tasks import train_run
    from tactinsert.training import read_metrics

    cfg = trial_config(point, common)
    run = Path(common["out"]) / "runs" / trial_key(point)
    train_run(
        cfg,
        run,
        budget=common.get("budget"),
        on_episode=_train_report(
            report, int(common.get("report_every", 1)), common.get("budget") or cfg.budget
        ),
    )
    policy, _, source = load_any(run)
    physics = cfg.env.kwargs.get("physics")  # a physics sweep evaluates in its own physics
    ecfg = EvalConfig(
        objects=tuple(common["objects"]),
        trials=int(common["trials"]),
        seed=common["eval_seed"],
        env_kwargs={} if physics is None else {"physics": physics},
    )
    edir = run / EVAL_DIR
    res = evaluate(
        policy,
        ecfg,
        name=trial_key(point),
        env_factory=make_fake_env if cfg.env.backend == "fake" else make_env,
        progress=False,
        source=source,
        journal=edir / TRIALS_JOURNAL,
        replace_other=True,  # trials of an earlier policy of this folder are stale
    )
    res.write(edir)
    rows = read_metrics(run)
    window = rows[-cfg.curriculum.window :]
    done = [o for o in res.objects if o.successes]
    final = {
        "rolling_success": _mean(float(r["success"]) for r in window),
        "return": _mean(float(r["reward"]) for r in window),
        "attempts": _mean(float(r["attempts"]) for r in window),
        "attempts_total": int(rows[-1]["attempts_total"]) if rows else 0,
        "eval_success": 100.0 * sum(o.successes for o in res.objects) / max(1, len(res.trials)),
        "eval_attempts": _mean(o.mean_attempts for o in done),
        "run": str(run),
    }
    if report is not None:
        report(final)
    return final


def _mean(values: Any) -> float:
    v = [float(x) for x in values]
    return sum(v) / len(v) if v else math.nan


def tune_trainable(config: dict[str, Any], common: dict[str, Any]) -> None:
    """The function Tune runs for each trial (``run_trial`` reporting to ``ray.tune``)."""
    from ray import tune

    run_trial(config, common, report=tune.report)


def check_grid(spec: SweepSpec) -> None:
    """Build every trial's config on the driver, so that a refused override fails before any
    trial starts."""
    common = spec.common()
    for point in spec.points():
        trial_config(point, common)


def _tuner(spec: SweepSpec, verbose: int) -> Any:
    from ray import tune

    common = spec.common()
    trainable = tune.with_resources(
        tune.with_parameters(tune_trainable, common=common),
        {"cpu": spec.cpus, "gpu": spec.gpus},
    )
    exp = spec.out / TUNE_DIR
    if tune.Tuner.can_restore(str(exp)):
        # the driver of an earlier invocation died: finished trials stay, the rest continue
        return tune.Tuner.restore(
            str(exp), trainable=trainable, resume_unfinished=True, resume_errored=True
        ), True
    points = spec.points()
    param_space = {
        "config": tune.grid_search(list(spec.configs)),
        "seed": tune.grid_search(list(spec.seeds)),
        "set": tune.grid_search(
            sorted({p["set"] for p in points}, key=[p["set"] for p in points].index)
        ),
        "physics": tune.grid_search(
            sorted({p["physics"] for p in points}, key=[p["physics"] for p in points].index)
        ),
    }
    scheduler = None
    if spec.asha:
        from ray.tune.schedulers import ASHAScheduler

        scheduler = ASHAScheduler(
            time_attr="attempts_total",
            metric="rolling_success",
            mode="max",
            max_t=max(2, int(spec.budget or 3000)),
            grace_period=max(1, int(spec.budget or 3000) // 4),
        )
    reporter = tune.CLIReporter(
        parameter_columns=["config", "seed", "set", "physics"],
        metric_columns=[*TRAIN_METRICS, "train_left_min", *EVAL_METRICS],
        metric=TABLE_METRIC,
        mode="max",
        max_report_frequency=15,
    )
    return tune.Tuner(
        trainable,
        param_space=param_space,
        tune_config=tune.TuneConfig(scheduler=scheduler),
        run_config=tune.RunConfig(
            name=TUNE_DIR,
            storage_path=str(spec.out),
            failure_config=tune.FailureConfig(max_failures=spec.max_failures),
            progress_reporter=reporter,
            verbose=verbose,
        ),
    ), False


def run_sweep(
    spec: SweepSpec,
    address: str | None = None,
    num_cpus: int | None = None,
    dashboard: bool = False,
    verbose: int = 1,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Run (or resume) the sweep on Ray (``init_ray``'s ``address``, ``num_cpus`` and
    ``dashboard``), write ``OUT/results.csv`` and ``OUT/results.md`` and return their rows,
    one per trial (its grid point, its final metrics, its Tune status)."""
    from tactinsert.execution.ray_backend import import_ray, init_ray

    import_ray()
    check_grid(spec)
    spec.out.mkdir(parents=True, exist_ok=True)
    saved = spec.out / SWEEP_FILE
    if saved.is_file() and json.loads(saved.read_text()) != spec.to_json():
        raise ValueError(
            f"{spec.out} holds another sweep ({saved}); use another --out or delete it"
        )
    atomic_io.write_json(saved, spec.to_json())
    # Tune's table of trials with our columns (its newer console output ignores a reporter)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    owned = init_ray(address, num_cpus, dashboard)
    try:
        import ray

        have = ray.cluster_resources().get("GPU", 0.0)
        if spec.gpus > have:  # such a trial would wait for a GPU forever
            raise ValueError(
                f"--gpus-per-trial: {spec.gpus:g} asked for, the Ray cluster has {have:g} GPU(s)"
            )
        tuner, restored = _tuner(spec, verbose)
        if restored:
            log(f"[sweep] resuming {spec.out / TUNE_DIR}")
        grid = tuner.fit()
        rows = []
        for r in grid:
            cfg = r.config or {}
            m = r.metrics or {}
            point = {k: cfg.get(k) for k in ("config", "seed", "set", "physics")}
            rows.append(
                {
                    **point,
                    "key": trial_key(point) if point["config"] is not None else "",
                    **{k: m.get(k) for k in (*TRAIN_METRICS, *EVAL_METRICS)},
                    "status": "error" if r.error is not None else "done",
                    "error": "" if r.error is None else " ".join(str(r.error).split())[:200],
                }
            )
    finally:
        if owned:
            import ray

            ray.shutdown()
    rows.sort(
        key=lambda d: (str(d["config"]), int(d["seed"] or 0), str(d["set"]), str(d["physics"]))
    )
    _write_table(spec.out, rows)
    return rows


def _write_table(out: Path, rows: list[dict[str, Any]]) -> None:
    import csv
    import io

    fields = list(rows[0]) if rows else ["config"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_io.write_text(out / RESULTS_CSV, buf.getvalue())
    cols = [
        "config",
        "seed",
        "set",
        "physics",
        "eval_success",
        "eval_attempts",
        "rolling_success",
        "status",
    ]

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.3g}"
        return "" if v is None else str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in rows]
    atomic_io.write_text(out / RESULTS_MD, "\n".join(lines) + "\n")

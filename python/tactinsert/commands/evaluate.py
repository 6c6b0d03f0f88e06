"""``tactinsert evaluate``: the paper's evaluation protocol on one trained policy."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from tactinsert import paper
from tactinsert.commands import _args, _executor, _overrides
from tactinsert.commands._args import UsageError

OBJECT_GROUPS = {
    "all": paper.TABLE_OBJECTS,
    "training": paper.TRAINING_OBJECTS,
    "novel": paper.NOVEL_OBJECTS,
}
_object_names = _args.names(paper.TABLE_OBJECTS, "objects")


def parse_objects(text: str) -> tuple[str, ...]:
    """``all``, ``training``, ``novel`` or a comma-separated list of object names (an argparse
    type: UsageError otherwise)."""
    t = text.strip()
    if t in OBJECT_GROUPS:
        return OBJECT_GROUPS[t]
    try:
        return _object_names(t)
    except UsageError as exc:
        raise UsageError(f"{exc}, or one of {', '.join(OBJECT_GROUPS)}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert evaluate`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "evaluate",
        help="evaluate a policy with the paper's protocol (hole env, 250 trials per object)",
        description=(
            "Evaluate a trained policy (run folder or checkpoint) or a scripted one (zero, "
            "random, oracle) in the hole env: initial errors uniform in x, y within 5 mm and "
            "theta within 10 degrees, at most 15 attempts. The same seed gives every policy the "
            "same trials. Writes trials.csv, summary.csv, summary.json and table.md, and "
            "trials.jsonl, the trials as they finish: an interrupted evaluation rerun with the "
            "same arguments runs only the trials it had not finished."
        ),
    )
    p.add_argument(
        "policy", metavar="RUN_OR_CHECKPOINT", help="run folder, .pt file, or zero|random|oracle"
    )
    p.add_argument(
        "--objects",
        type=parse_objects,
        default=paper.TABLE_OBJECTS,
        help="all|training|novel|NAME,... (default all)",
    )
    p.add_argument(
        "--trials",
        type=_args.integer(1),
        default=paper.EVAL_TRIALS_PER_OBJECT,
        help="per object (250)",
    )
    p.add_argument("--seed", type=_args.seed, default=0, help="seed of the sampled trials (0)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: RUN/eval_seedN); a rerun with the same arguments resumes "
        "an interrupted evaluation from its last finished trial",
    )
    p.add_argument(
        "--obs-mode",
        choices=("flow", "rgb", "ft"),
        default=None,
        help="observation mode (default: the policy's own; flow for scripted ones)",
    )
    p.add_argument(
        "--env-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra env option (VALUE parsed as JSON, else a string), e.g. decide_by=truth",
    )
    p.add_argument(
        "--workers",
        type=_args.workers,
        default=1,
        help="processes running trials in parallel (1 torch and 1 native thread each); the "
        "table is the same for any N (default 1; at most the number of cores)",
    )
    _executor.add_executor_flags(p)
    p.add_argument(
        "--yaw-sweep-deg",
        type=_args.real(0.0),
        default=None,
        metavar="DEG",
        help="evaluate the policy (any: RL, SL, scripted) with this yaw sweep over the attempts "
        "(offsets 0, +s, -s, +2s, -2s; s at most 2.5, a quarter of the unit yaw action; 0: none) "
        "in place of its own; with either search flag the policy's own sweep and bound are "
        "replaced (a flag not given: none), and the result is named and filed as POLICY + sweep "
        "+ bound",
    )
    p.add_argument(
        "--xy-bound",
        type=_args.real(0.0),
        default=None,
        metavar="MM",
        help="the same with this bound on the hand's travel from the episode's start, mm (a move "
        "past it heads for the mirror image; 0: none)",
    )
    _overrides.add_physics_flag(p)
    p.add_argument(
        "--failures",
        action="store_true",
        help="run nothing: how the trials of an existing evaluation ended, per object "
        "(successes, truncations at the attempt limit, divergences by the axis that left the "
        "bounds); its folder is --out, else RUN_OR_CHECKPOINT if it holds trials.csv, else the "
        "folder these arguments write",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


class WithSearch:
    """A policy's actions with a given yaw sweep, then a given x, y bound (each reset per trial),
    in place of any search of its own (``tactinsert.agents.search``)."""

    def __init__(self, policy: object, sweep_deg: float, bound_mm: float) -> None:
        from tactinsert.agents import XYBound, YawSweep

        self.policy = policy
        self.obs_mode = getattr(policy, "obs_mode", None)
        self.wants_info = bool(getattr(policy, "wants_info", False))
        # both at the env's action scale, their defaults; the largest turn of the sweep, 4
        # steps, is one unit yaw action
        top = math.degrees(YawSweep().action_scale / 4)
        if sweep_deg > top:
            raise UsageError(
                f"--yaw-sweep-deg: expected a number in [0, {top:g}] (4 steps make one unit yaw "
                f"action), got {sweep_deg:g}"
            )
        self.sweep = YawSweep(math.radians(sweep_deg))
        self.bound = XYBound(bound_mm * 1e-3)
        if hasattr(policy, "sweep"):  # the policy's own search, if any, is replaced
            policy.sweep = YawSweep()
        if hasattr(policy, "bound"):
            policy.bound = XYBound()

    def reset(self, seed: int | None = None) -> None:
        """A new trial: reset the policy (if it has a reset) with ``seed``, then the search."""
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset(seed)
        self.sweep.reset(seed)
        self.bound.reset(seed)

    def act(self, obs: object, info: object = None) -> object:
        """The policy's action for ``obs`` (and ``info``, if it wants it), with the sweep's turn
        added and the bound applied."""
        a = self.policy.act(obs, info) if self.wants_info else self.policy.act(obs)
        return self.bound.apply(self.sweep.apply(a))


def search_label(sweep_deg: float, bound_mm: float) -> str:
    """What ``WithSearch`` adds to a policy's name."""
    return f" + yaw sweep {sweep_deg:g} deg + x, y bound {bound_mm:g} mm"


def parse_env_opts(items: list[str]) -> dict[str, object]:
    """``["decide_by=truth", "randomize_sensor=true"]`` -> kwargs (JSON values, else strings)."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--env-opt: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def env_options() -> dict[str, type]:
    """The env options ``--env-opt`` may set, with their types: the env's fields whose value is
    a plain string, number or flag, less those the protocol sets."""
    import dataclasses

    from tactinsert.envs.config import EnvConfig
    from tactinsert.evaluation.protocol import PROTOCOL_ENV_KWARGS

    defaults = EnvConfig()
    return {
        f.name: type(getattr(defaults, f.name))
        for f in dataclasses.fields(EnvConfig)
        if f.name not in PROTOCOL_ENV_KWARGS
        and isinstance(getattr(defaults, f.name), (str, bool, int, float))
    }


def _has_type(value: object, want: type) -> bool:
    if want is bool or isinstance(value, bool):
        return want is bool and isinstance(value, bool)
    if want is float:
        return isinstance(value, (int, float)) and math.isfinite(value)
    return isinstance(value, want)


def check_env_opts(opts: dict[str, object]) -> dict[str, object]:
    """``opts`` if every key is an env option, its value has the option's type and the env
    accepts it, else UsageError naming the options that exist."""
    from tactinsert.envs.config import EnvConfig

    allowed = env_options()
    listing = ", ".join(f"{k} ({t.__name__})" for k, t in sorted(allowed.items()))
    for key, value in opts.items():
        if key not in allowed:
            raise UsageError(f"--env-opt: no env option {key!r}; the options are {listing}")
        if not _has_type(value, allowed[key]):
            raise UsageError(
                f"--env-opt: {key} expects a {'finite ' if allowed[key] is float else ''}"
                f"{allowed[key].__name__}, got {value!r}"
            )
    try:
        EnvConfig(**opts)  # type: ignore[arg-type]
    except ValueError as exc:
        raise UsageError(f"--env-opt: {exc}") from None
    return opts


def default_out(policy: str, seed: int, suffix: str = "") -> Path:
    """The output folder when --out is not given: ``RUN/eval_seedN`` for a run folder,
    ``eval_STEM_seedN`` beside a policy file, ``runs/eval/NAME_seedN`` for a scripted policy;
    ``suffix`` is appended to the folder's name."""
    src = Path(policy)
    if src.is_dir():
        return src / f"eval_seed{seed}{suffix}"
    if src.is_file():
        return src.parent / f"eval_{src.stem}_seed{seed}{suffix}"
    return Path("runs") / "eval" / f"{policy.removeprefix('scripted:')}_seed{seed}{suffix}"


def trial_ending(row: dict[str, str], max_xy: float, max_theta: float) -> str:
    """How one trial of trials.csv ended: its outcome, a divergence named by the axes past the
    episode's bounds (``diverged:x+theta``)."""
    if row["outcome"] != "diverged":
        return row["outcome"]
    x, y, t = (float(row[k]) for k in ("x_final", "y_final", "theta_final"))
    axes = [
        a
        for a, v, bound in (("x", x, max_xy), ("y", y, max_xy), ("theta", t, max_theta))
        if abs(v) > bound
    ]
    return "diverged:" + ("+".join(axes) or "?")


def print_failures(folder: Path) -> int:
    """``--failures``: the endings of the trials in ``folder/trials.csv``, overall and per
    object."""
    import collections
    import csv

    from tactinsert.envs.reward import RewardConfig

    bounds = RewardConfig()
    with open(folder / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    try:
        endings = [(r["object"], trial_ending(r, bounds.max_xy, bounds.max_theta)) for r in rows]
        policies = sorted({r["policy"] for r in rows})
    except (KeyError, ValueError):
        raise ValueError(
            f"{folder / 'trials.csv'}: not a trials.csv of tactinsert evaluate"
        ) from None
    per_object: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for obj, ending in endings:
        per_object[obj][ending] += 1
    total = collections.Counter(e for _, e in endings)

    def line(c: collections.Counter[str]) -> str:
        return ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))

    print(f"{folder} ({len(rows)} trials of {', '.join(policies)}): {line(total)}")
    for obj, c in per_object.items():
        print(f"  {obj:14s} {line(c)}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Evaluate the policy ``args.policy`` with the paper's protocol (resuming the output
    folder's trials), write the results and print the table; return 0."""
    from tactinsert import atomic_io
    from tactinsert.evaluation.protocol import EvalConfig
    from tactinsert.evaluation.results import TRIALS_JOURNAL
    from tactinsert.evaluation.runner import evaluate, load_any
    from tactinsert.evaluation.tables import markdown_table

    _executor.check_flags(args)
    searched = args.yaw_sweep_deg is not None or args.xy_bound is not None
    sweep_deg, bound_mm = args.yaw_sweep_deg or 0.0, args.xy_bound or 0.0
    suffix = f"_sweep{sweep_deg:g}_bound{bound_mm:g}" if searched else ""
    env_kwargs = check_env_opts(parse_env_opts(args.env_opt))
    ph = _overrides.physics(args.physics)
    if ph is not None:
        env_kwargs["physics"] = ph
        suffix += "_physics"
    out = args.out or default_out(args.policy, args.seed, suffix)
    if args.failures:
        own = Path(args.policy)
        return print_failures(args.out or (own if (own / "trials.csv").is_file() else out))
    atomic_io.check_fresh_folder(
        out,
        (TRIALS_JOURNAL, "summary.json"),
        "use another --out (an evaluation resumes only its own folder)",
    )
    cfg = EvalConfig(
        objects=args.objects,
        trials=args.trials,
        seed=args.seed,
        obs_mode=args.obs_mode,
        env_kwargs=env_kwargs,
    )
    policy, name, source = load_any(args.policy)
    if ph is not None:
        name += f" [physics {', '.join(args.physics)}]"
    if searched:
        policy = WithSearch(policy, sweep_deg, bound_mm)
        name += search_label(sweep_deg, bound_mm)
        source.update(yaw_sweep_deg=sweep_deg, xy_bound_mm=bound_mm, search="given")
    executor = _executor.executor_from(args) if args.ray is not None else None
    try:
        res = evaluate(
            policy,
            cfg,
            name=name,
            progress=not args.no_progress,
            source=source,
            workers=args.workers,
            journal=out / TRIALS_JOURNAL,
            executor=executor,
        )
    finally:
        if executor is not None:
            executor.close()
    paths = res.write(out)
    print(markdown_table([res], with_paper=True))
    print(f"wall time {res.wall_s:.1f} s")
    for key, path in paths.items():
        print(f"{key:<12} {path}")
    return 0

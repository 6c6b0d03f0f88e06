"""``tactinsert evaluate``: the paper's evaluation protocol on one trained policy."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from tactinsert import paper
from tactinsert.commands import _args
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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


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

    from tactinsert.env import EnvConfig
    from tactinsert.evaluation import PROTOCOL_ENV_KWARGS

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
    from tactinsert.env import EnvConfig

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


def default_out(policy: str, seed: int) -> Path:
    src = Path(policy)
    if src.is_dir():
        return src / f"eval_seed{seed}"
    if src.is_file():
        return src.parent / f"eval_{src.stem}_seed{seed}"
    return Path("runs") / "eval" / f"{policy.removeprefix('scripted:')}_seed{seed}"


def run(args: argparse.Namespace) -> int:
    from tactinsert import atomic_io
    from tactinsert.evaluation import (
        TRIALS_JOURNAL,
        EvalConfig,
        evaluate,
        load_any,
        markdown_table,
    )

    out = args.out or default_out(args.policy, args.seed)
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
        env_kwargs=check_env_opts(parse_env_opts(args.env_opt)),
    )
    policy, name, source = load_any(args.policy)
    res = evaluate(
        policy,
        cfg,
        name=name,
        progress=not args.no_progress,
        source=source,
        workers=args.workers,
        journal=out / TRIALS_JOURNAL,
    )
    paths = res.write(out)
    print(markdown_table([res], with_paper=True))
    print(f"wall time {res.wall_s:.1f} s")
    for key, path in paths.items():
        print(f"{key:<12} {path}")
    return 0

"""``tactinsert evaluate``: the paper's evaluation protocol on one trained policy."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tactinsert import paper


def parse_objects(text: str) -> tuple[str, ...]:
    """``all``, ``training``, ``novel`` or a comma-separated list of object names."""
    t = text.strip()
    if t == "all":
        return paper.TABLE_OBJECTS
    if t == "training":
        return paper.TRAINING_OBJECTS
    if t == "novel":
        return paper.NOVEL_OBJECTS
    names = tuple(n.strip() for n in t.split(",") if n.strip())
    bad = [n for n in names if n not in paper.TABLE_OBJECTS]
    if bad or not names:
        raise ValueError(
            f"--objects: unknown {bad or t!r}; expected all, training, novel or names from "
            f"{', '.join(paper.TABLE_OBJECTS)}"
        )
    return names


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a policy with the paper's protocol (hole env, 250 trials per object)",
        description=(
            "Evaluate a trained policy (run folder or checkpoint) or a scripted one (zero, "
            "random, oracle) in the hole env: initial errors uniform in x, y within 5 mm and "
            "theta within 10 degrees, at most 15 attempts. The same seed gives every policy the "
            "same trials. Writes trials.csv, summary.csv, summary.json and table.md."
        ),
    )
    p.add_argument(
        "policy", metavar="RUN_OR_CHECKPOINT", help="run folder, .pt file, or zero|random|oracle"
    )
    p.add_argument("--objects", default="all", help="all|training|novel|NAME,... (default all)")
    p.add_argument(
        "--trials", type=int, default=paper.EVAL_TRIALS_PER_OBJECT, help="per object (250)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled trials (0)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: RUN/eval_seedN)")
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
        help="extra env kwarg (VALUE parsed as JSON, else a string), e.g. decide_by=truth",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes running trials in parallel (1 torch and 1 native thread each); the "
        "table is the same for any N (default 1; 2 on this 2-core machine)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def parse_env_opts(items: list[str]) -> dict[str, object]:
    """``["decide_by=truth", "randomize_sensor=true"]`` -> kwargs (JSON values, else strings)."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--env-opt: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def default_out(policy: str, seed: int) -> Path:
    src = Path(policy)
    if src.is_dir():
        return src / f"eval_seed{seed}"
    if src.is_file():
        return src.parent / f"eval_{src.stem}_seed{seed}"
    return Path("runs") / "eval" / f"{policy.removeprefix('scripted:')}_seed{seed}"


def run(args: argparse.Namespace) -> int:
    from tactinsert.evaluation import EvalConfig, evaluate, load_any, markdown_table

    objects = parse_objects(args.objects)
    cfg = EvalConfig(
        objects=objects,
        trials=args.trials,
        seed=args.seed,
        obs_mode=args.obs_mode,
        env_kwargs=parse_env_opts(args.env_opt),
    )
    policy, name, source = load_any(args.policy)
    if args.workers < 1:
        raise ValueError(f"--workers: expected >= 1, got {args.workers}")
    res = evaluate(
        policy,
        cfg,
        name=name,
        progress=not args.no_progress,
        source=source,
        workers=args.workers,
    )
    out = args.out or default_out(args.policy, args.seed)
    paths = res.write(out)
    print(markdown_table([res], with_paper=True))
    print(f"wall time {res.wall_s:.1f} s")
    for key, path in paths.items():
        print(f"{key:<12} {path}")
    return 0

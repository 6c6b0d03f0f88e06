"""``tactinsert reproduce``: train the five policies of Table I, evaluate, compare, plot."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from tactinsert import paper
from tactinsert.commands import _args, _executor


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert reproduce`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "reproduce",
        help="train and evaluate the five policies of Table I; resumes a half-finished run",
        description=(
            "Train RL*, SL, RL without curriculum, RL RGB and RL F/T, evaluate each on the eight "
            "objects with the paper's protocol and write our Table I beside the paper's, with "
            "plots. Rerunning with the same --out resumes: finished steps are skipped and an "
            "interrupted training continues from its checkpoint. With --ray every training runs "
            "at once as a Ray task and each evaluation as its training ends. --quick is the "
            "make-demo job: "
            "RL* on a reduced budget against its untrained bootstrap on the training objects."
        ),
    )
    p.add_argument("--quick", action="store_true", help="reduced budget (the make demo job)")
    p.add_argument("--out", type=Path, default=None, help="runs/reproduce (runs/demo with --quick)")
    p.add_argument("--seed", type=_args.seed, default=0, help="seed of training and evaluation (0)")
    p.add_argument(
        "--trials", type=_args.integer(1), default=None, help="trials per object (250; 50 quick)"
    )
    p.add_argument(
        "--policies",
        type=_args.names(paper.POLICIES, "policies"),
        default=None,
        help="comma-separated subset of rl_star,sl,rl_no_curriculum,rl_rgb,rl_ft (default all)",
    )
    p.add_argument(
        "--workers",
        type=_args.workers,
        default=_args.cpu_count(),
        help="evaluation processes (default: the number of cores); the table does not depend on it",
    )
    p.add_argument(
        "--overlap",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="evaluate each policy in one background process while the next one trains "
        "(default on; the trainer leaves a core idle during its updates)",
    )
    _executor.add_executor_flags(p)
    p.add_argument(
        "--gpus-per-trial",
        type=_args.real(0.0),
        default=0.0,
        help="with --ray, GPUs per training (0: CPU); its networks train on the GPU",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the reproduction in its output folder (train, evaluate, compare, plot)
    and print Table I and the paths written; return 0."""
    from tactinsert import atomic_io
    from tactinsert.reproduction.pipeline import STATE_FILE, ReproduceConfig, reproduce

    _executor.check_flags(args)
    if args.quick:
        cfg = ReproduceConfig.quick_preset(out=args.out, seed=args.seed)
    else:
        cfg = ReproduceConfig(out=args.out or Path("runs/reproduce"), seed=args.seed)
    if args.trials is not None:
        cfg.trials = args.trials
    atomic_io.check_fresh_folder(
        cfg.out, (STATE_FILE,), "use another --out (a reproduction resumes only its own folder)"
    )
    if args.policies:
        cfg.policies = args.policies
    cfg.workers = args.workers
    cfg.overlap = args.overlap
    cfg.progress = not args.no_progress
    if args.gpus_per_trial and args.ray is None:
        raise _args.UsageError("--gpus-per-trial: trainings ask Ray for GPUs; add --ray")
    cfg.gpus_per_training = args.gpus_per_trial
    t0 = time.perf_counter()
    executor = _executor.executor_from(args) if args.ray is not None else None
    try:
        res = reproduce(cfg) if executor is None else reproduce(cfg, executor=executor)
    finally:
        if executor is not None:
            executor.close()
    print()
    print(res.table_md)
    if res.margin is not None:
        m = res.margin
        print(
            f"learning: RL* {m['rl_star']:.1f} % vs untrained bootstrap {m['bootstrap']:.1f} % "
            f"on the training objects, margin {m['margin_points']:+.1f} points"
            + (f" (McNemar p = {m['p_value']:.3g})" if "p_value" in m else "")
        )
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    for key, path in res.paths.items():
        print(f"{key:<18} {path}")
    return 0

"""``tactinsert sweep``: a grid of trainings and their evaluations on Ray Tune (resumable)."""

from __future__ import annotations

import argparse
from pathlib import Path

from tactinsert import paper
from tactinsert.commands import _args, _executor
from tactinsert.commands.evaluate import parse_objects


def _seeds(text: str) -> tuple[int, ...]:
    """``0,1,2`` or ``0-4`` (an argparse type)."""
    t = text.strip()
    if "-" in t and "," not in t:
        lo, _, hi = t.partition("-")
        a, b = _args.seed(lo), _args.seed(hi)
        if b < a:
            raise _args.UsageError(f"--seeds: expected LO-HI with LO <= HI, got {text!r}")
        return tuple(range(a, b + 1))
    return tuple(_args.seed(s) for s in t.split(",") if s.strip())


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert sweep`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "sweep",
        help="train and evaluate a grid of configs x seeds x overrides on Ray Tune",
        description=(
            "Every combination of --configs, --seeds and the values of each --set and "
            "--physics is a Tune trial: a training into OUT/runs/KEY (metrics reported to Tune "
            "as it goes), then its evaluation with the paper's protocol. Tune's experiment "
            "folder is OUT/tune and the final table OUT/results.csv and results.md. Rerunning "
            "the same command resumes: finished trials are kept, the others continue from "
            "their last checkpoint. Needs the ray extra: pip install tactinsert[ray]."
        ),
    )
    p.add_argument(
        "--configs",
        required=True,
        type=lambda t: tuple(s.strip() for s in t.split(",") if s.strip()),
        metavar="NAME,...",
        help="training configs (rl_star, sl, rl_no_curriculum, rl_rgb, rl_ft, NAME_quick)",
    )
    p.add_argument("--seeds", type=_seeds, default=(0,), help="0,1,2 or 0-2 (default 0)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=V1,V2",
        help="a config field and its values, one trial each (network.lstm_hidden=256,512; "
        "a list field's values in brackets: network.mlp_hidden=[64,64],[128,128]); repeatable, "
        "the grid is every combination",
    )
    p.add_argument(
        "--physics",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a GraspPhysics field and its values (k_shear=2000,2500); repeatable",
    )
    p.add_argument("--out", type=Path, default=Path("runs/sweep"), help="runs/sweep")
    p.add_argument("--budget", type=_args.integer(1), default=None, help="RL attempts per trial")
    p.add_argument(
        "--trials",
        type=_args.integer(1),
        default=paper.EVAL_TRIALS_PER_OBJECT,
        help="evaluation trials per object (250)",
    )
    p.add_argument(
        "--objects",
        type=parse_objects,
        default=paper.TABLE_OBJECTS,
        help="evaluation objects: all|training|novel|NAME,... (all)",
    )
    p.add_argument("--eval-seed", type=_args.seed, default=0, help="seed of the evaluation (0)")
    p.add_argument(
        "--cpus-per-trial",
        type=_args.real(0.0, lo_open=True),
        default=1.0,
        help="CPUs per trial (1)",
    )
    p.add_argument(
        "--gpus-per-trial",
        type=_args.real(0.0),
        default=0.0,
        help="GPUs per trial (0; > 0 trains the networks on the trial's GPU)",
    )
    p.add_argument(
        "--asha",
        action="store_true",
        help="stop bad trials early (Tune's ASHA on the rolling success; off by default)",
    )
    p.add_argument("--fake-env", action="store_true", help="the synthetic stand-in env")
    _executor.add_executor_flags(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run or resume the sweep and print its result table; return 0, or 1 if a trial failed."""
    from tactinsert import atomic_io
    from tactinsert.execution.sweep import (
        RESULTS_MD,
        SWEEP_FILE,
        SweepSpec,
        parse_axes,
        run_sweep,
    )

    atomic_io.check_fresh_folder(
        args.out, (SWEEP_FILE,), "use another --out (a sweep resumes only its own folder)"
    )
    args.ray = args.ray if args.ray is not None else _executor.LOCAL  # a sweep is always on Ray
    _executor.check_flags(args)
    spec = SweepSpec(
        out=args.out,
        configs=args.configs,
        seeds=args.seeds,
        sets=parse_axes(args.set, "--set"),
        physics=parse_axes(args.physics, "--physics"),
        fake_env=args.fake_env,
        budget=args.budget,
        trials=args.trials,
        objects=args.objects,
        eval_seed=args.eval_seed,
        cpus=args.cpus_per_trial,
        gpus=args.gpus_per_trial,
        asha=args.asha,
    )
    local = args.ray == _executor.LOCAL
    rows = run_sweep(spec, address=None if local else args.ray, dashboard=args.dashboard)
    print((spec.out / RESULTS_MD).read_text())
    print(f"experiment: {spec.out / 'tune'}; runs: {spec.out / 'runs'}")
    return 1 if any(r["status"] != "done" for r in rows) else 0

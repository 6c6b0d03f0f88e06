"""``tactinsert train``: train RL*, SL or a baseline into a run folder (resumable)."""

from __future__ import annotations

import argparse
import errno
from pathlib import Path

from tactinsert.commands import _args


def add_parser(sub: argparse._SubParsersAction) -> None:
    # The config names are checked by get_config (ValueError listing them), so that building the
    # parser does not import torch.
    p = sub.add_parser(
        "train",
        help="train a policy (rl_star, sl, rl_no_curriculum, rl_rgb, rl_ft, or NAME_quick)",
        description="Train a policy into a run folder: config.json, metrics.csv, checkpoint.pt, "
        "policy.pt, TensorBoard logs in tb/. Ctrl-C once stops after the current episode with a "
        "checkpoint; --resume continues exactly.",
    )
    p.add_argument(
        "--config",
        required=True,
        metavar="NAME",
        help="rl_star, sl, rl_no_curriculum, rl_rgb, rl_ft, or NAME_quick (smaller, demo-sized)",
    )
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/CONFIG)")
    p.add_argument("--seed", type=_args.seed, default=None, help="seed (default: the config's, 0)")
    p.add_argument(
        "--budget",
        type=_args.integer(1),
        default=None,
        help="total RL attempts (default: config's)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument(
        "--fake-env",
        action="store_true",
        help="use the synthetic stand-in env (for trying the trainer without the simulator)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from tactinsert import atomic_io
    from tactinsert.training import get_config, train

    out = args.out or Path("runs") / args.config
    cfg = get_config(args.config)
    if args.resume:
        atomic_io.check_writable(out, folder=True)
    else:
        resume = f"tactinsert train --config {args.config} --out {out} --resume"
        if (out / "checkpoint.pt").is_file():
            raise atomic_io.WriteError(
                errno.EEXIST,
                f"it holds a run with a checkpoint; continue it with: {resume}, or use another "
                "--out",
                str(out),
            )
        # A run folder without a checkpoint (stopped before its first one) starts again.
        atomic_io.check_fresh_folder(out, ("config.json",), "use another --out")
    if args.fake_env:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, backend="fake"))
    run_dir = train(
        cfg,
        out,
        seed=args.seed,
        budget=args.budget,
        resume=args.resume,
        progress=not args.no_progress,
    )
    print(f"run folder: {run_dir}")
    from tactinsert.training import run_finished

    if not run_finished(Path(run_dir)):  # stopped by Ctrl-C or SIGTERM, checkpoint saved
        print(
            f"stopped before the end of the budget; continue with: tactinsert train "
            f"--config {args.config} --out {run_dir} --resume"
        )
        return 130
    return 0

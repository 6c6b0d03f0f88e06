"""``tactinsert train``: train RL*, SL or a baseline into a run folder (resumable)."""

from __future__ import annotations

import argparse
import errno
from pathlib import Path
from typing import Any

from tactinsert.commands import _args, _overrides


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert train`` on the subcommands ``sub``."""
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
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="replace a field of the config (TrainConfig, dotted: augment_symmetry=false, "
        "network.lstm_hidden=256, env.obs_mode=rgb); repeatable; the run is named CONFIG_variant "
        "unless name= is set",
    )
    _overrides.add_physics_flag(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def check_sim_env(env: Any) -> None:
    """The simulated env that a training config's ``env`` (``training.config.EnvConfig``) asks
    for is one the env accepts, else UsageError naming ``--set`` (found before any work)."""
    from tactinsert.envs.config import EnvConfig

    try:
        EnvConfig(
            objects=tuple(env.objects),
            obs_mode=env.obs_mode,
            xy_range=env.xy_range,
            theta_range=env.theta_range,
            **env.kwargs,
        )
    except (TypeError, ValueError) as exc:
        raise _args.UsageError(f"--set env: {' '.join(str(exc).split())}") from None


def run(args: argparse.Namespace) -> int:
    """Train the config ``args.config`` (with its overrides) into the run folder, or resume it;
    return 0 at the end of the budget, 130 when stopped before it with a checkpoint saved."""
    import dataclasses

    from tactinsert import atomic_io
    from tactinsert.training import get_config, train

    out = args.out or Path("runs") / args.config
    cfg = get_config(args.config)
    ph = _overrides.physics(args.physics)
    if args.set:
        named = any(item.partition("=")[0].strip() == "name" for item in args.set)
        cfg = _overrides.apply_sets(cfg, args.set)
        if not named:
            cfg = dataclasses.replace(cfg, name=f"{args.config}_variant")
    if args.fake_env:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, backend="fake"))
    if ph is not None:
        if cfg.env.backend == "fake":
            raise _args.UsageError("--physics: the fake env has no physics; drop --fake-env")
        kwargs = {**cfg.env.kwargs, "physics": ph}
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, kwargs=kwargs))
    if args.set and cfg.env.backend == "sim":
        check_sim_env(cfg.env)
    if args.resume:
        for flag, given in (("--set", args.set), ("--physics", args.physics)):
            if given:
                raise _args.UsageError(
                    f"{flag}: a resumed run keeps the config of its checkpoint; drop {flag}"
                )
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

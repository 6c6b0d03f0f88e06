"""``tactinsert bench``: benchmarks of the learning side (``td3-pendulum``, ``train-speed``).

The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: td3-pendulum, train-speed")
    p.add_argument("name", choices=("td3-pendulum", "train-speed"))
    p.add_argument("--steps", type=int, default=20_000, help="td3-pendulum: env steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1: small nets, shared machine)",
    )
    p.add_argument("--config", default="rl_star", help="train-speed: named config")
    p.add_argument("--attempts", type=int, default=200, help="train-speed: RL attempts to time")
    p.add_argument("--fake-env", action="store_true", help="train-speed: the synthetic env")
    p.add_argument(
        "--with-bootstrap",
        action="store_true",
        help="train-speed: include the bootstrap (off: time the RL loop alone)",
    )
    p.add_argument("--out", type=Path, default=None, help="train-speed: run folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    threads = (
        args.threads if args.threads is not None else (1 if args.name == "td3-pendulum" else 0)
    )
    if threads > 0:
        torch.set_num_threads(threads)
    if args.name == "td3-pendulum":
        return _pendulum(args)
    return _train_speed(args)


def _pendulum(args: argparse.Namespace) -> int:
    from tactinsert.agents.gym_td3 import GymTD3Config, train_gym

    cfg = GymTD3Config(steps=args.steps, seed=args.seed)
    res = train_gym(cfg)
    for step, ret in res["evaluations"]:
        print(f"step {step:>6}: mean return {ret:9.1f} over {cfg.eval_episodes} episodes")
    print(
        json.dumps(
            {
                "bench": "td3-pendulum",
                "mean_return": round(res["mean_return"], 2),
                "steps": res["steps"],
                "seconds": round(res["seconds"], 2),
                "target": -250.0,
                "passed": res["mean_return"] >= -250.0,
                "best_eval": round(max(r for _, r in res["evaluations"]), 2)
                if res["evaluations"]
                else None,
            }
        )
    )
    return 0


def _train_speed(args: argparse.Namespace) -> int:
    """Wall time per 1000 RL attempts (env vs updates) of a config, measured on a short run."""
    import dataclasses
    import tempfile
    import time

    from tactinsert.training import get_config, train
    from tactinsert.training.trainer import load_checkpoint

    cfg = get_config(args.config)
    env = dataclasses.replace(cfg.env, backend="fake") if args.fake_env else cfg.env
    cfg = dataclasses.replace(
        cfg,
        env=env,
        # Time the steady state: actor unfrozen, updates from the first attempts on.
        exploration=dataclasses.replace(cfg.exploration, frozen_episodes=0, learning_starts=1),
        bootstrap=dataclasses.replace(cfg.bootstrap, enabled=args.with_bootstrap),
        run=dataclasses.replace(
            cfg.run,
            tensorboard=False,
            checkpoint_every=10**9,
            torch_threads=cfg.run.torch_threads if args.threads is None else args.threads,
        ),
    )
    out = args.out or Path(tempfile.mkdtemp(prefix="tactinsert-speed-"))
    t0 = time.perf_counter()
    train(cfg, out, seed=args.seed, budget=args.attempts, progress=False)
    wall = time.perf_counter() - t0
    ck = load_checkpoint(out / "checkpoint.pt")
    sec, n = ck["counters"]["seconds"], ck["counters"]["attempts_total"]
    per_k = {k: sec[k] / n * 1000 for k in ("env", "update")}
    other = wall - sum(sec.values())
    est_3000 = (per_k["env"] + per_k["update"]) * 3  # the RL loop of a 3000-attempt run
    print(
        f"{cfg.name}: {n} attempts, env {per_k['env']:.1f} s/1000, updates "
        f"{per_k['update']:.1f} s/1000, bootstrap {sec['bootstrap']:.1f} s, other {other:.1f} s"
    )
    print(
        json.dumps(
            {
                "bench": "train-speed",
                "config": cfg.name,
                "backend": env.backend,
                "torch_threads": cfg.run.torch_threads,
                "attempts": n,
                "seconds_per_1000_attempts": round(per_k["env"] + per_k["update"], 2),
                "env_seconds_per_1000": round(per_k["env"], 2),
                "update_seconds_per_1000": round(per_k["update"], 2),
                "bootstrap_seconds": round(sec["bootstrap"], 2),
                "other_seconds": round(other, 2),
                "estimated_minutes_3000_attempts_rl_loop": round(est_3000 / 60, 1),
                "rl_loop_fits_30_min": est_3000 < 1800,
            }
        )
    )
    return 0

"""``tactinsert bench``: benchmarks of the learning side (``td3-pendulum``, ``train-speed``,
``update-speed``).

The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tactinsert.commands import _args


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert bench`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "bench",
        help="benchmarks: td3-pendulum, train-speed, update-speed",
        description=(
            "Benchmarks of the learning side. td3-pendulum trains TD3 on Pendulum and checks "
            "its mean return against -250; train-speed times a short training run of a named "
            "config (seconds per 1000 RL attempts, split into env and updates); update-speed "
            "times one TD3 update of the tactile actor, the plain formulation beside the one "
            "training uses (target actor on the non-terminal rows only, channels_last "
            "convolutions). The last printed line is one JSON object."
        ),
    )
    p.add_argument(
        "name", choices=("td3-pendulum", "train-speed", "update-speed"), help="benchmark to run"
    )
    p.add_argument("--steps", type=_args.integer(1), default=20_000, help="td3-pendulum: env steps")
    p.add_argument("--seed", type=_args.seed, default=0, help="seed (default 0)")
    p.add_argument(
        "--threads",
        type=_args.integer(
            0, _args.cpu_count(), "0: torch's own choice; more than the cores only queue for them"
        ),
        default=1,
        help="torch threads (default 1: small nets, shared machine; 0: torch's default)",
    )
    p.add_argument("--config", default="rl_star", help="train-speed: named config")
    p.add_argument(
        "--attempts",
        type=_args.integer(1),
        default=200,
        help="train-speed: RL attempts to time",
    )
    p.add_argument("--fake-env", action="store_true", help="train-speed: the synthetic env")
    p.add_argument(
        "--with-bootstrap",
        action="store_true",
        help="train-speed: include the bootstrap (off: time the RL loop alone)",
    )
    p.add_argument("--out", type=Path, default=None, help="train-speed: run folder")
    p.add_argument(
        "--updates",
        type=_args.integer(1),
        default=10,
        help="update-speed: rounds of 2 updates per variant",
    )
    p.add_argument(
        "--done-fraction",
        type=_args.real(0.0, 1.0, why="a share of the transitions"),
        default=0.42,
        help="update-speed: share of terminal transitions in the replay (RL* run: 0.42)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark ``args.name`` and print its results; return 0."""
    if args.out is not None and args.name != "train-speed":
        raise _args.UsageError(f"--out: only train-speed writes a run folder, not {args.name}")
    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if args.name == "td3-pendulum":
        return _pendulum(args)
    if args.name == "update-speed":
        return _update_speed(args)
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
    import os
    import tempfile
    import time

    from tactinsert.training import get_config, train
    from tactinsert.training.checkpoints import load_checkpoint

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
            torch_threads=args.threads,
        ),
    )
    from tactinsert import atomic_io

    if args.out is not None:
        atomic_io.check_fresh_folder(args.out, (), "use another --out")
    out = args.out or Path(tempfile.mkdtemp(prefix="tactinsert-speed-"))
    t0, c0 = time.perf_counter(), time.process_time()
    train(cfg, out, seed=args.seed, budget=args.attempts, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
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
                "wall_seconds": round(wall, 1),
                "cpu_seconds": round(cpu, 1),  # this process (its native threads included)
                "updates": int(ck["agent"]["updates"]),
                "cpu_seconds_per_update": round(
                    ck["counters"]["cpu_seconds"]["update"] / max(1, ck["agent"]["updates"]), 3
                ),
                "wall_seconds_per_update": round(sec["update"] / max(1, ck["agent"]["updates"]), 3),
                "env_cpu_seconds_per_1000": round(
                    ck["counters"]["cpu_seconds"]["env"] / n * 1000, 2
                ),
                "loadavg_1min": round(os.getloadavg()[0], 2),
                "rl_loop_fits_30_min": est_3000 < 1800,
            }
        )
    )
    return 0


def _update_speed(args: argparse.Namespace) -> int:
    """One TD3 update of the paper's tactile actor (batch 64, flow replay in float16): the plain
    formulation (target actor on every row, NCHW convolutions) beside ours (target actor on the
    non-terminal rows only, channels_last convolutions), alternating in one process."""
    import os
    import time

    import numpy as np
    import torch

    from tactinsert.agents.networks import ActorSpec, FrameCNN, TwinCritic, build_actor
    from tactinsert.agents.replay import ReplayBuffer
    from tactinsert.agents.td3 import TD3, TD3Config

    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    spec = ActorSpec()
    agent = TD3(build_actor(spec), TwinCritic(3, 3), TD3Config())
    replay = ReplayBuffer(1000, spec.obs_shape, 3, 3, "flow")
    while len(replay) < 900:
        replay.start_episode(rng.normal(size=spec.obs_shape).astype(np.float32), rng.normal(size=3))
        while True:
            done = bool(rng.uniform() < args.done_fraction)
            obs = rng.normal(size=spec.obs_shape).astype(np.float32)
            replay.add(rng.uniform(-1, 1, 3), 1.0, obs, rng.normal(size=3), done)
            if done or len(replay) >= 900:
                break
    variants = {
        "plain": (False, lambda b: agent.update(b, skip_unused=False)),
        "ours": (True, agent.update),
    }
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}
    for rep in range(args.updates + 1):
        for name, (cl, fn) in variants.items():
            FrameCNN.channels_last = cl
            # policy_delay updates per turn: each variant gets its share of actor steps.
            batches = [replay.sample(64, rng) for _ in range(agent.cfg.policy_delay)]
            t, c = time.perf_counter(), time.process_time()
            for batch in batches:
                fn(batch)
            if rep > 0:  # the first round warms up oneDNN's kernels
                n = len(batches)
                times[name].append(((time.perf_counter() - t) / n, (time.process_time() - c) / n))
    FrameCNN.channels_last = True
    res = {k: np.asarray(v).mean(0) for k, v in times.items()}
    for k, (w, c) in res.items():
        print(f"{k:>6}: {w * 1e3:7.1f} ms wall, {c * 1e3:7.1f} ms CPU per update")
    print(
        json.dumps(
            {
                "bench": "update-speed",
                "torch_threads": torch.get_num_threads(),
                "updates_per_variant": args.updates,
                "done_fraction": args.done_fraction,
                "plain_ms_wall": round(float(res["plain"][0]) * 1e3, 1),
                "plain_ms_cpu": round(float(res["plain"][1]) * 1e3, 1),
                "ours_ms_wall": round(float(res["ours"][0]) * 1e3, 1),
                "ours_ms_cpu": round(float(res["ours"][1]) * 1e3, 1),
                "speedup_cpu": round(float(res["plain"][1] / res["ours"][1]), 2),
                "loadavg_1min": round(os.getloadavg()[0], 2),
            }
        )
    )
    return 0

"""Benchmark of ``InsertionEnv.step`` end to end (physics, 60 rendered frames, tracking, obs).

Baseline beside ours: the paper's real robot, about 3000 attempts in 8 hours (0.104 attempts/s).
Runs on ONE core: the native thread pool is limited to 1 thread before tactinsert is imported.
Prints a table and, as its last line, one JSON object with ``attempts_per_s``, ``physics_ms``,
``render_ms``, ``track_ms``, ``episode_start_ms`` (a reset's new grasp: reference frames and
trackers, averaged over all attempts), ``obs_ms`` (the rest: observation, reward, glue),
``cpu_s_per_attempt``, ``seeded_reset_cpu_ms`` (a reset with a seed, as every training episode
and evaluation trial makes: the sensor's noise rebuilt, one attempt at zero error),
``load_avg_1min`` and ``replay_mb_per_3000`` (per observation mode: the
observations of 3000 transitions, obs and next obs both stored, plus action, reward, error).

    .venv/bin/python benches/bench_env.py [--attempts 60] [--mode flow] [--kept-frames-only]
        [--truth]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

PAPER_ROBOT_ATTEMPTS_PER_S = 3000 / (8 * 3600)


def replay_mb_per_3000() -> dict[str, float]:
    from tactinsert.envs.config import observation_space

    out = {}
    for mode in ("flow", "rgb", "ft"):
        sp = observation_space(mode)
        obs = int(np.prod(sp.shape)) * np.dtype(sp.dtype).itemsize
        extra = 3 * 4 + 4 + 2 * 3 * 8 + 2  # action f32, reward f32, error before/after f64, flags
        out[mode] = round(3000 * (2 * obs + extra) / 2**20, 2)
    return out


def run(
    mode: str, attempts: int, env_name: str, seed: int, kept_only: bool = False, truth: bool = False
) -> dict[str, float]:
    from tactinsert.envs.insertion import InsertionEnv

    env = InsertionEnv(
        env=env_name,
        obs_mode=mode,
        render_all_frames=not kept_only,
        decide_by="truth" if truth else "detector",
        inserted_start="report",  # a reset's attempt is timed whether it inserts or not
    )
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)  # compiles the first model, builds the trackers
    for o in env.config.objects:  # warm the model cache: compile time is not step time
        done = env.reset(seed=seed, options={"object": o})[1]["done_at_reset"]
    phys, rend, trk, start, total = [], [], [], [], []
    c_start = time.process_time()
    n = 0  # attempts made (a reset makes one; a step beyond the bounds makes none)
    t_start = time.perf_counter()
    while n < attempts:
        before = env.last_attempt
        t0 = time.perf_counter()
        if done:
            done = env.reset()[1]["done_at_reset"]
        else:
            _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            done = term or trunc
        dt = time.perf_counter() - t0
        if env.last_attempt is not before:
            n += 1
            phys.append(env.last_timings["physics_s"])
            rend.append(env.last_timings["render_s"])
            trk.append(env.last_timings["track_s"])
            start.append(env.last_timings.get("episode_start_s", 0.0))
            total.append(dt)
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - c_start
    # A seeded reset, as the trainer and the evaluation make one per episode (the sensor is
    # reseeded: its noise rebuilt) with one attempt at zero error; CPU time, 10 resets.
    c0 = time.process_time()
    for k in range(10):
        env.reset(seed=seed + 1 + k, options={"error": (0.0, 0.0, 0.0)})
    seeded_reset = (time.process_time() - c0) / 10
    ms = lambda v: 1000.0 * float(np.mean(v)) if v else 0.0  # noqa: E731
    return {
        "attempts_per_s": n / wall,
        "physics_ms": ms(phys),
        "render_ms": ms(rend),
        "track_ms": ms(trk),
        # a reset's new grasp (reference frames rendered, trackers built), per attempt
        "episode_start_ms": ms(start),
        # the rest of a step: observation, reward, python glue
        "obs_ms": ms(total) - ms(phys) - ms(rend) - ms(trk) - ms(start),
        "cpu_s_per_attempt": cpu / max(n, 1),
        "seeded_reset_cpu_ms": 1000.0 * seeded_reset,
        "wall_s": wall,
        "load_avg_1min": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=60)
    ap.add_argument("--mode", default="flow", choices=("flow", "rgb", "ft"))
    ap.add_argument("--env", default="hole")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kept-frames-only", action="store_true", help="render 12 of the 30 frames")
    ap.add_argument("--truth", action="store_true", help="decide by the truth (ft: no rendering)")
    args = ap.parse_args()
    res = run(args.mode, args.attempts, args.env, args.seed, args.kept_frames_only, args.truth)
    res["replay_mb_per_3000"] = replay_mb_per_3000()
    res["mode"] = args.mode
    res["env"] = args.env
    res["attempts"] = args.attempts
    res["rendered_frames_per_attempt"] = (
        0 if (args.truth and args.mode == "ft") else (24 if args.kept_frames_only else 60)
    )
    res["paper_robot_attempts_per_s"] = PAPER_ROBOT_ATTEMPTS_PER_S
    res["ratio_vs_paper_robot"] = res["attempts_per_s"] / PAPER_ROBOT_ATTEMPTS_PER_S
    print(f"env {args.env}, obs {args.mode}, {args.attempts} attempts, 1 native thread")
    print(
        f"  attempts/s      {res['attempts_per_s']:8.2f}   (paper's robot {PAPER_ROBOT_ATTEMPTS_PER_S:.3f}/s, "
        f"ratio {res['ratio_vs_paper_robot']:.0f}x)"
    )
    for k in (
        "physics_ms",
        "render_ms",
        "track_ms",
        "episode_start_ms",
        "obs_ms",
        "seeded_reset_cpu_ms",
    ):
        print(f"  {k:<15} {res[k]:8.2f}")
    print(f"  replay MB / 3000 transitions: {res['replay_mb_per_3000']}")
    print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))


if __name__ == "__main__":
    main()

"""How a trained critic's Q values compare with the returns the run actually got (issue 7).

The asymmetric critic of the paper sees the true error and the action. With a curriculum, the
replay holds the walls' transitions beside the hole's, and the same error and action have other
outcomes there (a line wall stops the object one way only). This reads a finished RL run's
checkpoint (its critic and replay) and its metrics.csv, and prints, per environment, the
critic's mean Q(s, a) over the stored transitions beside the Monte-Carlo discounted return that
followed each of them in its episode; then, for the hole's transitions of the last episodes, the
same split by the x, y error the attempt left (``|(x', y')|``), where a critic that tells a
precise step from an imprecise one shows a Q that falls with the error as fast as the returns.

The Monte-Carlo return is of the behaviour policy at the time (exploration noise, the actor of
then) and stops at the 15-attempt truncation without bootstrapping, so it sits below Q on the
whole; compare the fall across the error bins, and runs with each other, rather than the levels.

Run: ``.venv/bin/python benches/critic_bias.py runs/reproduce_s10/runs/rl_star [RUN ...]``
(seconds; no simulation). The last printed line is one JSON object, keyed by run.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tactinsert.agents.networks import TwinCritic
from tactinsert.env import ACTION_SCALE
from tactinsert.training.trainer import load_checkpoint

BINS_MM: tuple[tuple[float, float], ...] = ((0, 1.5), (1.5, 3), (3, 5), (5, 9))


def critic_bias(run: Path, last_episodes: int = 150) -> dict[str, Any]:
    ck = load_checkpoint(run / "checkpoint.pt")
    gamma = float(ck["config"]["td3"]["gamma"])
    hidden = tuple(ck["config"]["network"]["critic_hidden"])
    rep = ck["replay"]
    n = int(rep["size"])
    states = rep["state"].numpy()
    s = states[rep["obs_idx"].numpy()[:n]]
    s2 = states[rep["next_idx"].numpy()[:n]]
    reward = rep["reward"][:n].numpy().astype(np.float64)
    action = torch.as_tensor(rep["action"][:n].numpy(), dtype=torch.float32)
    critic = TwinCritic(s.shape[1], action.shape[1], hidden)
    critic.load_state_dict(ck["agent"]["critic"])
    with torch.no_grad():
        q1, q2 = critic(torch.as_tensor(s), action)
        q = torch.min(q1, q2).numpy()

    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    # The replay holds the bootstrap's random episodes first, then every RL episode's steps (an
    # episode of k attempts stores k - 1 transitions: the first attempt is the reset's).
    steps = [max(int(r["attempts"]) - 1, 0) for r in rows]
    first = n - sum(steps)
    if first < 0:
        raise ValueError(f"{run}: the replay holds {n} transitions, metrics.csv {sum(steps)}")
    env, episode, index, mc = [], [], [], []
    i = first
    for k, (row, m) in enumerate(zip(rows, steps, strict=True)):
        g, rtg = 0.0, np.zeros(m)
        for j in reversed(range(m)):
            g = reward[i + j] + gamma * g
            rtg[j] = g
        env += [row["env"]] * m
        episode += [k] * m
        index += list(range(i, i + m))
        mc += list(rtg)
        i += m
    env_a, ep_a = np.array(env), np.array(episode)
    idx, mc_a = np.array(index, dtype=np.int64), np.array(mc)
    left_mm = np.hypot(*(s2[idx, :2] * ACTION_SCALE[:2] * 1e3).T)

    out: dict[str, Any] = {"bootstrap_transitions": first, "by_env": {}, "hole_by_error": {}}
    for e in dict.fromkeys(env):
        k = env_a == e
        out["by_env"][e] = {
            "n": int(k.sum()),
            "q": float(q[idx[k]].mean()),
            "mc": float(mc_a[k].mean()),
        }
    late = (env_a == "hole") & (ep_a > ep_a.max() - last_episodes)
    for lo, hi in BINS_MM:
        k = late & (left_mm >= lo) & (left_mm < hi)
        if k.any():
            out["hole_by_error"][f"{lo:g}-{hi:g} mm"] = {
                "n": int(k.sum()),
                "q": float(q[idx[k]].mean()),
                "mc": float(mc_a[k].mean()),
            }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="finished RL run folders")
    p.add_argument("--last-episodes", type=int, default=150, help="hole episodes split by error")
    args = p.parse_args()
    res = {}
    for run in args.runs:
        r = critic_bias(run, args.last_episodes)
        res[str(run)] = r
        print(f"{run} (bootstrap transitions {r['bootstrap_transitions']})")
        for e, v in r["by_env"].items():
            print(f"  {e:12s} n={v['n']:5d}  Q {v['q']:6.2f}  MC {v['mc']:6.2f}")
        print(f"  hole, last {args.last_episodes} episodes, by the x, y error left:")
        for b, v in r["hole_by_error"].items():
            print(
                f"    {b:10s} n={v['n']:4d}  Q {v['q']:6.2f}  MC {v['mc']:6.2f}  Q-MC {v['q'] - v['mc']:+.2f}"
            )
    print(json.dumps(res))


if __name__ == "__main__":
    main()

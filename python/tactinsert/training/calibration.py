"""Post-training calibration: per-output gains, a yaw sweep and an x, y bound for a trained actor.

``calibrate`` runs the deterministic actor on the last stage's episodes
(``Trainer.calibration_attempts``), proposes gains (``tactinsert.agents.calibration``), and keeps
each change only if the same episodes return more with it.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from tactinsert.agents.calibration import critic_gains, mean_q
from tactinsert.agents.search import YAW, XYBound, YawSweep, bound_radius
from tactinsert.agents.sl import error_to_action, fitted_gains, scale_output_rows
from tactinsert.training.setup import SEED_CALIB, episode_seed

if TYPE_CHECKING:  # annotations only: the trainer imports this module
    from tactinsert.training.trainer import Trainer


@dataclass
class Rollouts:
    """Episodes of a deterministic actor: the critic's state and the action at every attempt
    where it acted, the env attempts made (resets' included), each episode's return and end."""

    states: np.ndarray  # (N, 3)
    actions: np.ndarray  # (N, 3)
    attempts: int
    returns: np.ndarray  # (episodes,)
    successes: np.ndarray  # (episodes,) bool


def rollouts(
    trainer: Trainer,
    episodes: int,
    first: int = 0,
    gains: np.ndarray | None = None,
    yaw_sweep: float = 0.0,
    xy_bound: float = 0.0,
) -> Rollouts:
    """Episodes ``first``, ... of the deterministic actor (scaled by ``gains`` if given, with
    a yaw sweep of ``yaw_sweep`` rad steps and a bound of ``xy_bound`` m on the hand's travel:
    ``agents.search``) in the last stage: objects in
    turn, env seeds of their own (the same episodes for any gains), no draw from the
    trainer's RNG, so a later resume stays exact."""
    stage = trainer.cfg.curriculum.stages[-1]
    actor = trainer.agent.actor
    if gains is not None:
        actor = copy.deepcopy(actor)
        scale_output_rows(actor, np.asarray(gains))
    sweep = YawSweep(yaw_sweep, float(trainer.scale[YAW]))
    bound = XYBound(xy_bound, trainer.scale)
    states, actions, returns, successes = [], [], [], []
    attempts = 0
    for i in range(first, first + episodes):
        obj = stage.objects[i % len(stage.objects)]
        seed = episode_seed(trainer.cfg.seed, SEED_CALIB, i)
        obs, info = trainer.env.reset(seed=seed, options={"env": stage.env, "object": obj})
        sweep.reset()
        bound.reset()
        over = bool(
            info.get("done_at_reset", False)
            or info.get("success", False)
            or info.get("unstable", False)
        )
        ret = 0.0
        while not over:
            with torch.no_grad():
                x = torch.as_tensor(np.asarray(obs), device=trainer.device).unsqueeze(0)
                a = bound.apply(sweep.apply(actor(x).squeeze(0).cpu().numpy()))
            states.append(trainer.state_of(info))
            actions.append(a)
            obs, r, term, trunc, info = trainer.env.step(a)
            ret += float(r)
            over = bool(term or trunc or info.get("unstable", False))
        attempts += int(info.get("attempts", 1))
        returns.append(ret)
        successes.append(bool(info.get("success", False)))
    dim = len(trainer.scale)
    return Rollouts(
        states=np.asarray(states, np.float32).reshape(-1, trainer.state_dim),
        actions=np.asarray(actions, np.float32).reshape(-1, dim),
        attempts=attempts,
        returns=np.asarray(returns),
        successes=np.asarray(successes),
    )


def calibrate(trainer: Trainer) -> None:
    """Per-output gains of the actor on ``calibration_attempts``, by both rules of
    ``CalibrationConfig``; the gains of its ``method`` are proposed, the same episodes run
    again with them, and they are adopted only if their mean return is higher (a gain that
    fits one step can still stop a policy whose steps help over several: the demo's quick
    RL* got gains of 0 for x, y and theta). If not, and ``single_outputs``, each proposed
    gain alone is tried on the same episodes; the best of those that return more is
    adopted. Last, each step of ``yaw_sweep_deg`` is tried on the same episodes with the
    gains kept (``agents.search``), and the one that returns most is kept if it returns
    more than none; then, with ``xy_bound``, the same with the hand's travel bounded by the
    box where the training's errors put the target (``agents.search.bound_radius``) on top
    of what was kept."""
    c = trainer.cfg.calibration
    stage = trainer.cfg.curriculum.stages[-1]
    t0 = time.perf_counter()
    trained = trainer.calibration_attempts(c.episodes)
    states, actions = trained.states, trained.actions
    search = critic_gains(trainer.agent.critic, states, actions, c.grid, c.sweeps)
    regression = [1.0] * len(trainer.scale)  # no attempt (every episode inserted at once)
    if len(states):  # states are error / ACTION_SCALE (then the environment's one-hot)
        errors = states[:, : len(trainer.scale)] * trainer.scale
        regression = fitted_gains(
            actions, np.stack([error_to_action(e, trainer.scale) for e in errors])
        ).tolist()
    proposed = regression if c.method == "regression" else search.gains
    ones = [1.0] * len(trainer.scale)
    check = trained
    candidates = []  # (gains, the same episodes run with them), in the order tried
    if proposed != ones:
        check = trainer.calibration_attempts(c.episodes, gains=np.asarray(proposed))
        candidates.append((proposed, check))
    base = float(trained.returns.mean())
    if c.single_outputs and not check.returns.mean() > base:
        for i, g in enumerate(proposed):
            single = ones[:i] + [g] + ones[i + 1 :]
            if g != 1.0 and single != proposed:
                candidates.append(
                    (single, trainer.calibration_attempts(c.episodes, gains=np.asarray(single)))
                )
    better = [(g, r) for g, r in candidates if r.returns.mean() > base]
    gains, kept = max(better, key=lambda gr: gr[1].returns.mean()) if better else (ones, trained)
    adopted = bool(better)
    # Then a yaw sweep on top of the gains kept (agents.search): each step on the same
    # episodes, the one that returns most kept if it returns more than none.
    sweep_runs = [
        (
            deg,
            trainer.calibration_attempts(
                c.episodes,
                gains=np.asarray(gains) if adopted else None,
                yaw_sweep=math.radians(deg),
            ),
        )
        for deg in c.yaw_sweep_deg
    ]
    kept_return = float(kept.returns.mean())
    helps = [(d, r) for d, r in sweep_runs if r.returns.mean() > kept_return]
    sweep_deg = max(helps, key=lambda dr: dr[1].returns.mean())[0] if helps else 0.0
    before_bound = max([kept_return] + [float(r.returns.mean()) for _, r in helps])
    # Then the hand's travel bounded by where the training's errors put the target
    # (agents.search.XYBound), on top of the gains and sweep kept; kept if it returns more.
    radius = bound_radius(trainer.cfg.env.xy_range, trainer.cfg.env.theta_range)
    bound_run = None
    if c.xy_bound:
        bound_run = trainer.calibration_attempts(
            c.episodes,
            gains=np.asarray(gains) if adopted else None,
            yaw_sweep=math.radians(sweep_deg),
            xy_bound=radius,
        )
    bound_return = None if bound_run is None else float(bound_run.returns.mean())
    bound_m = radius if bound_return is not None and bound_return > before_bound else 0.0
    trainer.calibration = {
        "env": stage.env,
        "objects": list(stage.objects),
        "episodes": c.episodes,
        "env_attempts": trained.attempts
        + sum(r.attempts for _, r in candidates)
        + sum(r.attempts for _, r in sweep_runs)
        + (0 if bound_run is None else bound_run.attempts),
        "method": c.method,
        "gains": gains,
        "yaw_sweep_rad": math.radians(sweep_deg),  # 0: none (agents.search)
        "yaw_sweep_candidates": [  # each step with the gains kept, on the same episodes
            {"deg": d, "return": float(r.returns.mean()), "success": float(r.successes.mean())}
            for d, r in sweep_runs
        ],
        "return_kept": kept_return,  # the same episodes with the gains kept, no sweep
        "xy_bound_m": bound_m,  # 0: none (agents.search.XYBound)
        "xy_bound_return": bound_return,  # None: not tried
        "xy_bound_success": None if bound_run is None else float(bound_run.successes.mean()),
        "return_before_bound": before_bound,  # the gains and sweep kept, no bound
        "proposed_gains": proposed,
        "adopted": adopted,
        "candidates": [  # every set of gains tried on the same episodes
            {
                "gains": g,
                "return": float(r.returns.mean()),
                "success": float(r.successes.mean()),
            }
            for g, r in candidates
        ],
        "critic_gains": search.gains,
        "regression_gains": regression,
        "validation": {  # the same episodes with the actor as trained / the proposed gains
            "return_trained": float(trained.returns.mean()),
            "return_proposed": float(check.returns.mean()),
            "success_trained": float(trained.successes.mean()),
            "success_proposed": float(check.successes.mean()),
        },
        "q_before": search.q_before,  # the critic's mean Q at gains 1 ...
        "q_after": mean_q(trainer.agent.critic, states, actions, gains),  # nan without attempts
        "points": search.points,
        "curves": search.curves,  # ... and along each output's gain (critic_gains)
        "seconds": time.perf_counter() - t0,
    }
    if trainer.progress:
        v = trainer.calibration["validation"]
        g = ", ".join(f"{x:.2f}" for x in proposed)
        kept_gains = ", ".join(f"{x:.2f}" for x in gains)
        tried = ", ".join(f"{d:g} deg {r.returns.mean():.2f}" for d, r in sweep_runs)
        print(
            f"calibration ({c.method}): gains ({g}) from {search.points} attempts of "
            f"{c.episodes} episodes; mean return {v['return_trained']:.2f} as trained, "
            f"{v['return_proposed']:.2f} with them; "
            + (f"adopted: ({kept_gains})" if adopted else "not adopted")
            + (
                f"; yaw sweep ({tried}; {kept_return:.2f} without): "
                + (f"{sweep_deg:g} deg steps kept" if sweep_deg else "none kept")
                if sweep_runs
                else ""
            )
            + (
                f"; x, y bound at {1e3 * radius:.2f} mm ({bound_return:.2f}, "
                f"{before_bound:.2f} without): " + ("kept" if bound_m else "not kept")
                if bound_return is not None
                else ""
            ),
            flush=True,
        )

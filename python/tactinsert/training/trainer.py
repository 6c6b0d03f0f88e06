"""The training loop: bootstrap, frozen actor, curriculum, TD3 updates, logs and checkpoints.

One RL episode is one reset of the env followed by attempts until it ends. Everything the loop
depends on is saved at episode boundaries in ``checkpoint.pt`` (written atomically): networks,
optimizers, replay buffer, RNG states (python, numpy, torch), counters, curriculum stage and the
metrics so far. The env is reseeded at every reset from ``(seed, episode)``, so its random state
at a boundary is a function of the counters and ``--resume`` continues exactly: on CPU, N
episodes, stop, resume, M more gives bit-for-bit the parameters and losses of N + M straight.

When RL ends, the actor's outputs are calibrated (``tactinsert.agents.calibration``): episodes
of the deterministic policy in the last stage, then per-output gains measured on them.
``policy.pt`` is the calibrated actor; the checkpoint keeps the actor as trained and the gains
(``calibration.json``), so that a resume with a larger budget trains on and calibrates again.

Ctrl-C once (or SIGTERM to the ``tactinsert`` command): finish the current episode, write the
checkpoint, stop. Twice: stop at once (the last periodic checkpoint is intact, since every write
is atomic, and the checkpoint, ``policy.pt`` and ``calibration.json`` are written together,
signals held back until the last of them is in place).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import math
import random
import signal
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tactinsert import atomic_io
from tactinsert.agents import policy_payload, symmetry
from tactinsert.agents.calibration import critic_gains, mean_q
from tactinsert.agents.networks import ActorSpec, TwinCritic, build_actor, channel_stats
from tactinsert.agents.replay import ReplayBuffer
from tactinsert.agents.search import YAW, XYBound, YawSweep, bound_radius
from tactinsert.agents.sl import (
    error_to_action,
    fit_regression,
    fitted_gains,
    predict,
    scale_output_rows,
)
from tactinsert.agents.td3 import TD3
from tactinsert.scenes import ENVIRONMENTS
from tactinsert.training.config import StageConfig, TrainConfig, get_config
from tactinsert.training.curriculum import Curriculum

CHECKPOINT_VERSION = 1
METRIC_FIELDS = (
    "episode",
    "attempts_total",
    "env",
    "object",
    "reward",
    "success",
    "attempts",
    "stage",
    "stage_name",
    "actor_frozen",
    "critic_loss",
    "actor_loss",
    "seconds_env",
    "seconds_update",
    "acted",
)
# Offsets that keep the per-episode env seeds of the phases apart.
_SEED_RL, _SEED_BOOT, _SEED_HELDOUT, _SEED_SL, _SEED_CALIB = 0, 1 << 20, 2 << 20, 3 << 20, 4 << 20


def make_env(cfg: TrainConfig, env_name: str) -> Any:
    """The env of ``cfg.env`` (simulated or fake), starting in ``env_name``."""
    e = cfg.env
    kwargs = {
        "env": env_name,
        "objects": tuple(e.objects),
        "obs_mode": e.obs_mode,
        "xy_range": e.xy_range,
        "theta_range": e.theta_range,
        "seed": cfg.seed,
        # a start whose first attempt inserts is the trial's success with zero actions (the
        # paper's protocol): reset reports it, and the episode loops skip it
        "inserted_start": "report",
        **e.kwargs,
    }
    if e.backend == "fake":
        from tactinsert.training.fake_env import FakeInsertionEnv

        return FakeInsertionEnv(**kwargs)
    if e.backend == "sim":
        import gymnasium as gym

        import tactinsert.env  # noqa: F401  (registers tactinsert/Insertion-v0)
        from tactinsert.reward import RewardConfig

        # the TimeLimit never cuts an episode before the env's own truncation (tactinsert.env)
        steps = (kwargs.get("reward") or RewardConfig()).max_attempts
        return gym.make(
            "tactinsert/Insertion-v0",
            max_episode_steps=steps,
            disable_env_checker=True,
            **kwargs,
        )
    raise ValueError(f"env.backend: expected 'sim' or 'fake', got {e.backend!r}")


def action_scale_of(env: Any) -> np.ndarray:
    """The env's ACTION_SCALE: action 1.0 in (x m, y m, theta rad)."""
    scale = getattr(env.unwrapped, "ACTION_SCALE", None)
    if scale is None:
        import tactinsert.env as tenv

        scale = tenv.ACTION_SCALE
    return np.asarray(scale, np.float64).reshape(3)


def episode_seed(seed: int, phase: int, index: int) -> int:
    """A distinct, reproducible env seed for episode ``index`` of a phase."""
    return int(np.random.SeedSequence([seed, phase + index]).generate_state(1)[0])


def actor_spec_for(cfg: TrainConfig, obs_shape: tuple[int, ...]) -> ActorSpec:
    n = cfg.network
    return ActorSpec(
        kind=n.actor,
        obs_shape=tuple(obs_shape),
        conv_channels=tuple(n.conv_channels),
        conv_kernels=tuple(n.conv_kernels),
        conv_strides=tuple(n.conv_strides),
        features=n.features,
        lstm_hidden=n.lstm_hidden,
        lstm_layers=n.lstm_layers,
        mlp_hidden=tuple(n.mlp_hidden),
        input_scale=64.0 if cfg.env.obs_mode == "rgb" else 1.0,
    )


class _StopFlag:
    """Set by the first Ctrl-C; the second one raises KeyboardInterrupt as usual."""

    def __init__(self) -> None:
        self.set = False

    @contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = signal.getsignal(signal.SIGINT)

        def handler(signum: int, frame: Any) -> None:
            if self.set:
                raise KeyboardInterrupt
            self.set = True
            print("\nCtrl-C: stopping after this episode (Ctrl-C again to abort)", flush=True)

        signal.signal(signal.SIGINT, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


@dataclasses.dataclass
class Collected:
    """Random-policy data: observations with their error labels, and the episodes' transitions."""

    obs: list[np.ndarray]
    errors: list[np.ndarray]
    episodes: list[tuple[np.ndarray, np.ndarray, list[tuple]]]  # (obs0, state0, transitions)
    rows: list[dict]  # per-episode metrics of the collection
    attempts: int = 0
    groups: list[int] = dataclasses.field(default_factory=list)  # the episode of each observation


@dataclasses.dataclass
class Rollouts:
    """Episodes of a deterministic actor: the critic's state and the action at every attempt
    where it acted, the env attempts made (resets' included), each episode's return and end."""

    states: np.ndarray  # (N, 3)
    actions: np.ndarray  # (N, 3)
    attempts: int
    returns: np.ndarray  # (episodes,)
    successes: np.ndarray  # (episodes,) bool


class Trainer:
    """Owns the env, the agent, the replay, the curriculum and the run folder of one run."""

    def __init__(
        self, cfg: TrainConfig, out: Path, progress: bool = True, replay_capacity: int = 0
    ) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.progress = progress
        if cfg.run.torch_threads > 0:
            torch.set_num_threads(cfg.run.torch_threads)
        self.device = torch.device(cfg.run.device)
        random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.curriculum = Curriculum(cfg.curriculum)
        self.env = make_env(cfg, self.curriculum.current.env)
        self.scale = action_scale_of(self.env)
        self.obs_shape = tuple(self.env.observation_space.shape)
        self.spec = actor_spec_for(cfg, self.obs_shape)
        actor = build_actor(self.spec)
        self.state_dim = 3 + (len(ENVIRONMENTS) if cfg.network.critic_env else 0)
        critic = TwinCritic(self.state_dim, 3, cfg.network.critic_hidden)
        self.agent = TD3(actor, critic, cfg.td3, self.device)
        capacity = (
            replay_capacity
            or cfg.run.replay_capacity
            or (cfg.budget + cfg.bootstrap.attempts * int(cfg.bootstrap.enabled) + 1)
        )
        self.replay = ReplayBuffer(capacity, self.obs_shape, self.state_dim, 3, cfg.env.obs_mode)
        if cfg.augment_symmetry:
            symmetry.check_obs_shape(self.obs_shape, cfg.env.obs_mode)
        self.episode = 0
        self.attempts_total = 0
        self.bootstrapped = False
        self.finished = False
        self.metrics: list[dict] = []
        self.bootstrap_result: dict | None = None
        self.calibration: dict | None = None  # the gains of the last calibration, if any
        self.seconds = {"env": 0.0, "update": 0.0, "bootstrap": 0.0}
        # Process CPU time of the RL loop's env steps and updates (all threads of this process):
        # on the shared machine a steadier measure of the work than the wall time.
        self.cpu_seconds = {"env": 0.0, "update": 0.0}
        self.writer: Any = None
        self.stop = _StopFlag()
        self._last_save = time.perf_counter()

    # -- helpers -------------------------------------------------------------------------------
    def state_of(self, info: dict) -> np.ndarray:
        """The critic's input: the true error in action units (so every axis is O(1)), then,
        with ``network.critic_env``, the one-hot of the environment the attempt was made in."""
        error = (np.asarray(info["error"], np.float64) / self.scale).astype(np.float32)
        if self.state_dim == 3:
            return error
        which = np.zeros(len(ENVIRONMENTS), np.float32)
        which[ENVIRONMENTS.index(info["env"])] = 1.0
        return np.concatenate([error, which])

    def symmetries_of(self, env_name: str) -> int:
        """The symmetry mask a transition of ``env_name`` is stored with (0 without
        ``augment_symmetry``)."""
        return symmetry.mask_of(env_name) if self.cfg.augment_symmetry else 0

    def _reset(self, phase: int, index: int, env_name: str, objects: tuple[str, ...]) -> tuple:
        obj = objects[int(self.rng.integers(len(objects)))]
        seed = episode_seed(self.cfg.seed, phase, index)
        return self.env.reset(seed=seed, options={"env": env_name, "object": obj})

    # -- random-policy data (bootstrap, SL) ----------------------------------------------------
    def collect_random(self, env_name: str, points: int, phase: int) -> Collected:
        """Random-policy episodes in ``env_name`` until ``points`` labelled observations."""
        c = Collected([], [], [], [])
        i = 0
        while len(c.obs) < points:
            obs, info = self._reset(phase, i, env_name, tuple(self.cfg.env.objects))
            c.attempts += 1
            i += 1
            if info.get("unstable", False):
                continue
            c.obs.append(np.asarray(obs))
            c.errors.append(np.asarray(info["error"], np.float64))
            c.groups.append(i)
            obs0, state0, trans, ret = np.asarray(obs), self.state_of(info), [], 0.0
            succ = bool(info.get("success", False))
            over = bool(info.get("done_at_reset", False) or succ or info.get("unstable", False))
            while len(c.obs) < points and not over:
                a = self.rng.uniform(-1.0, 1.0, 3).astype(np.float32)
                obs, r, term, trunc, info = self.env.step(a)
                c.attempts += 1
                if info.get("unstable", False):
                    break
                if not info.get("failed", False):  # out of bounds: no attempt, zero observation
                    c.obs.append(np.asarray(obs))
                    c.errors.append(np.asarray(info["error"], np.float64))
                    c.groups.append(i)
                trans.append((a, float(r), np.asarray(obs), self.state_of(info), bool(term)))
                ret += float(r)
                succ = bool(info.get("success", False))
                if term or trunc:
                    break
            if trans:
                c.episodes.append((obs0, state0, trans))
            c.rows.append(
                {
                    "env": env_name,
                    "object": info.get("object", ""),
                    "reward": ret,
                    "success": int(succ),
                    "attempts": int(info.get("attempts", len(trans))),
                }
            )
        return c

    def _targets(self, errors: list[np.ndarray]) -> np.ndarray:
        return np.stack([error_to_action(e, self.scale) for e in errors])

    def _regression_report(self, obs: np.ndarray, targets: np.ndarray) -> dict[str, Any]:
        pred = predict(self.agent.actor, obs)
        err = (pred - targets) ** 2
        rmse_phys = np.sqrt(err.mean(0)) * self.scale
        return {
            "mse": float(err.mean()),
            "rmse_x_mm": float(rmse_phys[0] * 1e3),
            "rmse_y_mm": float(rmse_phys[1] * 1e3),
            "rmse_theta_deg": float(math.degrees(rmse_phys[2])),
        }

    def fit_actor(
        self,
        train: Collected,
        heldout: Collected,
        reg: Any,
        symmetries: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """Normalise the actor's input on ``train``, fit the error regression, report held-out.
        ``symmetries``: per point of ``train``, the mirror images the fit may show it as."""
        x = np.stack(train.obs)
        y = self._targets(train.errors)
        xh = np.stack(heldout.obs)
        yh = self._targets(heldout.errors)
        mean, std = channel_stats(torch.as_tensor(x), self.agent.actor.channel_axis)
        self.agent.actor.set_normalization(mean, std)
        before = self._regression_report(xh, yh)
        fit = fit_regression(
            self.agent.actor,
            x,
            y,
            reg,
            self.rng,
            groups=np.asarray(train.groups),
            symmetries=symmetries,
            obs_kind=self.cfg.env.obs_mode,
        )
        after = self._regression_report(xh, yh)
        self.agent.sync_actor_target()
        zero = float(np.mean(yh**2))
        return {
            "train_points": len(x) - fit.validation_points,
            "validation_points": fit.validation_points,
            "heldout_points": len(xh),
            "heldout_before": before,
            "heldout_after": after,
            "heldout_mse_of_zero_action": zero,
            "epoch_losses": fit.epoch_losses,
            "validation_mse": fit.validation_mse,
            "best_epoch": fit.best_epoch,
            "output_gains": fit.output_gains,
        }

    # -- the RL loop ---------------------------------------------------------------------------
    def bootstrap(self) -> None:
        b = self.cfg.bootstrap
        t0 = time.perf_counter()
        train = self.collect_random(b.env, b.attempts, _SEED_BOOT)
        heldout = self.collect_random(b.env, b.heldout_attempts, _SEED_HELDOUT)
        t_collect = time.perf_counter() - t0
        if b.add_to_replay:
            mask = self.symmetries_of(b.env)
            for obs0, state0, trans in train.episodes:
                self.replay.start_episode(obs0, state0)
                for a, r, o, s, d in trans:
                    self.replay.add(a, r, o, s, d, mask)
        self.bootstrap_result = self.fit_actor(train, heldout, b.regression)
        self.bootstrap_result["env_attempts"] = train.attempts + heldout.attempts
        self.bootstrap_result["seconds_collect"] = t_collect
        self.bootstrap_result["seconds_fit"] = time.perf_counter() - t0 - t_collect
        self.seconds["bootstrap"] += time.perf_counter() - t0
        self.bootstrapped = True
        atomic_io.write_json(self.out / "bootstrap.json", self.bootstrap_result)
        # The bootstrapped actor before any RL (the "untrained bootstrap" row of the demo; the
        # same weights as this config and seed stopped after one frozen-actor episode).
        boot = self.policy()
        atomic_io.write_with(self.out / "bootstrap_policy.pt", lambda f: torch.save(boot, f))
        if self.writer is not None:
            for k in ("before", "after"):
                self.writer.add_scalar(
                    f"bootstrap/heldout_mse_{k}", self.bootstrap_result[f"heldout_{k}"]["mse"], 0
                )

    def run_episode(self) -> dict[str, Any]:
        cfg = self.cfg
        stage: StageConfig = self.curriculum.current
        frozen = self.episode < cfg.exploration.frozen_episodes
        t_env = t_upd = c_env = c_upd = 0.0  # wall and process CPU seconds
        t, c = time.perf_counter(), time.process_time()
        obs, info = self._reset(_SEED_RL, self.episode, stage.env, tuple(stage.objects))
        t_env += time.perf_counter() - t
        c_env += time.process_time() - c
        ret, attempts, success = 0.0, 0, bool(info.get("success", False))
        steps = 0  # env.step calls: the policy acted when this is > 0
        closs: list[float] = []
        aloss: list[float] = []
        # The env makes the first attempt in reset; when it already inserted (or blew up) the
        # episode is over and there is no transition to learn from.
        over = bool(info.get("done_at_reset", False) or success or info.get("unstable", False))
        if not over:
            self.replay.start_episode(np.asarray(obs), self.state_of(info))
        while not over:
            a = self.agent.act(obs)
            a = np.clip(a + self.rng.normal(0.0, cfg.exploration.noise, 3), -1.0, 1.0)
            a = a.astype(np.float32)
            t, c = time.perf_counter(), time.process_time()
            obs, r, term, trunc, info = self.env.step(a)
            t_env += time.perf_counter() - t
            c_env += time.process_time() - c
            attempts += 1
            steps += 1
            ret += float(r)
            success = bool(info.get("success", False))
            if info.get("unstable", False):
                break  # a physics blow-up is not a transition worth learning from
            self.replay.add(
                a,
                float(r),
                np.asarray(obs),
                self.state_of(info),
                bool(term),
                self.symmetries_of(stage.env),
            )
            t, c = time.perf_counter(), time.process_time()
            if len(self.replay) >= cfg.exploration.learning_starts:
                for _ in range(cfg.exploration.updates_per_attempt):
                    batch = self.replay.sample(cfg.td3.batch_size, self.rng)
                    if cfg.augment_symmetry:
                        batch = symmetry.augment(batch, self.rng, cfg.env.obs_mode)
                    out = self.agent.update(batch, update_actor=not frozen)
                    closs.append(out["critic_loss"])
                    if "actor_loss" in out:
                        aloss.append(out["actor_loss"])
            t_upd += time.perf_counter() - t
            c_upd += time.process_time() - c
            if term or trunc:
                break
        self.seconds["env"] += t_env
        self.seconds["update"] += t_upd
        self.cpu_seconds["env"] += c_env
        self.cpu_seconds["update"] += c_upd
        attempts = int(info.get("attempts", attempts))  # the env counts the reset's attempt
        self.attempts_total += attempts
        row = {
            "episode": self.episode,
            "attempts_total": self.attempts_total,
            "env": stage.env,
            "object": str(info.get("object", "")),
            "reward": ret,
            "success": int(success),
            "attempts": attempts,
            "stage": self.curriculum.stage,
            "stage_name": self.curriculum.name(),
            "actor_frozen": int(frozen),
            "critic_loss": float(np.mean(closs)) if closs else float("nan"),
            "actor_loss": float(np.mean(aloss)) if aloss else float("nan"),
            "seconds_env": t_env,
            "seconds_update": t_upd,
            "acted": int(steps > 0),
        }
        self.episode += 1
        return row

    def train_rl(self) -> None:
        from tqdm import tqdm

        cfg = self.cfg
        if cfg.bootstrap.enabled and not self.bootstrapped:
            self.bootstrap()
            self.save()
        recent: deque[dict] = deque(
            self.metrics[-cfg.curriculum.window :], maxlen=cfg.curriculum.window
        )
        bar = tqdm(
            total=cfg.budget,
            initial=min(self.attempts_total, cfg.budget),
            unit="att",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        try:
            while not self.finished:
                if self.attempts_total >= cfg.budget or self.curriculum.done:
                    self.finished = True
                    break
                if self.stop.set:
                    break
                row = self.run_episode()
                event = self.curriculum.record(
                    row["reward"], row["attempts"], acted=bool(row["acted"])
                )
                self.metrics.append(row)
                recent.append(row)
                self._log(row, recent)
                bar.update(min(row["attempts"], max(0, cfg.budget - bar.n)))
                bar.set_postfix(
                    stage=self.curriculum.name(),
                    success=f"{np.mean([r['success'] for r in recent]):.0%}",
                    att_ep=f"{np.mean([r['attempts'] for r in recent]):.1f}",
                )
                periodic = (
                    self.episode % cfg.run.checkpoint_every == 0
                    and time.perf_counter() - self._last_save >= cfg.run.checkpoint_min_seconds
                )
                if event.advanced or event.done or periodic:
                    if event.advanced or event.done:
                        bar.write(
                            f"stage {row['stage']} ({row['env']}) ended by {event.reason} "
                            f"after {self.curriculum.history[-1]['attempts']} attempts"
                        )
                    self.save()
        finally:
            bar.close()
        if self.curriculum.done or self.attempts_total >= cfg.budget:
            self.finished = True
        if self.finished and self.calibration is None and cfg.calibration.episodes > 0:
            self.calibrate()
        self.save()

    def calibration_attempts(
        self,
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
        stage = self.cfg.curriculum.stages[-1]
        actor = self.agent.actor
        if gains is not None:
            actor = copy.deepcopy(actor)
            scale_output_rows(actor, np.asarray(gains))
        sweep = YawSweep(yaw_sweep, float(self.scale[YAW]))
        bound = XYBound(xy_bound, self.scale)
        states, actions, returns, successes = [], [], [], []
        attempts = 0
        for i in range(first, first + episodes):
            obj = stage.objects[i % len(stage.objects)]
            seed = episode_seed(self.cfg.seed, _SEED_CALIB, i)
            obs, info = self.env.reset(seed=seed, options={"env": stage.env, "object": obj})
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
                    x = torch.as_tensor(np.asarray(obs), device=self.device).unsqueeze(0)
                    a = bound.apply(sweep.apply(actor(x).squeeze(0).cpu().numpy()))
                states.append(self.state_of(info))
                actions.append(a)
                obs, r, term, trunc, info = self.env.step(a)
                ret += float(r)
                over = bool(term or trunc or info.get("unstable", False))
            attempts += int(info.get("attempts", 1))
            returns.append(ret)
            successes.append(bool(info.get("success", False)))
        dim = len(self.scale)
        return Rollouts(
            states=np.asarray(states, np.float32).reshape(-1, self.state_dim),
            actions=np.asarray(actions, np.float32).reshape(-1, dim),
            attempts=attempts,
            returns=np.asarray(returns),
            successes=np.asarray(successes),
        )

    def calibrate(self) -> None:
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
        c = self.cfg.calibration
        stage = self.cfg.curriculum.stages[-1]
        t0 = time.perf_counter()
        trained = self.calibration_attempts(c.episodes)
        states, actions = trained.states, trained.actions
        search = critic_gains(self.agent.critic, states, actions, c.grid, c.sweeps)
        regression = [1.0] * len(self.scale)  # no attempt (every episode inserted at once)
        if len(states):  # states are error / ACTION_SCALE (then the environment's one-hot)
            errors = states[:, : len(self.scale)] * self.scale
            regression = fitted_gains(actions, self._targets(errors)).tolist()
        proposed = regression if c.method == "regression" else search.gains
        ones = [1.0] * len(self.scale)
        check = trained
        candidates = []  # (gains, the same episodes run with them), in the order tried
        if proposed != ones:
            check = self.calibration_attempts(c.episodes, gains=np.asarray(proposed))
            candidates.append((proposed, check))
        base = float(trained.returns.mean())
        if c.single_outputs and not check.returns.mean() > base:
            for i, g in enumerate(proposed):
                single = ones[:i] + [g] + ones[i + 1 :]
                if g != 1.0 and single != proposed:
                    candidates.append(
                        (single, self.calibration_attempts(c.episodes, gains=np.asarray(single)))
                    )
        better = [(g, r) for g, r in candidates if r.returns.mean() > base]
        gains, kept = (
            max(better, key=lambda gr: gr[1].returns.mean()) if better else (ones, trained)
        )
        adopted = bool(better)
        # Then a yaw sweep on top of the gains kept (agents.search): each step on the same
        # episodes, the one that returns most kept if it returns more than none.
        sweep_runs = [
            (
                deg,
                self.calibration_attempts(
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
        radius = bound_radius(self.cfg.env.xy_range, self.cfg.env.theta_range)
        bound_run = None
        if c.xy_bound:
            bound_run = self.calibration_attempts(
                c.episodes,
                gains=np.asarray(gains) if adopted else None,
                yaw_sweep=math.radians(sweep_deg),
                xy_bound=radius,
            )
        bound_return = None if bound_run is None else float(bound_run.returns.mean())
        bound_m = radius if bound_return is not None and bound_return > before_bound else 0.0
        self.calibration = {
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
            "q_after": mean_q(self.agent.critic, states, actions, gains),  # nan without attempts
            "points": search.points,
            "curves": search.curves,  # ... and along each output's gain (critic_gains)
            "seconds": time.perf_counter() - t0,
        }
        if self.progress:
            v = self.calibration["validation"]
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

    def _log(self, row: dict, recent: deque) -> None:
        self._write_metrics()
        if self.writer is None:
            return
        step = row["attempts_total"]
        w = self.writer
        w.add_scalar("episode/reward", row["reward"], step)
        w.add_scalar("episode/success", row["success"], step)
        w.add_scalar("episode/attempts", row["attempts"], step)
        w.add_scalar("curriculum/stage", row["stage"], step)
        w.add_scalar("train/success_rate", float(np.mean([r["success"] for r in recent])), step)
        w.add_scalar("train/mean_reward", float(np.mean([r["reward"] for r in recent])), step)
        for k in ("critic_loss", "actor_loss"):
            if not math.isnan(row[k]):
                w.add_scalar(f"loss/{k}", row[k], step)

    # -- SL baseline ---------------------------------------------------------------------------
    def train_sl(self) -> None:
        sl = self.cfg.sl
        t0 = time.perf_counter()
        train = Collected([], [], [], [])
        held = Collected([], [], [], [])
        masks: list[int] = []  # per training point, with augment_symmetry
        for k, env_name in enumerate(sl.envs):
            c = self.collect_random(env_name, sl.attempts_per_env, _SEED_SL + 4096 * k)
            h = self.collect_random(
                env_name, sl.heldout_attempts // max(1, len(sl.envs)) or 1, _SEED_HELDOUT + 4096 * k
            )
            train.obs += c.obs
            train.errors += c.errors
            train.groups += [g + (k << 32) for g in c.groups]  # distinct across envs
            masks += [self.symmetries_of(env_name)] * len(c.obs)
            held.obs += h.obs
            held.errors += h.errors
            for row in c.rows:
                row.update(
                    episode=len(self.metrics),
                    attempts_total=self.attempts_total + row["attempts"],
                    stage=k,
                    stage_name=f"sl:{env_name}",
                    actor_frozen=0,
                    critic_loss=float("nan"),
                    actor_loss=float("nan"),
                    seconds_env=float("nan"),
                    seconds_update=float("nan"),
                )
                self.attempts_total += row["attempts"]
                self.metrics.append(row)
        self.seconds["env"] += time.perf_counter() - t0
        t1 = time.perf_counter()
        result = self.fit_actor(
            train, held, sl.regression, np.asarray(masks) if self.cfg.augment_symmetry else None
        )
        self.seconds["update"] += time.perf_counter() - t1
        self.bootstrap_result = result
        atomic_io.write_json(self.out / "sl.json", result)
        self._write_metrics()
        self.finished = True
        self.save()

    # -- persistence ---------------------------------------------------------------------------
    def _write_metrics(self) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, extrasaction="ignore")
        w.writeheader()
        for row in self.metrics:
            w.writerow(row)
        atomic_io.write_text(self.out / "metrics.csv", buf.getvalue())

    def policy(self) -> dict[str, Any]:
        """The deployable policy: the actor, scaled by the calibration's gains if there are."""
        actor = self.agent.actor
        if self.calibration is not None:
            actor = copy.deepcopy(actor)
            scale_output_rows(actor, np.asarray(self.calibration["gains"]))
        return policy_payload(
            actor,
            self.spec,
            algo=self.cfg.algo,
            config=self.cfg.name,
            obs_mode=self.cfg.env.obs_mode,
            action_scale=self.scale.tolist(),
            episode=self.episode,
            attempts_total=self.attempts_total,
            calibration_gains=None if self.calibration is None else self.calibration["gains"],
            yaw_sweep_rad=0.0
            if self.calibration is None
            else float(self.calibration.get("yaw_sweep_rad", 0.0)),
            xy_bound_m=0.0
            if self.calibration is None
            else float(self.calibration.get("xy_bound_m", 0.0)),
        )

    def checkpoint(self) -> dict[str, Any]:
        return {
            "version": CHECKPOINT_VERSION,
            "config": self.cfg.to_dict(),
            "policy": self.policy(),
            "agent": self.agent.state_dict(),
            "replay": self.replay.state_dict(),
            "curriculum": self.curriculum.state_dict(),
            "rng": {
                "python": random.getstate(),
                "numpy": self.rng.bit_generator.state,
                "torch": torch.get_rng_state(),
                # The env is reseeded from (seed, episode) at every reset; its generator's state
                # at the boundary is kept for the record only.
                "env": _env_rng_state(self.env),
            },
            "counters": {
                "episode": self.episode,
                "attempts_total": self.attempts_total,
                "bootstrapped": self.bootstrapped,
                "finished": self.finished,
                "seconds": dict(self.seconds),
                "cpu_seconds": dict(self.cpu_seconds),
            },
            "metrics": list(self.metrics),
            "bootstrap": self.bootstrap_result,
            "calibration": self.calibration,
        }

    def save(self) -> None:
        self._last_save = time.perf_counter()
        ck = self.checkpoint()
        with atomic_io.uninterrupted():  # the checkpoint, its policy and calibration agree
            atomic_io.write_with(self.out / "checkpoint.pt", lambda f: torch.save(ck, f))
            atomic_io.write_with(self.out / "policy.pt", lambda f: torch.save(ck["policy"], f))
            if self.calibration is not None:
                atomic_io.write_json(self.out / "calibration.json", self.calibration)

    def load(self, ck: dict[str, Any]) -> None:
        if ck.get("version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"checkpoint: expected version {CHECKPOINT_VERSION}, got {ck.get('version')}"
            )
        self.agent.load_state_dict(ck["agent"])
        self.replay.load_state_dict(ck["replay"])
        self.curriculum.load_state_dict(ck["curriculum"])
        rng = ck["rng"]
        random.setstate(rng["python"])
        self.rng.bit_generator.state = rng["numpy"]
        torch.set_rng_state(rng["torch"])
        c = ck["counters"]
        self.episode = int(c["episode"])
        self.attempts_total = int(c["attempts_total"])
        self.bootstrapped = bool(c["bootstrapped"])
        self.finished = bool(c["finished"])
        self.seconds = dict(c["seconds"])
        self.cpu_seconds = dict(c.get("cpu_seconds", {"env": 0.0, "update": 0.0}))
        self.metrics = list(ck["metrics"])
        self.bootstrap_result = ck["bootstrap"]
        self.calibration = ck.get("calibration")  # absent in runs from before calibration

    def open_writer(self, purge_step: int | None) -> None:
        if not self.cfg.run.tensorboard:
            return
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(self.out / "tb"), purge_step=purge_step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.env.close()


def _env_rng_state(env: Any) -> Any:
    try:
        return env.unwrapped.np_random.bit_generator.state
    except AttributeError:
        return None


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a run's ``checkpoint.pt`` (tensors and plain Python data only: ``weights_only``)."""
    return torch.load(path, map_location="cpu", weights_only=True)


def train(
    config: TrainConfig | str,
    out: str | Path,
    seed: int | None = None,
    budget: int | None = None,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Train a policy into the run folder ``out`` and return it.

    ``config``: a TrainConfig or a named config. ``seed``/``budget`` override the config's.
    ``resume``: continue from ``out/checkpoint.pt`` (its config wins; ``budget`` may raise the
    total), exactly where it stopped.
    """
    out = Path(out)
    ck = None
    if resume:
        path = out / "checkpoint.pt"
        if not path.is_file():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}")
        ck = load_checkpoint(path)
        cfg = TrainConfig.from_dict(ck["config"])
        if seed is not None and seed != cfg.seed:
            raise ValueError(f"seed: the run was trained with seed {cfg.seed}, got {seed}")
    else:
        cfg = get_config(config) if isinstance(config, str) else config
        if seed is not None:
            cfg = dataclasses.replace(cfg, seed=seed)
    if budget is not None:
        if budget < 1:
            raise ValueError(f"budget: expected >= 1 attempts, got {budget}")
        cfg = dataclasses.replace(cfg, budget=int(budget))
    out.mkdir(parents=True, exist_ok=True)
    threads_before = torch.get_num_threads()
    capacity = 0 if ck is None else _replay_capacity(ck)
    trainer = Trainer(cfg, out, progress=progress, replay_capacity=capacity)
    if ck is not None:
        trainer.load(ck)
        if trainer.attempts_total < cfg.budget and not trainer.curriculum.done:
            trainer.finished = False
            trainer.calibration = None  # the actor trains on: its gains are chosen again
    atomic_io.write_json(out / "config.json", cfg.to_dict())
    trainer.open_writer(purge_step=trainer.attempts_total if ck is not None else None)
    try:
        with trainer.stop.installed():
            if cfg.algo == "sl":
                if not trainer.finished:
                    trainer.train_sl()
            elif cfg.algo == "td3":
                trainer.train_rl()
            else:
                raise ValueError(f"algo: expected 'td3' or 'sl', got {cfg.algo!r}")
    finally:
        trainer.close()
        torch.set_num_threads(threads_before)
    atomic_io.write_json(out / "summary.json", summary(trainer))
    return out


def _replay_capacity(ck: dict[str, Any]) -> int:
    """The replay capacity a resumed trainer needs: a wrapped ring keeps its size (0: the
    config's)."""
    r = ck["replay"]
    return int(r["capacity"]) if r["size"] == r["capacity"] else 0


def recalibrate(
    run: str | Path,
    method: str | None = None,
    episodes: int | None = None,
    progress: bool = True,
    yaw_sweep_deg: tuple[float, ...] | None = None,
    xy_bound: bool | None = None,
) -> dict[str, Any]:
    """Calibrate a finished RL run again, by ``method`` and/or on ``episodes`` episodes and/or
    with the sweep steps ``yaw_sweep_deg`` (empty: no sweep; default: its config's) and/or with
    the x, y bound tried or not (``xy_bound``; default: its config's), and rewrite
    its policy.pt, checkpoint, calibration.json, config.json and summary.json. The actor as
    trained is untouched; returns the new calibration."""
    run = Path(run)
    path = run / "checkpoint.pt"
    if not path.is_file():
        raise FileNotFoundError(f"recalibrate: no checkpoint at {path}")
    ck = load_checkpoint(path)
    cfg = TrainConfig.from_dict(ck["config"])
    if cfg.algo != "td3":
        raise ValueError(f"recalibrate: {run} is an {cfg.algo!r} run; only RL runs have a critic")
    given = (
        ("method", method),
        ("episodes", episodes),
        ("yaw_sweep_deg", yaw_sweep_deg),
        ("xy_bound", xy_bound),
    )
    over = {k: v for k, v in given if v is not None}
    if "yaw_sweep_deg" in over:
        over["yaw_sweep_deg"] = tuple(float(d) for d in over["yaw_sweep_deg"])
    cal = dataclasses.replace(cfg.calibration, **over)  # validates the method
    if cal.episodes < 1:
        raise ValueError(f"recalibrate: expected episodes >= 1, got {cal.episodes}")
    cfg = dataclasses.replace(cfg, calibration=cal)
    threads_before = torch.get_num_threads()
    trainer = Trainer(cfg, run, progress=progress, replay_capacity=_replay_capacity(ck))
    try:
        trainer.load(ck)
        if not trainer.finished:
            raise ValueError(
                f"recalibrate: {run} has not finished training "
                "(tactinsert train --resume finishes and calibrates it)"
            )
        trainer.calibrate()
        with atomic_io.uninterrupted():  # the run's files agree on the new calibration
            trainer.save()
            atomic_io.write_json(run / "config.json", cfg.to_dict())
            atomic_io.write_json(run / "summary.json", summary(trainer))
    finally:
        trainer.close()
        torch.set_num_threads(threads_before)
    return trainer.calibration or {}


def summary(trainer: Trainer) -> dict[str, Any]:
    """Totals of a run: counts, success, wall time split (env vs updates)."""
    m = trainer.metrics
    return {
        "config": trainer.cfg.name,
        "episodes": trainer.episode,
        "attempts_total": trainer.attempts_total,
        "finished": trainer.finished,
        "stage": trainer.curriculum.stage,
        "curriculum_history": trainer.curriculum.history,
        "success_rate_last_30": float(np.mean([r["success"] for r in m[-30:]])) if m else None,
        "seconds": trainer.seconds,
        "cpu_seconds": trainer.cpu_seconds,
        "bootstrap": None
        if trainer.bootstrap_result is None
        else {k: v for k, v in trainer.bootstrap_result.items() if k != "epoch_losses"},
        "calibration": None
        if trainer.calibration is None
        else {k: v for k, v in trainer.calibration.items() if k != "curves"},
    }


def run_finished(run: Path) -> bool:
    """Whether the trainer says the run in ``run`` finished (its summary.json), not stopped by
    Ctrl-C. Without a summary (another trainer) a normal return counts as finished."""
    s = run / "summary.json"
    if not s.is_file():
        return True
    try:
        return bool(json.loads(s.read_text()).get("finished", True))
    except (OSError, json.JSONDecodeError):
        return False


def read_metrics(run: str | Path) -> list[dict[str, str]]:
    with open(Path(run) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def read_config(run: str | Path) -> TrainConfig:
    return TrainConfig.from_dict(json.loads((Path(run) / "config.json").read_text()))

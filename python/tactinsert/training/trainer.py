"""The training loop: bootstrap, frozen actor, curriculum, TD3 updates, logs and checkpoints.

Above 500 lines: ``Trainer`` is one state machine whose steps share its state (bootstrap, RL
episodes, the SL baseline); what can stand alone lives beside it: ``setup`` (env, seeds),
``checkpoints``, ``calibration``, ``metrics`` and ``runs`` (``train``, ``recalibrate``).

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
import dataclasses
import math
import random
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tactinsert import atomic_io
from tactinsert.agents import policy_payload, symmetry
from tactinsert.agents.networks import TwinCritic, build_actor, channel_stats
from tactinsert.agents.replay import ReplayBuffer
from tactinsert.agents.sl import (
    error_to_action,
    fit_regression,
    predict,
    scale_output_rows,
)
from tactinsert.agents.td3 import TD3
from tactinsert.sim.scenes import ENVIRONMENTS
from tactinsert.training import calibration, checkpoints
from tactinsert.training.calibration import Rollouts
from tactinsert.training.config import StageConfig, TrainConfig
from tactinsert.training.curriculum import Curriculum
from tactinsert.training.metrics import write_metrics
from tactinsert.training.setup import (
    SEED_BOOT,
    SEED_HELDOUT,
    SEED_RL,
    SEED_SL,
    action_scale_of,
    actor_spec_for,
    episode_seed,
    make_env,
    resolve_device,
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
        self.device = resolve_device(cfg.run.device)  # the networks and updates run there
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
        # Called after each RL episode with its metrics row and the curriculum window's rows
        # (a sweep reports them to Ray Tune as the training goes); None: nothing is called.
        self.on_episode: Callable[[dict, Sequence[dict]], None] | None = None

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
        """Collect random-policy attempts in the bootstrap env, fit the actor to their errors
        (optionally keeping them in the replay) and write ``bootstrap.json`` and
        ``bootstrap_policy.pt``."""
        b = self.cfg.bootstrap
        t0 = time.perf_counter()
        train = self.collect_random(b.env, b.attempts, SEED_BOOT)
        heldout = self.collect_random(b.env, b.heldout_attempts, SEED_HELDOUT)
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
        """Run one exploration episode in the current stage, storing its transitions and
        updating the agent as it goes; return its row of ``metrics.csv``."""
        cfg = self.cfg
        stage: StageConfig = self.curriculum.current
        frozen = self.episode < cfg.exploration.frozen_episodes
        t_env = t_upd = c_env = c_upd = 0.0  # wall and process CPU seconds
        t, c = time.perf_counter(), time.process_time()
        obs, info = self._reset(SEED_RL, self.episode, stage.env, tuple(stage.objects))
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
        """Train RL: the bootstrap if due, then episodes through the curriculum until the budget
        is spent, the last stage is learnt or a stop is asked for, checkpointing on the way; a
        finished run is then calibrated."""
        from tqdm import tqdm  # lazily: the SL baseline and tests without a bar skip it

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
        """The deterministic actor's episodes in the last stage (``calibration.rollouts``)."""
        return calibration.rollouts(self, episodes, first, gains, yaw_sweep, xy_bound)

    def calibrate(self) -> None:
        """Calibrate the actor's outputs (``tactinsert.training.calibration.calibrate``)."""
        calibration.calibrate(self)

    def _log(self, row: dict, recent: deque) -> None:
        self._write_metrics()
        if self.on_episode is not None:
            self.on_episode(row, recent)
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
        """Train the SL baseline: collect random-policy attempts in each of its envs, fit the
        actor to their errors, write ``sl.json`` and save the finished run."""
        sl = self.cfg.sl
        t0 = time.perf_counter()
        train = Collected([], [], [], [])
        held = Collected([], [], [], [])
        masks: list[int] = []  # per training point, with augment_symmetry
        for k, env_name in enumerate(sl.envs):
            c = self.collect_random(env_name, sl.attempts_per_env, SEED_SL + 4096 * k)
            h = self.collect_random(
                env_name, sl.heldout_attempts // max(1, len(sl.envs)) or 1, SEED_HELDOUT + 4096 * k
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
        write_metrics(self.out, self.metrics)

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
        """Everything a resume needs (``tactinsert.training.checkpoints.checkpoint``)."""
        return checkpoints.checkpoint(self)

    def save(self) -> None:
        """Write the checkpoint, ``policy.pt`` and ``calibration.json`` together, atomically."""
        self._last_save = time.perf_counter()
        checkpoints.save(self)

    def load(self, ck: dict[str, Any]) -> None:
        """Take the state of the checkpoint ``ck`` (as ``checkpoint`` made it)."""
        checkpoints.restore(self, ck)

    def open_writer(self, purge_step: int | None) -> None:
        """Open the TensorBoard writer in ``OUT/tb`` when the config asks for one, dropping the
        events from ``purge_step`` on (those past a resumed checkpoint)."""
        if not self.cfg.run.tensorboard:
            return
        from torch.utils.tensorboard import SummaryWriter  # lazily: seconds of start-up

        self.writer = SummaryWriter(log_dir=str(self.out / "tb"), purge_step=purge_step)

    def close(self) -> None:
        """Close the TensorBoard writer, if any, and the env."""
        if self.writer is not None:
            self.writer.close()
        self.env.close()

"""TD3 on an ordinary Gymnasium task (Pendulum-v1): the check that the algorithm itself is right,
apart from the tactile task. Same ``TD3`` class and replay buffer; MLP actor, MLP twin critic of
(observation, action) — i.e. ``state == obs``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np
import torch

from tactinsert.agents.networks import ActorSpec, TwinCritic, build_actor
from tactinsert.agents.replay import ReplayBuffer
from tactinsert.agents.td3 import TD3, TD3Config


@dataclass
class GymTD3Config:
    """Hyperparameters of the Pendulum check (Fujimoto et al.'s TD3 defaults, 256x256 MLPs)."""

    env_id: str = "Pendulum-v1"
    steps: int = 20_000
    seed: int = 0
    learning_starts: int = 1_000  # uniform-random steps before learning
    exploration_noise: float = 0.1
    hidden: tuple[int, ...] = (256, 256)
    eval_every: int = 2_000
    eval_episodes: int = 10
    td3: TD3Config = field(
        default_factory=lambda: TD3Config(
            gamma=0.99, tau=0.005, actor_lr=3e-4, critic_lr=3e-4, batch_size=256
        )
    )


def evaluate(agent: TD3, env_id: str, episodes: int, seed: int, high: np.ndarray) -> float:
    """Mean return of the deterministic policy over ``episodes`` fresh episodes."""
    env = gym.make(env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, ret = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs.astype(np.float32)) * high)
            ret += float(r)
            done = term or trunc
        returns.append(ret)
    env.close()
    return float(np.mean(returns))


def train_gym(cfg: GymTD3Config) -> dict:
    """Train TD3 for ``cfg.steps`` env steps; returns losses, evaluations and the final mean return."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    env = gym.make(cfg.env_id)
    obs_dim = env.observation_space.shape[0]
    act_dim = env.action_space.shape[0]
    high = env.action_space.high.astype(np.float32)
    spec = ActorSpec(kind="mlp", obs_shape=(obs_dim,), action_dim=act_dim, mlp_hidden=cfg.hidden)
    agent = TD3(build_actor(spec), TwinCritic(obs_dim, act_dim, cfg.hidden), cfg.td3)
    buf = ReplayBuffer(cfg.steps + 1, (obs_dim,), obs_dim, act_dim, "vector")
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=cfg.seed)
    obs = obs.astype(np.float32)
    buf.start_episode(obs, obs)
    ep_ret, ep_returns, losses, evals = 0.0, [], [], []
    for step in range(1, cfg.steps + 1):
        if step <= cfg.learning_starts:
            a = rng.uniform(-1.0, 1.0, act_dim).astype(np.float32)
        else:
            a = agent.act(obs) + rng.normal(0.0, cfg.exploration_noise, act_dim)
            a = np.clip(a, -1.0, 1.0).astype(np.float32)
        nxt, r, term, trunc, _ = env.step(a * high)
        nxt = nxt.astype(np.float32)
        buf.add(a, float(r), nxt, nxt, bool(term))
        ep_ret += float(r)
        obs = nxt
        if term or trunc:
            ep_returns.append(ep_ret)
            ep_ret = 0.0
            obs, _ = env.reset()
            obs = obs.astype(np.float32)
            buf.start_episode(obs, obs)
        if step > cfg.learning_starts:
            out = agent.update(buf.sample(cfg.td3.batch_size, rng))
            losses.append((out["critic_loss"], out.get("actor_loss", float("nan"))))
        if cfg.eval_every and step % cfg.eval_every == 0:
            evals.append((step, evaluate(agent, cfg.env_id, cfg.eval_episodes, 10_000, high)))
    seconds = time.perf_counter() - t0
    env.close()
    final = (
        evals[-1][1]
        if evals and evals[-1][0] == cfg.steps
        else evaluate(agent, cfg.env_id, cfg.eval_episodes, 10_000, high)
    )
    return {
        "env_id": cfg.env_id,
        "steps": cfg.steps,
        "seconds": seconds,
        "mean_return": final,
        "evaluations": evals,
        "train_episode_returns": ep_returns,
        "losses": np.asarray(losses, np.float64),
        "agent": agent,
        "config": asdict(cfg),
    }

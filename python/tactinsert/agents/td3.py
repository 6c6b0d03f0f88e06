"""TD3 (Fujimoto et al., 2018) with an asymmetric critic.

Clipped double Q (the target is the minimum of two target critics), target policy smoothing
(clipped Gaussian noise on the target action), delayed actor updates (every ``policy_delay``
critic updates) and Polyak averaging of the targets. The actor sees the observation (tactile
frames); the critics see a separate ``state`` (the true pose error), as in the paper. With
``state == obs`` this is ordinary TD3 (the Pendulum check).
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from tactinsert.agents.replay import Batch


@dataclass
class TD3Config:
    """TD3 hyperparameters (defaults: Fujimoto et al. except where the paper says otherwise)."""

    gamma: float = 0.99  # the paper's discount
    tau: float = 0.005  # Polyak factor of the target networks
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    policy_noise: float = 0.2  # target policy smoothing noise (std, action units)
    noise_clip: float = 0.5
    policy_delay: int = 2  # critic updates per actor update
    batch_size: int = 64
    grad_clip: float = 0.0  # max gradient norm of the actor (0: none)

    def to_dict(self) -> dict:
        """The config as a JSON-ready dict of its fields."""
        return asdict(self)


class TD3:
    """Actor, twin critic, their targets and optimizers; ``update`` does one gradient step."""

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        config: TD3Config,
        device: str | torch.device = "cpu",
    ) -> None:
        self.cfg = config
        self.device = torch.device(device)
        self.actor = actor.to(self.device)
        self.critic = critic.to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        self.updates = 0  # critic updates so far (the actor is updated every policy_delay)
        # The target-smoothing noise comes from a generator of the agent's own, forked from
        # torch's global one here, after the networks were initialised: the same numbers as
        # drawing from the global generator in a process that draws nothing else (the trainer
        # draws nothing else from it), and immune to anything else in the process that draws (a
        # policy built in another thread, as the background evaluation of ``tactinsert
        # reproduce`` did, advanced the global generator at a wall-clock moment and made the
        # training beside it irreproducible). Kept in ``state_dict`` for exact resumes.
        self._noise: torch.Generator | None = None
        self._noise_generator()

    # -- acting --------------------------------------------------------------------------------
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action for one observation."""
        x = torch.as_tensor(np.asarray(obs), device=self.device).unsqueeze(0)
        return self.actor(x).squeeze(0).cpu().numpy().astype(np.float32)

    # -- learning ------------------------------------------------------------------------------
    def _noise_generator(self) -> torch.Generator:
        if self._noise is None:
            g = torch.Generator(device=self.device)
            if self.device.type == "cuda":
                g.set_state(torch.cuda.get_rng_state(self.device))
            else:
                g.set_state(torch.get_rng_state())
            self._noise = g
        return self._noise

    def _target_noise(self, action: torch.Tensor) -> torch.Tensor:
        """Clipped Gaussian target-policy smoothing noise of ``action``'s shape (drawn as
        ``torch.randn_like`` draws, from the agent's generator)."""
        cfg = self.cfg
        eps = torch.randn(
            action.shape,
            generator=self._noise_generator(),
            dtype=action.dtype,
            device=action.device,
        )
        return (eps * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        """An observation batch as float32 (float16 flow storage is widened here, only when the
        batch is used)."""
        x = torch.as_tensor(obs, device=self.device)
        return x.float() if x.dtype == torch.float16 else x

    @torch.no_grad()
    def td_target(self, batch: Batch, skip_unused: bool = True) -> torch.Tensor:
        """The clipped double-Q target ``r + gamma * not_done * min(Q1', Q2')(s', a' + noise)`` of
        a batch (one draw of the target-policy noise from the agent's generator).

        With ``skip_unused`` the target actor runs only on the next observations of transitions
        that did not terminate (``not_done`` zeroes the bootstrap term of the others; their
        rows get a placeholder action); without it, on every row (the plain formulation). The
        two differ only by the target actor's batch size, which can change a float32 kernel's
        summation order: the same up to float32 rounding."""
        cfg = self.cfg
        f = {"dtype": torch.float32, "device": self.device}
        action = torch.as_tensor(batch.action, **f)
        reward = torch.as_tensor(batch.reward, **f)
        next_state = torch.as_tensor(batch.next_state, **f)
        not_done = torch.as_tensor(batch.not_done, **f)
        noise = self._target_noise(action)
        if skip_unused:
            # The (cheap) target critic still sees the whole batch.
            next_action = noise.clamp(-1.0, 1.0)
            live = np.flatnonzero(np.asarray(batch.not_done) > 0)
            if len(live):
                rows = torch.as_tensor(live, device=self.device)
                next_obs = self._obs(np.asarray(batch.next_obs)[live])
                next_action[rows] = (self.actor_target(next_obs) + noise[rows]).clamp(-1.0, 1.0)
        else:
            next_obs = self._obs(batch.next_obs)
            next_action = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
        tq1, tq2 = self.critic_target(next_state, next_action)
        return reward + not_done * cfg.gamma * torch.min(tq1, tq2)

    def update(
        self, batch: Batch, update_actor: bool = True, skip_unused: bool = True
    ) -> dict[str, float]:
        """One critic step and, every ``policy_delay`` steps and if ``update_actor``, an actor step
        and a Polyak update of both targets. Returns the losses of this step.

        ``skip_unused`` (the default) skips work whose result is multiplied by zero or never
        read: the target actor's rows of terminal transitions (``td_target``), and the
        observations' conversion on steps that do not update the actor (the critic is a
        function of the true error, not of the observation). ``skip_unused=False`` is the plain
        formulation, the baseline of ``tactinsert bench update-speed``.
        """
        cfg = self.cfg
        f = {"dtype": torch.float32, "device": self.device}
        state = torch.as_tensor(batch.state, **f)
        action = torch.as_tensor(batch.action, **f)
        obs = None if skip_unused else self._obs(batch.obs)
        target = self.td_target(batch, skip_unused)
        q1, q2 = self.critic(state, action)
        critic_loss = nn.functional.mse_loss(q1, target) + nn.functional.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        out = {"critic_loss": float(critic_loss.item()), "q": float(q1.mean().item())}
        if self.updates % cfg.policy_delay == 0:
            if update_actor:
                if obs is None:
                    obs = self._obs(batch.obs)
                actor_loss = -self.critic.q1_only(state, self.actor(obs)).mean()
                self.actor_opt.zero_grad(set_to_none=True)
                actor_loss.backward()
                if cfg.grad_clip > 0:
                    nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.grad_clip)
                self.actor_opt.step()
                out["actor_loss"] = float(actor_loss.item())
                self._polyak(self.actor, self.actor_target)
            self._polyak(self.critic, self.critic_target)
        return out

    @torch.no_grad()
    def _polyak(self, net: nn.Module, target: nn.Module) -> None:
        tau = self.cfg.tau
        for p, tp in zip(net.parameters(), target.parameters(), strict=True):
            tp.mul_(1.0 - tau).add_(p, alpha=tau)

    def sync_actor_target(self) -> None:
        """Copy the actor into its target (after the actor was bootstrapped by regression)."""
        self.actor_target.load_state_dict(self.actor.state_dict())

    # -- persistence ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything a checkpoint needs to resume the agent: the four networks, both
        optimizers, the update count and the state of the target-smoothing noise's generator."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
            "noise_rng": None if self._noise is None else self._noise.get_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore the agent from ``state_dict``'s output."""
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.actor_target.load_state_dict(d["actor_target"])
        self.critic_target.load_state_dict(d["critic_target"])
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        self.updates = int(d["updates"])
        # The noise generator's state is absent in checkpoints from before the agent had one:
        # their noise came from the global generator, which they also restore, so it is forked
        # from that again at the next draw (the trainer restores the global one after the
        # agent). A state of another device's generator (a CPU run resumed on a GPU) cannot be
        # continued: forked likewise, and the resume is not exact (it never was across devices).
        state = d.get("noise_rng")
        self._noise = None
        if state is not None:
            try:
                self._noise_generator().set_state(state)
            except RuntimeError:
                self._noise = None

"""The curriculum: stages of (env, objects) in order, each ended by the stop rule or its budget.

Stop rule (paper): the mean reward of the last ``window`` episodes of the stage is above the
stage's threshold and their standard deviation is below ``max_std`` (both derived from the reward
in ``tactinsert.training.config``). Only episodes in which the policy acted enter the window: one
that ended at the reset attempt returns 0 whatever the policy. A stage also ends when its attempt
budget is spent (all episodes count toward it). In the last stage the stop rule ends training
(``done``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from tactinsert.training.config import CurriculumConfig, StageConfig


@dataclass
class StageEvent:
    """What ``record`` decided after an episode."""

    advanced: bool
    reason: str  # "" | "stop_rule" | "budget"
    done: bool


class Curriculum:
    """Tracks the current stage and applies the stop rule after every episode."""

    def __init__(self, config: CurriculumConfig) -> None:
        if not config.stages:
            raise ValueError("curriculum: expected at least one stage")
        self.cfg = config
        self.stage = 0
        self.stage_attempts = 0
        self.stage_episodes = 0
        self.rewards: deque[float] = deque(maxlen=config.window)
        self.done = False
        self.history: list[dict] = []  # one entry per finished stage

    @property
    def current(self) -> StageConfig:
        """The config of the stage being trained."""
        return self.cfg.stages[self.stage]

    def name(self) -> str:
        """A short label of the current stage, ``INDEX:ENV[N OBJECTS]``, e.g. ``0:line_wall[1]``."""
        s = self.current
        return f"{self.stage}:{s.env}[{len(s.objects)}]"

    def stop_rule(self) -> bool:
        """Whether the stage is learnt: the window of episode returns is full, its mean is above
        the stage's threshold and its standard deviation below ``max_std``."""
        if len(self.rewards) < self.cfg.window:
            return False
        r = np.asarray(self.rewards)
        return bool(r.mean() > self.current.threshold and r.std() < self.cfg.max_std)

    def record(self, episode_reward: float, attempts: int, acted: bool = True) -> StageEvent:
        """Count a finished episode of the current stage; advance the stage if it is over.

        ``acted``: the policy made at least one step (False: the episode ended at reset; its
        attempts count toward the budget, its reward stays out of the stop rule's window)."""
        self.stage_attempts += attempts
        self.stage_episodes += 1
        if acted:
            self.rewards.append(float(episode_reward))
        reason = ""
        if self.stop_rule():
            reason = "stop_rule"
        elif self.current.budget is not None and self.stage_attempts >= self.current.budget:
            reason = "budget"
        if not reason:
            return StageEvent(False, "", False)
        last = self.stage == len(self.cfg.stages) - 1
        self.history.append(
            {
                "stage": self.stage,
                "env": self.current.env,
                "objects": list(self.current.objects),
                "episodes": self.stage_episodes,
                "attempts": self.stage_attempts,
                "reason": reason,
            }
        )
        if last:
            if reason == "stop_rule" and not self.cfg.stop_at_last_stage:
                self.history.pop()  # keep training in the last stage until the total budget
                return StageEvent(False, "", False)
            self.done = True
            return StageEvent(False, reason, True)
        self.stage += 1
        self.stage_attempts = 0
        self.stage_episodes = 0
        self.rewards.clear()
        return StageEvent(True, reason, False)

    def state_dict(self) -> dict:
        """The curriculum's progress for a checkpoint (JSON-ready)."""
        return {
            "stage": self.stage,
            "stage_attempts": self.stage_attempts,
            "stage_episodes": self.stage_episodes,
            "rewards": list(self.rewards),
            "done": self.done,
            "history": list(self.history),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore the progress ``state_dict`` saved."""
        self.stage = int(d["stage"])
        self.stage_attempts = int(d["stage_attempts"])
        self.stage_episodes = int(d["stage_episodes"])
        self.rewards = deque((float(r) for r in d["rewards"]), maxlen=self.cfg.window)
        self.done = bool(d["done"])
        self.history = list(d["history"])

"""The paper's evaluation protocol, with common random numbers.

Protocol (Sec. V of the paper): the hole environment; for each object, ``trials`` (250) trials
whose initial error is uniform in x, y within +-5 mm and theta within +-10 deg; a trial ends on
success, divergence (12 mm / 15 deg) or after 15 attempts. Per object we report the success
rate with a Wilson 95 % interval and the mean number of attempts over the successful trials.

Common random numbers: the initial error, the env seed and the policy seed of trial ``i`` of
object ``o`` are derived from ``(seed, o, i)`` only, never from the policy or the trial order,
so every policy faces the same trials and a rerun of the same checkpoint and seed gives the
same table.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tactinsert import paper

# --------------------------------------------------------------------------- config and plan
# The env's arguments that ``make_env`` takes from the protocol's own fields, and one the
# protocol fixes: a sampled start that inserts at its first attempt (made in reset) is a success
# with no action, as in the paper's protocol, not drawn again.
PROTOCOL_ENV_KWARGS = frozenset(
    {"env", "objects", "obs_mode", "xy_range", "theta_range", "seed", "inserted_start"}
)


INSERTED_START = "report"


@dataclass
class EvalConfig:
    """The protocol's parameters; the defaults are the paper's."""

    objects: tuple[str, ...] = paper.TABLE_OBJECTS
    trials: int = paper.EVAL_TRIALS_PER_OBJECT
    seed: int = 0
    env: str = paper.EVAL_ENV
    xy_range: float = paper.EVAL_XY_RANGE  # m
    theta_range: float = paper.EVAL_THETA_RANGE  # rad
    max_attempts: int = paper.MAX_ATTEMPTS
    obs_mode: str | None = None  # None: the policy's own (``policy.obs_mode``), else "flow"
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.objects = tuple(self.objects)
        if not self.objects:
            raise ValueError("objects: expected at least one object name")
        if self.trials < 1:
            raise ValueError(f"trials: expected >= 1, got {self.trials}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts: expected >= 1, got {self.max_attempts}")
        check_seed(self.seed)
        own = sorted(set(self.env_kwargs) & PROTOCOL_ENV_KWARGS)
        if own:
            raise ValueError(
                f"env_kwargs: {own} are set by the protocol (EvalConfig's env, objects, "
                "xy_range, theta_range, seed, obs_mode; inserted_start is always "
                f"{INSERTED_START!r}); set those fields instead"
            )

    def protocol(self) -> dict[str, Any]:
        """What determines the trials (and so the comparability of two evaluations)."""
        d = asdict(self)
        d["objects"] = list(self.objects)
        return d


SEED_LIMIT = 2**32  # the trials' seed enters a SeedSequence as one 32-bit word


def check_seed(seed: int) -> int:
    """``seed`` if it is an integer in [0, 2**32), else ValueError (two seeds must never give
    the same trials)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed: expected an integer, got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"seed: expected 0 <= seed < 2**32, got {seed}")
    return int(seed)


def _name_key(name: str) -> int:
    """A stable 64-bit key of an object name (Python's ``hash`` is salted per process)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


@dataclass(frozen=True)
class TrialPlan:
    """The sampled trials of one object: initial errors (N, 3) and the seeds of each trial."""

    object: str
    errors: np.ndarray  # (N, 3) float64: x m, y m, theta rad
    env_seeds: np.ndarray  # (N,) int64, passed to env.reset(seed=...)
    policy_seeds: np.ndarray  # (N,) int64, passed to policy.reset(seed=...) where it has one


def sample_trials(
    object_name: str,
    trials: int,
    seed: int,
    xy_range: float = paper.EVAL_XY_RANGE,
    theta_range: float = paper.EVAL_THETA_RANGE,
) -> TrialPlan:
    """The trials of ``object_name``, a function of (seed, object name, trial index) only.

    Each trial has its own seed sequence, so the first k trials are the same whatever ``trials``
    is, and any single trial can be recomputed alone.
    """
    seed = check_seed(seed)
    key = _name_key(object_name)
    errors = np.empty((trials, 3), dtype=np.float64)
    env_seeds = np.empty(trials, dtype=np.int64)
    policy_seeds = np.empty(trials, dtype=np.int64)
    half = np.array([xy_range, xy_range, theta_range], dtype=np.float64)
    for i in range(trials):
        ss = np.random.SeedSequence([seed, key, i])
        rng = np.random.default_rng(ss)
        errors[i] = rng.uniform(-1.0, 1.0, size=3) * half
        s = ss.generate_state(2, dtype=np.uint32)
        env_seeds[i] = int(s[0]) & 0x7FFFFFFF
        policy_seeds[i] = int(s[1]) & 0x7FFFFFFF
    return TrialPlan(object_name, errors, env_seeds, policy_seeds)

"""tactinsert: tactile RL for peg insertion, after Dong et al. (ICRA 2021).

The hot paths (marker tracking, tactile sensor simulation) live in the Rust extension
``tactinsert._native``; this package holds the MuJoCo scenes, the Gymnasium environment,
the agents, training, evaluation and the command line.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("tactinsert")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]

# The Gymnasium env, by a string entry point so that importing tactinsert stays cheap. Gymnasium
# 1.x has no plugin loading: ``gym.make("tactinsert:tactinsert/Insertion-v0")`` imports this
# package first; the bare id needs ``import tactinsert``. The TimeLimit counts steps and the
# env's own truncation counts attempts, the reset's included (tactinsert.envs.insertion): with
# the default RewardConfig the env truncates after 14 steps, so this limit never cuts an episode
# first.
from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry as _registry

from tactinsert.envs.reward import RewardConfig as _RewardConfig

if "tactinsert/Insertion-v0" not in _registry:
    _register(
        id="tactinsert/Insertion-v0",
        entry_point="tactinsert.envs.insertion:InsertionEnv",
        max_episode_steps=_RewardConfig().max_attempts,
    )

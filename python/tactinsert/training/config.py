"""Every hyperparameter of a training run, one dataclass per concern, and the named configs.

Named configs (``get_config(name)``): ``rl_star`` (the paper's RL*: flow, bootstrap, frozen actor,
curriculum), ``sl`` (the SL baseline), ``rl_no_curriculum`` (hole only), ``rl_rgb`` (RGB input),
``rl_ft`` (F/T input and actor, hole directly). ``NAME_quick`` (or ``quick=True``) is the same
procedure at a demo-sized budget with SMALLER networks than the paper's (see ``QUICK_NETWORK``);
the full configs keep the paper's architecture.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tactinsert.agents.search import MAX_SWEEP_STEP_DEG
from tactinsert.agents.sl import RegressionConfig
from tactinsert.agents.td3 import TD3Config
from tactinsert.envs.reward import RewardConfig
from tactinsert.sim.objects import TRAINING_OBJECTS
from tactinsert.sim.scenes import ENVIRONMENTS


@dataclass
class TrainEnvConfig:
    """Which env and how: ``backend`` "sim" is ``tactinsert/Insertion-v0``, "fake" the synthetic
    stand-in of ``tactinsert.envs.fake`` (tests and benchmarks of the trainer alone)."""

    backend: str = "sim"
    obs_mode: str = "flow"  # "flow" | "rgb" | "ft"
    objects: tuple[str, ...] = TRAINING_OBJECTS
    xy_range: float = 0.006  # m, training error range (paper: +-6 mm)
    theta_range: float = math.radians(10.0)  # rad (paper: +-10 deg)
    kwargs: dict[str, Any] = field(default_factory=dict)  # extra env kwargs (sensor, physics)


@dataclass
class NetworkConfig:
    """Size knobs of the actor and critic. Defaults are the paper's tactile actor; ``actor`` is
    "tactile" (CNN + LSTM + MLP) or "ft" (LSTM + MLP)."""

    actor: str = "tactile"
    conv_channels: tuple[int, ...] = (32, 64, 64, 64)
    conv_kernels: tuple[int, ...] = (5, 3, 3, 3)  # the paper's kernels
    conv_strides: tuple[int, ...] = (2, 2, 1, 2)
    features: int = 512  # per-frame CNN features (paper: 512)
    lstm_hidden: int = 512  # paper: 2 layers of 512
    lstm_layers: int = 2
    mlp_hidden: tuple[int, ...] = (512, 256)  # paper: 512, 256
    critic_hidden: tuple[int, ...] = (256, 256)  # "a small MLP" of (error, action)
    # The critic also sees which environment a transition is from (a one-hot of the four, after
    # the error). Not in the paper, whose critic sees the error alone; with a curriculum its
    # replay holds the walls' transitions beside the hole's, where the same error and action
    # have other outcomes (docs/results.md, "Agents and training").
    critic_env: bool = False


# The paper's F/T actor is "a smaller RNN + MLP"; these are our sizes for it.
FT_NETWORK = NetworkConfig(actor="ft", lstm_hidden=128, lstm_layers=2, mlp_hidden=(128, 64))
# Demo-sized networks of the quick variants (NOT the paper's sizes; chosen for CPU speed).
QUICK_NETWORK = NetworkConfig(
    conv_channels=(16, 32, 32, 32), features=128, lstm_hidden=128, mlp_hidden=(128, 64)
)
QUICK_FT_NETWORK = NetworkConfig(actor="ft", lstm_hidden=64, lstm_layers=1, mlp_hidden=(64, 64))


@dataclass
class BootstrapConfig:
    """The SL bootstrap of the actor: random-policy attempts in ``env``, regression of the error."""

    enabled: bool = True
    env: str = "line_wall"
    attempts: int = 300  # paper: 300 data points of a random policy in the first environment
    heldout_attempts: int = 60  # extra attempts, only to measure the bootstrap's effect
    add_to_replay: bool = True  # the random transitions also seed the replay buffer
    regression: RegressionConfig = field(default_factory=RegressionConfig)


@dataclass
class CalibrationConfig:
    """After RL: per-output gains of the actor, measured on fresh attempts
    (``tactinsert.agents.calibration``; the reason is there). The attempts are episodes of the
    deterministic policy in the last curriculum stage, objects in turn; they are not RL data and
    not counted in ``budget`` (the run's summary reports them). Both rules are computed and
    recorded; ``method`` says which one is proposed: "regression" (the gains that fit the
    corrective action -error / ACTION_SCALE best, the rule of the SL fit) or "critic" (those the
    critic values most). The same episodes are then run with the proposed gains, which are
    adopted only if their mean return is higher (else the policy is the actor as trained).
    Regression is the default: it varies less between draws of episodes than the critic's rule;
    the check is there because a one-step fit can stop a policy whose steps help over several.
    With ``single_outputs``, a proposal that is not adopted is followed by each of its gains
    alone (the others left at 1) on the same episodes, and the one that returns most, if more
    than the actor as trained, is adopted. Last, a yaw sweep over the attempts
    (``yaw_sweep_deg``) is tried on top of the gains kept: the actors cannot read the yaw's
    sign, so they do not turn. Then, with ``xy_bound``, the hand's travel from an episode's
    start is bounded by the box where the training's errors put the target (``env.xy_range``
    turned by up to ``env.theta_range``: ``agents.search.bound_radius``) on top of what was
    kept, kept if it returns more. docs/results.md ("Agents and training") has the measurements."""

    # 0: no calibration, the policy is the actor as trained. Every choice is made on the same
    # episodes, paired; 240 because at 80 the choices of the sweep and the bound were chance.
    episodes: int = 240
    method: str = "regression"
    grid: int = 21  # gains tried per output, evenly spaced in [0, 1]
    sweeps: int = 3  # coordinate-ascent passes over the outputs
    single_outputs: bool = True  # a rejected proposal: try each of its gains alone
    # Steps (degrees) of a yaw sweep (offsets 0, +s, -s, +2s, -2s over the attempts) tried on
    # the same episodes with the gains kept; the one that returns most is kept if it returns
    # more than none (tactinsert.agents.search has the reason). Empty: no sweep.
    yaw_sweep_deg: tuple[float, ...] = (1.5, 2.0, 2.5)
    # Try the bound of the hand's travel (agents.search.XYBound, at bound_radius) on the same
    # episodes with the gains and sweep kept; kept if it returns more than without.
    xy_bound: bool = True

    def __post_init__(self) -> None:
        if self.method not in ("critic", "regression"):
            raise ValueError(
                f"calibration.method: expected 'critic' or 'regression', got {self.method!r}"
            )
        if not all(math.isfinite(d) and 0.0 < d <= MAX_SWEEP_STEP_DEG for d in self.yaw_sweep_deg):
            raise ValueError(
                f"calibration.yaw_sweep_deg: expected steps in (0, {MAX_SWEEP_STEP_DEG:g}] degrees "
                f"(a quarter of the unit action at most), got {self.yaw_sweep_deg}"
            )


# -- the curriculum's stop rule, derived from the reward ------------------------------------
#
# The paper's rule: a stage ends when the mean reward of the last 30 episodes is above a
# threshold and their std is below one. The paper gives neither the threshold nor the unit of e;
# at our reward scale (``tactinsert.envs.reward``: e = ||(x / 1 mm, y / 1 mm, theta / 1 deg)||, P = 1,
# R_s = 10, alpha = 1 on success, else 0) both numbers follow from the reward's definition:
#
# 1. An episode's return telescopes. The env makes the first attempt inside ``reset`` (no reward),
#    so an episode of k attempts has k - 1 steps and
#        G = sum_t (e_{t-1} - e_t - P + alpha_t R_s) = (e_0 - e_K) - (k - 1) P + R_s [success],
#    with e_0 the initial error and e_K the error at the last attempt.
# 2. Threshold. A policy that inserts every time in k* attempts without making the error worse
#    (e_K <= e_0) earns at least R_s - (k* - 1) P. With k* = 3 (the paper's RL* needs 2.3-5.4,
#    3.6 on average over the training objects) that is 10 - 2 = 8.0. A failure earns at most
#    e_0 - 12 - (k - 1) P when it leaves the bounds and e_0 - e_K - 14 P at truncation: about -15
#    (measured: -11 to -18 per stage, docs/benchmarks.md), so one failure in a window of 30 lowers
#    the mean by about 0.8; mean > 8 asks for (nearly) no failures and few attempts.
# 3. Std. In the paper's (presumably SI) units the shaping term e_0 - e_K is negligible beside P
#    and R_s, so "std below one" meant: every episode of the window succeeded and the number of
#    attempts varied by less than one (one P). Here the shaping term is not negligible: e_0 of
#    the training errors (x, y uniform in +-6 mm, theta in +-10 deg) has mean 7.20 and std 2.33,
#    a spread no policy controls. The same condition at our scale is therefore
#        std(G) < sqrt((1 P)^2 + Var(e_0) + Var(e_K)) <= sqrt(P^2 + 2 Var(e_0)) = 3.45
#    (e_K is at most as spread as e_0; the measured std of successful episodes at a fixed number
#    of attempts is 2.5-3.2 per stage). One failure in 30 episodes already gives a std of about
#    25 sqrt(1/30 * 29/30) = 4.5, so the std condition keeps the paper's meaning: no failure in
#    the window, stable attempts.
# 4. Episodes that end at the reset attempt (the object went in, or physics blew up, before the
#    policy acted) have G = 0 whatever the policy; they are 19-61 % of the episodes per stage of
#    the full RL* run and would pin the mean near zero and the std near 5. The rule looks only at
#    episodes in which the policy acted (``Curriculum.record(..., acted=...)``); their attempts
#    still count toward the stage budget.
# tests/test_training.py checks the rule against synthetic episodes built with tactinsert.envs.reward:
# it fires for a policy inserting in 2-3 attempts and does not for one with 15 % failures or
# one that needs 8-10 attempts.

TARGET_ATTEMPTS = 3  # k*: attempts per successful episode the stop rule asks for


def initial_error_moments(
    xy_range: float, theta_range: float, reward: RewardConfig | None = None, n: int = 60
) -> tuple[float, float]:
    """Mean and std of e_0 for errors uniform in [-xy, xy]^2 x [-theta, theta] (SI), by the
    midpoint rule on an n^3 grid (deterministic; 1e-3 accurate at n = 60)."""
    r = reward or RewardConfig()
    u = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    x = u * xy_range / r.xy_unit
    t = u * theta_range / r.theta_unit
    e = np.sqrt(x[:, None, None] ** 2 + x[None, :, None] ** 2 + t[None, None, :] ** 2)
    return float(e.mean()), float(e.std())


def success_return(
    attempts: int, reward: RewardConfig | None = None, shaping: float = 0.0
) -> float:
    """G of an episode that inserts at attempt ``attempts`` (the reset's attempt is 1) with
    e_0 - e_K = ``shaping``: R_s - (attempts - 1) P + shaping."""
    r = reward or RewardConfig()
    return r.success_bonus - (attempts - 1) * r.penalty + shaping


def stop_rule_max_std(
    xy_range: float,
    theta_range: float,
    reward: RewardConfig | None = None,
    attempt_spread: float = 1.0,
) -> float:
    """The paper's "std below one" at our reward scale: sqrt((spread P)^2 + 2 Var(e_0))."""
    r = reward or RewardConfig()
    _, sd = initial_error_moments(xy_range, theta_range, r)
    return math.sqrt((attempt_spread * r.penalty) ** 2 + 2.0 * sd**2)


STOP_THRESHOLD = success_return(TARGET_ATTEMPTS)  # 8.0
STOP_MAX_STD = round(stop_rule_max_std(0.006, math.radians(10.0)), 2)  # 3.45


@dataclass
class StageConfig:
    """One curriculum stage: an env, the objects drawn in it, a stop threshold and a budget.

    ``threshold``: the stop rule's mean-return bound, ``STOP_THRESHOLD`` = R_s - (3 - 1) P = 8.0
    (the derivation is above ``TARGET_ATTEMPTS``).
    """

    env: str
    objects: tuple[str, ...]
    budget: int | None = None  # attempts; None: no stage limit (only the total budget)
    threshold: float = STOP_THRESHOLD  # stop rule: mean return of the window above this ...


@dataclass
class CurriculumConfig:
    """The stages in order and the stop rule shared by all of them."""

    stages: tuple[StageConfig, ...] = ()
    window: int = 30  # episodes (in which the policy acted) in the stop rule's window (paper: 30)
    max_std: float = STOP_MAX_STD  # ... and their std below this (paper: one; see above)
    stop_at_last_stage: bool = True  # the stop rule in the last stage ends training


@dataclass
class ExplorationConfig:
    """How the actor acts and when it learns."""

    noise: float = 0.1  # Gaussian exploration noise std, action units
    frozen_episodes: int = 50  # paper: the actor is frozen for the first 50 episodes
    learning_starts: int = 64  # transitions in the replay before updates start
    updates_per_attempt: int = 1


@dataclass
class SLConfig:
    """The SL baseline: random-policy data in each env, then the error regression."""

    envs: tuple[str, ...] = ENVIRONMENTS
    attempts_per_env: int = 300
    heldout_attempts: int = 100
    regression: RegressionConfig = field(default_factory=lambda: RegressionConfig(epochs=40))


@dataclass
class RunConfig:
    """Bookkeeping: devices, threads, logs and checkpoints."""

    device: str = "cpu"
    # torch intra-op threads (0: torch's default). 1 because on the shared 2-core machine two
    # threads oversubscribe the cores and an update became 2-6x slower (docs/benchmarks.md).
    torch_threads: int = 1
    checkpoint_every: int = 10  # episodes between periodic checkpoints ...
    # ... and at least this many seconds since the last one. A paper-sized checkpoint (networks,
    # Adam, replay) is ~300 MB and took ~1.5 s to write; every 10 episodes of the wall stages
    # (1.4 attempts each) that was ~140 writes, ~200 s of a 32-minute RL* run. Stage changes,
    # Ctrl-C and the end always write one; resume is exact from any of them.
    checkpoint_min_seconds: float = 60.0
    tensorboard: bool = True
    replay_capacity: int = 0  # transitions; 0: the budget plus the bootstrap attempts


@dataclass
class TrainConfig:
    """A complete, resolvable training configuration."""

    name: str = "rl_star"
    algo: str = "td3"  # "td3" | "sl"
    seed: int = 0  # seeds torch, the trainer's numpy RNG and (per episode) the env
    budget: int = 3000  # total RL attempts (paper: about 3000); bootstrap attempts not counted
    # TD3 learns from every sampled transition under a mirror symmetry of its environment drawn
    # per row (``tactinsert.agents.symmetry``; flow and F/T); with algo "sl", the SL regression
    # from every batch row likewise (RL's bootstrap fit is not augmented). Not in the paper; on
    # in the named flow and F/T RL configs, off here so that a config of a run trained without
    # it, which lacks the key, reads as it was trained.
    augment_symmetry: bool = False
    env: TrainEnvConfig = field(default_factory=TrainEnvConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    td3: TD3Config = field(default_factory=TD3Config)
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    sl: SLConfig = field(default_factory=SLConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict[str, Any]:
        """The config as nested plain dicts (tuples stay tuples)."""
        return asdict(self)

    def to_json(self) -> str:
        """The config as indented JSON with sorted keys, the form of a run's ``config.json``."""
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """The config that ``to_dict`` (or ``config.json``) holds, nested dataclasses and tuples
        rebuilt; ValueError for a key the config does not have."""
        return _from_dict(cls, d)


def _from_dict(tp: Any, value: Any) -> Any:
    """Rebuild nested dataclasses and tuples from ``asdict``/JSON output, by the field types."""
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp)}
        unknown = set(value) - names
        if unknown:
            raise ValueError(f"config: unknown keys {sorted(unknown)} for {tp.__name__}")
        return tp(**{k: _from_dict(hints[k], v) for k, v in value.items()})
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        if value is None:
            return None
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return _from_dict(inner[0], value)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        item = args[0] if args else Any
        return tuple(_from_dict(item, v) for v in value)
    return value


# -- the named configs -----------------------------------------------------------------------


def curriculum_stages(
    objects: tuple[str, ...] = TRAINING_OBJECTS, scale: float = 1.0
) -> tuple[StageConfig, ...]:
    """The paper's curriculum: line wall with objects added one by one, then corner, U, hole.

    Stage budgets (attempts; the stop rule may end a stage earlier) follow the paper's account
    of its RL* run (Sec. V-A: 25 corner-wall episodes of 2 attempts, ~500 attempts in the U
    wall, ~2000 of its 3000 in the hole): 100 per line-wall stage (200 for all four objects),
    200 in the corner, 500 in the U, 1200 before the hole at ``scale=1``; the hole stage runs
    until the total budget.
    """

    def b(n: int) -> int:
        return max(1, round(n * scale))

    line = tuple(
        StageConfig("line_wall", objects[: i + 1], budget=b(100)) for i in range(len(objects))
    )
    line = line[:-1] + (dataclasses.replace(line[-1], budget=b(200)),)
    return line + (
        StageConfig("corner_wall", objects, budget=b(200)),
        StageConfig("u_wall", objects, budget=b(500)),
        StageConfig("hole", objects, budget=None),
    )


def hole_only(objects: tuple[str, ...] = TRAINING_OBJECTS) -> tuple[StageConfig, ...]:
    """A curriculum of one stage, the hole env with ``objects``, limited by the total budget
    alone (the configs without a curriculum)."""
    return (StageConfig("hole", objects, budget=None),)


def _rl_star() -> TrainConfig:
    return TrainConfig(
        name="rl_star",
        augment_symmetry=True,
        curriculum=CurriculumConfig(stages=curriculum_stages()),
    )


def _sl() -> TrainConfig:
    return TrainConfig(
        name="sl",
        algo="sl",
        budget=sum_sl_attempts(SLConfig()),
        bootstrap=BootstrapConfig(enabled=False),
        curriculum=CurriculumConfig(stages=hole_only()),
    )


def sum_sl_attempts(sl: SLConfig) -> int:
    """The attempts the SL baseline collects for training: ``attempts_per_env`` in each env."""
    return sl.attempts_per_env * len(sl.envs)


def _rl_no_curriculum() -> TrainConfig:
    return TrainConfig(
        name="rl_no_curriculum",
        augment_symmetry=True,
        curriculum=CurriculumConfig(stages=hole_only()),
    )


def _rl_rgb() -> TrainConfig:
    # No mirror images: the LEDs light the gel from one side, so a mirrored frame is not a frame
    # the sensor could give (``agents.symmetry``).
    return TrainConfig(
        name="rl_rgb",
        env=TrainEnvConfig(obs_mode="rgb"),
        curriculum=CurriculumConfig(stages=curriculum_stages()),
    )


def _rl_ft() -> TrainConfig:
    return TrainConfig(
        name="rl_ft",
        augment_symmetry=True,
        env=TrainEnvConfig(obs_mode="ft"),
        network=dataclasses.replace(FT_NETWORK),
        curriculum=CurriculumConfig(stages=hole_only()),
    )


CONFIGS = {
    "rl_star": _rl_star,
    "sl": _sl,
    "rl_no_curriculum": _rl_no_curriculum,
    "rl_rgb": _rl_rgb,
    "rl_ft": _rl_ft,
}
QUICK_BUDGET = 300


def quick(cfg: TrainConfig, budget: int = QUICK_BUDGET) -> TrainConfig:
    """The demo-sized variant: same procedure, smaller budgets and networks (not the paper's)."""
    ratio = budget / cfg.budget
    net = QUICK_FT_NETWORK if cfg.network.actor == "ft" else QUICK_NETWORK
    stages = cfg.curriculum.stages
    if len(stages) > 1:
        stages = curriculum_stages(cfg.env.objects, scale=ratio)
    sl = dataclasses.replace(cfg.sl, attempts_per_env=60, heldout_attempts=20)
    return dataclasses.replace(
        cfg,
        name=cfg.name + "_quick",
        budget=sum_sl_attempts(sl) if cfg.algo == "sl" else budget,
        network=dataclasses.replace(net),
        bootstrap=dataclasses.replace(
            cfg.bootstrap,
            attempts=100,
            heldout_attempts=30,
            regression=RegressionConfig(epochs=20),
        ),
        calibration=dataclasses.replace(cfg.calibration, episodes=30),
        curriculum=dataclasses.replace(cfg.curriculum, stages=stages, window=10),
        exploration=dataclasses.replace(cfg.exploration, frozen_episodes=5),
        sl=sl,
        td3=dataclasses.replace(cfg.td3, batch_size=32),
    )


def config_names() -> tuple[str, ...]:
    """The names ``get_config`` accepts: each named config, then each with ``_quick``."""
    return tuple(CONFIGS) + tuple(n + "_quick" for n in CONFIGS)


def get_config(name: str, quick_variant: bool = False) -> TrainConfig:
    """A named config (``NAME`` or ``NAME_quick``); ValueError listing the names otherwise."""
    base = name[: -len("_quick")] if name.endswith("_quick") else name
    if base not in CONFIGS:
        raise ValueError(f"config: expected one of {', '.join(config_names())}, got {name!r}")
    cfg = CONFIGS[base]()
    return quick(cfg) if (quick_variant or name.endswith("_quick")) else cfg

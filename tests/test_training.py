"""Training: configs, curriculum, trainer end to end on the fake env, resume, frozen phase."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import signal

import numpy as np
import pytest
import torch

from tactinsert.agents import SLPolicy, load_policy
from tactinsert.envs.fake import FakeInsertionEnv
from tactinsert.training import config as C
from tactinsert.training import read_metrics, train
from tactinsert.training.checkpoints import load_checkpoint
from tactinsert.training.curriculum import Curriculum
from tactinsert.training.metrics import METRIC_FIELDS
from tactinsert.training.trainer import Trainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(name: str, budget: int = 30, **over) -> C.TrainConfig:
    """A named config on the fake env with tiny networks and budgets (same procedure)."""
    cfg = C.get_config(name)
    n = cfg.network
    net = dataclasses.replace(
        n,
        conv_channels=(4, 4, 4, 4),
        features=16,
        lstm_hidden=16,
        lstm_layers=1,
        mlp_hidden=(16, 16),
        critic_hidden=(32, 32),
    )
    stages = cfg.curriculum.stages
    if len(stages) > 1:
        stages = C.curriculum_stages(scale=0.01)  # 1, 1, 1, 2, 2, 5 attempts, then the hole
    cfg = dataclasses.replace(
        cfg,
        budget=budget if cfg.algo == "td3" else cfg.budget,
        env=dataclasses.replace(cfg.env, backend="fake"),
        network=net,
        td3=dataclasses.replace(cfg.td3, batch_size=16),
        bootstrap=dataclasses.replace(
            cfg.bootstrap,
            attempts=20,
            heldout_attempts=10,
            regression=dataclasses.replace(cfg.bootstrap.regression, epochs=2),
        ),
        curriculum=dataclasses.replace(cfg.curriculum, stages=stages, window=5),
        exploration=dataclasses.replace(cfg.exploration, frozen_episodes=2, learning_starts=16),
        sl=dataclasses.replace(
            cfg.sl,
            attempts_per_env=10,
            heldout_attempts=8,
            regression=dataclasses.replace(cfg.sl.regression, epochs=2),
        ),
        calibration=dataclasses.replace(cfg.calibration, episodes=4, grid=5),
        run=dataclasses.replace(cfg.run, tensorboard=False, checkpoint_every=3),
    )
    return dataclasses.replace(cfg, **over)


# -- configs ---------------------------------------------------------------------------------
def test_named_configs_roundtrip_and_describe_the_paper() -> None:
    for name in C.config_names():
        cfg = C.get_config(name)
        assert C.TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg
    star = C.get_config("rl_star")
    envs = [s.env for s in star.curriculum.stages]
    assert envs == ["line_wall"] * 4 + ["corner_wall", "u_wall", "hole"]
    assert [len(s.objects) for s in star.curriculum.stages[:4]] == [1, 2, 3, 4]
    assert star.budget == 3000 and star.bootstrap.attempts == 300
    assert star.bootstrap.env == "line_wall" and star.exploration.frozen_episodes == 50
    assert star.curriculum.window == 30 and star.curriculum.max_std == C.STOP_MAX_STD
    assert all(s.threshold == C.STOP_THRESHOLD for s in star.curriculum.stages)
    assert star.td3.gamma == 0.99 and star.network.lstm_hidden == 512
    assert star.network.mlp_hidden == (512, 256) and star.network.conv_kernels == (5, 3, 3, 3)
    assert [s.env for s in C.get_config("rl_no_curriculum").curriculum.stages] == ["hole"]
    ft = C.get_config("rl_ft")
    assert ft.env.obs_mode == "ft" and ft.network.actor == "ft" and ft.bootstrap.enabled
    assert [s.env for s in ft.curriculum.stages] == ["hole"]
    assert C.get_config("rl_rgb").env.obs_mode == "rgb"
    # our mirror images: every TD3 config whose observation has them, and its quick variant
    for name in ("rl_star", "rl_no_curriculum", "rl_ft"):
        assert (
            C.get_config(name).augment_symmetry and C.get_config(name + "_quick").augment_symmetry
        )
    assert not C.get_config("rl_rgb").augment_symmetry and not C.get_config("sl").augment_symmetry
    assert not C.TrainConfig.from_dict({"name": "old_run"}).augment_symmetry
    assert C.get_config("sl").algo == "sl"
    q = C.get_config("rl_star_quick")
    assert q.budget == C.QUICK_BUDGET and q.network.lstm_hidden < 512
    with pytest.raises(ValueError, match="rl_star"):
        C.get_config("nope")
    with pytest.raises(ValueError, match="unknown keys"):
        C.TrainConfig.from_dict({"bogus": 1})


def test_curriculum_stop_rule_budget_and_end() -> None:
    cfg = C.CurriculumConfig(
        stages=(
            C.StageConfig("line_wall", ("cylinder",), budget=100, threshold=5.0),
            C.StageConfig("hole", ("cylinder",), budget=None, threshold=5.0),
        ),
        window=3,
        max_std=1.0,
    )
    cur = Curriculum(cfg)
    assert not cur.record(6.0, 2).advanced and not cur.record(6.5, 2).advanced  # window not full
    ev = cur.record(9.0, 2)  # mean 7.2 > 5 but std 1.3 > 1
    assert not ev.advanced
    ev = cur.record(6.0, 2)  # window 6.5, 9, 6: std 1.35
    assert not ev.advanced
    cur.record(6.2, 2)
    ev = cur.record(6.4, 2)  # window 6.0, 6.2, 6.4: mean 6.2, std 0.16
    assert ev.advanced and ev.reason == "stop_rule" and cur.current.env == "hole"
    assert len(cur.rewards) == 0 and cur.stage_attempts == 0
    for _ in range(3):
        ev = cur.record(7.0, 1)
    assert ev.done and cur.done
    # Stage budget.
    cur = Curriculum(cfg)
    ev = cur.record(-10.0, 100)
    assert ev.advanced and ev.reason == "budget"


def test_stop_rule_constants_follow_from_the_reward() -> None:
    from tactinsert.envs.reward import RewardConfig

    r = RewardConfig()
    assert C.STOP_THRESHOLD == r.success_bonus - (C.TARGET_ATTEMPTS - 1) * r.penalty == 8.0
    # e_0 of x, y ~ U(+-6 mm), theta ~ U(+-10 deg): E[e^2] = 2 * 36 / 3 + 100 / 3 exactly.
    mean, sd = C.initial_error_moments(0.006, np.radians(10.0))
    assert mean**2 + sd**2 == pytest.approx(2 * 36 / 3 + 100 / 3, rel=2e-3)
    rng = np.random.default_rng(0)
    e = np.linalg.norm(rng.uniform(-1, 1, (200_000, 3)) * [6.0, 6.0, 10.0], axis=1)
    assert mean == pytest.approx(e.mean(), abs=0.02) and sd == pytest.approx(e.std(), abs=0.02)
    assert C.STOP_MAX_STD == pytest.approx(np.sqrt(1.0 + 2 * sd**2), abs=0.01)


def _synthetic_episode(rng, p_success: float, attempts: tuple[int, int]) -> tuple[float, int]:
    """Return and attempts of one episode built with tactinsert.envs.reward: training errors, a
    success with probability ``p_success`` at an attempt in ``attempts`` (the reset's attempt is
    the first) ending inside 2 mm / 3 deg, else wandering errors until truncation."""
    from tactinsert.envs import reward as rwd

    cfg = rwd.RewardConfig()
    lim = np.array([0.006, 0.006, np.radians(10.0)])
    err = rng.uniform(-lim, lim)
    succeed = rng.uniform() < p_success
    k = int(rng.integers(attempts[0], attempts[1] + 1)) if succeed else cfg.max_attempts
    ret = 0.0
    for attempt in range(2, k + 1):
        last = attempt == k
        if succeed and last:
            new = rng.uniform(-1, 1, 3) * [0.002, 0.002, np.radians(3.0)]
        elif succeed:
            new = err * 0.6  # moving toward the hole
        else:
            new = np.clip(err + rng.normal(0, 1, 3) * lim * 0.3, -lim * 1.5, lim * 1.5)
        out = rwd.outcome(err, new, succeed and last, attempt, cfg)
        ret += out.reward
        err = new
        if out.terminated or out.truncated:
            return ret, attempt
    return ret, k


def _stop_rule_fires(p_success: float, attempts: tuple[int, int], episodes: int = 150) -> bool:
    cfg = C.CurriculumConfig(stages=(C.StageConfig("hole", ("cylinder",)),))
    cur = Curriculum(cfg)
    rng = np.random.default_rng(7)
    for _ in range(episodes):
        ret, k = _synthetic_episode(rng, p_success, attempts)
        if cur.record(ret, k).done:
            return True
    return False


def test_derived_stop_rule_fires_for_a_converged_policy_only() -> None:
    # Inserts every time in 2-3 attempts: the rule ends the stage.
    assert _stop_rule_fires(1.0, (2, 3))
    # 15 % failures (truncated episodes, about -15 each): the std condition holds it back.
    assert not _stop_rule_fires(0.85, (2, 3))
    # Always inserts, but needs 8-10 attempts: the mean condition holds it back.
    assert not _stop_rule_fires(1.0, (8, 10))
    # The paper's literal "std below one" never fires at this reward scale, even when converged.
    cfg = C.CurriculumConfig(stages=(C.StageConfig("hole", ("cylinder",)),), max_std=1.0)
    cur, rng = Curriculum(cfg), np.random.default_rng(7)
    assert not any(cur.record(*_synthetic_episode(rng, 1.0, (2, 3))).done for _ in range(150))


def test_episodes_ended_at_reset_stay_out_of_the_window() -> None:
    cfg = C.CurriculumConfig(
        stages=(C.StageConfig("line_wall", ("cylinder",), budget=1000), C.StageConfig("hole", ())),
        window=3,
    )
    cur = Curriculum(cfg)
    for _ in range(2):
        assert not cur.record(9.0, 2).advanced
        assert not cur.record(0.0, 1, acted=False).advanced  # inserted at reset: no policy step
    assert cur.stage_attempts == 6 and list(cur.rewards) == [9.0, 9.0]
    ev = cur.record(10.0, 2)
    assert ev.advanced and ev.reason == "stop_rule"
    # Counted in, the zeros would have kept the stage going (mean 6.3, std 4.5).
    cur = Curriculum(cfg)
    for r in (9.0, 0.0, 9.0, 0.0, 10.0):
        ev = cur.record(r, 2)
    assert not ev.advanced


# -- end to end ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["rl_star", "sl", "rl_no_curriculum", "rl_rgb", "rl_ft"])
def test_each_config_trains_end_to_end_on_the_fake_env(tmp_path, name) -> None:
    cfg = tiny(name, budget=25)
    run = train(cfg, tmp_path / name, progress=False)
    for f in ("config.json", "metrics.csv", "checkpoint.pt", "policy.pt", "summary.json"):
        assert (run / f).is_file(), f
    saved = C.TrainConfig.from_dict(json.loads((run / "config.json").read_text()))
    assert saved == cfg
    rows = read_metrics(run)
    assert rows and list(rows[0]) == list(METRIC_FIELDS)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["finished"]
    if cfg.algo == "td3":
        assert summary["attempts_total"] >= 25
        assert int(rows[-1]["attempts_total"]) == summary["attempts_total"]
        assert sum(int(r["attempts"]) for r in rows) == summary["attempts_total"]
        assert any(np.isfinite(float(r["critic_loss"])) for r in rows)
        assert (run / "bootstrap.json").is_file()
    else:
        assert (run / "sl.json").is_file()
        assert {r["stage_name"] for r in rows} == {f"sl:{e}" for e in cfg.sl.envs}
        sl = load_policy(run)
        assert isinstance(sl, SLPolicy)
        obs = np.random.default_rng(0).standard_normal((2, 12, 4, 24, 32)).astype(np.float32)
        # the same forward twice, then minus the action times the scale (float64) both ways
        np.testing.assert_array_equal(
            sl.predict_error(obs), -sl.act_batch(obs) * FakeInsertionEnv.ACTION_SCALE
        )
    pol = load_policy(run)
    shape = {"flow": (12, 4, 24, 32), "rgb": (12, 6, 48, 64), "ft": (32, 5)}[cfg.env.obs_mode]
    dtype = np.uint8 if cfg.env.obs_mode == "rgb" else np.float32
    a = pol.act(np.zeros(shape, dtype))
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)


def test_curriculum_runs_through_its_stages_in_order(tmp_path) -> None:
    run = train(tiny("rl_star", budget=60), tmp_path / "r", progress=False)
    rows = read_metrics(run)
    stages = [int(r["stage"]) for r in rows]
    assert stages == sorted(stages) and stages[-1] == 6  # reached the hole
    first_objs = {r["object"] for r in rows if r["stage"] == "0"}
    assert first_objs == {"cylinder"}
    assert {r["env"] for r in rows if r["stage"] == "4"} == {"corner_wall"}


def test_tensorboard_logs_are_written(tmp_path) -> None:
    cfg = tiny("rl_no_curriculum", budget=10)
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, tensorboard=True))
    run = train(cfg, tmp_path / "tb", progress=False)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for t in (
        "episode/reward",
        "episode/success",
        "episode/attempts",
        "curriculum/stage",
        "loss/critic_loss",
        "bootstrap/heldout_mse_before",
    ):
        assert t in tags, t


def _params(ck: dict) -> dict[str, torch.Tensor]:
    out = {}
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for k, v in ck["agent"][net].items():
            out[f"{net}.{k}"] = v
    for opt in ("actor_opt", "critic_opt"):
        for i, st in ck["agent"][opt]["state"].items():
            for k, v in st.items():
                out[f"{opt}.{i}.{k}"] = v
    return out


def test_resume_is_bit_for_bit(tmp_path) -> None:
    cfg = tiny("rl_star", budget=40)
    straight = train(cfg, tmp_path / "straight", progress=False)
    part = train(cfg, tmp_path / "part", budget=18, progress=False)
    assert load_checkpoint(part / "checkpoint.pt")["counters"]["attempts_total"] < 40
    resumed = train(cfg, tmp_path / "part", budget=40, resume=True, progress=False)
    a, b = load_checkpoint(straight / "checkpoint.pt"), load_checkpoint(resumed / "checkpoint.pt")
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys() and len(pa) > 20
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    assert a["counters"]["episode"] == b["counters"]["episode"]
    keys = (
        "episode",
        "attempts_total",
        "env",
        "object",
        "reward",
        "success",
        "stage",
        "critic_loss",
        "actor_loss",
    )
    ra, rb = read_metrics(straight), read_metrics(resumed)
    assert [[r[k] for k in keys] for r in ra] == [[r[k] for k in keys] for r in rb]
    assert a["replay"]["size"] == b["replay"]["size"]
    np.testing.assert_array_equal(a["replay"]["obs"], b["replay"]["obs"])
    # the part run calibrated at its end without disturbing the RNGs; both ends calibrated alike
    for k in ("gains", "q_before", "q_after", "points", "env_attempts"):
        assert a["calibration"][k] == b["calibration"][k], k


def test_training_is_deaf_to_random_draws_elsewhere_in_the_process(tmp_path, monkeypatch) -> None:
    """``tactinsert reproduce`` evaluates the previous policy in a thread beside the next
    training; whatever else in the process draws from torch's global generator while a run
    trains (here: every env step, and a policy loaded each step) must not change the run."""
    cfg = tiny("rl_star", budget=40)
    quiet = train(cfg, tmp_path / "quiet", progress=False)
    step = FakeInsertionEnv.step

    def noisy_step(self, action):
        torch.randn(13)
        load_policy(quiet)
        return step(self, action)

    monkeypatch.setattr(FakeInsertionEnv, "step", noisy_step)
    noisy = train(cfg, tmp_path / "noisy", progress=False)
    pa = _params(load_checkpoint(quiet / "checkpoint.pt"))
    pb = _params(load_checkpoint(noisy / "checkpoint.pt"))
    assert pa.keys() == pb.keys() and len(pa) > 20
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    keys = ("reward", "success", "critic_loss", "actor_loss")
    ra, rb = read_metrics(quiet), read_metrics(noisy)
    assert [[r[k] for k in keys] for r in ra] == [[r[k] for k in keys] for r in rb]


def test_critic_env_gives_the_critic_the_environment_of_each_transition(tmp_path) -> None:
    from tactinsert.sim.scenes import ENVIRONMENTS

    base = tiny("rl_star", budget=80)  # reaches the hole
    cfg = dataclasses.replace(base, network=dataclasses.replace(base.network, critic_env=True))
    run = train(cfg, tmp_path / "run", progress=False)
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["agent"]["critic"]["q1.0.weight"].shape[1] == 3 + len(ENVIRONMENTS) + 3
    rep = ck["replay"]
    n = int(rep["size"])
    states = rep["state"].numpy()
    which = states[:, 3:]
    assert np.all(which.sum(axis=1) == 1.0)  # exactly one environment per stored state
    # A transition's state and next state are in the same environment, and the curriculum's
    # environments all appear, in its order (the bootstrap's line wall first).
    s, s2 = states[rep["obs_idx"].numpy()[:n]], states[rep["next_idx"].numpy()[:n]]
    np.testing.assert_array_equal(s[:, 3:], s2[:, 3:])
    seen = [ENVIRONMENTS[i] for i in which.argmax(axis=1)]
    firsts = sorted(set(seen), key=seen.index)
    assert firsts == list(ENVIRONMENTS)
    # the error part is unchanged: the same as a run without the flag would store
    trainer = Trainer(base, tmp_path / "plain", progress=False)
    try:
        info = {"error": (0.001, -0.002, 0.05), "env": "u_wall"}
        plain = trainer.state_of(info)
    finally:
        trainer.close()
    trainer = Trainer(cfg, tmp_path / "flagged", progress=False)
    try:
        flagged = trainer.state_of(info)
    finally:
        trainer.close()
    np.testing.assert_array_equal(flagged[:3], plain)
    np.testing.assert_array_equal(flagged[3:], [0, 0, 1, 0])
    resumed = train(cfg, run, budget=90, resume=True, progress=False)  # a checkpoint resumes
    assert load_checkpoint(resumed / "checkpoint.pt")["counters"]["attempts_total"] >= 90


def test_symmetry_augmentation_stores_masks_and_augments_only_when_asked(tmp_path) -> None:
    from tactinsert.agents import symmetry

    plain = load_checkpoint(
        train(tiny("rl_star", budget=80, augment_symmetry=False), tmp_path / "p", progress=False)
        / "checkpoint.pt"
    )
    assert int(plain["replay"]["symmetries"].sum()) == 0
    cfg = tiny("rl_star", budget=80, augment_symmetry=True)
    ck = load_checkpoint(train(cfg, tmp_path / "a", progress=False) / "checkpoint.pt")
    rep = ck["replay"]
    n = int(rep["size"])
    masks = rep["symmetries"].numpy()[:n]
    # the bootstrap's line wall first, then the curriculum's environments in order: line (y
    # mirror), corner (none), U (y mirror), hole (all three)
    values = list(dict.fromkeys(masks.tolist()))
    assert values[0] == symmetry.mask_of("line_wall") and masks[-1] == symmetry.mask_of("hole")
    assert set(values) == {2, 0, 7}
    # the augmented run learned from other batches than the plain one
    assert not torch.equal(
        ck["agent"]["actor"]["head.0.weight"], plain["agent"]["actor"]["head.0.weight"]
    )
    with pytest.raises(ValueError, match="lighting is not mirror-symmetric"):
        cfg_rgb = tiny("rl_rgb", augment_symmetry=True)
        Trainer(cfg_rgb, tmp_path / "rgb", progress=False)


def test_sl_regression_sees_the_mirror_images_of_its_environments_when_asked(
    tmp_path, monkeypatch
) -> None:
    """augment_symmetry on the SL config: the regression gets each point's mask, by the env
    it was collected in (line, corner, U, hole: 2, 0, 2, 7); off, it gets none."""
    from tactinsert.agents import symmetry
    from tactinsert.training import trainer as trainer_mod

    seen: dict[str, np.ndarray | None] = {}
    real = trainer_mod.fit_regression

    def spy(*args, **kwargs):
        seen["masks"] = kwargs.get("symmetries")
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer_mod, "fit_regression", spy)
    cfg = tiny("sl", augment_symmetry=False)
    train(cfg, tmp_path / "plain", progress=False)
    assert seen["masks"] is None
    cfg = tiny("sl", augment_symmetry=True)
    run = train(cfg, tmp_path / "mirrored", progress=False)
    masks = seen["masks"]
    per_env = cfg.sl.attempts_per_env
    assert len(masks) >= per_env * len(cfg.sl.envs)  # at least one observation per attempt
    runs = [m for m, _ in itertools.groupby(masks.tolist())]  # one run per env, in order
    assert runs == [symmetry.mask_of(e) for e in cfg.sl.envs] == [2, 0, 2, 7]
    assert isinstance(load_policy(run), SLPolicy)


def test_policy_is_the_actor_scaled_by_the_calibrated_gains(tmp_path) -> None:
    from tactinsert.agents.sl import output_layer

    run = train(tiny("rl_no_curriculum", budget=30), tmp_path / "run", progress=False)
    ck = load_checkpoint(run / "checkpoint.pt")
    cal = json.loads((run / "calibration.json").read_text())
    assert cal == json.loads(json.dumps(ck["calibration"]))
    assert cal["episodes"] == 4 and cal["env"] == "hole" and cal["points"] > 0
    assert cal["method"] == "regression" and cal["proposed_gains"] == cal["regression_gains"]
    for rule in ("critic_gains", "regression_gains"):
        assert len(cal[rule]) == 3 and all(0.0 <= g <= 1.0 for g in cal[rule])
    assert json.loads((run / "summary.json").read_text())["calibration"]["gains"] == cal["gains"]
    trained, policy = ck["agent"]["actor"], torch.load(run / "policy.pt", weights_only=True)
    assert policy["meta"]["calibration_gains"] == cal["gains"]
    assert policy["meta"]["yaw_sweep_rad"] == cal["yaw_sweep_rad"]
    assert policy["meta"]["xy_bound_m"] == cal["xy_bound_m"]
    actor = load_policy(run).actor
    head = next(n for n, m in actor.named_modules() if m is output_layer(actor))
    g = torch.tensor(cal["gains"], dtype=torch.float32)
    for k, v in policy["actor"].items():
        if k == f"{head}.weight":
            torch.testing.assert_close(v, trained[k] * g[:, None])
        elif k == f"{head}.bias":
            torch.testing.assert_close(v, trained[k] * g)
        else:
            assert torch.equal(v, trained[k]), k
    # resuming the finished run neither trains nor calibrates again
    again = train(tiny("rl_no_curriculum", budget=30), run, resume=True, progress=False)
    assert load_checkpoint(again / "checkpoint.pt")["calibration"]["gains"] == cal["gains"]


def test_calibration_gains_by_regression_and_by_the_critic(tmp_path) -> None:
    from tactinsert import cli

    cfg = tiny("rl_no_curriculum", budget=30)
    run = train(cfg, tmp_path / "run", progress=False)
    cal = load_checkpoint(run / "checkpoint.pt")["calibration"]
    # the same attempts again (the trainer's episodes are reproducible): the gains that fit
    # the corrective action -state (the critic's state is error / ACTION_SCALE)
    trainer = Trainer(cfg, tmp_path / "again", progress=False)
    trainer.load(load_checkpoint(run / "checkpoint.pt"))
    r = trainer.calibration_attempts(cfg.calibration.episodes)
    states, actions = r.states, r.actions
    assert len(states) == cal["points"]
    # By hand: per output, the least-squares factor g of g * action ~ the corrective action
    # -state (the critic's state is error / ACTION_SCALE), clipped to [0, 1], solved by numpy's
    # lstsq. Both are float64 sums of n products: each off by at most n eps64 sum|a y| (and
    # sum a^2 likewise), so the gains agree to 4 n eps64 (sum|a y| / sum a^2 + 1).
    p = actions.astype(np.float64)
    y = np.clip(-states[:, :3], -1.0, 1.0).astype(np.float64)
    by_hand = [float(np.clip(np.linalg.lstsq(p[:, [k]], y[:, k])[0][0], 0, 1)) for k in range(3)]
    n, eps = len(p), np.finfo(np.float64).eps
    tol = 4 * n * eps * (np.abs(p * y).sum(0) / (p**2).sum(0) + 1)
    assert np.all(np.abs(np.asarray(cal["regression_gains"]) - by_hand) <= tol)
    assert cal["proposed_gains"] == cal["regression_gains"]
    # Every return recorded is that of the same episodes run again with its gains (the same
    # code path, run again in this process: bit for bit). Which of them is adopted is checked
    # on synthetic returns (test_calibration_decisions_on_synthetic_returns).
    v, tried = cal["validation"], cal["candidates"]
    assert v["return_trained"] == float(r.returns.mean())
    if tried:
        assert tried[0]["gains"] == cal["proposed_gains"]
        assert tried[0]["return"] == v["return_proposed"]
    else:
        assert cal["proposed_gains"] == [1.0, 1.0, 1.0] and not cal["adopted"]
    for t in tried:
        again = trainer.calibration_attempts(cfg.calibration.episodes, gains=np.asarray(t["gains"]))
        assert t["return"] == float(again.returns.mean())
    kept = np.asarray(cal["gains"]) if cal["adopted"] else None
    sweeps = cal["yaw_sweep_candidates"]
    assert [c["deg"] for c in sweeps] == list(cfg.calibration.yaw_sweep_deg)
    for c in sweeps:
        again = trainer.calibration_attempts(
            cfg.calibration.episodes, gains=kept, yaw_sweep=float(np.radians(c["deg"]))
        )
        assert c["return"] == float(again.returns.mean())
    # the x, y bound is tried at the half-width of the square of errors turned by up to
    # theta_range
    radius = cfg.env.xy_range * (math.cos(cfg.env.theta_range) + math.sin(cfg.env.theta_range))
    again = trainer.calibration_attempts(
        cfg.calibration.episodes,
        gains=kept,
        yaw_sweep=cal["yaw_sweep_rad"],
        xy_bound=radius,
    )
    assert cal["xy_bound_return"] == float(again.returns.mean())
    assert cal["xy_bound_m"] in (0.0, pytest.approx(radius))
    meta = torch.load(run / "policy.pt", weights_only=True)["meta"]
    assert meta["xy_bound_m"] == cal["xy_bound_m"]
    trainer.close()
    # the same run calibrated again by the critic, from the command line; no training
    before = load_checkpoint(run / "checkpoint.pt")
    assert cli.main(["calibrate", str(run), "--method", "critic", "--episodes", "3"]) == 0
    ck = load_checkpoint(run / "checkpoint.pt")
    new = ck["calibration"]
    assert new["method"] == "critic" and new["episodes"] == 3
    assert new["proposed_gains"] == new["critic_gains"]
    assert ck["config"]["calibration"]["method"] == "critic"
    assert json.loads((run / "calibration.json").read_text())["gains"] == new["gains"]
    policy = torch.load(run / "policy.pt", weights_only=True)
    assert policy["meta"]["calibration_gains"] == new["gains"]
    assert ck["counters"] == before["counters"]
    trained, was = _params(ck), _params(before)
    assert all(torch.equal(trained[k], was[k]) for k in was)
    # and without the sweep (the paper's memoryless policy): no step tried, none in the policy
    assert cli.main(["calibrate", str(run), "--episodes", "3", "--yaw-sweep-deg"]) == 0
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["calibration"]["yaw_sweep_candidates"] == []
    assert ck["calibration"]["yaw_sweep_rad"] == 0.0
    assert list(ck["config"]["calibration"]["yaw_sweep_deg"]) == []
    assert load_policy(run).sweep.step == 0.0
    # and without the bound
    assert cli.main(["calibrate", str(run), "--episodes", "3", "--no-xy-bound"]) == 0
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["calibration"]["xy_bound_return"] is None
    assert ck["calibration"]["xy_bound_m"] == 0.0
    assert ck["config"]["calibration"]["xy_bound"] is False
    assert load_policy(run).bound.radius == 0.0
    with pytest.raises(ValueError, match="calibration.method"):
        C.CalibrationConfig(method="oracle")
    with pytest.raises(ValueError, match="only RL runs"):
        from tactinsert.training import recalibrate

        recalibrate(train(tiny("sl"), tmp_path / "sl", progress=False))


def test_calibration_decisions_on_synthetic_returns(tmp_path, monkeypatch) -> None:
    # Synthetic returns on the same episodes: the actor as trained 1.0, the whole proposal
    # (0.3, 0, 0.5) 0.5, its gains alone 1.2 (x), 0.8 (y), 1.5 (theta): theta's alone is kept.
    import tactinsert.training.calibration as T
    from tactinsert.training.calibration import Rollouts

    cfg = tiny("rl_no_curriculum", budget=30)
    run = train(cfg, tmp_path / "run", progress=False)
    trainer = Trainer(cfg, tmp_path / "again", progress=False)
    trainer.load(load_checkpoint(run / "checkpoint.pt"))
    table = {
        (1.0, 1.0, 1.0): 1.0,
        (0.3, 0.0, 0.5): 0.5,
        (0.3, 1.0, 1.0): 1.2,
        (1.0, 0.0, 1.0): 0.8,
        (1.0, 1.0, 0.5): 1.5,
    }
    asked = []

    # then the yaw sweep on top of the gains kept: 1.5 deg 1.4, 2 deg 1.9, 2.5 deg 1.7 (with
    # the gains kept), and 0.9 / 0.95 / 0.7 with the actor as trained (the second trainer below);
    # last the x, y bound on top of both: 2.1 (kept: more than 1.9), and 0.99 with neither (not
    # kept: less than the actor as trained, 1.0)
    swept = {
        ((1.0, 1.0, 0.5), 1.5): 1.4,
        ((1.0, 1.0, 0.5), 2.0): 1.9,
        ((1.0, 1.0, 0.5), 2.5): 1.7,
        ((1.0, 1.0, 1.0), 1.5): 0.9,
        ((1.0, 1.0, 1.0), 2.0): 0.95,
        ((1.0, 1.0, 1.0), 2.5): 0.7,
    }
    bounded = {((1.0, 1.0, 0.5), 2.0): 2.1, ((1.0, 1.0, 1.0), 0.0): 0.99}
    asked, asked_bound = [], []

    def attempts(episodes, first=0, gains=None, yaw_sweep=0.0, xy_bound=0.0):
        g = (1.0, 1.0, 1.0) if gains is None else tuple(float(v) for v in gains)
        deg = round(float(np.degrees(yaw_sweep)), 9)
        if xy_bound:
            asked_bound.append((g, deg, xy_bound))
            ret = bounded[(g, deg)]
        else:
            asked.append((g, deg))
            ret = swept[(g, deg)] if deg else table[g]
        z = np.zeros((4, 3))
        return Rollouts(z, z, 4, np.full(2, ret), np.zeros(2, dtype=bool))

    monkeypatch.setattr(trainer, "calibration_attempts", attempts)
    monkeypatch.setattr(T, "fitted_gains", lambda a, t: np.array([0.3, 0.0, 0.5]))
    trainer.calibrate()
    cal = trainer.calibration
    policy = trainer.policy()
    trainer.close()
    assert asked == [(g, 0.0) for g in table] + [((1.0, 1.0, 0.5), d) for d in (1.5, 2.0, 2.5)]
    assert [c["gains"] for c in cal["candidates"]] == [list(g) for g in list(table)[1:]]
    assert cal["adopted"] and cal["gains"] == [1.0, 1.0, 0.5]
    assert cal["proposed_gains"] == [0.3, 0.0, 0.5]
    assert cal["validation"]["return_proposed"] == 0.5
    assert cal["return_kept"] == 1.5
    assert [(c["deg"], c["return"]) for c in cal["yaw_sweep_candidates"]] == [
        (1.5, 1.4),
        (2.0, 1.9),
        (2.5, 1.7),
    ]
    assert cal["yaw_sweep_rad"] == pytest.approx(np.radians(2.0))
    assert policy["meta"]["yaw_sweep_rad"] == pytest.approx(np.radians(2.0))
    # the square of errors turned by up to theta_range: its corners reach r (cos t + sin t)
    radius = cfg.env.xy_range * (math.cos(cfg.env.theta_range) + math.sin(cfg.env.theta_range))
    assert asked_bound == [((1.0, 1.0, 0.5), 2.0, pytest.approx(radius))]
    assert cal["return_before_bound"] == 1.9 and cal["xy_bound_return"] == 2.1
    assert cal["xy_bound_m"] == pytest.approx(radius)
    assert cal["xy_bound_m"] == policy["meta"]["xy_bound_m"]
    # without the fallback the proposal is simply rejected
    trainer = Trainer(
        dataclasses.replace(
            cfg, calibration=dataclasses.replace(cfg.calibration, single_outputs=False)
        ),
        tmp_path / "off",
        progress=False,
    )
    trainer.load(load_checkpoint(run / "checkpoint.pt"))
    monkeypatch.setattr(trainer, "calibration_attempts", attempts)
    trainer.calibrate()
    assert not trainer.calibration["adopted"] and trainer.calibration["gains"] == [1.0, 1.0, 1.0]
    # no sweep returns more than the actor as trained (1.0): none is kept
    assert trainer.calibration["yaw_sweep_rad"] == 0.0
    assert trainer.policy()["meta"]["yaw_sweep_rad"] == 0.0
    # nor the bound, which returns less than the actor as trained
    assert asked_bound[-1] == ((1.0, 1.0, 1.0), 0.0, pytest.approx(radius))
    assert trainer.calibration["xy_bound_m"] == 0.0
    assert trainer.policy()["meta"]["xy_bound_m"] == 0.0
    trainer.close()
    # a proposal that returns more than the actor as trained (1.3 > 1.0) is adopted at once, no
    # single gain tried; no sweep beats it (1.2, 1.1, 1.0), the bound does (1.4)
    table[0.3, 0.0, 0.5] = 1.3
    swept.update({((0.3, 0.0, 0.5), d): r for d, r in ((1.5, 1.2), (2.0, 1.1), (2.5, 1.0))})
    bounded[(0.3, 0.0, 0.5), 0.0] = 1.4
    trainer = Trainer(cfg, tmp_path / "adopt", progress=False)
    trainer.load(load_checkpoint(run / "checkpoint.pt"))
    monkeypatch.setattr(trainer, "calibration_attempts", attempts)
    trainer.calibrate()
    cal = trainer.calibration
    assert cal["adopted"] and cal["gains"] == [0.3, 0.0, 0.5]
    assert [c["gains"] for c in cal["candidates"]] == [[0.3, 0.0, 0.5]]
    assert cal["return_kept"] == 1.3 and cal["yaw_sweep_rad"] == 0.0
    assert cal["xy_bound_return"] == 1.4 and cal["xy_bound_m"] == pytest.approx(radius)
    trainer.close()
    with pytest.raises(ValueError, match="yaw_sweep_deg"):
        C.CalibrationConfig(yaw_sweep_deg=(2.0, 3.0))


def test_calibration_off_leaves_the_trained_actor(tmp_path) -> None:
    cfg = tiny("rl_ft", budget=10)
    cfg = dataclasses.replace(cfg, calibration=dataclasses.replace(cfg.calibration, episodes=0))
    run = train(cfg, tmp_path / "run", progress=False)
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["calibration"] is None and not (run / "calibration.json").exists()
    policy = torch.load(run / "policy.pt", weights_only=True)["actor"]
    assert all(torch.equal(policy[k], v) for k, v in ck["agent"]["actor"].items())


def test_frozen_phase_leaves_the_actor_unchanged(tmp_path) -> None:
    cfg = tiny("rl_no_curriculum", budget=30)
    cfg = dataclasses.replace(
        cfg,
        bootstrap=dataclasses.replace(cfg.bootstrap, enabled=False),
        exploration=dataclasses.replace(cfg.exploration, frozen_episodes=10**6),
    )
    fresh = Trainer(cfg, tmp_path / "fresh", progress=False)
    actor0 = {k: v.clone() for k, v in fresh.agent.actor.state_dict().items()}
    critic0 = {k: v.clone() for k, v in fresh.agent.critic.state_dict().items()}
    fresh.close()
    ck = load_checkpoint(train(cfg, tmp_path / "frozen", progress=False) / "checkpoint.pt")
    assert ck["agent"]["updates"] > 10
    for k, v in ck["agent"]["actor"].items():
        assert torch.equal(v, actor0[k]), k
    assert any(not torch.equal(v, critic0[k]) for k, v in ck["agent"]["critic"].items())
    # The same run without the freeze does change the actor (the check can fail).
    cfg2 = dataclasses.replace(
        cfg, exploration=dataclasses.replace(cfg.exploration, frozen_episodes=0)
    )
    ck2 = load_checkpoint(train(cfg2, tmp_path / "free", progress=False) / "checkpoint.pt")
    assert any(not torch.equal(v, actor0[k]) for k, v in ck2["agent"]["actor"].items())


def test_bootstrap_lowers_the_heldout_error(tmp_path) -> None:
    cfg = tiny("rl_star", budget=1)
    cfg = dataclasses.replace(
        cfg,
        bootstrap=dataclasses.replace(
            cfg.bootstrap,
            attempts=300,
            heldout_attempts=100,
            regression=dataclasses.replace(cfg.bootstrap.regression, epochs=15, lr=1e-3),
        ),
    )
    run = train(cfg, tmp_path / "b", progress=False)
    res = json.loads((run / "bootstrap.json").read_text())
    # 20 % of the 300 points (whole episodes) validate the early stopping and the shrinkage
    assert res["train_points"] + res["validation_points"] == 300 and res["heldout_points"] == 100
    assert 60 <= res["validation_points"] < 120
    assert res["best_epoch"] == int(np.argmin(res["validation_mse"]))
    # The fake line wall reveals x only: the x error must drop well below the untrained actor's.
    assert res["heldout_after"]["rmse_x_mm"] < 0.5 * res["heldout_before"]["rmse_x_mm"]
    assert res["heldout_after"]["mse"] < res["heldout_before"]["mse"]
    assert res["output_gains"][0] > 0.5  # x kept


def test_bootstrap_snapshot_is_the_actor_the_rl_phase_started_from(tmp_path) -> None:
    cfg = tiny("rl_star", budget=30)
    long = train(cfg, tmp_path / "long", progress=False)
    short = train(cfg, tmp_path / "short", budget=1, progress=False)  # frozen actor: no RL step
    snap = torch.load(long / "bootstrap_policy.pt", weights_only=True)["actor"]
    # the actor as trained (policy.pt is the calibrated one)
    stopped = load_checkpoint(short / "checkpoint.pt")["agent"]["actor"]
    final = torch.load(long / "policy.pt", weights_only=True)["actor"]
    assert all(torch.equal(snap[k], stopped[k]) for k in snap)
    assert any(not torch.equal(snap[k], final[k]) for k in snap)  # RL moved the actor on


def test_ctrl_c_stops_after_the_episode_with_a_usable_checkpoint(tmp_path, monkeypatch) -> None:
    cfg = tiny("rl_no_curriculum", budget=80)  # more than the 4 episodes it is stopped after
    original = Trainer.run_episode

    def interrupted(self):
        row = original(self)
        if self.episode == 4:
            os.kill(os.getpid(), signal.SIGINT)  # the real signal path: the handler sets a flag
        return row

    monkeypatch.setattr(Trainer, "run_episode", interrupted)
    handler_before = signal.getsignal(signal.SIGINT)
    run = train(cfg, tmp_path / "c", progress=False)
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["counters"]["episode"] == 4 and not ck["counters"]["finished"]
    assert len(read_metrics(run)) == 4
    assert signal.getsignal(signal.SIGINT) is handler_before  # the trainer restored it
    monkeypatch.setattr(Trainer, "run_episode", original)
    train(cfg, run, resume=True, progress=False)
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["counters"]["finished"] and ck["counters"]["attempts_total"] >= 40


def test_sigterm_to_the_cli_stops_a_training_like_ctrl_c(tmp_path, monkeypatch, capsys) -> None:
    import tactinsert.training
    from tactinsert import cli

    monkeypatch.setattr(tactinsert.training, "get_config", lambda name: tiny("rl_ft", 80))
    original = Trainer.run_episode

    def terminated(self):
        row = original(self)
        if self.episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)  # a scheduler's stop, a CI timeout
        return row

    monkeypatch.setattr(Trainer, "run_episode", terminated)
    out = tmp_path / "t"
    assert cli.main(["train", "--config", "rl_ft", "--out", str(out), "--no-progress"]) == 130
    assert "--resume" in capsys.readouterr().out  # says how to continue
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck["counters"]["episode"] == 3 and not ck["counters"]["finished"]


def test_cli_train_and_resume(tmp_path, monkeypatch) -> None:
    import tactinsert.training
    from tactinsert import cli

    monkeypatch.setattr(tactinsert.training, "get_config", lambda name: tiny("rl_ft", 10))
    out = tmp_path / "cli"
    assert cli.main(["train", "--config", "rl_ft", "--out", str(out), "--no-progress"]) == 0
    assert (
        cli.main(
            [
                "train",
                "--config",
                "rl_ft",
                "--out",
                str(out),
                "--budget",
                "20",
                "--resume",
                "--no-progress",
            ]
        )
        == 0
    )
    assert load_checkpoint(out / "checkpoint.pt")["counters"]["attempts_total"] >= 20
    assert (
        cli.main(
            [
                "train",
                "--config",
                "rl_ft",
                "--out",
                str(tmp_path / "none"),
                "--resume",
                "--no-progress",
            ]
        )
        == 1
    )

"""The evaluation protocol against a fake env with known dynamics (fast; no MuJoCo).

The fake follows the real env's contract (``tactinsert/env.py``): its spaces and info keys;
``reset`` makes the FIRST attempt at the initial error (done at reset if that inserts); a step
moves the gripper by ``action * SCALE`` in its own frame (yaw = theta; ``frame="target"``: in
the target frame), terminates without an attempt when the error leaves 12 mm / 15 deg, else
attempts again. An attempt inserts iff |x|, |y| <= CLEAR and |theta| <= CLEAR_TH. Seeded
noise (``noise > 0``) perturbs each move. The observation encodes the error, so a fake
"learned" policy can read it.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from tactinsert import paper
from tactinsert.agents import policy_payload
from tactinsert.agents.baselines import OraclePolicy, RandomPolicy, ZeroPolicy, make_scripted
from tactinsert.evaluation import runner as ev
from tactinsert.evaluation.protocol import EvalConfig, sample_trials
from tactinsert.evaluation.results import TRIAL_FIELDS, load_result
from tactinsert.evaluation.statistics import mcnemar_exact, paired_comparison, wilson_interval
from tactinsert.evaluation.tables import markdown_table
from tactinsert.sim import objects

SCALE = np.array([0.004, 0.004, math.radians(8.0)])
CLEAR = 0.0015
CLEAR_TH = math.radians(3.0)


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


class FakeInsertionEnv(gym.Env):
    """Contract-shaped stand-in for tactinsert/Insertion-v0 (flow mode)."""

    def __init__(self, noise: float = 0.0, obs_mode: str = "flow", frame: str = "gripper") -> None:
        self.observation_space = gym.spaces.Box(-50, 50, (12, 4, 24, 32), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (3,), np.float32)
        self.noise = noise
        self.obs_mode = obs_mode
        self.frame = frame
        self.resets: list[tuple[int | None, tuple[float, ...], str]] = []
        self.error = np.zeros(3)
        self.attempts = 0
        self.obj = "cylinder"
        self.done_at_reset = False

    def _obs(self) -> np.ndarray:
        o = np.zeros(self.observation_space.shape, np.float32)
        o[0, :3, 0, 0] = self.error / SCALE
        return o

    def _info(self, success: bool = False) -> dict:
        return {
            "error": self.error.copy(),
            "success": success,
            "attempts": self.attempts,
            "object": self.obj,
            "env": "hole",
            "blocked": not success,
            "blocked_truth": not success,
            "unstable": False,
            "done_at_reset": self.done_at_reset,
        }

    def _attempt(self) -> bool:
        self.attempts += 1
        e = self.error
        return bool(abs(e[0]) <= CLEAR and abs(e[1]) <= CLEAR and abs(e[2]) <= CLEAR_TH)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "error" in options:
            self.error = np.asarray(options["error"], np.float64).copy()
        else:
            self.error = self.np_random.uniform(-1, 1, 3) * np.array([0.005, 0.005, 0.17])
        self.obj = options.get("object", self.obj)
        self.attempts = 0
        self.resets.append((seed, tuple(self.error), self.obj))
        ok = self._attempt()
        self.done_at_reset = ok
        return self._obs(), self._info(ok)

    def step(self, action):
        if self.done_at_reset:
            return self._obs(), 0.0, True, False, self._info(True)
        d = np.clip(np.asarray(action, np.float64), -1, 1) * SCALE
        if self.frame == "gripper":
            d[:2] = _rot(self.error[2]) @ d[:2]
        self.error = self.error + d
        if self.noise:
            self.error += self.np_random.normal(0, self.noise, 3) * np.array([1e-3, 1e-3, 0.02])
        out = abs(self.error[0]) > 0.012 or abs(self.error[1]) > 0.012
        out = out or abs(self.error[2]) > math.radians(15)
        ok = False if out else self._attempt()
        term = ok or out
        trunc = (not term) and self.attempts >= 15
        return self._obs(), (10.0 if ok else -1.0), term, trunc, self._info(ok)


class FakeLearnedPolicy:
    """Reads the error encoded in the observation and corrects ``gain`` of it."""

    obs_mode = "flow"

    def __init__(self, gain: float = 0.6) -> None:
        self.gain = gain

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(-self.gain * obs[0, :3, 0, 0], -1, 1).astype(np.float32)


def fake_factory(noise: float = 0.0, envs: list | None = None, frame: str = "gripper"):
    def make(obs_mode: str, cfg: EvalConfig) -> FakeInsertionEnv:
        env = FakeInsertionEnv(noise=noise, obs_mode=obs_mode, frame=frame)
        if envs is not None:
            envs.append(env)
        return env

    return make


SMALL = dict(objects=("cylinder", "cuboid", "charger"), trials=12, seed=3)


# ------------------------------------------------------------------ statistics
def test_wilson_matches_hand_computation():
    # 8 of 10 at 95 %: z = 1.959964, z^2/n = 0.384146; centre = (0.8 + 0.192073) / 1.384146
    # = 0.716745; half = z * sqrt(0.016 + 0.0096036) / 1.384146 = 0.226572.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.490162, abs=1e-5)
    assert hi == pytest.approx(0.943318, abs=1e-5)
    # 0 of n: lower 0, upper z^2 / (n + z^2).
    z2 = 1.959963984540054**2
    lo0, hi0 = wilson_interval(0, 250)
    assert lo0 == 0.0 and hi0 == pytest.approx(z2 / (250 + z2), rel=1e-9)
    # Mirror symmetry: (k, n) <-> (n - k, n).
    lo1, hi1 = wilson_interval(243, 250)
    lo2, hi2 = wilson_interval(7, 250)
    assert lo1 == pytest.approx(1 - hi2) and hi1 == pytest.approx(1 - lo2)
    # A wider interval at higher confidence, and the point estimate inside.
    l99, h99 = wilson_interval(8, 10, 0.99)
    assert l99 < lo < 0.8 < hi < h99
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


# ------------------------------------------------------------------ trial sampling
def test_sampled_trials_follow_protocol_and_depend_only_on_seed_object_index():
    a = sample_trials("cuboid", 250, seed=0)
    assert a.errors.shape == (250, 3)
    assert np.all(np.abs(a.errors[:, :2]) <= paper.EVAL_XY_RANGE)
    assert np.all(np.abs(a.errors[:, 2]) <= paper.EVAL_THETA_RANGE)
    # Uniform over the range: it is filled to near the edges and centred.
    assert np.abs(a.errors[:, :2]).max() > 0.95 * paper.EVAL_XY_RANGE
    assert np.abs(a.errors[:, 2]).max() > 0.95 * paper.EVAL_THETA_RANGE
    assert np.all(np.abs(a.errors.mean(0) / [0.005, 0.005, paper.EVAL_THETA_RANGE]) < 0.15)
    b = sample_trials("cuboid", 250, seed=0)
    np.testing.assert_array_equal(a.errors, b.errors)
    np.testing.assert_array_equal(a.env_seeds, b.env_seeds)
    # Prefix-stable: 40 trials are the first 40 of 250.
    c = sample_trials("cuboid", 40, seed=0)
    np.testing.assert_array_equal(c.errors, a.errors[:40])
    # Other objects and other seeds give other trials.
    assert not np.allclose(sample_trials("cylinder", 40, 0).errors, c.errors)
    assert not np.allclose(sample_trials("cuboid", 40, 1).errors, c.errors)
    assert len(set(a.env_seeds.tolist())) == 250


# ------------------------------------------------------------------ the loop
def test_common_random_numbers_across_policies():
    cfg = EvalConfig(**SMALL)
    envs_a: list = []
    envs_b: list = []
    ra = ev.evaluate(
        FakeLearnedPolicy(0.6), cfg, env_factory=fake_factory(0.5, envs_a), progress=False
    )
    rb = ev.evaluate(RandomPolicy(), cfg, env_factory=fake_factory(0.5, envs_b), progress=False)
    # The env saw the same resets (seed, initial error, object), in the same order.
    assert envs_a[0].resets == envs_b[0].resets
    assert len(envs_a[0].resets) == 3 * 12
    xa = [(t.object, t.x0, t.y0, t.theta0, t.env_seed) for t in ra.trials]
    xb = [(t.object, t.x0, t.y0, t.theta0, t.env_seed) for t in rb.trials]
    assert xa == xb
    # ... and they are the sampled plan, whatever the policy is.
    plan = sample_trials("cuboid", 12, 3)
    got = np.array([[t.x0, t.y0, t.theta0] for t in ra.trials if t.object == "cuboid"])
    np.testing.assert_array_equal(got, plan.errors)
    # The first attempt (in reset, before any action) is the same for both.
    assert [o.first_attempt for o in ra.objects] == [o.first_attempt for o in rb.objects]
    # Results differ (the policies differ), so the test can tell CRN from identical behaviour.
    assert [t.success for t in ra.trials] != [t.success for t in rb.trials]


def test_evaluation_is_reproducible_bytes(tmp_path):
    cfg = EvalConfig(**SMALL)
    outs = []
    for k in range(2):
        res = ev.evaluate(RandomPolicy(seed=k), cfg, env_factory=fake_factory(0.7), progress=False)
        outs.append(res.write(tmp_path / f"run{k}"))
    for key in ("trials", "summary_csv", "table"):
        assert outs[0][key].read_bytes() == outs[1][key].read_bytes(), key
    # A different seed gives a different table.
    res = ev.evaluate(
        RandomPolicy(),
        EvalConfig(**{**SMALL, "seed": 4}),
        env_factory=fake_factory(0.7),
        progress=False,
    )
    p = res.write(tmp_path / "other")
    assert p["trials"].read_bytes() != outs[0]["trials"].read_bytes()


def test_zero_policy_succeeds_exactly_where_the_initial_error_fits():
    cfg = EvalConfig(objects=("cylinder",), trials=200, seed=0, xy_range=0.002, theta_range=0.07)
    res = ev.evaluate(ZeroPolicy(), cfg, env_factory=fake_factory(0.0), progress=False)
    plan = sample_trials("cylinder", 200, 0, 0.002, 0.07)
    fits = (np.abs(plan.errors[:, 0]) <= CLEAR) & (np.abs(plan.errors[:, 1]) <= CLEAR)
    fits &= np.abs(plan.errors[:, 2]) <= CLEAR_TH
    assert 0 < fits.sum() < 200
    r = res.objects[0]
    assert r.successes == fits.sum() and r.success_rate == pytest.approx(fits.mean())
    assert r.first_attempt == fits.sum()  # all at the reset's attempt
    assert r.mean_attempts == 1.0
    assert (r.ci_low, r.ci_high) == pytest.approx(wilson_interval(int(fits.sum()), 200))
    # Every failure ran to the 15-attempt limit.
    assert all(
        t.attempts == 15 and t.outcome == "max_attempts" for t in res.trials if not t.success
    )
    assert r.max_attempts == 200 - fits.sum()


def test_oracle_inserts_in_the_attempts_its_reach_needs():
    cfg = EvalConfig(objects=("cuboid", "paper_box"), trials=30, seed=1, xy_range=0.011)
    oracle = OraclePolicy(action_scale=SCALE, frame="target")
    res = ev.evaluate(oracle, cfg, env_factory=fake_factory(frame="target"), progress=False)
    assert all(r.success_rate == 1.0 for r in res.objects)
    # The reset's attempt, then k moves of reach SCALE: the fewest k with |e| - k * reach
    # within the clearance in every axis (errors up to 11 mm here, so 1 + 1..3 attempts).
    counts = set()
    lim = [CLEAR, CLEAR, CLEAR_TH]
    for t in res.trials:
        e = np.abs([t.x0, t.y0, t.theta0])
        need = 1 + next(k for k in range(16) if np.all(np.maximum(e - k * SCALE, 0) <= lim))
        assert t.attempts == need
        counts.add(need)
    assert {2, 3, 4} <= counts <= {1, 2, 3, 4}
    with pytest.raises(ValueError, match="info"):
        oracle.act(np.zeros(1), None)


def test_gripper_frame_oracle_corrects_in_one_move_where_the_target_frame_one_does_not():
    # Errors within one action's reach: the gripper-frame oracle needs exactly reset + 1 move.
    cfg = EvalConfig(objects=("cuboid",), trials=40, seed=2, xy_range=0.0025)
    good = ev.evaluate(OraclePolicy(SCALE), cfg, env_factory=fake_factory(), progress=False)
    assert good.objects[0].success_rate == 1.0
    assert {t.attempts for t in good.trials if abs(t.theta0) > CLEAR_TH} == {2}
    moved = [t for t in good.trials if t.attempts == 2]
    assert moved and all(abs(t.x_final) < 1e-8 and abs(t.y_final) < 1e-8 for t in moved)
    # The target-frame oracle leaves the rotation's residual |(R(theta) - I) e_xy| behind.
    naive = OraclePolicy(SCALE, frame="target")
    bad = ev.evaluate(naive, cfg, env_factory=fake_factory(), progress=False)
    for g, b in zip(good.trials, bad.trials, strict=True):
        if g.attempts == 2 and b.attempts == 2:
            want = np.hypot(*((_rot(g.theta0) - np.eye(2)) @ [g.x0, g.y0]))
            # the oracle's move goes through a float32 action (rel eps32 / 2 per component)
            # before the float64 rotation: rel 1e-6 = 8 eps32
            assert np.hypot(b.x_final, b.y_final) == pytest.approx(want, rel=1e-6)


def test_diverging_policy_is_recorded_as_diverged_with_mean_attempts_nan():
    class Away:
        def act(self, obs):
            return np.sign(obs[0, :3, 0, 0] + 1e-9).astype(np.float32)

    cfg = EvalConfig(objects=("hexagon",), trials=10, seed=5, theta_range=0.2)
    res = ev.evaluate(Away(), cfg, env_factory=fake_factory(), progress=False)
    fits = [
        abs(t.x0) <= CLEAR and abs(t.y0) <= CLEAR and abs(t.theta0) <= CLEAR_TH for t in res.trials
    ]
    assert not any(fits)  # with this seed none inserts at the reset's attempt
    assert all(t.outcome == "diverged" and not t.success for t in res.trials)
    assert res.objects[0].diverged == 10 and math.isnan(res.objects[0].mean_attempts)
    assert "– " in markdown_table([res]) or "/ –" in markdown_table([res])


def test_protocol_cap_applies_even_if_env_never_truncates():
    class NoTrunc(FakeInsertionEnv):
        def step(self, action):
            o, r, term, _, info = super().step(action)
            return o, r, term, False, info

    cfg = EvalConfig(objects=("cylinder",), trials=5, seed=0, max_attempts=4, xy_range=0.01)
    res = ev.evaluate(ZeroPolicy(), cfg, env_factory=lambda m, c: NoTrunc(), progress=False)
    assert max(t.attempts for t in res.trials) == 4


def test_write_and_load_round_trip_and_table_contents(tmp_path):
    cfg = EvalConfig(**SMALL)
    res = ev.evaluate(
        FakeLearnedPolicy(), cfg, name="rl_star", env_factory=fake_factory(0.5), progress=False
    )
    paths = res.write(tmp_path)
    back = load_result(tmp_path)
    assert back.policy == "rl_star" and back.config == cfg
    assert repr(back.objects) == repr(res.objects)  # repr: NaN == NaN
    assert back.trials == res.trials  # floats survive exactly (written with repr)
    with paths["trials"].open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 36 and set(rows[0]) == set(TRIAL_FIELDS)
    md = markdown_table([res], with_paper=True)
    assert "| RL* | ours |" in md and "| | paper | 97.1 / 2.96 |" in md.replace("|  |", "| |")
    assert "Phone charger" in md and "96.8 / 2.55" in md  # the paper's charger cell


def test_scripted_names_and_errors():
    assert isinstance(make_scripted("zero"), ZeroPolicy)
    pol, name, src = ev.load_any("scripted:oracle")
    assert name == "oracle" and isinstance(pol, OraclePolicy) and src == {"scripted": "oracle"}
    with pytest.raises(ValueError):
        make_scripted("nope")
    with pytest.raises(FileNotFoundError):
        ev.load_any("/no/such/run")
    with pytest.raises(ValueError):
        EvalConfig(trials=0)


def test_a_seed_outside_32_bits_is_refused_not_folded():
    """The seed is one 32-bit word of the trials' seed sequence: s and s + 2**32 would give the
    same trials, so anything outside [0, 2**32) is an error, at the config and at sampling."""
    top = sample_trials("cuboid", 3, 2**32 - 1)
    assert not np.allclose(top.errors, sample_trials("cuboid", 3, 0).errors)
    for bad in (-1, 2**32, 2**32 + 5, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            EvalConfig(seed=bad)
        with pytest.raises(ValueError, match="seed"):
            sample_trials("cuboid", 3, bad)
    assert EvalConfig(seed=np.int64(7)).seed == 7


def test_random_policy_is_reseeded_per_trial():
    p = RandomPolicy()
    p.reset(seed=5)
    a = [p.act(None) for _ in range(3)]
    p.reset(seed=5)
    assert all(np.array_equal(x, p.act(None)) for x in a)
    assert np.all(np.abs(a) <= 1)


def _tex_table(tex: Path) -> list[tuple[list[float], list[float]]]:
    """(success %, attempts) rows of Table I parsed from the paper's LaTeX source."""
    text = tex.read_text()
    body = text[text.index("\\label{tab:result}") : text.index("\\end{tabular}")]
    succ, att = [], []
    for line in body.splitlines():
        cells = line.split("&")
        if len(cells) < 10 or not ("Success" in cells[1] or "Attempt" in cells[1]):
            continue
        nums = [float(re.sub(r"[^0-9.]", "", c)) for c in cells[2:10]]
        (succ if "Success" in cells[1] else att).append(nums)
    return list(zip(succ, att, strict=True))


def test_paper_table_matches_the_tex_and_objects_module(paper_tex: Path):
    rows = _tex_table(paper_tex)
    order = [*paper.POLICIES, "rl_srl"]
    assert len(rows) == len(order)
    for name, (succ, att) in zip(order, rows, strict=True):
        row = {**paper.TABLE_I, **paper.TABLE_I_EXTRA}[name]
        assert [row[o].success for o in paper.TABLE_OBJECTS] == succ, name
        assert [row[o].attempts for o in paper.TABLE_OBJECTS] == att, name
    t = paper.TABLE_I
    assert set(t) == set(paper.POLICIES)
    assert paper.paper_mean_success("rl_star", paper.TRAINING_OBJECTS) == pytest.approx(95.45)
    assert paper.paper_mean_success("rl_star", paper.NOVEL_OBJECTS) == pytest.approx(86.1)
    assert t["sl"]["charger"].success == 42.46 and t["rl_ft"]["cylinder"].attempts == 1.82
    assert paper.TRAINING_OBJECTS == tuple(objects.TRAINING_OBJECTS)
    assert paper.NOVEL_OBJECTS == tuple(objects.NOVEL_OBJECTS)


def _write_tiny_flow_checkpoint(path, **meta):
    """A small random flow actor (seed 0) in the agents' real checkpoint format."""
    from tactinsert.agents.networks import ActorSpec, build_actor

    torch.manual_seed(0)
    spec = ActorSpec(
        obs_shape=(12, 4, 24, 32),
        conv_channels=(4, 4, 4, 4),
        features=16,
        lstm_hidden=16,
        lstm_layers=1,
        mlp_hidden=(16, 16),
    )
    torch.save(policy_payload(build_actor(spec), spec, obs_mode="flow", **meta), path)


def test_same_checkpoint_and_seed_give_the_same_table(tmp_path):
    """Through the agents' real checkpoint format and load_policy (a small random actor)."""
    run = tmp_path / "run"
    run.mkdir()
    _write_tiny_flow_checkpoint(run / "policy.pt")
    cfg = EvalConfig(objects=("cylinder", "cuboid"), trials=5, seed=11)
    tables = []
    for k in range(2):
        pol, name, src = ev.load_any(run)
        assert src["sha256"] == ev.file_sha256(run / "policy.pt") and src["obs_mode"] == "flow"
        res = ev.evaluate(pol, cfg, name=name, env_factory=fake_factory(0.5), progress=False)
        paths = res.write(tmp_path / f"eval{k}")
        tables.append((paths["table"].read_bytes(), paths["trials"].read_bytes()))
    assert tables[0] == tables[1]


def test_mcnemar_exact_matches_hand_computation():
    # b=8, c=1: p = 2 * (C(9,0) + C(9,1)) / 2^9 = 20 / 512.
    assert mcnemar_exact(8, 1) == pytest.approx(20 / 512)
    assert mcnemar_exact(1, 8) == mcnemar_exact(8, 1)
    assert mcnemar_exact(0, 0) == 1.0 and mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)


def test_paired_comparison_pairs_crn_trials_and_rejects_mismatched_ones():
    cfg = EvalConfig(**SMALL)
    good = ev.evaluate(FakeLearnedPolicy(0.9), cfg, env_factory=fake_factory(0.5), progress=False)
    weak = ev.evaluate(FakeLearnedPolicy(0.2), cfg, env_factory=fake_factory(0.5), progress=False)
    c = paired_comparison(good.trials, weak.trials)
    assert c.n == 36
    assert c.a_success == pytest.approx(good.mean_success(cfg.objects))
    only_a = sum(a.success and not b.success for a, b in zip(good.trials, weak.trials, strict=True))
    assert c.only_a == only_a and c.p_value == mcnemar_exact(c.only_a, c.only_b)
    assert paired_comparison(good.trials, weak.trials, ["cuboid"]).n == 12
    other = ev.evaluate(
        FakeLearnedPolicy(0.2),
        EvalConfig(**{**SMALL, "seed": 9}),
        env_factory=fake_factory(0.5),
        progress=False,
    )
    with pytest.raises(ValueError, match="different initial"):
        paired_comparison(good.trials, other.trials)


# Larger errors than the protocol's, so that the trials need moves (seed 0: 6, 10, 1 attempts).
SIM_CFG = EvalConfig(objects=("cuboid",), trials=3, seed=0, xy_range=0.008, theta_range=0.2)


@pytest.fixture(scope="module")
def sim_oracle():
    """The real simulator's env for ``SIM_CFG`` and the oracle's evaluation on it."""
    env = ev.make_env("flow", SIM_CFG)
    orc = ev.evaluate(OraclePolicy(), SIM_CFG, env_factory=lambda m, c: env, progress=False)
    yield env, orc
    env.close()


def test_real_env_same_checkpoint_same_trials_and_the_oracle_inserts(tmp_path, sim_oracle):
    """Against the real simulator (a few attempts): a checkpoint evaluated twice with one seed
    gives identical trials, and the oracle (true error, gripper frame) decides success in every
    trial, the simulator confirming each trial it had to move in."""
    env, orc = sim_oracle
    _write_tiny_flow_checkpoint(tmp_path / "policy.pt")
    runs = []
    for _ in range(2):
        pol, name, _ = ev.load_any(tmp_path)
        res = ev.evaluate(pol, SIM_CFG, name=name, env_factory=lambda m, c: env, progress=False)
        runs.append(res.trials)
    assert runs[0] == runs[1]
    assert any(t.attempts > 1 for t in runs[0])  # the trials exercised the step loop
    assert all(t.success for t in orc.trials)
    assert max(t.attempts for t in orc.trials) <= 3
    # The simulator's truth rides along: the oracle moves to the true error, so a trial it had
    # to move in went in.
    assert all(t.inserted_truth is not None for t in orc.trials)
    moved = [t for t in orc.trials if t.attempts > 1]
    assert moved and all(t.inserted_truth for t in moved)
    assert "Successes that the simulator confirms" in markdown_table([orc])
    # Common random numbers: the first attempt (in reset) came out the same for both policies.
    assert [t.attempts == 1 and t.success for t in orc.trials] == [
        t.attempts == 1 and t.success for t in runs[0]
    ]


def test_real_env_every_oracle_success_is_a_true_insertion(sim_oracle):
    """The oracle knows the error, so each of its trials ends truly inserted, and each success
    the detector decides is one the simulator confirms."""
    _, orc = sim_oracle
    assert [t.inserted_truth for t in orc.trials] == [True] * len(orc.trials)
    assert orc.objects[0].confirmed == orc.objects[0].successes


def test_workers_give_the_same_table_for_any_n():
    """Trials in 1, 2 or 3 spawned processes (chunks of 2, so each worker sees interleaved
    trials of both objects): the same records, in the same order, as the serial loop."""
    cfg = EvalConfig(objects=("cylinder", "cuboid"), trials=7, seed=5)
    pol = RandomPolicy()  # reseeded per trial: its actions are common random numbers too
    serial = ev.evaluate(pol, cfg, env_factory=ev.make_fake_env, progress=False)
    assert len({t.attempts for t in serial.trials}) > 2  # the trials differ: the check can fail
    for n in (2, 3):
        par = ev.evaluate(
            pol, cfg, env_factory=ev.make_fake_env, progress=False, workers=n, chunk=2
        )
        assert par.trials == serial.trials
        assert markdown_table([par]) == markdown_table([serial])
    with pytest.raises(ValueError, match="workers"):
        ev.evaluate(pol, cfg, env_factory=ev.make_fake_env, progress=False, workers=0)


def test_a_policy_with_a_yaw_sweep_gives_the_same_trials_for_any_workers(tmp_path):
    """The sweep and the x, y bound restart at every trial: serial, again, and in 2 workers the
    same trials; the turns do change them (the same actor without the sweep)."""
    cfg = EvalConfig(objects=("cylinder", "cuboid"), trials=6, seed=2)
    for name, meta in (
        ("plain", {}),
        ("sweep", {"action_scale": SCALE.tolist(), "yaw_sweep_rad": math.radians(2.0)}),
        (
            "bound",
            {
                "action_scale": SCALE.tolist(),
                "yaw_sweep_rad": math.radians(2.0),
                "xy_bound_m": 0.002,
            },
        ),
    ):
        (tmp_path / name).mkdir()
        _write_tiny_flow_checkpoint(tmp_path / name / "policy.pt", **meta)
    runs = {}
    for name in ("plain", "sweep", "bound"):
        pol = ev.load_any(tmp_path / name)[0]
        runs[name] = [
            ev.evaluate(pol, cfg, name="p", env_factory=ev.make_fake_env, progress=False, **kw)
            for kw in ({}, {}, {"workers": 2, "chunk": 2})
        ]
    a, b, par = runs["sweep"]
    assert a.trials == b.trials == par.trials
    bounded, again, bpar = runs["bound"]
    assert bounded.trials == again.trials == bpar.trials
    assert bounded.trials != a.trials  # the bound did act, so its restarts were tested
    pol, _, source = ev.load_any(tmp_path / "sweep")
    assert pol.sweep.step == pytest.approx(math.radians(2.0))
    assert source["yaw_sweep_deg"] == 2.0  # traced in the evaluation's summary
    assert "yaw_sweep_deg" not in ev.load_any(tmp_path / "plain")[2]
    assert "xy_bound_mm" not in source
    assert ev.load_any(tmp_path / "bound")[2]["xy_bound_mm"] == 2.0
    assert [t.theta_final for t in a.trials] != [t.theta_final for t in runs["plain"][0].trials]


def test_truth_column_is_optional_and_round_trips(tmp_path):
    """An env without the simulator's truth (a real robot) leaves the column empty and the table
    without the confirmed line; a record with truth round-trips."""

    class NoTruth(gym.Wrapper):
        def reset(self, **kw):
            obs, info = self.env.reset(**kw)
            info.pop("blocked_truth", None)
            return obs, info

        def step(self, action):
            *out, info = self.env.step(action)
            info.pop("blocked_truth", None)
            return *out, info

    cfg = EvalConfig(objects=("cylinder",), trials=3, seed=1)
    fake = ev.evaluate(RandomPolicy(), cfg, env_factory=ev.make_fake_env, progress=False)
    assert fake.objects[0].confirmed == fake.objects[0].successes  # its truth is its decision
    res = ev.evaluate(
        RandomPolicy(),
        cfg,
        env_factory=lambda m, c: NoTruth(ev.make_fake_env(m, c)),
        progress=False,
    )
    assert all(t.inserted_truth is None for t in res.trials)
    assert res.objects[0].confirmed == -1
    assert "confirms" not in markdown_table([res])
    res.trials[0] = dataclasses.replace(res.trials[0], success=True, inserted_truth=False)
    res.trials[1:] = [dataclasses.replace(t, inserted_truth=t.success) for t in res.trials[1:]]
    res.write(tmp_path)
    back = load_result(tmp_path)
    assert back.trials == res.trials
    assert back.objects[0].confirmed == sum(t.success for t in res.trials) - 1


def test_real_env_workers_give_the_serial_trials(tmp_path):
    """The simulator in two worker processes (one trial per chunk, so no worker reuses the
    serial loop's env history) gives the serial loop's trials exactly."""
    cfg = EvalConfig(
        objects=("cuboid", "cylinder"),
        trials=2,
        seed=0,
        xy_range=0.008,
        theta_range=0.2,
        max_attempts=5,
    )
    _write_tiny_flow_checkpoint(tmp_path / "policy.pt")
    pol, name, _ = ev.load_any(tmp_path)
    serial = ev.evaluate(pol, cfg, name=name, progress=False)
    par = ev.evaluate(pol, cfg, name=name, progress=False, workers=2, chunk=1)
    assert any(t.attempts > 1 for t in serial.trials)
    assert par.trials == serial.trials


def test_make_env_truncates_at_the_protocols_max_attempts_and_refuses_its_own_kwargs():
    from tactinsert.envs.reward import RewardConfig

    for n in (4, 20):
        env = ev.make_env("ft", EvalConfig(objects=("cuboid",), max_attempts=n))
        try:
            assert env.unwrapped.config.reward.max_attempts == n  # the env's truncation
        finally:
            env.close()
    given = EvalConfig(
        objects=("cuboid",), max_attempts=7, env_kwargs={"reward": RewardConfig(success_bonus=2.0)}
    )
    env = ev.make_env("ft", given)
    try:
        assert env.unwrapped.config.reward == RewardConfig(success_bonus=2.0, max_attempts=7)
    finally:
        env.close()
    with pytest.raises(ValueError, match="set by the protocol"):
        EvalConfig(env_kwargs={"xy_range": 0.01})

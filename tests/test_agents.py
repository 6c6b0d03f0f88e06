"""Agents: networks, replay buffer, TD3 mechanics, SL regression, policy loading."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from tactinsert.agents import ActorPolicy, load_policy, policy_payload
from tactinsert.agents.networks import ActorSpec, TwinCritic, build_actor, channel_stats
from tactinsert.agents.replay import ReplayBuffer
from tactinsert.agents.sl import (
    RegressionConfig,
    SLPolicy,
    action_to_error,
    error_to_action,
    fit_regression,
    predict,
    regression_mse,
    scale_output_rows,
    validation_split,
)
from tactinsert.agents.td3 import TD3, TD3Config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


TINY = {"conv_channels": (4, 4, 4, 4), "features": 16, "lstm_hidden": 16, "mlp_hidden": (16, 16)}


# -- networks --------------------------------------------------------------------------------
def test_paper_tactile_actor_architecture_and_bounds() -> None:
    torch.manual_seed(0)
    actor = build_actor(ActorSpec())
    convs = [m for m in actor.cnn.conv if isinstance(m, nn.Conv2d)]
    assert [c.kernel_size[0] for c in convs] == [5, 3, 3, 3]
    assert actor.cnn.fc[0].out_features == 512
    assert (actor.lstm.num_layers, actor.lstm.hidden_size) == (2, 512)
    linears = [m for m in actor.head if isinstance(m, nn.Linear)]
    assert [m.out_features for m in linears] == [512, 256, 3]
    x = 50.0 * torch.randn(3, 12, 4, 24, 32)  # large inputs: tanh must still bound the action
    a = actor(x)
    assert a.shape == (3, 3) and torch.all(a.abs() <= 1.0)
    # The LSTM reads the frames in order: reversing them changes the action.
    assert not torch.allclose(actor(x), actor(x.flip(1)))


def test_rgb_and_ft_actors_take_their_observations() -> None:
    rgb = build_actor(ActorSpec(obs_shape=(12, 6, 48, 64), input_scale=64.0, **TINY))
    out = rgb(torch.randint(0, 255, (2, 12, 6, 48, 64), dtype=torch.uint8))
    assert out.shape == (2, 3)
    ft = build_actor(ActorSpec(kind="ft", obs_shape=(32, 5), lstm_hidden=32, mlp_hidden=(32,)))
    assert ft(torch.randn(4, 32, 5)).shape == (4, 3)
    with pytest.raises(ValueError, match="actor kind"):
        build_actor(ActorSpec(kind="nope"))


def test_normalization_is_per_channel_and_saved_with_weights() -> None:
    torch.manual_seed(0)
    spec = ActorSpec(**TINY)
    a = build_actor(spec)
    b = copy.deepcopy(a)
    x = torch.randn(5, 12, 4, 24, 32) * torch.tensor([1.0, 2.0, 3.0, 4.0]).view(1, 1, 4, 1, 1) + 7
    mean, std = channel_stats(x, a.channel_axis)
    # a sample std of 46080 values per channel: relative standard error 0.3 %, rtol 5 %
    assert torch.allclose(std, torch.tensor([1.0, 2.0, 3.0, 4.0]), rtol=0.05)
    a.set_normalization(mean, std)
    # a on raw input == b (identity normalisation) on input normalised by hand.
    xn = (x - mean.view(1, 1, 4, 1, 1)) / std.view(1, 1, 4, 1, 1)
    # another computation of the normalisation (in the net vs by hand), through a float32 net
    # whose outputs are tanh-bounded: atol 1e-5 = 84 eps32
    assert torch.allclose(a(x), b(xn), atol=1e-5)
    c = build_actor(spec)
    c.load_state_dict(a.state_dict())
    assert torch.equal(c(x), a(x))


def test_twin_critic_heads_are_independent() -> None:
    torch.manual_seed(0)
    c = TwinCritic(3, 3, (32, 32))
    s, a = torch.randn(8, 3), torch.randn(8, 3)
    q1, q2 = c(s, a)
    assert q1.shape == q2.shape == (8,)
    assert not torch.allclose(q1, q2)
    assert torch.equal(c.q1_only(s, a), q1)


# -- replay ----------------------------------------------------------------------------------
def _fill(buf: ReplayBuffer, episodes: list[int], shape: tuple[int, ...], seed: int = 0) -> list:
    """Add episodes of the given lengths; return the ground-truth transitions."""
    rng = np.random.default_rng(seed)
    truth = []
    for k in episodes:
        o = rng.standard_normal(shape).astype(np.float32)
        s = rng.standard_normal(3).astype(np.float32)
        buf.start_episode(o, s)
        for t in range(k):
            a = rng.uniform(-1, 1, 3).astype(np.float32)
            o2 = rng.standard_normal(shape).astype(np.float32)
            s2 = rng.standard_normal(3).astype(np.float32)
            done = t == k - 1
            buf.add(a, float(t), o2, s2, done)
            truth.append((o, s, a, float(t), o2, s2, done))
            o, s = o2, s2
    return truth


def test_replay_chains_observations_and_survives_wraparound() -> None:
    shape = (2, 3)
    buf = ReplayBuffer(10, shape, 3, 3, "vector")
    truth = _fill(buf, [3, 1, 5, 4, 2, 6, 1, 3], shape)  # 25 transitions through a ring of 10
    assert len(buf) == 10
    live = truth[-10:]
    # Rows are a ring: the oldest live row is at ptr.
    rows = (buf.ptr + np.arange(10)) % 10
    b = buf.gather(rows)
    for i, (o, s, a, r, o2, s2, done) in enumerate(live):
        np.testing.assert_array_equal(b.obs[i], o)
        np.testing.assert_array_equal(b.next_obs[i], o2)
        np.testing.assert_array_equal(b.state[i], s)
        np.testing.assert_array_equal(b.next_state[i], s2)
        np.testing.assert_array_equal(b.action[i], a)
        assert b.reward[i] == r and b.not_done[i] == (0.0 if done else 1.0)


def test_replay_abandoned_reset_reuses_its_slot() -> None:
    buf = ReplayBuffer(4, (1,), 3, 3, "vector")
    buf.start_episode(np.ones(1, np.float32), np.zeros(3, np.float32))
    buf.start_episode(np.full(1, 2.0, np.float32), np.zeros(3, np.float32))
    buf.add(np.zeros(3, np.float32), 1.0, np.full(1, 3.0, np.float32), np.zeros(3), True)
    b = buf.gather(np.array([0]))
    assert b.obs[0, 0] == 2.0 and b.next_obs[0, 0] == 3.0 and buf.slot_ptr == 2


def test_replay_flow_storage_is_float16_and_memory_is_as_stated() -> None:
    shape = (12, 4, 24, 32)
    buf = ReplayBuffer(3000, shape, 3, 3, "flow")
    assert buf.obs.dtype == np.float16
    truth = _fill(buf, [6, 4], shape)
    b = buf.gather(np.arange(10))
    # float16 storage: rounding to half precision, rel eps16 / 2 = 4.9e-4 (rtol = eps16)
    np.testing.assert_allclose(b.obs[3], truth[3][0], atol=2e-3, rtol=1e-3)
    # 10 transitions over 2 episodes: 12 slots.
    per_obs = 12 * 4 * 24 * 32 * 2 + 12
    assert buf.nbytes() == 12 * per_obs + 10 * (8 + 8 + 12 + 4 + 1 + 1)
    # 3000 transitions in 500 episodes (6 attempts each), per mode (the figures in the docs).
    flow = ReplayBuffer.nbytes_for(3000, 500, shape, "flow")
    rgb = ReplayBuffer.nbytes_for(3000, 500, (12, 6, 48, 64), "rgb")
    ft = ReplayBuffer.nbytes_for(3000, 500, (32, 5), "ft")
    assert round(flow / 2**20) == 246 and round(rgb / 2**20) == 738 and round(ft / 2**20, 1) == 2.3
    naive_flow = 2 * 3000 * 12 * 4 * 24 * 32 * 4  # float32, obs and next obs per transition
    assert flow < 0.3 * naive_flow  # (3000 + 500) / 6000 slots x half the bytes


def test_replay_state_dict_roundtrip() -> None:
    shape = (3,)
    a = ReplayBuffer(8, shape, 3, 3, "vector")
    _fill(a, [3, 4, 5], shape)
    b = ReplayBuffer(8, shape, 3, 3, "vector")
    b.load_state_dict(a.state_dict())
    ra, rb = np.random.default_rng(1), np.random.default_rng(1)
    x, y = a.sample(16, ra), b.sample(16, rb)
    for f in ("obs", "state", "action", "reward", "next_obs", "next_state", "not_done"):
        np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(9, shape, 3, 3, "vector").load_state_dict(a.state_dict())


# -- TD3 -------------------------------------------------------------------------------------
def _mlp_td3(**cfg) -> TD3:
    torch.manual_seed(0)
    spec = ActorSpec(kind="mlp", obs_shape=(3,), mlp_hidden=(16,))
    return TD3(build_actor(spec), TwinCritic(3, 3, (16,)), TD3Config(**cfg))


def _batch(n: int = 32, seed: int = 0):
    from tactinsert.agents.replay import Batch

    r = np.random.default_rng(seed)
    f = np.float32
    return Batch(
        obs=r.standard_normal((n, 3)).astype(f),
        state=r.standard_normal((n, 3)).astype(f),
        action=r.uniform(-1, 1, (n, 3)).astype(f),
        reward=r.standard_normal(n).astype(f),
        next_obs=r.standard_normal((n, 3)).astype(f),
        next_state=r.standard_normal((n, 3)).astype(f),
        not_done=(r.uniform(size=n) > 0.3).astype(f),
    )


def test_td3_critic_target_is_clipped_double_q() -> None:
    agent = _mlp_td3(policy_noise=0.0, gamma=0.9)
    b = _batch()
    t = {k: torch.as_tensor(v) for k, v in vars(b).items() if v is not None}
    with torch.no_grad():
        na = agent.actor_target(t["next_obs"]).clamp(-1, 1)
        tq1, tq2 = agent.critic_target(t["next_state"], na)
        target = t["reward"] + 0.9 * t["not_done"] * torch.minimum(tq1, tq2)
        q1, q2 = agent.critic(t["state"], t["action"])
        expected = float(((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())
        # max instead of min would give a different loss: the check can fail.
        wrong = t["reward"] + 0.9 * t["not_done"] * torch.maximum(tq1, tq2)
        assert abs(float(((q1 - wrong) ** 2).mean() + ((q2 - wrong) ** 2).mean()) - expected) > 1e-4
    out = agent.update(b)
    # the same loss computed by the update's code: float32 means of 32 terms, rel = 64 eps32
    assert out["critic_loss"] == pytest.approx(expected, rel=64 * float(np.finfo(np.float32).eps))


def _params_of(agent: TD3) -> list[torch.Tensor]:
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return [p.detach().clone() for net in nets for p in net.parameters()]


def test_td3_noise_is_the_global_stream_drawn_by_the_agent_alone() -> None:
    """The target-smoothing noise is what ``randn_like`` on torch's global generator gave (the
    published runs' numbers), forked when the agent is built; later draws elsewhere in the
    process (a policy built in another thread) leave the agent's updates as they were."""
    cfg = {"policy_noise": 0.3, "noise_clip": 0.4}
    agent = _mlp_td3(**cfg)
    action = torch.zeros(64, 3)
    start = torch.get_rng_state()
    torch.randn(9)  # not the agent's generator
    mine = agent._target_noise(action)
    torch.set_rng_state(start)
    plain = (torch.randn_like(action) * 0.3).clamp(-0.4, 0.4)
    assert torch.equal(mine, plain) and mine.abs().max() == np.float32(0.4)  # clamped to 0.4

    def trained(draws: bool) -> TD3:
        agent = _mlp_td3()
        for k in range(6):
            agent.update(_batch(seed=k))
            if draws:
                torch.randn(101)  # another thread's draw between two updates
        return agent

    for p, q in zip(_params_of(trained(False)), _params_of(trained(True)), strict=True):
        assert torch.equal(p, q)


def test_td3_state_dict_carries_the_noise_generator() -> None:
    a = _mlp_td3()
    for k in range(3):
        a.update(_batch(seed=k))
    b = _mlp_td3()
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    torch.randn(7)  # the global generator is not where either draws from now
    for k in range(3, 6):
        a.update(_batch(seed=k))
        b.update(_batch(seed=k))
    for p, q in zip(_params_of(a), _params_of(b), strict=True):
        assert torch.equal(p, q)
    # a checkpoint from before the agent's generator: forked again from the global generator,
    # which such a checkpoint restores (the trainer does) to where its noise came from
    old = copy.deepcopy(a.state_dict())
    old.pop("noise_rng")
    c = _mlp_td3()
    c.load_state_dict(old)
    state = torch.get_rng_state()
    first = c._target_noise(torch.zeros(5, 3))
    torch.set_rng_state(state)
    assert torch.equal(first, (torch.randn(5, 3) * 0.2).clamp(-0.5, 0.5))
    # another device's generator state (a GPU run's Philox state on a CPU agent): forked
    # likewise instead of failing the resume
    old["noise_rng"] = torch.zeros(16, dtype=torch.uint8)
    c.load_state_dict(old)
    state = torch.get_rng_state()
    first = c._target_noise(torch.zeros(5, 3))
    torch.set_rng_state(state)
    assert torch.equal(first, (torch.randn(5, 3) * 0.2).clamp(-0.5, 0.5))


def test_td3_delayed_actor_updates_and_polyak() -> None:
    agent = _mlp_td3(policy_delay=3, tau=0.1)
    actor0 = copy.deepcopy(agent.actor.state_dict())
    target0 = copy.deepcopy(agent.critic_target.state_dict())
    b = _batch()
    out1 = agent.update(b)
    out2 = agent.update(b)
    assert "actor_loss" not in out1 and "actor_loss" not in out2
    for k, v in agent.actor.state_dict().items():
        assert torch.equal(v, actor0[k])
    assert all(torch.equal(v, target0[k]) for k, v in agent.critic_target.state_dict().items())
    out3 = agent.update(b)
    assert np.isfinite(out3["actor_loss"])
    assert any(not torch.equal(v, actor0[k]) for k, v in agent.actor.state_dict().items())
    # Polyak: target = (1 - tau) * old target + tau * critic (after the 3rd critic step).
    for k, v in agent.critic_target.state_dict().items():
        exp = 0.9 * target0[k] + 0.1 * agent.critic.state_dict()[k]
        # float32 lerp vs two products and a sum: torch's float32 default (rtol 1.3e-6 = 11 eps32)
        torch.testing.assert_close(v, exp)


def test_td3_update_actor_false_freezes_the_actor() -> None:
    agent = _mlp_td3(policy_delay=1)
    actor0 = copy.deepcopy(agent.actor.state_dict())
    critic0 = copy.deepcopy(agent.critic.state_dict())
    for i in range(5):
        agent.update(_batch(seed=i), update_actor=False)
    assert all(torch.equal(v, actor0[k]) for k, v in agent.actor.state_dict().items())
    assert any(not torch.equal(v, critic0[k]) for k, v in agent.critic.state_dict().items())


def test_td3_update_skips_only_unused_work() -> None:
    """``update`` runs the target actor on the non-terminal rows only, and the TD target it
    learns from is the plain formulation's (target actor on every row) on the tactile actor
    with float16 flow storage: the terminal rows' bootstrap term is multiplied by zero."""
    torch.manual_seed(0)
    spec = ActorSpec(obs_shape=(12, 4, 24, 32), **TINY)
    agent = TD3(build_actor(spec), TwinCritic(3, 3, (32, 32)), TD3Config(batch_size=16))
    rb = ReplayBuffer(200, spec.obs_shape, 3, 3, "flow")
    r = np.random.default_rng(0)
    for _ in range(40):
        rb.start_episode(r.standard_normal(spec.obs_shape).astype(np.float32), r.normal(size=3))
        for k in range(3):
            obs = r.standard_normal(spec.obs_shape).astype(np.float32)
            rb.add(r.uniform(-1, 1, 3), r.normal(), obs, r.normal(size=3), k == 2)
    batches = [rb.sample(16, r) for _ in range(6)]
    assert batches[0].obs.dtype == np.float16 and 0 < batches[0].not_done.mean() < 1
    rows: list[int] = []
    agent.actor_target.register_forward_hook(lambda m, i, o: rows.append(i[0].shape[0]))
    for batch in batches:
        noise_state = agent._noise_generator().get_state()
        rows.clear()
        skipped = agent.td_target(batch, skip_unused=True)
        assert rows == [int(batch.not_done.sum())]  # only the live next observations
        agent._noise_generator().set_state(noise_state)  # the same noise draw for both
        plain = agent.td_target(batch, skip_unused=False)
        assert rows[-1] == 16
        # The two run the target actor at different batch sizes, which may change a float32
        # kernel's summation order: the targets agree to float32 rounding of the target
        # critic's and actor's sums (a few hundred terms): rtol = 1e3 * eps32.
        eps32 = float(np.finfo(np.float32).eps)
        np.testing.assert_allclose(skipped.numpy(), plain.numpy(), rtol=1e3 * eps32, atol=1e-6)
        agent.update(batch)
    # All rows terminal: no target-actor call at all, and the target is the reward, exactly.
    done = dataclasses.replace(batches[0], not_done=np.zeros(16, np.float32))
    rows.clear()
    target = agent.td_target(done)
    assert rows == []
    np.testing.assert_array_equal(target.numpy(), np.asarray(done.reward, np.float32))
    # An update with update_actor=False leaves the actor as it was, with either formulation.
    actor0 = copy.deepcopy(agent.actor.state_dict())
    for batch in batches:
        agent.update(batch, update_actor=False, skip_unused=False)
    assert all(torch.equal(v, actor0[k]) for k, v in agent.actor.state_dict().items())


def test_td3_pendulum_smoke() -> None:
    from tactinsert.agents.gym_td3 import GymTD3Config, train_gym

    cfg = GymTD3Config(
        steps=400, learning_starts=200, eval_every=0, eval_episodes=1, hidden=(32, 32)
    )
    cfg.td3.batch_size = 32
    res = train_gym(cfg)
    losses = res["losses"]
    assert losses.shape == (200, 2)
    assert np.all(np.isfinite(losses[:, 0]))
    actor_losses = losses[1::2, 1]  # the actor steps every second critic step
    assert np.all(np.isfinite(actor_losses)) and np.all(np.isnan(losses[0::2, 1]))
    assert len(res["train_episode_returns"]) == 2  # 200-step episodes
    # The reported return is the returned agent's, on the evaluation's seed (10000), summed
    # here from Pendulum's documented cost of the state before each step. Float64 sums of 200
    # terms of 3 products each: rel = 3 * 200 * eps64; but the env's control cost 0.001 u^2 is
    # float32 (u is): up to 0.004 * eps32 a step, abs = 200 * 0.004 * eps32.
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=10_000)
    ret, done = 0.0, False
    while not done:
        th, thdot = env.unwrapped.state
        u = float(np.clip(res["agent"].act(obs.astype(np.float32))[0] * 2.0, -2.0, 2.0))
        th = (th + np.pi) % (2 * np.pi) - np.pi
        ret -= th**2 + 0.1 * thdot**2 + 0.001 * u**2
        obs, _, term, trunc, _ = env.step(np.array([u], np.float32))
        done = term or trunc
    env.close()
    tol = {
        "rel": 600 * float(np.finfo(np.float64).eps),
        "abs": 0.8 * float(np.finfo(np.float32).eps),
    }
    assert res["mean_return"] == pytest.approx(ret, **tol)
    a = res["agent"].act(np.zeros(3, np.float32))
    assert a.shape == (1,) and abs(a[0]) <= 1


def test_td3_learns_the_best_action_of_a_one_step_task() -> None:
    """One-step episodes with reward -(a - s)^2 for a state s in [-0.8, 0.8]: the best action is
    the state itself. From 2000 transitions of uniform random actions, 500 TD3 updates bring
    the actor within 0.02 mean squared error of it. A random policy scores 1/3 + 0.8^2/3 = 0.55
    and the zero policy 0.21; an actor that ascends the wrong way (or a critic that does not
    learn the reward) stays far above."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    spec = ActorSpec(kind="mlp", obs_shape=(1,), action_dim=1, mlp_hidden=(32, 32))
    agent = TD3(build_actor(spec), TwinCritic(1, 1, (64, 64)), TD3Config(actor_lr=1e-3))
    buf = ReplayBuffer(2000, (1,), 1, 1, "vector")
    for _ in range(2000):
        s = rng.uniform(-0.8, 0.8, 1).astype(np.float32)
        a = rng.uniform(-1.0, 1.0, 1).astype(np.float32)
        buf.start_episode(s, s)
        buf.add(a, float(-((a[0] - s[0]) ** 2)), s, s, True)
    for _ in range(500):
        agent.update(buf.sample(64, rng))
    states = np.linspace(-0.8, 0.8, 33, dtype=np.float32)[:, None]
    acts = np.array([agent.act(x) for x in states])
    # 0.001-0.003 on seeds 0-3 here; a learning rule with the wrong sign gave 1.2
    assert float(((acts - states) ** 2).mean()) < 0.02


# -- SL --------------------------------------------------------------------------------------
def test_error_action_conversion_is_minus_the_error_in_action_units() -> None:
    scale = np.array([0.006, 0.006, np.radians(10)])
    e = np.array([0.003, -0.0015, np.radians(-5)])
    a = error_to_action(e, scale)
    # float32 actions: one rounding, rel eps32 / 2; rtol = 1e-6 (8 eps32)
    np.testing.assert_allclose(a, [-0.5, 0.25, 0.5], rtol=1e-6)
    np.testing.assert_allclose(action_to_error(a, scale), e, rtol=1e-6)
    np.testing.assert_array_equal(error_to_action(np.array([1.0, -1.0, 0.0]), scale), [-1, 1, 0])


def test_fit_regression_learns_a_linear_map_and_sl_acts_with_it() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    spec = ActorSpec(kind="ft", obs_shape=(4, 3), lstm_hidden=16, lstm_layers=1, mlp_hidden=(16,))
    actor = build_actor(spec)
    err = rng.uniform(-0.5, 0.5, (300, 3)).astype(np.float32)
    obs = np.repeat(err[:, None, :], 4, axis=1) + 0.01 * rng.standard_normal((300, 4, 3))
    obs = obs.astype(np.float32)
    before = regression_mse(actor, obs[200:], err[200:])
    cfg = RegressionConfig(epochs=30, lr=1e-2, batch_size=50)
    hist = fit_regression(actor, obs[:200], err[:200], cfg, rng).epoch_losses
    after = regression_mse(actor, obs[200:], err[200:])
    assert hist[-1] < hist[0] and after < 0.1 * before
    pol = SLPolicy(actor, action_scale=np.ones(3))
    # the error is minus the action times the scale (1): the same forward, negated exactly
    np.testing.assert_array_equal(pol.predict_error(obs[200:202]), -pol.act_batch(obs[200:202]))


def test_early_stopping_and_output_shrinkage_on_a_target_the_input_cannot_predict() -> None:
    """Few points, many inputs, one target the input determines (x) and one it says nothing
    about (yaw). Trained to the end the network fits the yaw noise. Early stopping restores the
    epoch of lowest validation MSE; the per-output shrinkage then cuts the yaw output toward 0
    and leaves x as it was."""
    n, d = 120, 64
    data_rng = np.random.default_rng(1)
    obs = data_rng.standard_normal((n + 400, d)).astype(np.float32)
    err = np.zeros((n + 400, 3), np.float32)
    err[:, 0] = 0.5 * np.tanh(obs[:, 0])  # predictable
    err[:, 2] = data_rng.uniform(-0.9, 0.9, n + 400)  # unpredictable
    spec = ActorSpec(kind="mlp", obs_shape=(d,), mlp_hidden=(256, 256))
    fits, pred = {}, {}
    for vf, shrink in ((0.0, False), (0.25, False), (0.25, True)):
        torch.manual_seed(0)
        actor = build_actor(spec)
        cfg = RegressionConfig(
            epochs=150, lr=3e-3, batch_size=30, validation_fraction=vf, shrink_outputs=shrink
        )
        fits[vf, shrink] = fit_regression(actor, obs[:n], err[:n], cfg, np.random.default_rng(0))
        pred[vf, shrink] = predict(actor, obs[n:])
        if vf and not shrink:
            res = fits[vf, shrink]
            assert res.validation_points == 30 and len(res.validation_mse) == 151
            assert res.best_epoch == int(np.argmin(res.validation_mse))
            # the restored weights are the best epoch's: the same validation MSE again
            val = np.sort(np.random.default_rng(0).permutation(n)[:30])
            again = regression_mse(actor, obs[val], err[val])
            # the same weights and function on the points in another order: a float32 mean of
            # 30 x 3 terms, rel = 90 eps32
            eps32 = float(np.finfo(np.float32).eps)
            assert again == pytest.approx(res.validation_mse[res.best_epoch], rel=90 * eps32)
    assert fits[0.0, False].best_epoch is None and fits[0.0, False].output_gains is None
    gains = fits[0.25, True].output_gains
    assert gains[0] > 0.9 and gains[1] == 0.0 and gains[2] < 0.6, gains
    # the same network before the shrinkage (same seeds): x untouched, yaw output cut
    # x's gain > 0.9 (asserted above): tanh(g z) within 0.02 of tanh(z) for the outputs here
    np.testing.assert_allclose(pred[0.25, True][:, 0], pred[0.25, False][:, 0], atol=0.02)
    assert pred[0.25, True][:, 2].std() < 0.6 * pred[0.25, False][:, 2].std()
    yaw_mse = {k: float(((p[:, 2] - err[n:, 2]) ** 2).mean()) for k, p in pred.items()}
    assert yaw_mse[0.25, True] < yaw_mse[0.25, False]


def test_validation_split_keeps_groups_whole() -> None:
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(30), rng.integers(1, 8, 30))  # episodes of 1-7 attempts
    n = len(groups)
    val, fit = validation_split(n, 0.2, np.random.default_rng(3), groups)
    assert sorted([*val, *fit]) == list(range(n))
    assert not set(groups[val]) & set(groups[fit])  # no episode on both sides
    assert 0.2 * n <= len(val) < 0.2 * n + 7  # whole groups until the fraction is reached
    plain_val, plain_fit = validation_split(n, 0.2, np.random.default_rng(3))
    assert len(plain_val) == round(0.2 * n) and len(plain_val) + len(plain_fit) == n
    assert validation_split(n, 0.0, rng, groups)[0].size == 0
    with pytest.raises(ValueError, match="groups: expected"):
        validation_split(n, 0.2, rng, groups[:-1])
    with pytest.raises(ValueError, match="no point for training"):
        validation_split(4, 0.5, rng, np.zeros(4, int))


def test_scaling_an_output_row_silences_that_output_of_every_actor_kind() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cases = [
        (ActorSpec(**TINY), rng.standard_normal((5, 12, 4, 24, 32))),
        (
            ActorSpec(kind="ft", obs_shape=(32, 5), lstm_hidden=8, mlp_hidden=(8,)),
            rng.standard_normal((5, 32, 5)),
        ),
        (ActorSpec(kind="mlp", obs_shape=(6,), mlp_hidden=(8,)), rng.standard_normal((5, 6))),
    ]
    for spec, obs in cases:
        actor = build_actor(spec)
        obs = obs.astype(np.float32)
        before = predict(actor, obs)
        scale_output_rows(actor, np.array([1.0, 0.0, 1.0]))
        after = predict(actor, obs)
        np.testing.assert_array_equal(after[:, 1], 0.0)
        # rows scaled by 1.0 are unchanged bit for bit, and predict is the same forward
        np.testing.assert_array_equal(after[:, [0, 2]], before[:, [0, 2]])
        with pytest.raises(ValueError, match="gains: expected"):
            scale_output_rows(actor, np.ones(2))


def test_fit_regression_rejects_a_validation_split_that_leaves_nothing() -> None:
    actor = build_actor(ActorSpec(kind="mlp", obs_shape=(2,), mlp_hidden=(4,)))
    obs, err = np.zeros((3, 2), np.float32), np.zeros((3, 3), np.float32)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="validation_fraction"):
        fit_regression(actor, obs, err, RegressionConfig(validation_fraction=1.0), rng)
    with pytest.raises(ValueError, match="leaves 0 for validation"):
        fit_regression(actor, obs, err, RegressionConfig(validation_fraction=0.1), rng)
    with pytest.raises(ValueError, match="shrink_outputs: needs a validation split"):
        cfg = RegressionConfig(validation_fraction=0.0, shrink_outputs=True)
        fit_regression(actor, obs, err, cfg, rng)


def test_load_policy_from_file_and_folder(tmp_path) -> None:
    torch.manual_seed(0)
    spec = ActorSpec(**TINY)
    actor = build_actor(spec)
    torch.save(policy_payload(actor, spec, algo="td3"), tmp_path / "policy.pt")
    obs = np.random.default_rng(0).standard_normal((12, 4, 24, 32)).astype(np.float32)
    saved = ActorPolicy(actor).act(obs)
    for p in (tmp_path, tmp_path / "policy.pt"):
        before = torch.get_rng_state()
        pol = load_policy(p)
        # built without initialising: loading never advances torch's global generator
        assert torch.equal(torch.get_rng_state(), before)
        assert isinstance(pol, ActorPolicy) and pol.meta["algo"] == "td3"
        # the weights come back bit for bit (a tensor file round trip) ...
        loaded = pol.actor.state_dict()
        assert loaded.keys() == actor.state_dict().keys()
        assert all(torch.equal(loaded[k], v) for k, v in actor.state_dict().items())
        # ... so the same forward (ActorPolicy.act: eval mode, no autograd) of the same weights
        # in this process gives the same action bit for bit. The actor's own autograd-mode
        # forward is another code path (kernels may differ by an ulp), so it is not compared.
        np.testing.assert_array_equal(pol.act(obs), saved)
    torch.save({"x": 1}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a tactinsert policy"):
        load_policy(tmp_path / "bad.pt")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing")


def test_yaw_sweep_visits_its_offsets_in_turn_and_restarts_on_reset() -> None:
    from tactinsert.agents.search import PATTERN, YawSweep

    scale = np.radians(10.0)
    a = np.array([0.5, -0.25, 0.0], np.float32)
    off = YawSweep()
    assert off.step == 0.0 and np.array_equal(off.apply(a), a) and off.apply(a) is not a
    s = YawSweep(np.radians(2.0), scale)
    offsets = np.cumsum([s.apply(a)[2] for _ in range(12)]) * 10.0  # degrees from the start
    # 0 -> +2 -> -2 -> +4 -> -4 -> 0 -> +2 ...: the pattern's offsets, 2 degrees a step
    # 12 float32 turns (each rounded once) summed in float32, sums <= 0.5: 24 roundings of at
    # most eps32 / 4, times 10 degrees: 7e-6 < atol 1e-5
    np.testing.assert_allclose(offsets, [2, -2, 4, -4, 0, 2, -2, 4, -4, 0, 2, -2], atol=1e-5)
    assert PATTERN == (0, 1, -1, 2, -2) and np.abs(offsets).max() <= 4.0 + 1e-5
    assert np.array_equal(s.apply(a)[:2], a[:2])
    s.reset(123)  # a new episode: from its start again (the seed does not matter)
    np.testing.assert_allclose(s.apply(a)[2] * 10.0, 2.0, rtol=1e-5)  # a float32 0.2: eps32 / 2
    # the sum with the actor's own yaw is clipped to the action box
    top = YawSweep(scale / 4, scale)
    top.apply(a)  # -> +1 step
    assert top.apply(np.array([0, 0, -0.9], np.float32))[2] == -1.0  # -0.9 - 0.5
    for bad in (-0.01, scale / 4 * 1.01, float("nan")):
        with pytest.raises(ValueError, match="step must be in"):
            YawSweep(bad, scale)
    with pytest.raises(ValueError, match="action_scale"):
        YawSweep(0.01, 0.0)
    with pytest.raises(ValueError, match="needs action_scale"):
        YawSweep.from_meta({"yaw_sweep_rad": 0.03})
    assert YawSweep.from_meta({}).step == 0.0


def test_actor_policy_applies_the_yaw_sweep_its_meta_names(tmp_path) -> None:
    torch.manual_seed(0)
    spec = ActorSpec(**TINY)
    actor = build_actor(spec)
    obs = np.random.default_rng(0).standard_normal((12, 4, 24, 32)).astype(np.float32)
    plain = ActorPolicy(actor).act_batch(obs[None])[0]  # the same forward as the loaded policy's
    scale = [0.006, 0.006, float(np.radians(10.0))]
    payload = policy_payload(
        actor, spec, algo="td3", action_scale=scale, yaw_sweep_rad=float(np.radians(2.5))
    )
    torch.save(payload, tmp_path / "policy.pt")
    pol = load_policy(tmp_path)
    pol.reset(3)
    acts = np.array([pol.act(obs) for _ in range(5)])
    np.testing.assert_array_equal(acts[:, :2], np.tile(plain[:2], (5, 1)))
    # turns of +1, -2, +3, -4, +2 steps of 2.5 degrees (0.25 of the unit action), clipped
    turns = np.array([0.25, -0.5, 0.75, -1.0, 0.5])
    # float32 sums of two terms <= 1 against float64: atol = 2 ulp(2) = 4 * eps32, rounded up
    np.testing.assert_allclose(acts[:, 2], np.clip(plain[2] + turns, -1, 1), atol=1e-6)
    pol.reset()
    np.testing.assert_array_equal(acts, [pol.act(obs) for _ in range(5)])
    np.testing.assert_array_equal(pol.act_batch(obs[None])[0], plain)  # the actor alone


def test_xy_bound_tracks_the_hand_and_mirrors_a_move_past_its_radius() -> None:
    from tactinsert.agents.search import XYBound

    # Tolerances: the actions out are float32 (values <= 1: atol 1e-6 = 8 eps32); the travel is
    # float64 metres of float32 actions times 6 mm (0.006 * eps32 = 7e-10 a step: atol 1e-9).
    scale = np.array([0.006, 0.006, np.radians(10.0)])
    off = XYBound()
    a = np.array([0.9, -2.0, 0.3], np.float32)
    np.testing.assert_array_equal(off.apply(a), np.clip(a, -1, 1))  # clipped as the env does
    b = XYBound(0.006, scale)
    # within the radius the actions pass unchanged; the hand's travel is their sum
    for step in ([0.5, 0.25, 0.0], [0.25, -0.5, 0.0]):
        np.testing.assert_array_equal(b.apply(np.array(step)), np.float32(step))
    np.testing.assert_allclose(b.xy, [0.0045, -0.0015], atol=1e-12)
    # x would reach 7.5 mm: the hand heads for x = -4.5 mm instead (y where it was asked to
    # go), a move of (-1.5, 0.25) unit actions shortened as a whole to one unit on x
    out = b.apply(np.array([0.5, 0.25, 0.0]))
    np.testing.assert_allclose(out, [-1.0, 0.25 / 1.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(b.xy, [-0.0015, -0.0005], atol=1e-9)
    assert b.mirrored == 1
    # from -5 mm a move to -6.5 mm goes to the mirror, +5 mm: clipped to one unit, +1 mm
    b.reset()
    assert b.apply(np.array([-5 / 6, 0, 0]))[0] == pytest.approx(-5 / 6)
    np.testing.assert_allclose(b.apply(np.array([-0.25, 0, 0])), [1.0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(b.xy, [0.001, 0.0], atol=1e-9)
    # the travel is tracked in the start's frame: after a 90 degree turn (9 actions of 10
    # degrees) the gripper's +x is the start's +y
    turn = XYBound(0.006, scale)
    for _ in range(9):
        turn.apply(np.array([0.0, 0.0, 1.0]))
    turn.apply(np.array([0.5, 0.0, 0.0]))
    np.testing.assert_allclose(turn.xy, [0.0, 0.003], atol=1e-9)
    out = turn.apply(np.array([0.75, 0.0, 0.0]))  # y would reach 7.5 mm: mirror to -3 mm
    np.testing.assert_allclose(out[:2], [-1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(turn.xy, [0.0, -0.003], atol=1e-9)
    # a turned move can leave the radius from the start itself: clipped at the radius there
    # (no mirror image of the start to head for). After 45 degrees, the gripper's (6, 6) mm is
    # the start's (0, 8.49) mm: the hand goes to (0, 6) mm, (4.24, 4.24) mm in the gripper
    cut = XYBound(0.006, scale)
    for _ in range(9):
        cut.apply(np.array([0.0, 0.0, 0.5]))
    out = cut.apply(np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(out[:2], [np.sqrt(0.5), np.sqrt(0.5)], atol=1e-6)
    np.testing.assert_allclose(cut.xy, [0.0, 0.006], atol=1e-9)
    assert cut.mirrored == 1
    # the hand never leaves the radius, whatever the actor asks
    rng = np.random.default_rng(0)
    walk = XYBound(0.006, scale)
    for _ in range(200):
        walk.apply(rng.uniform(-1.5, 1.5, 3))
        assert np.all(np.abs(walk.xy) <= 0.006 + 1e-9)  # to the float32 of the actions
    for bad in (-0.001, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="radius"):
            XYBound(bad, scale)
    with pytest.raises(ValueError, match="action_scale"):
        XYBound(0.006, [0.006, 0.0, 0.1])
    with pytest.raises(ValueError, match="needs action_scale"):
        XYBound.from_meta({"xy_bound_m": 0.006})
    assert XYBound.from_meta({}).radius == 0.0
    assert XYBound.from_meta({"xy_bound_m": 0.006, "action_scale": scale.tolist()}).radius == 0.006


def test_xy_bound_follows_the_hand_as_the_env_moves_it() -> None:
    """The bound's travel is the hand's own, from the env's action model: random actions at a
    random start (yaw error, object off the hand's centre) moved by ``attempt.apply_action``
    as ``env.step`` does (clipped, times ``ACTION_SCALE``); the hand's displacement from its
    start, seen in its start's frame, is ``bound.xy`` and stays within the radius."""
    from tactinsert.agents.search import XYBound
    from tactinsert.envs import insertion as E
    from tactinsert.envs.attempt import apply_action, hand_pose_for_error

    rng = np.random.default_rng(7)
    for _ in range(5):
        offset = tuple(rng.uniform(-0.002, 0.002, 2))
        error = np.array([*rng.uniform(-0.006, 0.006, 2), rng.uniform(-0.17, 0.17)])
        start = hand_pose_for_error(error, offset)
        c, s_ = np.cos(start[2]), np.sin(start[2])
        to_start = np.array([[c, s_], [-s_, c]])  # R(-yaw0)
        bound = XYBound(0.005, E.ACTION_SCALE)
        for _ in range(40):
            a = bound.apply(rng.uniform(-1.5, 1.5, 3))
            error = apply_action(error, np.clip(a, -1, 1) * E.ACTION_SCALE, offset)
            hand = hand_pose_for_error(error, offset)
            moved = to_start @ (hand[:2] - start[:2])
            np.testing.assert_allclose(moved, bound.xy, atol=1e-9)
            np.testing.assert_allclose(hand[2] - start[2], bound.yaw, atol=1e-9)
            assert np.all(np.abs(moved) <= 0.005 + 1e-9)
        assert bound.mirrored > 0


def test_bound_radius_holds_every_target_of_the_error_range() -> None:
    """Errors uniform in +-6 mm and +-10 degrees: seen from the hand's start, the target (the
    hand's displacement that zeroes the error, with the object at the hand's centre) lies
    within the radius on each axis, and the square's corners come close to it."""
    from tactinsert.agents.search import bound_radius

    r, t = 0.006, np.radians(10.0)
    assert bound_radius(r, t) == pytest.approx(0.006 * (np.cos(t) + np.sin(t)))  # 6.95 mm
    assert bound_radius(r, 0.0) == r
    rng = np.random.default_rng(1)
    xy = rng.uniform(-r, r, (20000, 2))
    yaw = rng.uniform(-t, t, 20000)
    c, s = np.cos(yaw), np.sin(yaw)
    # the hand at (x, y) turned by yaw; the target at the origin, in the hand's frame
    seen = np.stack([-(c * xy[:, 0] + s * xy[:, 1]), -(-s * xy[:, 0] + c * xy[:, 1])], 1)
    assert np.abs(seen).max() <= bound_radius(r, t)
    assert np.abs(seen).max() > 0.98 * bound_radius(r, t)
    assert (np.abs(seen) > r).any(axis=1).mean() > 0.01  # a box of xy_range leaves targets out
    for bad in ((-0.001, t), (r, -0.1), (r, float("nan")), (float("inf"), t)):
        with pytest.raises(ValueError, match="bound radius"):
            bound_radius(*bad)


class _QuadraticCritic(torch.nn.Module):
    """Q(s, a) = -|a - s|^2: the best action is the state (a TwinCritic's q1_only interface)."""

    def __init__(self) -> None:
        super().__init__()
        self.unused = torch.nn.Parameter(torch.zeros(1))

    def q1_only(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return -((action - state) ** 2).sum(-1)


def test_critic_gains_keep_a_useful_output_and_silence_a_random_one() -> None:
    from tactinsert.agents.calibration import critic_gains

    rng = np.random.default_rng(0)
    s = rng.uniform(-0.5, 0.5, (400, 3)).astype(np.float32)
    a = np.stack(
        [
            s[:, 0],  # exactly right: gain 1
            0.5 * s[:, 1],  # right direction, too small: still the largest gain tried
            rng.uniform(-0.5, 0.5, 400),  # uncorrelated with its target: gain ~0
        ],
        axis=1,
    ).astype(np.float32)
    r = critic_gains(_QuadraticCritic(), s, a, grid=11, sweeps=3)
    assert r.gains[0] == 1.0 and r.gains[1] == 1.0
    assert r.gains[2] <= 0.1
    assert r.q_after > r.q_before and r.points == 400 and len(r.curves) == 3
    # the search's value is the critic's at the chosen gains
    chosen = np.tanh(np.arctanh(a) * np.asarray(r.gains, np.float32))
    assert r.q_after == pytest.approx(float(-((chosen - s) ** 2).sum(1).mean()), rel=1e-5)


def test_critic_gains_validate_their_input() -> None:
    from tactinsert.agents.calibration import critic_gains

    c = _QuadraticCritic()
    with pytest.raises(ValueError, match="states/actions"):
        critic_gains(c, np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="grid"):
        critic_gains(c, np.zeros((4, 3)), np.zeros((4, 3)), grid=1)
    assert critic_gains(c, np.zeros((0, 3)), np.zeros((0, 3))).gains == [1.0, 1.0, 1.0]

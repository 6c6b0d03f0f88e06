"""The cell's mirror symmetries: their algebra, their truth in the simulator, the augmentation of
TD3's batches and of the SL regression's, and the replay's record of which symmetries each
transition has."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tactinsert.agents import symmetry
from tactinsert.agents.replay import Batch, ReplayBuffer
from tactinsert.agents.symmetry import ELEMENTS, transform_obs, transform_vec
from tactinsert.sim.robot import GraspVariation

NO_NOISE = GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)


def _flow(n: int = 5, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, 12, 4, 6, 8)).astype(np.float32)


def test_each_element_is_an_involution_and_the_two_mirrors_make_the_turn() -> None:
    obs = _flow()
    vec = np.random.default_rng(1).standard_normal((5, 7)).astype(np.float32)
    for e in ELEMENTS:
        assert not np.array_equal(transform_obs(obs, e), obs)
        np.testing.assert_array_equal(transform_obs(transform_obs(obs, e), e), obs)
        np.testing.assert_array_equal(transform_vec(transform_vec(vec, e), e), vec)
        np.testing.assert_array_equal(transform_vec(vec, e)[:, 3:], vec[:, 3:])  # the one-hot
    both = transform_obs(transform_obs(obs, "mirror_y"), "mirror_x")
    np.testing.assert_array_equal(both, transform_obs(obs, "turn_180"))
    np.testing.assert_array_equal(
        transform_vec(transform_vec(vec, "mirror_y"), "mirror_x"), transform_vec(vec, "turn_180")
    )
    # the inputs are untouched and the dtype kept (float16 replay storage)
    half = obs.astype(np.float16)
    assert transform_obs(half, "mirror_x").dtype == np.float16
    # by hand: sensor 0's horizontal flow at column 0 goes to column W-1, negated
    m = transform_obs(obs, "mirror_x")
    assert m[0, 0, 0, 0, -1] == -obs[0, 0, 0, 0, 0] and m[0, 0, 1, 0, -1] == obs[0, 0, 1, 0, 0]
    t = transform_obs(obs, "turn_180")
    np.testing.assert_array_equal(t[:, :, 0:2], obs[:, :, 2:4])
    np.testing.assert_array_equal(transform_vec(np.array([1.0, 2.0, 3.0]), "mirror_y"), [1, -2, -3])


def test_ft_elements_negate_the_forces_and_torques_a_mirror_turns() -> None:
    ft = np.random.default_rng(2).standard_normal((3, 32, 5)).astype(np.float32)
    for e in ELEMENTS:
        np.testing.assert_array_equal(transform_obs(transform_obs(ft, e, "ft"), e, "ft"), ft)
    both = transform_obs(transform_obs(ft, "mirror_y", "ft"), "mirror_x", "ft")
    np.testing.assert_array_equal(both, transform_obs(ft, "turn_180", "ft"))
    # the x mirror: Fx and Ty change sign (a torque about y turns the other way), Fz never
    m = transform_obs(ft, "mirror_x", "ft")
    np.testing.assert_array_equal(m[..., [0, 4]], -ft[..., [0, 4]])
    np.testing.assert_array_equal(m[..., [1, 2, 3]], ft[..., [1, 2, 3]])
    with pytest.raises(ValueError, match="expected F/T"):
        transform_obs(ft[..., :4], "mirror_x", "ft")


def test_masks_and_shape_checks() -> None:
    assert symmetry.mask_of("hole") == 0b111 and symmetry.mask_of("corner_wall") == 0
    assert symmetry.elements_of(symmetry.mask_of("u_wall")) == ("mirror_y",)
    with pytest.raises(ValueError, match="unknown environment"):
        symmetry.mask_of("table")
    symmetry.check_obs_shape((12, 4, 24, 32), "flow")
    symmetry.check_obs_shape((32, 5), "ft")
    with pytest.raises(ValueError, match="lighting is not mirror-symmetric"):
        symmetry.check_obs_shape((12, 6, 48, 64), "rgb")
    with pytest.raises(ValueError, match="a flow observation is"):
        symmetry.check_obs_shape((12, 6, 48, 64), "flow")
    with pytest.raises(ValueError, match="an? ft observation is|a ft observation is"):
        symmetry.check_obs_shape((32, 6), "ft")
    with pytest.raises(ValueError, match="expected flow"):
        transform_obs(np.zeros((32, 5)), "mirror_x")
    with pytest.raises(ValueError, match="element must be"):
        transform_obs(_flow(), "mirror_z")
    with pytest.raises(ValueError, match="kind must be"):
        transform_obs(_flow(), "mirror_x", "rgb")


@pytest.fixture(scope="module")
def flow_env():
    from tactinsert.envs.insertion import InsertionEnv

    # given starts that insert at once are reported (info["done_at_reset"]), not refused
    return InsertionEnv(
        env="hole",
        obs_mode="flow",
        grasp=NO_NOISE,
        render_all_frames=False,
        inserted_start="report",
    )


def _mirrored_error(err: tuple[float, float, float], element: str) -> tuple[float, ...]:
    return tuple(float(v) for v in transform_vec(np.asarray(err, np.float64), element))


@pytest.mark.parametrize(
    "env_name,obj,err",
    [
        ("hole", "cylinder", (0.0035, -0.0025, math.radians(4.0))),
        ("hole", "hexagon", (-0.0030, 0.0040, math.radians(-6.0))),
        ("hole", "ellipse", (0.0045, 0.0020, math.radians(2.0))),
        ("hole", "cuboid", (-0.0020, -0.0035, math.radians(-3.0))),
        ("line_wall", "cylinder", (0.0040, -0.0020, math.radians(-2.0))),
        ("u_wall", "cuboid", (-0.0035, 0.0030, math.radians(3.0))),
    ],
)
def test_a_mirrored_error_gives_the_mirrored_flow(flow_env, env_name, obj, err) -> None:
    """The truth the augmentation rests on, in the simulator: for every element of the
    environment's group the flow of the mirrored error is the mirrored flow, much closer to it
    than the flow of the error itself is (measured: 1-5 % of that difference)."""
    opts = {"env": env_name, "object": obj}
    obs, info = flow_env.reset(seed=0, options={**opts, "error": err})
    obs = obs.astype(np.float64)
    assert info["blocked_truth"]
    elements = symmetry.elements_of(symmetry.mask_of(env_name))
    assert elements
    for e in elements:
        seen, minfo = flow_env.reset(seed=0, options={**opts, "error": _mirrored_error(err, e)})
        assert minfo["blocked_truth"] == info["blocked_truth"], e
        predicted = transform_obs(obs, e)
        off = np.abs(seen - predicted).mean()
        unlike = np.abs(seen - obs).mean()
        assert off < 0.03 * np.abs(obs).mean(), (e, off, np.abs(obs).mean())
        if unlike > 0.1 * np.abs(obs).mean():  # the line wall's y mirror changes little
            assert off < 0.15 * unlike, (e, off, unlike)


@pytest.mark.parametrize("obj", ["cylinder", "cuboid"])
def test_a_mirrored_error_gives_the_mirrored_wrench(obj) -> None:
    """The F/T observation under the same elements (the wrist sensor in the hand frame)."""
    from tactinsert.envs.insertion import InsertionEnv

    env = InsertionEnv(env="hole", obs_mode="ft", grasp=NO_NOISE, decide_by="truth")
    err = (0.0035, -0.0025, math.radians(4.0))
    ft, info = env.reset(seed=0, options={"object": obj, "error": err})
    assert info["blocked_truth"]
    for e in ELEMENTS:
        seen, _ = env.reset(seed=0, options={"object": obj, "error": _mirrored_error(err, e)})
        off = np.abs(seen - transform_obs(ft, e, "ft")).mean()
        assert off < 0.15 * np.abs(seen - ft).mean() and off < 0.03 * np.abs(ft).mean(), (e, off)


def test_the_corner_wall_has_no_mirror_the_gripper_shares(flow_env) -> None:
    """Why the corner records none: its y-mirror blocks where the original inserts."""
    opts = {"env": "corner_wall", "object": "cylinder"}
    err = (0.0001, 0.0045, math.radians(-7.1))
    _, info = flow_env.reset(seed=0, options={**opts, "error": err})
    _, minfo = flow_env.reset(seed=0, options={**opts, "error": _mirrored_error(err, "mirror_y")})
    assert info["blocked_truth"] != minfo["blocked_truth"]


def _batch(masks: list[int], seed: int = 0) -> Batch:
    r = np.random.default_rng(seed)
    n = len(masks)
    f = np.float32
    return Batch(
        obs=r.standard_normal((n, 12, 4, 6, 8)).astype(np.float16),
        state=r.standard_normal((n, 7)).astype(f),
        action=r.uniform(-1, 1, (n, 3)).astype(f),
        reward=r.standard_normal(n).astype(f),
        next_obs=r.standard_normal((n, 12, 4, 6, 8)).astype(np.float16),
        next_state=r.standard_normal((n, 7)).astype(f),
        not_done=np.ones(n, f),
        symmetries=np.asarray(masks, np.uint8),
    )


def _element_of(before: Batch, after: Batch, row: int) -> str:
    """Which element maps row ``row`` of ``before`` onto ``after`` (every field alike)."""
    found = []
    for e in ("identity", *ELEMENTS):

        def g(x, kind, e=e):
            if e == "identity":
                return x
            return transform_obs(x, e) if kind == "obs" else transform_vec(x, e)

        if all(
            np.array_equal(g(getattr(before, k)[row], kind), getattr(after, k)[row])
            for k, kind in (
                ("obs", "obs"),
                ("next_obs", "obs"),
                ("state", "vec"),
                ("next_state", "vec"),
                ("action", "vec"),
            )
        ):
            found.append(e)
    assert len(found) == 1, (row, found)
    return found[0]


def test_augment_draws_one_element_per_row_among_its_environments() -> None:
    hole, line, none = (symmetry.mask_of(e) for e in ("hole", "line_wall", "corner_wall"))
    masks = [hole] * 400 + [line] * 200 + [none] * 50
    before = _batch(masks)
    after = symmetry.augment(before, np.random.default_rng(3))
    np.testing.assert_array_equal(after.reward, before.reward)
    np.testing.assert_array_equal(after.not_done, before.not_done)
    picked = [_element_of(before, after, r) for r in range(len(masks))]
    hole_counts = {e: picked[:400].count(e) for e in ("identity", *ELEMENTS)}
    assert all(70 <= c <= 130 for c in hole_counts.values()), hole_counts  # 100 each expected
    assert set(picked[400:600]) == {"identity", "mirror_y"}
    assert 70 <= picked[400:600].count("mirror_y") <= 130
    assert set(picked[600:]) == {"identity"}
    # deterministic in its generator; a batch without masks is refused
    again = symmetry.augment(before, np.random.default_rng(3))
    np.testing.assert_array_equal(again.obs, after.obs)
    with pytest.raises(ValueError, match="no symmetry masks"):
        symmetry.augment(dataclasses.replace(before, symmetries=None), np.random.default_rng(0))


def test_replay_records_the_masks_and_loads_checkpoints_without_them() -> None:
    buf = ReplayBuffer(8, (12, 4, 6, 8), 3, 3, "flow")
    obs = _flow(4)
    buf.start_episode(obs[0], np.zeros(3, np.float32))
    for i, m in enumerate((7, 2, 0)):
        buf.add(np.zeros(3, np.float32), 0.0, obs[i + 1], np.zeros(3, np.float32), False, m)
    np.testing.assert_array_equal(buf.gather(np.arange(3)).symmetries, [7, 2, 0])
    state = buf.state_dict()
    other = ReplayBuffer(8, (12, 4, 6, 8), 3, 3, "flow")
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.symmetries[:3], [7, 2, 0])
    del state["symmetries"]  # a checkpoint from before the masks
    old = ReplayBuffer(8, (12, 4, 6, 8), 3, 3, "flow")
    old.symmetries[:] = 5
    old.load_state_dict(state)
    np.testing.assert_array_equal(old.symmetries[:3], 0)


def _quadrant_ft_data(n: int, rng: np.random.Generator, signs=(1.0, 1.0)):
    """F/T windows (n, 8, 5) whose Fx, Ty carry the error's x and Fy, Tx its y, as the cell's do
    (forces a vector, torques a pseudovector: the mirrors act on them as on the cell's), errors
    (x, y) in one quadrant of +-(0.1 ... 0.5) given by ``signs``, theta 0."""
    err = np.zeros((n, 3), np.float32)
    err[:, :2] = rng.uniform(0.1, 0.5, (n, 2)) * np.asarray(signs)
    obs = np.zeros((n, 8, 5), np.float32)
    obs[..., 0] = err[:, None, 0]
    obs[..., 1] = err[:, None, 1]
    obs[..., 2] = 1.0
    obs[..., 3] = 0.5 * err[:, None, 1]
    obs[..., 4] = 0.5 * err[:, None, 0]
    return obs + 0.01 * rng.standard_normal(obs.shape).astype(np.float32), err


def test_a_regression_shown_the_mirror_images_predicts_the_quadrants_it_never_saw() -> None:
    """Trained on errors of the +x, +y quadrant only, the regression with every point's mirror
    images (a hole's mask: all three elements) predicts the other three quadrants as well as
    the one it saw; without them it does not."""
    import torch

    from tactinsert.agents.networks import ActorSpec, build_actor
    from tactinsert.agents.sl import RegressionConfig, fit_regression, regression_mse

    rng = np.random.default_rng(0)
    obs, err = _quadrant_ft_data(300, rng)
    spec = ActorSpec(kind="ft", obs_shape=(8, 5), lstm_hidden=16, lstm_layers=1, mlp_hidden=(16,))
    cfg = RegressionConfig(epochs=40, lr=1e-2, batch_size=30, shrink_outputs=False)
    mse = {}
    for name, masks in (("plain", None), ("mirrored", np.full(300, symmetry.mask_of("hole")))):
        torch.manual_seed(0)
        actor = build_actor(spec)
        fit_regression(
            actor, obs, err, cfg, np.random.default_rng(1), symmetries=masks, obs_kind="ft"
        )
        for signs in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
            o, e = _quadrant_ft_data(200, np.random.default_rng(9), signs)
            mse[name, signs] = regression_mse(actor, o, e)
    seen = mse["mirrored", (1, 1)]
    assert seen < 0.005, mse
    for signs in ((-1, 1), (1, -1), (-1, -1)):
        assert mse["mirrored", signs] < max(2 * seen, 0.005), mse
        assert mse["plain", signs] > 5 * mse["mirrored", signs], mse
    # the masks are the points'; an observation the symmetries do not act on is refused
    with pytest.raises(ValueError, match="symmetries: expected"):
        fit_regression(build_actor(spec), obs, err, cfg, rng, symmetries=np.zeros(3), obs_kind="ft")
    with pytest.raises(ValueError, match="lighting is not mirror-symmetric"):
        fit_regression(
            build_actor(spec), obs, err, cfg, rng, symmetries=np.zeros(300), obs_kind="rgb"
        )

"""InsertionEnv under random input (hypothesis): bad actions and options raise ValueError naming
them, good ones give an observation in the space; nothing else escapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim import objects, scenes

# one attempt costs tens of ms: few examples, no deadline
SETTINGS = settings(max_examples=20, deadline=None)
BOUND_XY, BOUND_THETA = 0.012, math.radians(15.0)  # the episode's bounds (tactinsert.envs.reward)


@pytest.fixture(scope="module")
def env() -> InsertionEnv:
    return InsertionEnv(
        env="hole", objects="cuboid", obs_mode="ft", decide_by="truth", inserted_start="report"
    )


def _start(env: InsertionEnv) -> None:
    """A start 5 mm off toward -y: blocked, the episode open."""
    _, info = env.reset(seed=0, options={"error": (0.0, -0.005, 0.0)})
    assert not info["done_at_reset"]


finite = st.floats(-3.0, 3.0, allow_nan=False)
bad_value = st.sampled_from([math.nan, math.inf, -math.inf])


@st.composite
def bad_actions(draw: st.DrawFn) -> object:
    kind = draw(st.sampled_from(["nonfinite", "shape", "dtype", "ragged", "none"]))
    if kind == "nonfinite":
        a = [draw(finite) for _ in range(3)]
        a[draw(st.integers(0, 2))] = draw(bad_value)
        return np.array(a, dtype=draw(st.sampled_from([np.float32, np.float64])))
    if kind == "shape":
        n = draw(st.sampled_from([(), (2,), (4,), (1, 3), (3, 1), (0,)]))
        return np.zeros(n)
    if kind == "dtype":
        return draw(
            st.sampled_from(
                [np.array(["a", "b", "c"]), np.array([1 + 1j, 0, 0]), np.array([{}, 0, 0])]
            )
        )
    if kind == "ragged":
        return [0.1, [0.2, 0.3], 0.4]
    return None


@SETTINGS
@given(action=bad_actions())
def test_bad_actions_raise_value_error_naming_action(env: InsertionEnv, action: object) -> None:
    _start(env)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


@SETTINGS
@given(
    action=st.lists(finite, min_size=3, max_size=3),
    dtype=st.sampled_from([np.float32, np.float64, np.int64]),
)
def test_finite_actions_of_any_number_dtype_step(
    env: InsertionEnv, action: list[float], dtype: type
) -> None:
    _start(env)
    obs, r, term, trunc, info = env.step(np.array(action).astype(dtype))
    assert env.observation_space.contains(obs) and math.isfinite(r)
    assert np.isfinite(info["error"]).all()


def _in_bounds(err: tuple[float, float, float]) -> bool:
    return abs(err[0]) <= BOUND_XY and abs(err[1]) <= BOUND_XY and abs(err[2]) <= BOUND_THETA


@SETTINGS
@given(
    err=st.tuples(
        st.floats(-0.02, 0.02, allow_nan=False),
        st.floats(-0.02, 0.02, allow_nan=False),
        st.floats(-0.4, 0.4, allow_nan=False),
    )
)
def test_errors_within_the_bounds_start_and_beyond_are_refused(
    env: InsertionEnv, err: tuple[float, float, float]
) -> None:
    if _in_bounds(err):
        obs, info = env.reset(seed=1, options={"error": err})
        assert env.observation_space.contains(obs)
        assert np.array_equal(info["error"], np.array(err))
    else:
        with pytest.raises(ValueError, match=r"options\['error'\]"):
            env.reset(seed=1, options={"error": err})


@SETTINGS
@given(
    key=st.sampled_from(["env", "object", "error", "colour"]),
    value=st.one_of(
        st.text(max_size=12),
        st.integers(),
        st.lists(st.floats(allow_nan=True), max_size=4),
        st.none(),
    ),
)
def test_random_options_are_taken_or_refused_by_name(
    env: InsertionEnv, key: str, value: object
) -> None:
    valid = {
        "env": scenes.ENVIRONMENTS,
        "object": objects.ALL_OBJECTS,
    }
    try:
        env.reset(seed=2, options={key: value})
    except ValueError as e:
        msg = str(e)
        assert (key == "colour" and "colour" in msg) or f"options['{key}']" in msg, msg
        assert key != "colour" or "unknown keys" in msg
        if key in valid:
            assert value not in valid[key]
    else:
        assert key != "colour"
        assert key == "error" or value is None or value in valid[key]

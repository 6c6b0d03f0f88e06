"""The mirror symmetries of the insertion cell, acting on flow observations, errors and actions.

The gripper, its two GelSlims and every training object are symmetric under a reflection across
the hand's x-z plane and across its y-z plane (the pads face each other along y), and so is the
hole: a reflected error gives the reflected observation. The line and U walls keep only the
reflection that maps the wall onto itself (y -> -y), the corner wall none that the gripper shares.
With the error in the hand's frame (x, y, theta) and the action (dx, dy, dtheta) likewise:

=============  ================  ==================================================  =======================
element        error, action     flow (12, 4, H, W): sensor s at channels 2s, 2s + 1  F/T (32, Fx Fy Fz Tx Ty)
=============  ================  ==================================================  =======================
``mirror_x``   (-x, y, -theta)   columns reversed, horizontal flow negated           (-Fx, Fy, Fz, Tx, -Ty)
``mirror_y``   (x, -y, -theta)   the two sensors swapped, columns reversed,          (Fx, -Fy, Fz, -Tx, Ty)
                                 horizontal flow negated (each pad's image x is
                                 the other's mirrored)
``turn_180``   (-x, -y, theta)   the two sensors swapped (mirror_x after mirror_y)   (-Fx, -Fy, Fz, -Tx, -Ty)
=============  ================  ==================================================  =======================

(a force is a vector and a torque a pseudovector: a reflection negates the torque's components
in the mirror's plane, a turn those across its axis).

Checked in the simulator, not assumed (``tests/test_symmetry.py``; the measured deviations are
in docs/results.md, "Environment and probe"): over random blocked hole attempts the flow of the
transformed error is close to the transformed flow, which holds with Coulomb's (elliptic)
friction cone and not with MuJoCo's pyramidal one, whose tangent frame breaks the mirror. The
reward, termination and success depend on the error's size only, so a transition reflected as a
whole (observations, true errors, action) is a transition the cell could have produced.
``augment`` applies one element, drawn per row among those valid for its environment (identity
included), to a sampled batch: the replay holds each attempt once and the learner sees all its
mirror images (``TrainConfig.augment_symmetry``; our addition, not the paper's). ``draw`` and
``apply_drawn`` do the same for the SL regression's batches (``agents.sl.fit_regression``).
The RGB frames are not symmetric (the LEDs light the gel from one side): flow and F/T only.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tactinsert.agents.replay import Batch

ELEMENTS: tuple[str, ...] = ("mirror_x", "mirror_y", "turn_180")
# The elements each environment is symmetric under (the identity is always one).
ENV_SYMMETRIES: dict[str, tuple[str, ...]] = {
    "line_wall": ("mirror_y",),
    "corner_wall": (),
    "u_wall": ("mirror_y",),
    "hole": ELEMENTS,
}
# Sign of each (x, y, theta) component under each element.
_SIGNS = {
    "mirror_x": np.array([-1.0, 1.0, -1.0], np.float32),
    "mirror_y": np.array([1.0, -1.0, -1.0], np.float32),
    "turn_180": np.array([-1.0, -1.0, 1.0], np.float32),
}
FLOW_CHANNELS = 4  # (dx, dy) of sensor 0, then of sensor 1
FT_CHANNELS = 5  # Fx, Fy, Fz, Tx, Ty in the hand frame
_FT_SIGNS = {
    "mirror_x": np.array([-1.0, 1.0, 1.0, 1.0, -1.0], np.float32),
    "mirror_y": np.array([1.0, -1.0, 1.0, -1.0, 1.0], np.float32),
    "turn_180": np.array([-1.0, -1.0, 1.0, -1.0, -1.0], np.float32),
}
OBS_KINDS = ("flow", "ft")


def mask_of(env_name: str) -> int:
    """The bit mask (bit i: ``ELEMENTS[i]``) of the elements ``env_name`` is symmetric under."""
    if env_name not in ENV_SYMMETRIES:
        raise ValueError(f"symmetry: unknown environment {env_name!r}")
    return sum(1 << ELEMENTS.index(e) for e in ENV_SYMMETRIES[env_name])


def elements_of(mask: int) -> tuple[str, ...]:
    """The elements a mask names, in ``ELEMENTS``' order."""
    return tuple(e for i, e in enumerate(ELEMENTS) if mask & (1 << i))


def check_obs_shape(obs_shape: tuple[int, ...], kind: str) -> None:
    """ValueError unless ``obs_shape`` is one observation of ``kind``: flow (T, 4, H, W) or F/T
    (T, 5)."""
    if kind not in OBS_KINDS:
        raise ValueError(
            f"symmetry: acts on {' and '.join(OBS_KINDS)} observations, not {kind!r} (the RGB "
            "frames' lighting is not mirror-symmetric)"
        )
    flow = len(obs_shape) == 4 and obs_shape[1] == FLOW_CHANNELS
    ft = len(obs_shape) == 2 and obs_shape[1] == FT_CHANNELS
    if not (flow if kind == "flow" else ft):
        want = "(frames, 4, rows, columns)" if kind == "flow" else "(samples, 5)"
        raise ValueError(f"symmetry: a {kind} observation is {want}, got {tuple(obs_shape)}")


def _check_element(element: str) -> None:
    if element not in ELEMENTS:
        raise ValueError(f"symmetry: element must be one of {ELEMENTS}, got {element!r}")


def transform_obs(obs: np.ndarray, element: str, kind: str = "flow") -> np.ndarray:
    """``element`` applied to observations of ``kind``: flow (..., 4, H, W) or F/T (..., 5); a
    new array of the same dtype."""
    _check_element(element)
    if kind == "ft":
        if obs.ndim < 1 or obs.shape[-1] != FT_CHANNELS:
            raise ValueError(f"symmetry: expected F/T (..., 5), got shape {obs.shape}")
        return obs * _FT_SIGNS[element].astype(obs.dtype)
    if kind != "flow":
        raise ValueError(f"symmetry: kind must be one of {OBS_KINDS}, got {kind!r}")
    if obs.ndim < 3 or obs.shape[-3] != FLOW_CHANNELS:
        raise ValueError(f"symmetry: expected flow (..., 4, H, W), got shape {obs.shape}")
    if element == "turn_180":
        return np.ascontiguousarray(obs[..., [2, 3, 0, 1], :, :])
    order = [0, 1, 2, 3] if element == "mirror_x" else [2, 3, 0, 1]
    out = np.ascontiguousarray(obs[..., order, :, ::-1])
    out[..., 0, :, :] *= -1
    out[..., 2, :, :] *= -1
    return out


def transform_vec(v: np.ndarray, element: str) -> np.ndarray:
    """``element`` applied to errors or actions (..., n >= 3): the first three components are
    (x, y, theta); the rest (the critic's environment one-hot) are kept."""
    _check_element(element)
    out = np.array(v, copy=True)
    out[..., :3] *= _SIGNS[element].astype(out.dtype)
    return out


def draw(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per row of ``masks`` (symmetry bit masks), an element drawn uniformly from the identity
    and those its mask names: 0 for the identity, i + 1 for ``ELEMENTS[i]``. ``rng`` draws one
    number per row."""
    masks = np.asarray(masks).reshape(-1)
    u = rng.random(len(masks))
    pick = np.zeros(len(masks), np.int64)
    for r, m in enumerate(masks):
        choices = [0] + [i + 1 for i in range(len(ELEMENTS)) if int(m) & (1 << i)]
        pick[r] = choices[min(int(u[r] * len(choices)), len(choices) - 1)]
    return pick


def apply_drawn(
    pick: np.ndarray, kind: str, obs: tuple[np.ndarray, ...], vecs: tuple[np.ndarray, ...]
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Row r of every array in ``obs`` (observations of ``kind``) and ``vecs`` (errors, actions)
    under the element ``pick[r]`` of ``draw``: new arrays, the inputs untouched."""
    out_obs = [np.array(a, copy=True) for a in obs]
    out_vecs = [np.array(a, copy=True) for a in vecs]
    for i, element in enumerate(ELEMENTS):
        rows = np.flatnonzero(pick == i + 1)
        if len(rows) == 0:
            continue
        for a in out_obs:
            a[rows] = transform_obs(a[rows], element, kind)
        for a in out_vecs:
            a[rows] = transform_vec(a[rows], element)
    return out_obs, out_vecs


def augment(batch: Batch, rng: np.random.Generator, kind: str = "flow") -> Batch:
    """Each row of ``batch`` (observations of ``kind``) under one element drawn uniformly from
    the identity and those of its ``symmetries`` mask, the same for its observation, next
    observation, errors and action. Rows whose mask is 0 stay as they are; ``rng`` draws one
    number per row."""
    if batch.symmetries is None:
        raise ValueError("symmetry: the batch carries no symmetry masks")
    pick = draw(batch.symmetries, rng)
    if not pick.any():
        return batch
    (obs, next_obs), (state, next_state, action) = apply_drawn(
        pick,
        kind,
        (batch.obs, batch.next_obs),
        (batch.state, batch.next_state, batch.action),
    )
    return dataclasses.replace(
        batch, obs=obs, next_obs=next_obs, state=state, next_state=next_state, action=action
    )

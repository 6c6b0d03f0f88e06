"""The probe's network readout (``probe_net``): against fields whose error is known."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.agents import symmetry
from tactinsert.analysis import probe, probe_net

HOLE = symmetry.mask_of("hole")
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _field(error: np.ndarray, rng: np.random.Generator, noise: float = 0.05) -> np.ndarray:
    """Flow (N, 3, 4, 6, 8) of a known, mirror-symmetric cell: the object's in-grasp x slides
    both pads along their width (pad x = -/+ hand x: sensor 1's dx is minus sensor 0's), its y
    presses one pad up and the other down; the amount grows with |x| and |y| away from the
    clearance (a rim contact), and is felt more on the lower rows (the contact is low)."""
    n = len(error)
    rows = np.linspace(0.2, 1.0, 6)[:, None] * np.ones((1, 8))
    ax = np.sign(error[:, 0]) * np.maximum(np.abs(error[:, 0]) - 1.0, 0.0)
    ay = np.sign(error[:, 1]) * np.maximum(np.abs(error[:, 1]) - 1.0, 0.0)
    f = np.zeros((n, 3, 4, 6, 8))
    for t in range(3):
        s = (t + 1) / 3
        f[:, t, 0] = s * ax[:, None, None] * rows
        f[:, t, 2] = -s * ax[:, None, None] * rows
        f[:, t, 1] = s * ay[:, None, None] * rows
        f[:, t, 3] = -s * ay[:, None, None] * rows
    return f + noise * rng.standard_normal(f.shape)


def _errors(n: int, rng: np.random.Generator) -> np.ndarray:
    return np.column_stack([rng.uniform(-6, 6, (n, 2)), rng.uniform(-10, 10, n)])


def test_the_test_field_has_the_cells_mirror_symmetries() -> None:
    rng = np.random.default_rng(0)
    e = _errors(20, rng)
    for element in symmetry.ELEMENTS:
        ge = symmetry.transform_vec(e, element)
        mirrored = symmetry.transform_obs(_field(e, rng, noise=0.0), element, "flow")
        assert np.allclose(mirrored, _field(ge, rng, noise=0.0))


def _split(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.arange(n)
    return idx[: n // 2], idx[n // 2 : 3 * n // 4], idx[3 * n // 4 :]


def test_the_net_readout_recovers_a_rim_contacts_error() -> None:
    rng = np.random.default_rng(1)
    e = _errors(320, rng)
    obs = _field(e, rng)
    fit, val, test = _split(len(e))
    cfg = probe_net.NetConfig(epochs=30, seed=0)
    pred, info = probe_net.fit_heldout(obs, e, fit, val, test, cfg, "flow", HOLE)
    r2 = probe.r2(e[test], pred)
    # beyond the 1 mm clearance x and y are read in magnitude too; within it the field is zero
    assert r2[0] > 0.95 and r2[1] > 0.95, r2
    assert info["mirrors"] and 1 <= info["best_epoch"] <= cfg.epochs
    assert set(info["validation_r2"]) == {"x", "y", "theta"}
    # the same seed gives the same network
    again, _ = probe_net.fit_heldout(obs, e, fit, val, test, cfg, "flow", HOLE)
    assert np.array_equal(again, pred)


def test_mirror_images_teach_the_side_it_never_saw() -> None:
    """Trained on x > 0 only: with the cell's mirror images it reads x < 0 too, without them it
    cannot (it has never seen the other pad direction)."""
    rng = np.random.default_rng(2)
    e = _errors(480, rng)
    obs = _field(e, rng)
    pos, neg = np.flatnonzero(e[:, 0] > 0), np.flatnonzero(e[:, 0] < -2)
    fit, val = pos[: 2 * len(pos) // 3], pos[2 * len(pos) // 3 :]
    cfg = probe_net.NetConfig(epochs=30, seed=0)
    with_m, _ = probe_net.fit_heldout(obs, e, fit, val, neg, cfg, "flow", HOLE)
    without, info = probe_net.fit_heldout(obs, e, fit, val, neg, cfg, None)
    err_with = np.abs(with_m[:, 0] - e[neg, 0]).mean()
    err_without = np.abs(without[:, 0] - e[neg, 0]).mean()
    assert err_with < 0.5, err_with  # mm, on x in [-6, -2]
    assert err_without > 2.5, (err_with, err_without)  # it reads them as x > 0
    assert not info["mirrors"]


def test_the_net_readout_reads_a_stream() -> None:
    rng = np.random.default_rng(3)
    e = _errors(300, rng)
    w = rng.standard_normal((3, 8 * 5))
    obs = (e / [6, 6, 10]) @ w + 0.05 * rng.standard_normal((len(e), 40))
    fit, val, test = _split(len(e))
    pred, _ = probe_net.fit_heldout(
        obs.reshape(-1, 8, 5), e, fit, val, test, probe_net.NetConfig(epochs=60, seed=0)
    )
    assert (probe.r2(e[test], pred) > 0.9).all()


def test_the_net_readout_rejects_bad_input() -> None:
    e = np.zeros((10, 3))
    idx = np.arange(10)
    cfg = probe_net.NetConfig(epochs=1)
    with pytest.raises(ValueError, match=r"\(F, C, H, W\) or \(T, C\)"):
        probe_net.fit_heldout(np.zeros((10, 5)), e, idx[:5], idx[5:8], idx[8:], cfg)
    with pytest.raises(ValueError, match="error \\(N, 3\\)"):
        probe_net.fit_heldout(np.zeros((10, 8, 5)), e[:, :2], idx[:5], idx[5:8], idx[8:], cfg)
    bad = np.zeros((10, 8, 5))
    bad[3, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        probe_net.fit_heldout(bad, e, idx[:5], idx[5:8], idx[8:], cfg)
    with pytest.raises(ValueError, match="validation"):
        probe_net.fit_heldout(np.zeros((10, 8, 5)), e, idx[:5], idx[:0], idx[8:], cfg)
    with pytest.raises(ValueError, match="a flow observation"):
        probe_net.fit_heldout(
            np.zeros((10, 8, 5)), e, idx[:5], idx[5:8], idx[8:], cfg, "flow", HOLE
        )
    with pytest.raises(ValueError, match="epochs"):
        probe_net.NetConfig(epochs=0)
    with pytest.raises(ValueError, match="dropout"):
        probe_net.NetConfig(dropout=1.0)
    with pytest.raises(ValueError, match="threads"):
        probe_net.NetConfig(threads=-1)


def test_feature_layout_of_each_mode() -> None:
    n = 3
    shapes = {"flow": (12, 4, 6, 8), "markers": (12, 4, 6, 8), "rgb": (12, 6, 12, 16)}
    shapes |= {"ft": (32, 5), "truth": (30, 7)}
    for mode, shape in shapes.items():
        x = np.arange(n * int(np.prod(shape)), dtype=float).reshape(n, -1)
        assert probe.feature_layout(x, mode).shape == (n, *shape)
    obs = np.zeros((12, 4, 24, 32))
    assert probe.feature_layout(probe.pooled_features(obs, "flow")[None], "flow").shape == (
        1,
        12,
        4,
        6,
        8,
    )
    with pytest.raises(ValueError, match="not \\(N, k \\* 5\\)"):
        probe.feature_layout(np.zeros((2, 7)), "ft")


def test_the_readout_is_a_function_of_its_seed_whatever_torchs_threads() -> None:
    """One torch thread while training (``NetConfig.threads``): the same network whatever the
    caller's thread count, which is restored afterwards."""
    import torch

    rng = np.random.default_rng(4)
    e = _errors(160, rng)
    obs = _field(e, rng)
    fit, val, test = _split(len(e))
    cfg = probe_net.NetConfig(epochs=5, seed=0)
    before = torch.get_num_threads()
    try:
        preds = []
        for n in (1, 2):
            torch.set_num_threads(n)
            preds.append(probe_net.fit_heldout(obs, e, fit, val, test, cfg, "flow", HOLE)[0])
            assert torch.get_num_threads() == n
        assert np.array_equal(preds[0], preds[1])
    finally:
        torch.set_num_threads(before)


def test_the_probes_net_readout_over_objects_and_per_object() -> None:
    """``probe.net_heldout``: one network over every object's split (each object's test
    predictions returned apart), or one object's alone; None for ``cfg.net`` is refused."""
    rng = np.random.default_rng(5)
    n = 240
    e = _errors(n, rng)
    data = {
        "feat_flow": _field(e, rng).reshape(n, -1),
        "error": e,
        "object": np.arange(n) % 2,
        "unstable": np.zeros(n, bool),
    }
    cfg = probe.ProbeConfig(objects=("cuboid", "cylinder"), net=probe_net.NetConfig(epochs=20))
    splits = probe.splits(data, cfg)
    preds, info = probe.net_heldout(data, "flow", splits, cfg)
    assert info["mirrors"]
    for obj, s in splits.items():
        assert preds[obj].shape == (len(s.test), 3)
        assert (probe.r2(e[s.test], preds[obj])[:2] > 0.9).all()
    one, info = probe.net_heldout(data, "flow", {"cuboid": splits["cuboid"]}, cfg, mirrors=False)
    assert set(one) == {"cuboid"} and not info["mirrors"]
    with pytest.raises(ValueError, match="cfg.net"):
        probe.net_heldout(data, "flow", splits, probe.ProbeConfig(net=None))

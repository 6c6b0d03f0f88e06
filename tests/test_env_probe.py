"""The probe: its regressor and R^2 on known data, and a small end-to-end smoke run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tactinsert.analysis import probe
from tactinsert.sim.robot import GraspVariation


def test_r2_by_hand() -> None:
    y = np.array([[1.0], [2.0], [3.0]])
    assert probe.r2(y, y)[0] == pytest.approx(1.0)
    assert probe.r2(y, np.full_like(y, 2.0))[0] == pytest.approx(0.0)
    # residuals (0.5, 0, -0.5): 1 - 0.5 / 2 = 0.75
    assert probe.r2(y, y + np.array([[0.5], [0.0], [-0.5]]))[0] == pytest.approx(0.75)


def test_ridge_recovers_a_linear_map() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 40))
    w = rng.normal(size=(40, 3))
    y = x @ w + 0.01 * rng.normal(size=(300, 3))
    model = probe.ridge_fit(x[:200], y[:200], alpha=0.1)
    assert probe.r2(y[200:], probe.ridge_predict(model, x[200:])).min() > 0.99
    # unrelated targets: held-out R^2 near or below zero
    noise = rng.normal(size=(300, 3))
    model = probe.ridge_fit(x[:200], noise[:200], alpha=10.0)
    assert probe.r2(noise[200:], probe.ridge_predict(model, x[200:])).max() < 0.1


def test_rbf_readout_recovers_a_magnitude_that_a_linear_one_cannot() -> None:
    """y = |x0| (a sign-symmetric map, as "which edge was hit" against "how far"): linear
    R^2 near zero, the kernel readout close to one; a linear map stays recoverable."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, size=(400, 3))
    y = np.stack([np.abs(x[:, 0]), x[:, 1], rng.normal(size=400)], axis=1)
    lin = probe.r2(y[300:], probe.ridge_predict(probe.ridge_fit(x[:300], y[:300], 1.0), x[300:]))
    rbf = probe.r2(y[300:], probe.rbf_predict(probe.rbf_fit(x[:300], y[:300], 1e-2, 1.0), x[300:]))
    assert lin[0] < 0.05 and rbf[0] > 0.9
    assert rbf[1] > 0.95
    assert rbf[2] < 0.1  # noise stays unpredictable


def test_splits_and_heldout_readouts() -> None:
    """The probe's split per object: disjoint, unstable attempts left out, a quarter held out;
    a readout of features that hold x and y exactly gets them back on the held-out part, and
    theta (noise) not; an object with too few usable attempts is refused by name."""
    rng = np.random.default_rng(2)
    n = 400
    err = rng.uniform(-1.0, 1.0, size=(n, 3))
    data = {
        "error": err,
        "object": np.arange(n) % 2,
        "unstable": np.arange(n) % 10 == 0,
        "feat": np.concatenate([err[:, :2], rng.normal(size=(n, 5))], axis=1),
    }
    cfg = probe.ProbeConfig(objects=("cuboid", "cylinder"), seed=3)
    sp = probe.splits(data, cfg)
    for oi, obj in enumerate(cfg.objects):
        s = sp[obj]
        usable = np.flatnonzero((data["object"] == oi) & ~data["unstable"])
        parts = np.concatenate([s.fit, s.val, s.test])
        assert sorted(parts.tolist()) == usable.tolist()  # disjoint, complete
        assert len(s.test) == round(len(usable) * cfg.test_fraction)
        assert sorted(s.train.tolist()) == sorted(np.concatenate([s.fit, s.val]).tolist())
        for heldout in (probe.ridge_heldout, probe.rbf_heldout):
            hyper, pred = heldout(data["feat"], err, s, cfg)
            assert len(hyper) == 3 and pred.shape == (len(s.test), 3)
            score = probe.r2(err[s.test], pred)
            assert score[0] > 0.95 and score[1] > 0.95 and score[2] < 0.2
    few = dict(data, unstable=data["object"] == 1)  # no usable cylinder attempt
    with pytest.raises(ValueError, match="cylinder has 0 usable attempts"):
        probe.splits(few, cfg)


def test_pooled_features_shapes() -> None:
    assert probe.pooled_features(np.zeros((12, 4, 24, 32), np.float32), "flow").shape == (
        12 * 4 * 6 * 8,
    )
    assert probe.pooled_features(np.zeros((12, 6, 48, 64), np.uint8), "rgb").shape == (
        12 * 6 * 12 * 16,
    )
    assert probe.pooled_features(np.zeros((32, 5), np.float32), "ft").shape == (160,)


def test_probe_command_smoke(tmp_path: Path) -> None:
    from tactinsert.cli import main

    out = tmp_path / "probe"
    args = ["probe", "--attempts", "20", "--objects", "cuboid,cylinder", "--kept-frames-only"]
    args += ["--save-features", "--grasp-tilt-deg", "0.5", "--grasp-x-offset-mm", "0"]
    args += ["--net-epochs", "2", "--net-seed", "3"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    res = json.loads((out / "probe.json").read_text())
    # the grasp variations given on the command line, the others the env's defaults
    assert res["config"]["grasp"]["tilt"] == pytest.approx(math.radians(0.5))
    assert res["config"]["grasp"]["x_offset"] == 0.0
    assert res["config"]["grasp"]["height_offset"] == GraspVariation().height_offset
    assert res["config"]["net"]["epochs"] == 2 and res["config"]["net"]["seed"] == 3
    for obj in ("cuboid", "cylinder"):
        for mode in probe.MODES:
            assert set(res[obj][mode]) >= {"x", "y", "theta", "alpha", "rbf", "net"}
            assert set(res[obj][mode]["net"]) == {"x", "y", "theta"}
    for mode in probe.MODES:  # one network per mode, mirror images where the mode has them
        assert res["net"][mode]["mirrors"] == (mode in probe.MIRROR_KIND)
        assert 1 <= res["net"][mode]["best_epoch"] <= 2
    sd = res["slip_detector"]
    assert (
        sd["true_blocked"] + sd["true_inserted"] + sd["false_blocked"] + sd["missed_blocked"] == 20
    )
    md = (out / "probe.md").read_text()
    assert "| cuboid | flow |" in md and "net R^2 x" in md
    data = np.load(out / "probe_features.npz")
    assert data["error"].shape == (20, 3)
    assert data["feat_markers"].shape == data["feat_flow"].shape == (20, 12 * 4 * 6 * 8)


def test_probe_command_rejects_negative_net_epochs(tmp_path: Path, capsys) -> None:
    from tactinsert.cli import main

    args = ["probe", "--attempts", "40", "--net-epochs", "-1", "--out", str(tmp_path)]
    assert main(args) != 0
    assert "--net-epochs: expected >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "probe.json").exists()


def test_the_probe_without_a_network_readout() -> None:
    """``net=None`` (``--net-epochs 0``): the linear and kernel readouts only, and the table
    without the network's columns."""
    rng = np.random.default_rng(0)
    n = 64
    data = {f"feat_{m}": rng.standard_normal((n, 12 * 5)) for m in probe.MODES}
    data.update(
        error=rng.standard_normal((n, 3)),
        object=np.arange(n) % 2,
        unstable=np.zeros(n, bool),
        blocked=np.zeros(n, bool),
        blocked_truth=np.zeros(n, bool),
    )
    cfg = probe.ProbeConfig(objects=("cuboid", "cylinder"), net=None)
    res = probe.fit_and_score(data, cfg)
    assert "net" not in res and "net" not in res["cuboid"]["flow"]
    assert "net R^2" not in probe.markdown(res)


def test_probe_command_rejects_a_negative_grasp_range(tmp_path: Path, capsys) -> None:
    from tactinsert.cli import main

    args = ["probe", "--attempts", "40", "--grasp-tilt-deg", "-1", "--out", str(tmp_path)]
    assert main(args) != 0
    assert "--grasp-tilt-deg: expected a finite value >= 0, got -1.0" in capsys.readouterr().err
    assert not (tmp_path / "probe.json").exists()


def test_flow_summary_recovers_a_rigid_motion_and_ignores_a_dilation() -> None:
    """A known field per pad: a translation (a, b) plus a small rotation t (dx = a - t v,
    dy = b + t u) gives means (a, b) and the rotation terms (-t, t); a radial dilation on top
    (the gel pushed outward by pressing) changes none of the four."""
    h, w = 6, 8
    v = (np.arange(h) - 2.5)[:, None] * np.ones((1, w))
    u = np.ones((h, 1)) * (np.arange(w) - 3.5)[None]
    flow = np.zeros((3, 4, h, w))  # 3 frames
    motions = [(2.0, -1.0, 0.1), (-0.5, 3.0, -0.05)]  # (a, b, t) per pad
    for pad, (a, b, t) in enumerate(motions):
        for f in range(3):
            k = f + 1  # each frame the motion grows
            flow[f, 2 * pad] = k * (a - t * v) + 0.3 * u
            flow[f, 2 * pad + 1] = k * (b + t * u) + 0.3 * v
    got = probe.flow_summary(flow)
    assert got.shape == (3, 8)
    for pad, (a, b, t) in enumerate(motions):
        for f in range(3):
            k = f + 1
            np.testing.assert_allclose(
                got[f, 4 * pad : 4 * pad + 4], k * np.array([a, b, -t, t]), atol=1e-12
            )
    # leading batch dimensions pass through
    assert probe.flow_summary(np.stack([flow, flow])).shape == (2, 3, 8)


def test_pooled_markers_by_hand() -> None:
    """Per-cell means of known marker displacements, in the flow's channel order."""
    # 4 markers on a 480x640 image: cells of 80x80 px on a (6, 8) grid
    ref0 = np.array([[10.0, 10.0], [20.0, 30.0], [630.0, 470.0], [400.0, 250.0]])
    ref = np.stack([ref0, ref0 + 1.0])  # (P=2, M, 2)
    disp = np.zeros((1, 2, 4, 2))
    disp[0, 0, 0] = (1.0, 2.0)  # pad 0: the two markers of cell (0, 0) average to (2, 3)
    disp[0, 0, 1] = (3.0, 4.0)
    disp[0, 1, 2] = (-3.0, 0.5)  # pad 1: cell (5, 7) alone
    feats = probe.pooled_markers(ref[None] + disp, ref, (480, 640)).reshape(1, 4, 6, 8)
    expect = np.zeros((1, 4, 6, 8))
    expect[0, 0, 0, 0], expect[0, 1, 0, 0] = 2.0, 3.0
    expect[0, 2, 5, 7], expect[0, 3, 5, 7] = -3.0, 0.5
    np.testing.assert_allclose(feats, expect)
    # the same layout as the pooled flow features
    assert feats.size == probe.pooled_features(np.zeros((1, 4, 24, 32)), "flow").size

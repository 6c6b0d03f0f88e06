"""The probe: does the tactile signal carry the pose error? (The paper's premise, before any RL.)

Collect random single attempts in an environment (by default the hole) over the training
objects, each at an error drawn uniformly in the training ranges with a fresh grasp, keep the
observation of the attempt in all three modes (flow, rgb, ft), and fit a ridge regressor per
object and mode from the (pooled, standardised) observation to the true error (x, y, theta),
and beside it a Gaussian-kernel ridge (``rbf``: a nonlinear readout of the same features).
Two more rows separate the physics from the sensing: ``markers`` fits the same regressor to the
simulator's TRUE marker displacements (vs the reference frames of the grasp) pooled on the same
6x8 cells as the flow, i.e. the flow without the tracker; ``truth`` fits it to the simulator's
own in-grasp motion (slip and 6-DoF deflection at the 30 frame times): how much of the error the
object's own motion in one attempt reveals to a linear readout, the ceiling of the tactile modes'
linear readouts (not of the network's below: the flow also shows where and how the contact sits
on the pad, and the truth row is trained without mirror images). A third readout, ``net``
(``probe_net``), is a small network on the same features laid out as frames and channels,
trained on every object's training attempts together and with the cell's mirror images (flow,
markers, F/T; not RGB, whose lighting is not symmetric), scored on the same held-out attempts of
each object.
Report the held-out R^2 per object, mode and axis, and how often the slip detector's blocked
decision agrees with the simulator's truth.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tactinsert import atomic_io
from tactinsert.agents import symmetry
from tactinsert.analysis import probe_net
from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim.objects import TRAINING_OBJECTS
from tactinsert.sim.robot import GraspVariation
from tactinsert.sim.scenes import GraspPhysics

# markers: the simulator's TRUE marker displacements pooled like the flow (the sensor physics
# without the tracker); truth: the simulator's in-grasp motion (the ceiling of the tactile modes)
MODES = ("flow", "markers", "rgb", "ft", "truth")
OBS_MODES = ("flow", "rgb", "ft")
# px: tracker outliers (a marker grid lost by a spacing or more) would dominate a linear fit.
# Above the gel's largest physical shear (about one marker spacing, 32 px, at the grasp's
# friction): the vertical shear that carries y must not be clipped (20 px did clip it).
FLOW_FEATURE_CLIP = 40.0
AXES = ("x", "y", "theta")
# a feature vector of each mode as (frames or samples, *this): what the network readout sees
FEATURE_LAYOUT = {
    "flow": (4, 6, 8),  # the 24x32 flow pooled 4x4: (dx, dy) of sensor 0, then of sensor 1
    "markers": (4, 6, 8),  # the same cells and channels (pooled_markers)
    "rgb": (6, 12, 16),  # the 48x64 RGB of both sensors pooled 4x4
    "ft": (5,),  # Fx, Fy, Fz, Tx, Ty
    "truth": (7,),  # slip z, in-grasp x, y, z, rx, ry, rz
}
# the mirror images the network readout is trained with, per mode (agents.symmetry's kinds)
MIRROR_KIND = {"flow": "flow", "markers": "flow", "ft": "ft"}


def _training_objects() -> tuple[str, ...]:
    return tuple(TRAINING_OBJECTS)


@dataclass
class ProbeConfig:
    attempts: int = 2000
    env: str = "hole"
    objects: tuple[str, ...] = field(default_factory=_training_objects)
    xy_range: float = 0.006
    theta_range: float = math.radians(10.0)
    seed: int = 0
    test_fraction: float = 0.25
    alphas: tuple[float, ...] = (0.1, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5)
    # the nonlinear readout: kernel ridge with a Gaussian kernel of width gamma_scale times the
    # median squared distance between training samples
    rbf_alphas: tuple[float, ...] = (1e-3, 1e-2, 0.1, 1.0)
    rbf_gamma_scales: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    render_all_frames: bool = True  # False: render and track only the 12 kept frames (faster)
    grasp: GraspVariation = field(default_factory=GraspVariation)  # per-attempt grasp variations
    physics: GraspPhysics = field(default_factory=GraspPhysics)  # the simulation's settings
    # the network readout (None: the linear and kernel readouts only)
    net: probe_net.NetConfig | None = field(default_factory=probe_net.NetConfig)


def pooled_features(obs: np.ndarray, mode: str) -> np.ndarray:
    """A small feature vector of an observation: flow/rgb average-pooled 4x4 over the grid
    (flow clipped to +-FLOW_FEATURE_CLIP px first); ft and truth as they are."""
    if mode in ("ft", "truth"):
        return obs.astype(np.float64).reshape(-1)
    x = obs.astype(np.float64)
    if mode == "flow":
        x = np.clip(x, -FLOW_FEATURE_CLIP, FLOW_FEATURE_CLIP)
    f, c, h, w = x.shape
    x = x.reshape(f, c, h // 4, 4, w // 4, 4).mean(axis=(3, 5))
    return x.reshape(-1)


def flow_summary(flow: np.ndarray) -> np.ndarray:
    """Four numbers per pad and frame of a flow field (..., F, 4, H, W) (channels: pad 0 dx, dy,
    pad 1 dx, dy; rows down the image, v, and columns across, u): the mean dx and dy (the
    object's in-grasp translation along the pad and up it), d(dx)/dv (its rotation in the pad's
    plane, which shears a tall contact strip along u) and d(dy)/du (the same rotation seen across
    the pad), least squares over the grid, in px and px per grid step. Returns (..., F, 8): pad 0's
    four, then pad 1's."""
    x = np.asarray(flow, dtype=np.float64)
    h, w = x.shape[-2:]
    v = (np.arange(h) - (h - 1) / 2)[:, None] * np.ones((1, w))
    u = np.ones((h, 1)) * (np.arange(w) - (w - 1) / 2)[None]
    out = []
    for pad in range(2):
        dx, dy = x[..., 2 * pad, :, :], x[..., 2 * pad + 1, :, :]
        out += [
            dx.mean(axis=(-2, -1)),
            dy.mean(axis=(-2, -1)),
            (dx * v).sum(axis=(-2, -1)) / (v * v).sum(),
            (dy * u).sum(axis=(-2, -1)) / (u * u).sum(),
        ]
    return np.stack(out, axis=-1)


def pooled_markers(
    markers: np.ndarray,
    reference: np.ndarray,
    image_size: tuple[int, int],
    cells: tuple[int, int] = (6, 8),
) -> np.ndarray:
    """True marker displacements (F, P, M, 2) px vs their rest positions (P, M, 2), averaged in
    the ``cells`` (rows, cols) of the image that ``pooled_features`` gives the flow (4x4 of the
    24x32 grid), as (F, 2P, rows, cols) flattened: the flow features without the tracker."""
    m = np.asarray(markers, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    h, w = image_size
    rows, cols = cells
    f, p = m.shape[:2]
    out = np.zeros((f, p, 2, rows * cols))
    for s in range(p):
        r = np.clip((ref[s, :, 1] * rows / h).astype(int), 0, rows - 1)
        c = np.clip((ref[s, :, 0] * cols / w).astype(int), 0, cols - 1)
        cell = r * cols + c
        disp = m[:, s] - ref[s]  # (F, M, 2)
        for i in np.unique(cell):
            out[:, s, :, i] = disp[:, cell == i].mean(axis=1)
    return out.reshape(-1)


def collect(cfg: ProbeConfig, progress: bool = False) -> dict[str, np.ndarray]:
    """``attempts`` random attempts: features per mode, errors, object ids, decisions."""
    env = InsertionEnv(
        env=cfg.env,
        objects=cfg.objects,
        obs_mode="flow",
        xy_range=cfg.xy_range,
        theta_range=cfg.theta_range,
        render_all_frames=cfg.render_all_frames,
        grasp=cfg.grasp,
        physics=cfg.physics,
        keep_rgb="observed",  # every mode's observation of the same attempts
        inserted_start="report",  # every attempt is a first attempt, inserted or not
    )
    feats: dict[str, list[np.ndarray]] = {m: [] for m in MODES}
    errors, obj_ids, blocked, truth, unstable, raw = [], [], [], [], [], []
    t0 = time.perf_counter()
    for i in range(cfg.attempts):
        obj = cfg.objects[i % len(cfg.objects)]
        _, info = env.reset(seed=cfg.seed if i == 0 else None, options={"object": obj})
        res = env.last_attempt
        assert res is not None
        for m in OBS_MODES:
            feats[m].append(pooled_features(env.observation_for(res, m), m))
        rd = res.reading
        if rd is None or rd.markers_truth is None:  # unstable: no frames (excluded from fits)
            feats["markers"].append(np.zeros_like(feats["flow"][-1]))
        else:
            feats["markers"].append(
                pooled_markers(
                    np.asarray(rd.markers_truth)[env.kept_frame_positions],
                    np.asarray(env.sensor.reference_markers_truth),
                    env.sensor.sim.image_size,
                )
            )
        # the physics itself: slip and the 6-DoF in-grasp motion at the 30 frame times
        feats["truth"].append(pooled_features(res.record.deflection, "truth"))
        errors.append(info["error"])
        obj_ids.append(cfg.objects.index(obj))
        blocked.append(info["blocked"])
        truth.append(info["blocked_truth"])
        unstable.append(info["unstable"])
        # the tracker's raw per-frame slip flag in any frame (the env's decision before
        # BlockedDetector), kept to compare the two decisions on the same attempts
        raw.append(res.reading.slipped if res.reading is not None else info["blocked"])
        if progress and (i + 1) % 200 == 0:
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"probe: {i + 1}/{cfg.attempts} attempts ({rate:.1f}/s)", flush=True)
    out = {f"feat_{m}": np.stack(v) for m, v in feats.items()}
    out.update(
        error=np.stack(errors),
        object=np.asarray(obj_ids),
        blocked=np.asarray(blocked, dtype=bool),
        blocked_truth=np.asarray(truth, dtype=bool),
        unstable=np.asarray(unstable, dtype=bool),
        raw_slip=np.asarray(raw, dtype=bool),
    )
    return out


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mu = x.mean(axis=0)
    sd = x.std(axis=0)
    sd[sd < 1e-9] = 1.0
    return mu, sd, np.clip((x - mu) / sd, -5.0, 5.0)


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


def ridge_fit(
    x: np.ndarray, y: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ridge on standardised features (clipped to +-5 sd: robust to outliers); returns (mean,
    scale, weights, intercept). Dual form (features >> samples)."""
    mu, sd, z = _standardise(x)
    ym = y.mean(axis=0)
    k = z @ z.T
    a = np.linalg.solve(k + alpha * np.eye(len(z)), y - ym)
    return mu, sd, z.T @ a, ym


def ridge_predict(
    model: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], x: np.ndarray
) -> np.ndarray:
    """The predictions (samples x targets) of a ``ridge_fit`` model for the features ``x``."""
    mu, sd, w, b = model
    return np.clip((x - mu) / sd, -5.0, 5.0) @ w + b


def rbf_fit(x: np.ndarray, y: np.ndarray, alpha: float, gamma_scale: float) -> dict[str, Any]:
    """Kernel ridge with a Gaussian kernel ``exp(-|z - z'|^2 / (gamma_scale * median))`` on the
    standardised features (as ``ridge_fit``); ``median``: of the squared distances between the
    training samples. A nonlinear readout: "which edge was hit" can become a magnitude."""
    mu, sd, z = _standardise(x)
    d = _sq_dist(z, z)
    med = float(np.median(d[np.triu_indices(len(z), k=1)])) if len(z) > 1 else 1.0
    width = gamma_scale * max(med, 1e-12)
    ym = y.mean(axis=0)
    a = np.linalg.solve(np.exp(-d / width) + alpha * np.eye(len(z)), y - ym)
    return {"mu": mu, "sd": sd, "z": z, "width": width, "coef": a, "ym": ym}


def rbf_predict(model: dict[str, Any], x: np.ndarray) -> np.ndarray:
    """The predictions (samples x targets) of an ``rbf_fit`` model for the features ``x``."""
    z = np.clip((x - model["mu"]) / model["sd"], -5.0, 5.0)
    return np.exp(-_sq_dist(z, model["z"]) / model["width"]) @ model["coef"] + model["ym"]


def r2(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The coefficient of determination of the predictions ``p`` of ``y``, one per column
    (1: exact; 0: no better than the mean of ``y``; negative: worse)."""
    ss_res = ((y - p) ** 2).sum(axis=0)
    ss_tot = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
    return 1.0 - ss_res / np.maximum(ss_tot, 1e-30)


@dataclass(frozen=True)
class Split:
    """One object's usable attempts: ``test`` held out, ``train`` = ``fit`` + ``val``."""

    fit: np.ndarray
    val: np.ndarray
    test: np.ndarray

    @property
    def train(self) -> np.ndarray:
        """The attempts a final fit trains on: ``val`` then ``fit``."""
        return np.concatenate([self.val, self.fit])


def splits(data: dict[str, np.ndarray], cfg: ProbeConfig) -> dict[str, Split]:
    """The probe's split of each object's usable (stable) attempts, drawn from ``cfg.seed``."""
    rng = np.random.default_rng(cfg.seed)
    out = {}
    for oi, obj in enumerate(cfg.objects):
        idx = np.flatnonzero((data["object"] == oi) & ~data["unstable"])
        idx = rng.permutation(idx)
        if len(idx) < 8:
            raise ValueError(f"probe: {obj} has {len(idx)} usable attempts; need at least 8")
        n_test = max(2, int(round(len(idx) * cfg.test_fraction)))
        test, train = idx[:n_test], idx[n_test:]
        n_val = max(2, len(train) // 5)
        out[obj] = Split(fit=train[n_val:], val=train[:n_val], test=test)
    return out


def _per_axis_heldout(
    fit_fn: Any,
    predict_fn: Any,
    grid: list[Any],
    x: np.ndarray,
    y: np.ndarray,
    split: Split,
) -> tuple[list[Any], np.ndarray]:
    """One readout per axis: the hyperparameters picked per axis on the validation split (a
    common choice on the mean over x, y, theta let theta, unpredictable, choose it for x, y),
    refitted on the whole train split; returns the choice per axis and the test predictions."""
    val_r2 = {
        h: r2(y[split.val], predict_fn(fit_fn(x[split.fit], y[split.fit], *h), x[split.val]))
        for h in grid
    }
    best = [max(grid, key=lambda h, k=k: float(val_r2[h][k])) for k in range(3)]
    pred = np.empty_like(y[split.test])
    for h in sorted(set(best)):
        p = predict_fn(fit_fn(x[split.train], y[split.train], *h), x[split.test])
        for k in range(3):
            if best[k] == h:
                pred[:, k] = p[:, k]
    return best, pred


def ridge_heldout(
    x: np.ndarray, y: np.ndarray, split: Split, cfg: ProbeConfig
) -> tuple[list[float], np.ndarray]:
    """The linear readout: alpha per axis, and its predictions on the test split."""
    best, pred = _per_axis_heldout(
        ridge_fit, ridge_predict, [(a,) for a in cfg.alphas], x, y, split
    )
    return [h[0] for h in best], pred


def rbf_heldout(
    x: np.ndarray, y: np.ndarray, split: Split, cfg: ProbeConfig
) -> tuple[list[tuple[float, float]], np.ndarray]:
    """The kernel readout: (alpha, width scale) per axis, and its predictions on the test split."""
    grid = [(a, g) for a in cfg.rbf_alphas for g in cfg.rbf_gamma_scales]
    return _per_axis_heldout(rbf_fit, rbf_predict, grid, x, y, split)


def feature_layout(x: np.ndarray, mode: str) -> np.ndarray:
    """Feature vectors (N, D) of ``mode`` as (N, frames or samples, *FEATURE_LAYOUT[mode])."""
    layout = FEATURE_LAYOUT[mode]
    per = int(np.prod(layout))
    if x.ndim != 2 or x.shape[1] % per:
        raise ValueError(f"probe: {mode} features of shape {x.shape} are not (N, k * {per})")
    return x.reshape(len(x), -1, *layout)


def net_heldout(
    data: dict[str, np.ndarray],
    mode: str,
    object_splits: dict[str, Split],
    cfg: ProbeConfig,
    progress: bool = False,
    mirrors: bool = True,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The network readout of ``mode``: one network trained on the fitting attempts of every
    object in ``object_splits`` (early stopping on all their validation attempts; one object's
    split alone: a network of that object), with the env's mirror images where the mode has
    them (``mirrors``); returns its predictions on each object's test attempts and a summary."""
    if cfg.net is None:
        raise ValueError("probe: net_heldout needs cfg.net (the network readout's config)")
    parts = list(object_splits.values())
    fit = np.concatenate([s.fit for s in parts])
    val = np.concatenate([s.val for s in parts])
    test = np.concatenate([s.test for s in parts])
    kind = MIRROR_KIND.get(mode) if mirrors else None
    mask = symmetry.mask_of(cfg.env) if kind is not None else 0
    obs = feature_layout(data[f"feat_{mode}"], mode)  # (the flow clipped by pooled_features)
    pred, info = probe_net.fit_heldout(
        obs,
        data["error"],
        fit,
        val,
        test,
        cfg.net,
        mirror_kind=kind if mask else None,
        mirror_mask=mask,
        label=mode,
        progress=progress,
    )
    out, start = {}, 0
    for obj, s in object_splits.items():
        out[obj] = pred[start : start + len(s.test)]
        start += len(s.test)
    return out, info


def fit_and_score(
    data: dict[str, np.ndarray], cfg: ProbeConfig, progress: bool = False
) -> dict[str, Any]:
    """Held-out R^2 per object, mode and axis of the linear and the kernel readout (their
    hyperparameters picked per axis on a validation split of the train), and of the network
    readout (``cfg.net``; one per mode over all objects)."""
    y = data["error"]
    results: dict[str, Any] = {}
    object_splits = splits(data, cfg)
    nets = {}
    if cfg.net is not None:
        for m in MODES:
            nets[m] = net_heldout(data, m, object_splits, cfg, progress=progress)
            results.setdefault("net", {})[m] = nets[m][1]
    for obj, split in object_splits.items():
        results[obj] = {"n_train": int(len(split.train)), "n_test": int(len(split.test))}
        for m in MODES:
            x = data[f"feat_{m}"]
            alphas, pred = ridge_heldout(x, y, split, cfg)
            hyper, pred_rbf = rbf_heldout(x, y, split, cfg)
            score, score_rbf = r2(y[split.test], pred), r2(y[split.test], pred_rbf)
            results[obj][m] = {
                "alpha": {ax: float(a) for ax, a in zip(AXES, alphas, strict=True)},
                **{ax: float(s) for ax, s in zip(AXES, score, strict=True)},
                "rbf": {
                    "alpha": {ax: float(h[0]) for ax, h in zip(AXES, hyper, strict=True)},
                    "gamma_scale": {ax: float(h[1]) for ax, h in zip(AXES, hyper, strict=True)},
                    **{ax: float(s) for ax, s in zip(AXES, score_rbf, strict=True)},
                },
            }
            if m in nets:
                score_net = r2(y[split.test], nets[m][0][obj])
                results[obj][m]["net"] = {
                    ax: float(s) for ax, s in zip(AXES, score_net, strict=True)
                }
    b, t = data["blocked"], data["blocked_truth"]
    results["slip_detector"] = {
        "agreement": float((b == t).mean()) if len(b) else float("nan"),
        "true_blocked": int((b & t).sum()),
        "true_inserted": int((~b & ~t).sum()),
        "false_blocked": int((b & ~t).sum()),
        "missed_blocked": int((~b & t).sum()),
        "unstable": int(data["unstable"].sum()),
    }
    raw = data.get("raw_slip")
    if raw is not None:
        results["raw_slip_flag"] = {
            "agreement": float((raw == t).mean()) if len(raw) else float("nan"),
            "false_blocked": int((raw & ~t).sum()),
            "missed_blocked": int((~raw & t).sum()),
        }
    return results


def run_probe(cfg: ProbeConfig, progress: bool = False, features_out: Any = None) -> dict[str, Any]:
    """Collect, fit and score; ``features_out``: a path for the collected features and errors
    (.npz, written atomically) to refit offline."""
    t0 = time.perf_counter()
    data = collect(cfg, progress=progress)
    t1 = time.perf_counter()
    if features_out is not None:
        atomic_io.write_with(features_out, lambda f: np.savez_compressed(f, **data))
    res = fit_and_score(data, cfg, progress=progress)
    cfg_d = asdict(cfg)
    res["config"] = cfg_d
    res["collect_s"] = t1 - t0
    res["attempts_per_s"] = cfg.attempts / max(t1 - t0, 1e-9)
    return res


def markdown(res: dict[str, Any]) -> str:
    """The R^2 table and the detector agreement as markdown."""
    objs = [k for k in res if isinstance(res[k], dict) and "n_test" in res[k]]
    has_net = any("net" in res[o][m] for o in objs for m in MODES)
    head = "| object | mode | R^2 x | R^2 y | R^2 theta | RBF R^2 x | RBF R^2 y | RBF R^2 theta |"
    rule = "|---|---|---|---|---|---|---|---|"
    if has_net:
        head += " net R^2 x | net R^2 y | net R^2 theta |"
        rule += "---|---|---|"
    lines = [head, rule]

    def cells(k: dict[str, Any]) -> str:
        return " | ".join(f"{k[a]:.3f}" if a in k else "-" for a in AXES)

    for o in objs:
        for m in MODES:
            s = res[o][m]
            row = f"| {o} | {m} | {cells(s)} | {cells(s.get('rbf', {}))} |"
            if has_net:
                row += f" {cells(s.get('net', {}))} |"
            lines.append(row)
    lines.append("")
    lines.append(
        "R^2: linear ridge; RBF R^2: kernel ridge with a Gaussian kernel (nonlinear); both per "
        "object, on the same held-out attempts, hyperparameters picked per axis on a validation "
        "split."
        + (
            " net R^2: a small network per mode trained on every object's training attempts "
            "together, with the cell's mirror images (flow, markers, F/T), early-stopped on the "
            "validation attempts, scored on the same held-out attempts."
            if has_net
            else ""
        )
    )
    sd = res["slip_detector"]
    lines.append("")
    lines.append(
        f"Slip detector vs simulator truth: agreement {sd['agreement']:.3f} (blocked both {sd['true_blocked']}, "
        f"inserted both {sd['true_inserted']}, detector-only blocked {sd['false_blocked']}, "
        f"missed blocked {sd['missed_blocked']}; unstable {sd['unstable']})."
    )
    raw = res.get("raw_slip_flag")
    if raw is not None:
        lines.append(
            f"Raw tracker slip flag (any frame) on the same attempts: agreement {raw['agreement']:.3f} "
            f"(detector-only blocked {raw['false_blocked']}, missed blocked {raw['missed_blocked']})."
        )
    return "\n".join(lines) + "\n"

"""Where the probe's x goes: which attempts it is lost on, and what of it the flow carries.

From a ``tactinsert probe --save-features`` run, per training object, three things:

1. The probe's own held-out readouts (linear and Gaussian-kernel ridge, hyperparameters picked
   per axis on the validation split, exactly as ``tactinsert probe``) of the flow and of the
   simulator's in-grasp motion (``truth``), scored on parts of the test split: the attempts
   whose y error is within the hole's gap per side (the rim is hit in x only) and the others;
   and how often the linear readout gets the sign of x right where |x| > 2 mm.
2. On the blocked attempts (the simulator's truth), the correlation of the in-grasp motion's
   last frame with the flow summary's (``probe.flow_summary``): the translation along the pads
   (truth x) with each pad's mean dx, the rotation in the pads' plane (truth ry) with each pad's
   d(dx)/dv.
3. The kernel readout's held-out R^2 x / y of a few of the in-grasp motion's components (at the
   12 kept frame times; ``gel z``: the vertical motion less the slip, what the gel follows) and
   of the flow summary (12 frames x 8 numbers): how much of x the components carry that the
   flow measures, and how much of it the flow's summary of them keeps.

Run: ``.venv/bin/python benches/probe_x_signals.py runs/s15/probe/probe_features.npz`` (the
probe: ``tactinsert probe --attempts 2000 --seed 0 --save-features --out runs/s15/probe``);
about 1 min. ``--plot PATH``: the flow's held-out linear x against the true x, per object, the
attempts whose y is within the gap apart from the others. The last printed line is one JSON
object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tactinsert import probe
from tactinsert.env import frame_indices
from tactinsert.scenes import side_gap

SIGN_MM = 2.0  # |x| above which the sign of x is scored
TRUTH = ("slip_z", "x", "y", "z", "rx", "ry", "rz")  # RunRecord.deflection's columns


def _truth_sets(truth: np.ndarray) -> dict[str, np.ndarray]:
    col = {name: truth[..., i] for i, name in enumerate(TRUTH)}
    gel_z = col["z"] - col["slip_z"]
    return {
        "truth x, ry": np.stack([col["x"], col["ry"]], -1),
        "truth x, gel z": np.stack([col["x"], gel_z], -1),
        "truth x, gel z, ry": np.stack([col["x"], gel_z, col["ry"]], -1),
    }


def _plot(
    scatter: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    scores: dict[str, dict],
    gap: float,
    path: Path,
) -> None:
    from tactinsert.plots import plt, save_figure

    fig, axes = plt.subplots(1, len(scatter), figsize=(3.4 * len(scatter), 3.4), sharey=True)
    for ax, (obj, (true, pred, y_in)) in zip(np.atleast_1d(axes), scatter.items(), strict=True):
        s = scores[obj]["flow"]
        for sel, colour, label in (
            (y_in, "tab:blue", f"|y| < {gap * 1e3:.1f} mm: R^2 {s['x y_within_gap']:.2f}"),
            (~y_in, "tab:orange", f"|y| beyond: R^2 {s['x y_beyond_gap']:.2f}"),
        ):
            ax.scatter(true[sel] * 1e3, pred[sel] * 1e3, s=8, c=colour, alpha=0.7, label=label)
        lim = 1e3 * float(np.abs(true).max())
        ax.plot([-lim, lim], [-lim, lim], "k:", lw=0.8)
        ax.set_title(f"{obj}: flow x, R^2 {s['x']:.2f}")
        ax.set_xlabel("true x error (mm)")
        ax.legend(fontsize=7, loc="upper left")
    np.atleast_1d(axes)[0].set_ylabel("held-out linear readout (mm)")
    save_figure(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("features", type=Path, help="probe_features.npz of a probe run")
    ap.add_argument("--first", type=int, help="only the first N attempts (how R^2 grows with data)")
    ap.add_argument("--plot", type=Path, help="PNG of the flow's held-out x against the truth")
    args = ap.parse_args()
    data = {k: v[: args.first] for k, v in np.load(args.features).items()}
    meta = args.features.with_name("probe.json")
    cfg = probe.ProbeConfig()
    if meta.exists():  # the objects' order and the split's seed of that run
        c = json.loads(meta.read_text())["config"]
        cfg = probe.ProbeConfig(objects=tuple(c["objects"]), seed=c["seed"])
    n = len(data["error"])
    kept = frame_indices()
    truth = data["feat_truth"].reshape(n, -1, len(TRUTH))[:, kept]
    summary = probe.flow_summary(data["feat_flow"].reshape(n, len(kept), 4, 6, 8))
    derived = {**_truth_sets(truth), "flow summary": summary}
    for name, x in derived.items():
        data[f"feat_{name}"] = x.reshape(n, -1)
    gap = side_gap("hole")
    y = data["error"]
    out: dict[str, dict] = {}
    scatter: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for obj, split in probe.splits(data, cfg).items():
        yt = y[split.test]
        y_in = np.abs(yt[:, 1]) < gap
        big = np.abs(yt[:, 0]) > SIGN_MM * 1e-3
        row: dict[str, dict] = {}
        for mode in ("flow", "truth"):
            x = data[f"feat_{mode}"]
            _, lin = probe.ridge_heldout(x, y, split, cfg)
            _, ker = probe.rbf_heldout(x, y, split, cfg)
            if mode == "flow":
                scatter[obj] = (yt[:, 0], lin[:, 0], y_in)
            row[mode] = {
                "x": float(probe.r2(yt, lin)[0]),
                "x y_within_gap": float(probe.r2(yt[y_in], lin[y_in])[0]),
                "x y_beyond_gap": float(probe.r2(yt[~y_in], lin[~y_in])[0]),
                "rbf x": float(probe.r2(yt, ker)[0]),
                "rbf x y_within_gap": float(probe.r2(yt[y_in], ker[y_in])[0]),
                "rbf x y_beyond_gap": float(probe.r2(yt[~y_in], ker[~y_in])[0]),
                "x sign right": float((np.sign(lin[big, 0]) == np.sign(yt[big, 0])).mean()),
                "x sign right y_within_gap": float(
                    (np.sign(lin[big & y_in, 0]) == np.sign(yt[big & y_in, 0])).mean()
                ),
            }
        oi = cfg.objects.index(obj)
        blocked = (data["object"] == oi) & data["blocked_truth"] & ~data["unstable"]
        last_t, last_f = truth[blocked, -1], summary[blocked, -1]
        row["corr blocked"] = {
            f"truth {t} ~ pad {p} {f}": float(
                np.corrcoef(last_t[:, ti], last_f[:, 4 * p + fi])[0, 1]
            )
            for t, ti, f, fi in (("x", 1, "mean dx", 0), ("ry", 5, "d(dx)/dv", 2))
            for p in (0, 1)
        }
        for name in derived:
            _, ker = probe.rbf_heldout(data[f"feat_{name}"], y, split, cfg)
            s = probe.r2(yt, ker)
            row[name] = {"rbf x": float(s[0]), "rbf y": float(s[1])}
        out[obj] = row
        print(obj, json.dumps(row, indent=None))
    if args.plot is not None:
        _plot(scatter, out, gap, args.plot)
        print(f"wrote {args.plot}")
    print(json.dumps({"features": str(args.features), "side_gap_mm": gap * 1e3, "objects": out}))


if __name__ == "__main__":
    main()

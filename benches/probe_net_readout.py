"""The probe's network readout of the flow: its spread over training seeds, what it owes to the
mirror images and to training over all objects, and its held-out predictions beside the linear
readout's.

From a ``tactinsert probe --save-features`` run: the flow's network readout
(``probe.net_heldout``, exactly as ``tactinsert probe``: one network over the four objects'
training attempts, with the cell's mirror images) refitted with each of ``--net-seeds``, and
held-out R^2 x / y per object; with ``--ablate`` also (net seed 0) without the mirror images, one
network per object with them, and one per object without. ``--plot PATH``: the held-out
predictions of x and y against the truth per object, the linear readout's and the network's.

Run: ``.venv/bin/python benches/probe_net_readout.py runs/s16/probe/probe_features.npz --ablate
--plot docs/img/probe_net_flow.png`` (the probe: ``tactinsert probe --attempts 2000 --seed 0
--save-features --out runs/s16/probe``); about 4 min on 2 cores. The last printed line is one
JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tactinsert import probe
from tactinsert.probe_net import NetConfig

MODE = "flow"


def _scores(data: dict, preds: dict[str, np.ndarray], splits: dict) -> dict[str, dict]:
    y = data["error"]
    return {
        obj: dict(zip(("x", "y"), map(float, probe.r2(y[s.test], preds[obj])[:2]), strict=True))
        for obj, s in splits.items()
    }


def _plot(data: dict, splits: dict, linear: dict, net: dict, scores: dict, path: Path) -> None:
    from tactinsert.plots import plt, save_figure

    objs = list(splits)
    fig, axes = plt.subplots(2, len(objs), figsize=(3.2 * len(objs), 6.4), squeeze=False)
    for j, obj in enumerate(objs):
        true = data["error"][splits[obj].test] * 1e3
        for i, axis in enumerate(("x", "y")):
            ax = axes[i, j]
            for pred, colour, name in (
                (linear, "tab:gray", "linear"),
                (net, "tab:blue", "network"),
            ):
                r2 = scores[name][obj][axis]
                ax.scatter(
                    true[:, i],
                    pred[obj][:, i] * 1e3,
                    s=7,
                    c=colour,
                    alpha=0.6,
                    label=f"{name}: R^2 {r2:.2f}",
                )
            lim = float(np.abs(true[:, i]).max())
            ax.plot([-lim, lim], [-lim, lim], "k:", lw=0.8)
            ax.set_title(f"{obj}: flow {axis}")
            ax.set_xlabel(f"true {axis} error (mm)")
            ax.legend(fontsize=7, loc="upper left")
    for i in range(2):
        axes[i, 0].set_ylabel("held-out prediction (mm)")
    fig.tight_layout()
    save_figure(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("features", type=Path, help="probe_features.npz of a probe run")
    ap.add_argument("--net-seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    ap.add_argument("--epochs", type=int, default=NetConfig.epochs, help="epochs per network")
    ap.add_argument("--ablate", action="store_true", help="also without mirrors / per object")
    ap.add_argument("--plot", type=Path, help="PNG of the held-out predictions")
    args = ap.parse_args()
    data = dict(np.load(args.features))
    seeds = [int(s) for s in args.net_seeds.split(",") if s.strip()]
    if not seeds:
        raise SystemExit("--net-seeds: expected at least one seed")
    base = probe.ProbeConfig()
    splits = probe.splits(data, base)
    out: dict[str, dict] = {"seeds": {}}
    preds0 = None
    for seed in seeds:
        cfg = probe.ProbeConfig(net=NetConfig(epochs=args.epochs, seed=seed))
        preds, info = probe.net_heldout(data, MODE, splits, cfg)
        out["seeds"][seed] = _scores(data, preds, splits) | {"best_epoch": info["best_epoch"]}
        print(f"net seed {seed}:", json.dumps(out["seeds"][seed]), flush=True)
        preds0 = preds0 if preds0 is not None else preds
    if args.ablate:
        cfg = probe.ProbeConfig(net=NetConfig(epochs=args.epochs, seed=seeds[0]))
        variants = {
            "all objects, no mirrors": (False, True),
            "per object, mirrors": (True, False),
            "per object, no mirrors": (False, False),
        }
        for name, (mirrors, joint) in variants.items():
            preds = {}
            for part in [splits] if joint else [{o: s} for o, s in splits.items()]:
                preds |= probe.net_heldout(data, MODE, part, cfg, mirrors=mirrors)[0]
            out[name] = _scores(data, preds, splits)
            print(f"{name}:", json.dumps(out[name]), flush=True)
    linear = {}
    for obj, s in splits.items():
        linear[obj] = probe.ridge_heldout(data[f"feat_{MODE}"], data["error"], s, base)[1]
    out["linear"] = _scores(data, linear, splits)
    print("linear:", json.dumps(out["linear"]), flush=True)
    if args.plot is not None:
        assert preds0 is not None
        scores = {"linear": out["linear"], "network": out["seeds"][seeds[0]]}
        _plot(data, splits, linear, preds0, scores, args.plot)
        print(f"wrote {args.plot}")
    print(json.dumps({"features": str(args.features), "epochs": args.epochs, **out}))


if __name__ == "__main__":
    main()

"""Two policies over several training seeds: the spread of their success, paired comparisons, and
how fast each reached 80 % rolling success in the hole (the curriculum finding of the paper).

Each group is a list of ``RUN:EVAL`` pairs (a run folder with metrics.csv, the folder of its
``tactinsert evaluate``); every evaluation must use the same trials (the same seed and trials
per object). Per seed: success on the training and the novel objects, attempts spent until the
rolling success over 30 hole episodes first reached 80 %; per pair of seeds (A's i-th against
B's i-th) and pooled over all pairs: the exact McNemar test on the same trials.

Run::

    .venv/bin/python benches/seed_spread.py \\
        --a rl_star runs/reproduce_s5/runs/rl_star:runs/reproduce_s5/eval/rl_star \\
            runs/seeds/rl_star_s1:runs/seeds/rl_star_s1/eval ... \\
        --b rl_no_curriculum RUN:EVAL ...

The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def outcomes(eval_dir: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Per object, the success of each trial (in trial order), and the evaluation's protocol."""
    from tactinsert.evaluation import load_result

    r = load_result(eval_dir)
    by_obj: dict[str, list[tuple[int, int]]] = {}
    for t in r.trials:
        by_obj.setdefault(t.object, []).append((t.trial, int(t.success)))
    out = {o: np.array([s for _, s in sorted(v)]) for o, v in by_obj.items()}
    proto = {k: v for k, v in vars(r.config).items() if k in ("seed", "trials", "objects")}
    return out, proto


def summarise(name: str, pairs: list[str]) -> list[dict]:
    from tactinsert.objects import NOVEL_OBJECTS, TRAINING_OBJECTS
    from tactinsert.reproduce import hole_learning

    rows = []
    for p in pairs:
        run, ev = (Path(s) for s in p.split(":", 1))
        succ, proto = outcomes(ev)
        rows.append(
            {
                "policy": name,
                "run": str(run),
                "eval": str(ev),
                "protocol": proto,
                "outcomes": succ,
                "training": 100 * float(np.mean([succ[o].mean() for o in TRAINING_OBJECTS])),
                "novel": 100 * float(np.mean([succ[o].mean() for o in NOVEL_OBJECTS])),
                "per_object": {o: 100 * float(v.mean()) for o, v in succ.items()},
                "learning": hole_learning(run),
            }
        )
    return rows


def paired(a: dict, b: dict, objects: tuple[str, ...]) -> tuple[int, int]:
    """Trials only A succeeded on, trials only B succeeded on, over ``objects``."""
    x = np.concatenate([a["outcomes"][o] for o in objects])
    y = np.concatenate([b["outcomes"][o] for o in objects])
    return int(((x == 1) & (y == 0)).sum()), int(((x == 0) & (y == 1)).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--a", nargs="+", required=True, metavar="NAME_OR_RUN:EVAL")
    ap.add_argument("--b", nargs="+", required=True, metavar="NAME_OR_RUN:EVAL")
    args = ap.parse_args()
    from tactinsert.evaluation import mcnemar_exact
    from tactinsert.objects import NOVEL_OBJECTS, TRAINING_OBJECTS

    groups = [summarise(g[0], g[1:]) for g in (args.a, args.b)]
    protos = {json.dumps(r["protocol"], sort_keys=True, default=list) for g in groups for r in g}
    if len(protos) != 1:
        raise SystemExit(f"evaluations: expected the same trials for all, got {sorted(protos)}")
    for g in groups:
        for r in g:
            lr = r["learning"] or {}
            print(
                f"{r['policy']:<18} {r['run']:<44} training {r['training']:5.1f} % "
                f"novel {r['novel']:5.1f} %  attempts to 80 % in the hole "
                f"{lr.get('attempts_to_level', float('nan')):6.0f}"
            )
        tr, nv = [r["training"] for r in g], [r["novel"] for r in g]
        print(
            f"{g[0]['policy']:<18} mean over {len(g)} seeds: training {np.mean(tr):.1f} "
            f"(range {min(tr):.1f}-{max(tr):.1f}), novel {np.mean(nv):.1f} "
            f"(range {min(nv):.1f}-{max(nv):.1f})"
        )
    comparisons = {}
    for label, objs in (("training", TRAINING_OBJECTS), ("novel", NOVEL_OBJECTS)):
        per_pair = [paired(a, b, objs) for a, b in zip(*groups, strict=False)]
        pooled = tuple(int(sum(v)) for v in zip(*per_pair, strict=True))
        comparisons[label] = {
            "per_seed_pair": [
                {"only_a": x, "only_b": y, "p": mcnemar_exact(x, y)} for x, y in per_pair
            ],
            "pooled": {"only_a": pooled[0], "only_b": pooled[1], "p": mcnemar_exact(*pooled)},
        }
        ps = ", ".join(f"{x}/{y} p={mcnemar_exact(x, y):.2g}" for x, y in per_pair)
        print(
            f"{label}: {groups[0][0]['policy']} only / {groups[1][0]['policy']} only per seed "
            f"pair: {ps}; pooled {pooled[0]}/{pooled[1]} p={mcnemar_exact(*pooled):.2g}"
        )
    for g in groups:
        for r in g:
            del r["outcomes"]
    print(json.dumps({"groups": groups, "comparisons": comparisons}, default=float))


if __name__ == "__main__":
    main()

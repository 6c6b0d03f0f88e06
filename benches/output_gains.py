"""Output gains of a trained RL run, two ways, as policies to evaluate side by side.

On fresh episodes of the run's deterministic actor in its last curriculum stage (the trainer's
``calibration_attempts``; ``--first`` picks another draw of episodes than the trainer's own,
which starts at 0), this computes per-output gains
- ``critic``: those the critic prefers (``tactinsert.agents.calibration.critic_gains``), and
- ``regression``: those that fit the corrective action -error / ACTION_SCALE best in squared error
  (``tactinsert.agents.sl.fitted_gains``, the SL fit's rule; what the trainer proposes by
  default since session 5, adopted only if the same episodes return more with it),
and writes ``trained.pt`` (the actor as trained, no gains), ``critic.pt``, ``regression.pt`` and
``no_yaw.pt`` (gains 1, 1, 0) into ``--out``. Evaluate each with
``tactinsert evaluate OUT/critic.pt --objects training --workers 2``.

Run: ``.venv/bin/python benches/output_gains.py runs/reproduce_s4/runs/rl_star --episodes 80
--first 1000 --out runs/output_gains``. The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run", type=Path, help="a run folder (its checkpoint.pt); SL: no critic")
    ap.add_argument("--episodes", type=int, default=80)
    ap.add_argument("--first", type=int, default=1000, help="index of the first episode drawn")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    import torch

    from tactinsert.agents.calibration import critic_gains
    from tactinsert.agents.sl import fitted_gains
    from tactinsert.training.config import TrainConfig
    from tactinsert.training.trainer import Trainer, load_checkpoint

    ck = load_checkpoint(args.run / "checkpoint.pt")
    cfg = TrainConfig.from_dict(ck["config"])
    rl = cfg.algo == "td3"  # an SL run has no trained critic: regression gains only
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, tensorboard=False))
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp), progress=False)
        trainer.load(ck)
        r = trainer.calibration_attempts(args.episodes, args.first)
        states, actions, attempts = r.states, r.actions, r.attempts
        trainer.close()
    search = critic_gains(trainer.agent.critic, states, actions, cfg.calibration.grid)
    targets = trainer._targets(states * trainer.scale)  # the corrective actions
    variants = {
        "trained": np.ones(3),
        **({"critic": np.asarray(search.gains)} if rl else {}),
        "regression": fitted_gains(actions, targets),
        "no_yaw": np.array([1.0, 1.0, 0.0]),
    }
    corr = [float(np.corrcoef(actions[:, k], targets[:, k])[0, 1]) for k in range(3)]
    args.out.mkdir(parents=True, exist_ok=True)
    for name, gains in variants.items():
        trainer.calibration = {"gains": [float(g) for g in gains]}  # what policy() applies
        torch.save(trainer.policy(), args.out / f"{name}.pt")
        print(f"{name:10s} gains {np.round(gains, 3).tolist()}")
    print(
        f"{len(states)} attempts in {args.episodes} episodes ({attempts} env attempts); "
        f"corr(action, corrective action) x/y/theta {np.round(corr, 2).tolist()}"
        + (f"; critic's mean Q {search.q_before:.3f} -> {search.q_after:.3f}" if rl else "")
    )
    print(
        json.dumps(
            {
                "run": str(args.run),
                "episodes": args.episodes,
                "first": args.first,
                "points": len(states),
                "gains": {k: [float(g) for g in v] for k, v in variants.items()},
                "corr": corr,
                "q_before": search.q_before if rl else None,
                "q_after": search.q_after if rl else None,
            }
        )
    )


if __name__ == "__main__":
    main()

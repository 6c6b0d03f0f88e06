"""The simulated first attempt against geometric capture (``tactinsert.sim.capture``).

For each object and constrained environment, errors are drawn as the evaluation protocol draws
its trials (``tactinsert.evaluation.protocol.sample_trials``: x, y uniform in +-5 mm, theta in
+-10 degrees, trial ``i`` a function of the seed, the object and ``i``), each with the grasp
that the env's first draw after ``reset(seed=env_seed)`` gives. The first attempt is simulated
with the simulator's truth and no tactile rendering (``MujocoRobot.attempt``: physics only, the
path ``decide_by="truth"`` takes), and its outcome is compared with the error's capture class:
``fits`` must insert, ``rim`` must be blocked, ``band`` is the physics' to decide (reported).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tactinsert.envs.attempt import hand_pose_for_error
from tactinsert.paper import EVAL_TRIALS_PER_OBJECT as EVAL_TRIALS
from tactinsert.sim import capture, scenes
from tactinsert.sim.robot import GraspVariation, MujocoRobot


@dataclass(frozen=True)
class CaptureStudyConfig:
    """What the study runs: objects, environments, errors per pair, seed, physics."""

    objects: tuple[str, ...]
    envs: tuple[str, ...] = capture.CAPTURE_ENVIRONMENTS
    errors: int = 2000
    seed: int = 0
    physics: scenes.GraspPhysics = field(default_factory=scenes.GraspPhysics)
    grasp: GraspVariation = field(default_factory=GraspVariation)


def _one_pair(cfg: CaptureStudyConfig, env: str, obj: str, progress: bool) -> dict[str, Any]:
    from tactinsert.evaluation.protocol import sample_trials

    plan = sample_trials(obj, cfg.errors, cfg.seed)
    classes = capture.classify(env, obj, plan.errors)
    robot = MujocoRobot(env=env, physics=cfg.physics)
    inserted = np.zeros(cfg.errors, dtype=bool)
    unstable = np.zeros(cfg.errors, dtype=bool)
    t0 = time.perf_counter()
    for i, (err, seed) in enumerate(zip(plan.errors, plan.env_seeds, strict=True)):
        grasp = cfg.grasp.sample(np.random.default_rng(int(seed)))
        robot.grasp(obj, grasp)
        rec = robot.attempt(hand_pose_for_error(err, robot.hand_from_object_planar()))
        inserted[i] = bool(rec.inserted)
        unstable[i] = rec.unstable
        if progress and (i + 1) % 500 == 0:
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"  {env} {obj}: {i + 1}/{cfg.errors} ({rate:.1f} attempts/s)", file=sys.stderr)
    return summarize(env, obj, plan.errors, classes, inserted, unstable, time.perf_counter() - t0)


def summarize(
    env: str,
    obj: str,
    errors: np.ndarray,
    classes: np.ndarray,
    inserted: np.ndarray,
    unstable: np.ndarray,
    seconds: float = 0.0,
) -> dict[str, Any]:
    """Counts and agreement of one (env, object): the outcomes against the capture classes."""
    fits, band, rim = (classes == c for c in (capture.FITS, capture.BAND, capture.RIM))
    blocked = ~inserted
    on_rim_inserted = rim & inserted
    fits_blocked = fits & blocked
    judged = int(fits.sum() + rim.sum())
    agree = int((fits & inserted).sum() + (rim & blocked).sum())

    def listed(mask: np.ndarray) -> list[list[float]]:
        return [[float(v) for v in e] for e in errors[mask]]

    return {
        "env": env,
        "object": obj,
        "errors": len(errors),
        "fits": int(fits.sum()),
        "band": int(band.sum()),
        "rim": int(rim.sum()),
        "agreement": agree / judged if judged else float("nan"),
        "inserted_though_on_rim": int(on_rim_inserted.sum()),
        "blocked_though_fits": int(fits_blocked.sum()),
        "band_inserted": int((band & inserted).sum()),
        "band_blocked": int((band & blocked).sum()),
        "first_attempt_rate": float(inserted.mean()),
        # the evaluation protocol's trials are the first of these (trial i depends on i only)
        "first_attempt_rate_250": float(inserted[:EVAL_TRIALS].mean()),
        "unstable": int(unstable.sum()),
        "disagreements": {
            "inserted_though_on_rim": listed(on_rim_inserted),
            "blocked_though_fits": listed(fits_blocked),
        },
        "seconds": seconds,
        "_arrays": {"errors": errors, "classes": classes, "inserted": inserted},
    }


def run_study(
    cfg: CaptureStudyConfig, workers: int = 1, progress: bool = True
) -> list[dict[str, Any]]:
    """Every (env, object) pair of ``cfg``, on ``workers`` processes; the rows in order."""
    pairs = [(env, obj) for env in cfg.envs for obj in cfg.objects]
    if workers <= 1:
        return [_one_pair(cfg, env, obj, progress) for env, obj in pairs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = [pool.submit(_one_pair, cfg, env, obj, progress) for env, obj in pairs]
        return [f.result() for f in futs]


def report(cfg: CaptureStudyConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The JSON report: the config, the rounding constants and the rows (no raw arrays)."""
    return {
        "config": {
            **dataclasses.asdict(cfg),
            "objects": list(cfg.objects),
            "envs": list(cfg.envs),
        },
        "object_edge_rounding": capture.OBJECT_EDGE_ROUNDING,
        "rim_edge_rounding": capture.RIM_EDGE_ROUNDING,
        "rows": [{k: v for k, v in r.items() if k != "_arrays"} for r in rows],
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table of the rows (one per env and object)."""
    head = (
        "| env | object | fits | band | rim | agreement % | inserted on rim | blocked though "
        f"fits | band inserted / blocked | first attempt % | of the first {EVAL_TRIALS} % | "
        "unstable |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {r['env']} | {r['object']} | {r['fits']} | {r['band']} | {r['rim']} | "
        f"{100 * r['agreement']:.1f} | {r['inserted_though_on_rim']} | "
        f"{r['blocked_though_fits']} | {r['band_inserted']} / {r['band_blocked']} | "
        f"{100 * r['first_attempt_rate']:.1f} | {100 * r['first_attempt_rate_250']:.1f} | "
        f"{r['unstable']} |\n"
        for r in rows
    )
    return head + body


def save_arrays(rows: list[dict[str, Any]], path: Any) -> None:
    """Every row's errors, classes and outcomes in one ``.npz``, written atomically."""
    import numpy as np

    from tactinsert import atomic_io

    arrays = {f"{r['env']}/{r['object']}/{k}": v for r in rows for k, v in r["_arrays"].items()}
    atomic_io.write_with(path, lambda f: np.savez_compressed(f, **arrays))


def plot(rows: list[dict[str, Any]], path: Any) -> None:
    """Per (env, object): the errors in x, y coloured by class, disagreements marked; written
    atomically to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tactinsert import atomic_io

    envs = sorted({r["env"] for r in rows}, key=[r["env"] for r in rows].index)
    objs = sorted({r["object"] for r in rows}, key=[r["object"] for r in rows].index)
    fig, axes = plt.subplots(
        len(envs), len(objs), figsize=(2.4 * len(objs), 2.9 * len(envs)), squeeze=False
    )
    colours = {capture.FITS: "tab:green", capture.BAND: "tab:orange", capture.RIM: "tab:blue"}
    for r in rows:
        ax = axes[envs.index(r["env"])][objs.index(r["object"])]
        a = r["_arrays"]
        e, c, ins = a["errors"] * 1e3, a["classes"], a["inserted"]
        for k, col in colours.items():
            m = c == k
            ax.scatter(e[m, 0], e[m, 1], s=2, c=col, label=capture.CLASS_NAMES[k])
        bad = ((c == capture.RIM) & ins) | ((c == capture.FITS) & ~ins)
        ax.scatter(e[bad, 0], e[bad, 1], s=12, c="red", marker="x", label="disagrees")
        ax.set_title(f"{r['env']} {r['object']}\n{100 * r['agreement']:.1f} %", fontsize=8)
        ax.set_xlim(-5, 5)
        ax.set_ylim(-5, 5)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    axes[0][0].legend(fontsize=5, markerscale=2, loc="lower left")
    fig.supxlabel("x error (mm)")
    fig.supylabel("y error (mm)")
    fig.tight_layout()
    atomic_io.write_with(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)

"""``tactinsert calibrate``: measure a trained RL run's output gains again."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tactinsert.agents.search import MAX_SWEEP_STEP_DEG
from tactinsert.commands import _args

# The largest sweep step: the protocol's yaw errors lie within +-EVAL_THETA_RANGE, and a step
# beyond that range sweeps past every one of them.


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert calibrate`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "calibrate",
        help="re-measure a trained RL run's output gains (policy.pt is rewritten)",
        description="Run fresh episodes of a finished RL run's deterministic actor in its last "
        "curriculum stage and scale each output by the gain measured on them: 'regression' fits "
        "the corrective action, 'critic' maximises the critic's value; the gains are adopted "
        "only if the same episodes, run with them, return more; then a yaw sweep over the "
        "attempts (offsets 0, +s, -s, +2s, -2s; s = 1.5, 2 or 2.5 degrees) is tried on top "
        "(tactinsert.agents.search) and kept if it returns more than none, and last a bound on "
        "the hand's travel from the episode's start (the box where the training's errors put "
        "the target: their range turned by up to their yaw; a move past it heads for the mirror "
        "image) is tried on top and kept if it returns more. Training does "
        "this at its end; this command redoes it with another method or number of episodes, or "
        "calibrates a run whose config skipped it (calibration.episodes=0). The actor as "
        "trained is kept in "
        "checkpoint.pt; policy.pt, calibration.json and summary.json are rewritten.",
    )
    p.add_argument("run", type=Path, metavar="RUN", help="run folder of a finished RL run")
    p.add_argument(
        "--method",
        choices=("regression", "critic"),
        default=None,
        help="how the gains are measured (default: the config's, regression)",
    )
    p.add_argument(
        "--episodes",
        type=_args.integer(1),
        default=None,
        help="episodes (default: config's, 240)",
    )
    p.add_argument(
        "--yaw-sweep-deg",
        type=_args.real(
            0.0,
            MAX_SWEEP_STEP_DEG,
            lo_open=True,
            why="the sweep's largest turn is 4 steps, at most one unit yaw action",
        ),
        nargs="*",
        default=None,
        metavar="DEG",
        help="sweep steps to try (default: the config's, 1.5 2 2.5); none given: no sweep, the "
        "paper's memoryless policy",
    )
    p.add_argument(
        "--xy-bound",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="try the bound of the hand's travel where the training's errors put the target "
        "(default: the config's, yes); --no-xy-bound: never",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Measure the gains of the run ``args.run`` again, rewrite its ``policy.pt`` and print
    what was found and kept; return 0."""
    from tactinsert import atomic_io
    from tactinsert.training import recalibrate

    if not args.run.is_dir():
        raise FileNotFoundError(f"RUN {args.run} is not a run folder")
    atomic_io.check_writable(args.run / "policy.pt", folder=False)

    cal = recalibrate(
        args.run,
        method=args.method,
        episodes=args.episodes,
        yaw_sweep_deg=args.yaw_sweep_deg,
        xy_bound=args.xy_bound,
    )
    gains = ", ".join(f"{g:.2f}" for g in cal["proposed_gains"])
    v = cal["validation"]
    kept = ", ".join(f"{g:.2f}" for g in cal["gains"])
    verdict = (
        f"adopted ({kept})" if cal["adopted"] else "not adopted: the policy is the actor as trained"
    )
    yaw = cal.get("yaw_sweep_rad", 0.0)
    sweep = (
        f"; yaw sweep in steps of {math.degrees(yaw):g} deg"
        if yaw
        else "; no yaw sweep"
        if cal.get("yaw_sweep_candidates")
        else ""
    )
    bound_mm = 1e3 * float(cal.get("xy_bound_m") or 0.0)
    if cal.get("xy_bound_return") is not None:
        sweep += f"; x, y bound {f'at {bound_mm:.2f} mm' if bound_mm else 'not kept'}"
    print(
        f"{args.run}: {cal['method']} gains ({gains}) from {cal['points']} attempts of "
        f"{cal['episodes']} episodes in the {cal['env']}; mean return {v['return_trained']:.2f} "
        f"as trained, {v['return_proposed']:.2f} with them: {verdict}{sweep}; policy.pt "
        "rewritten"
    )
    return 0

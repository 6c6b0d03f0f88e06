"""``tactinsert capture``: the simulated first attempt against the geometric capture sets."""

from __future__ import annotations

import argparse
from pathlib import Path

from tactinsert.commands import _args, _overrides
from tactinsert.commands._args import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert capture`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "capture",
        help="first attempts against geometric capture: inserts where the footprint fits, "
        "blocked where it lands on the rim",
        description="Draw errors per object as the evaluation protocol draws its trials, "
        "simulate the first attempt with the simulator's truth (physics only), and compare the "
        "outcome with the error's capture class (fits: must insert; rim: must be blocked; band: "
        "the physics decides). Writes OUT/capture.json, OUT/capture.md, OUT/capture.png and OUT/capture_arrays.npz.",
    )
    from tactinsert.sim.capture import CAPTURE_ENVIRONMENTS

    p.add_argument(
        "--errors", type=int, default=2000, help="errors per object and env (default 2000)"
    )
    p.add_argument(
        "--envs",
        default=",".join(CAPTURE_ENVIRONMENTS),
        help=f"comma-separated environments among {', '.join(CAPTURE_ENVIRONMENTS)} "
        "(default: both)",
    )
    p.add_argument("--objects", default=None, help="comma-separated objects (default: all eight)")
    p.add_argument("--seed", type=_args.seed, default=0, help="protocol seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--out", type=Path, default=Path("runs/capture"), help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    _overrides.add_physics_flag(p)
    p.set_defaults(func=run)


def _names(text: str, valid: tuple[str, ...], flag: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [n for n in names if n not in valid]
    if bad or not names:
        raise UsageError(
            f"{flag}: unknown {', '.join(bad) or repr(text)}; expected a comma-separated list "
            f"from {', '.join(valid)}"
        )
    return names


def run(args: argparse.Namespace) -> int:
    """Run the study, write ``capture.json``, ``capture.md`` and ``capture.png``; return 0."""
    from tactinsert import atomic_io
    from tactinsert.analysis import capture as study
    from tactinsert.sim.capture import CAPTURE_ENVIRONMENTS
    from tactinsert.sim.objects import ALL_OBJECTS

    objs = ALL_OBJECTS if args.objects is None else _names(args.objects, ALL_OBJECTS, "--objects")
    envs = _names(args.envs, CAPTURE_ENVIRONMENTS, "--envs")
    if args.errors < 1:
        raise UsageError(f"--errors: expected >= 1, got {args.errors}")
    if args.workers < 1:
        raise UsageError(f"--workers: expected >= 1, got {args.workers}")
    ph = _overrides.physics(args.physics)
    atomic_io.check_writable(args.out, folder=True)
    cfg = study.CaptureStudyConfig(
        objects=objs,
        envs=envs,
        errors=args.errors,
        seed=args.seed,
        **({} if ph is None else {"physics": ph}),
    )
    rows = study.run_study(cfg, workers=args.workers, progress=not args.no_progress)
    atomic_io.write_json(args.out / "capture.json", study.report(cfg, rows))
    md = study.markdown(rows)
    atomic_io.write_text(args.out / "capture.md", md)
    study.plot(rows, args.out / "capture.png")
    study.save_arrays(rows, args.out / "capture_arrays.npz")
    print(md, end="")
    print(f"wrote {args.out / 'capture.json'}, capture.md and capture.png")
    return 0

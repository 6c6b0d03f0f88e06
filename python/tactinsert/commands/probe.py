"""``tactinsert probe``: does tactile flow carry the pose error? Held-out R^2 per object and mode."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from tactinsert.commands import _args, _overrides
from tactinsert.commands._args import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert probe`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "probe",
        help="random attempts in the hole env; ridge, kernel and network readouts of the error",
        description="Collect random attempts (fresh grasp and uniform error each) in an environment "
        "over the training objects, fit a linear ridge and a Gaussian-kernel ridge per object and "
        "observation mode (flow, rgb, ft) to the true error, and a small network per mode over "
        "all objects (with the cell's mirror images), and report held-out R^2 for x, y, theta "
        "and the slip detector's agreement with the simulator. Writes OUT/probe.json and "
        "OUT/probe.md.",
    )
    from tactinsert.sim.scenes import ENVIRONMENTS

    p.add_argument(
        "--attempts",
        type=int,
        default=2000,
        help="number of attempts, at least 8 per object (default 2000)",
    )
    p.add_argument("--env", default="hole", choices=ENVIRONMENTS, help="environment (default hole)")
    p.add_argument("--seed", type=_args.seed, default=0, help="seed (default 0)")
    p.add_argument(
        "--objects",
        default="cylinder,hexagon,ellipse,cuboid",
        help="comma-separated objects (default: the four training objects)",
    )
    p.add_argument(
        "--kept-frames-only",
        action="store_true",
        help="render and track only the 12 kept frames of the 30 (faster)",
    )
    p.add_argument(
        "--grasp-tilt-deg",
        type=_args.real(),
        default=None,
        help="range (+-) of the in-grasp tilt noise, degrees (default: the env's, 2)",
    )
    p.add_argument(
        "--grasp-x-offset-mm",
        type=_args.real(),
        default=None,
        help="range (+-) of the grasp's offset along the pads, mm (default: the env's, 1)",
    )
    p.add_argument(
        "--net-epochs",
        type=int,
        default=None,
        help="epochs of the network readout (default: probe_net.NetConfig's, 120; 0: the linear "
        "and kernel readouts only)",
    )
    p.add_argument(
        "--net-seed", type=_args.seed, default=0, help="seed of the network readout (default 0)"
    )
    p.add_argument("--out", type=Path, default=Path("runs/probe"), help="output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.add_argument(
        "--save-features",
        action="store_true",
        help="also write OUT/probe_features.npz (features per mode, errors, decisions)",
    )
    _overrides.add_physics_flag(p)
    p.add_argument(
        "--calibrate-detector",
        action="store_true",
        help="instead of the readouts: score the blocked detector's thresholds against the "
        "simulator's truth on --attempts hole attempts over --objects (320 settings on half of "
        "them, the best and the defaults on the other half); writes "
        "OUT/detector_attempts_seedN.npz and OUT/detector_calibration.json",
    )
    p.add_argument(
        "--detector-data",
        type=Path,
        nargs="+",
        default=None,
        metavar="NPZ",
        help="with --calibrate-detector: score these saved collections together, collecting none",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Collect the random attempts, fit and score the readouts, write ``probe.json`` and
    ``probe.md`` in the output folder and print the table (or, with --calibrate-detector, score
    the blocked detector instead); return 0."""
    from tactinsert import atomic_io
    from tactinsert.analysis.probe import ProbeConfig, markdown, run_probe
    from tactinsert.analysis.probe_net import NetConfig
    from tactinsert.sim.objects import all_objects
    from tactinsert.sim.robot import GraspVariation

    catalogue = tuple(o.name for o in all_objects())
    objs = tuple(o.strip() for o in args.objects.split(",") if o.strip())
    unknown = [o for o in objs if o not in catalogue]
    if unknown or not objs:
        raise UsageError(
            f"--objects: unknown {', '.join(unknown) or repr(args.objects)}; expected a "
            f"comma-separated list from {', '.join(catalogue)}"
        )
    if args.attempts < 8 * len(objs):
        raise UsageError(
            f"--attempts: expected at least 8 per object ({8 * len(objs)}), got {args.attempts}"
        )
    ph = _overrides.physics(args.physics)
    if args.detector_data and not args.calibrate_detector:
        raise UsageError("--detector-data: only with --calibrate-detector")
    if args.calibrate_detector:
        if args.env != "hole":
            raise UsageError(f"--calibrate-detector: scores hole attempts, got --env {args.env}")
        return calibrate_detector(args, objs, ph)
    if args.net_epochs is not None and args.net_epochs < 0:
        raise UsageError(f"--net-epochs: expected >= 0, got {args.net_epochs}")
    epochs = {} if args.net_epochs is None else {"epochs": args.net_epochs}
    net = NetConfig(seed=args.net_seed, **epochs) if args.net_epochs != 0 else None
    grasp = {}
    for flag, name, value, unit in (
        ("--grasp-tilt-deg", "tilt", args.grasp_tilt_deg, math.radians(1.0)),
        ("--grasp-x-offset-mm", "x_offset", args.grasp_x_offset_mm, 1e-3),
    ):
        if value is not None:
            if not (math.isfinite(value) and value >= 0):
                raise UsageError(f"{flag}: expected a finite value >= 0, got {value}")
            grasp[name] = value * unit
    atomic_io.check_writable(args.out, folder=True)
    cfg = ProbeConfig(
        attempts=args.attempts,
        env=args.env,
        objects=objs,
        seed=args.seed,
        render_all_frames=not args.kept_frames_only,
        grasp=dataclasses.replace(GraspVariation(), **grasp),
        **({} if ph is None else {"physics": ph}),
        net=net,
    )
    feats = args.out / "probe_features.npz" if args.save_features else None
    res = run_probe(cfg, progress=not args.no_progress, features_out=feats)
    atomic_io.write_json(args.out / "probe.json", res)
    md = markdown(res)
    atomic_io.write_text(args.out / "probe.md", md)
    print(md, end="")
    print(
        f"wrote {args.out / 'probe.json'} and {args.out / 'probe.md'} ({res['attempts_per_s']:.1f} attempts/s)"
    )
    return 0


def calibrate_detector(args: argparse.Namespace, objects: tuple[str, ...], physics: object) -> int:
    """``--calibrate-detector``: collect (or read ``--detector-data``), score, write, print."""
    import json
    import zipfile

    import numpy as np

    from tactinsert import atomic_io
    from tactinsert.analysis import detector_calibration as dc

    atomic_io.check_writable(args.out, folder=True)
    if args.detector_data:
        parts = []
        for path in args.detector_data:
            try:
                with np.load(path) as f:
                    part = {k: f[k] for k in dc.COLLECTED}
            except (KeyError, ValueError, zipfile.BadZipFile):
                raise ValueError(
                    f"--detector-data {path}: not a collection written by tactinsert probe "
                    "--calibrate-detector"
                ) from None
            parts.append(part)
        data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        data = dc.collect(args.attempts, args.seed, objects, physics, progress=not args.no_progress)
        path = args.out / f"detector_attempts_seed{args.seed}.npz"
        atomic_io.write_with(path, lambda f: np.savez_compressed(f, **data))
        print(f"wrote {path}")
    report = dc.calibrate(data)
    atomic_io.write_json(args.out / "detector_calibration.json", report)
    print(
        f"{report['attempts']} attempts, {report['blocked_by_truth']} blocked by the truth; "
        f"settings scored on {report['calibration_half']}, held out {report['held_out_half']}"
    )
    for label, row in [("default", report["default"])] + [("candidate", r) for r in report["best"]]:
        print(f"{label} (held out): {row}")
    print(f"wrote {args.out / 'detector_calibration.json'}")
    print(json.dumps(report))
    return 0

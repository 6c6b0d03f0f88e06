"""tactinsert render: one simulated GelSlim frame with its ground truth, or the docs sheet.

    tactinsert render --object cylinder --pose=0,-60,16.5,90,0,0 --out runs/render

writes frame.png, reference.png, truth.npz (markers, reference markers, depth, contact mask,
shear), truth.json (pose, contact summary, grid geometry, config) and contact_sheet.png. The
pose is the object's pose in the pad frame, x, y, z in mm and roll, pitch, yaw in degrees
(R = Rz(yaw) Ry(pitch) Rx(roll)); without --pose the object is grasped by its side and pressed
--press mm into the gel.

    tactinsert render --sheet

writes docs/img/rendered_vs_real.png: real GelSlim 3.0 frames (top) beside rendered ones
(bottom).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from tactinsert import atomic_io
from tactinsert.commands import _args
from tactinsert.commands._args import UsageError

DEFAULT_REAL_DIR = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert render`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "render",
        help="render a simulated GelSlim frame with ground truth, or the rendered-vs-real sheet",
        # the module docstring, plain text (no markup) since --help prints it as it is
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--object", default="cylinder", help="catalogue object name")
    p.add_argument(
        "--pose",
        type=pose_arg,
        default=None,
        help="x,y,z,roll,pitch,yaw in mm and deg, the object in the pad frame (use --pose=-1,...)",
    )
    p.add_argument(
        "--grasp-pose",
        type=pose_arg,
        default=None,
        help="pose when the grasp formed, with --pose (default: --pose, no shear)",
    )
    p.add_argument(
        "--press",
        type=press_mm,
        default=None,
        help="press depth in mm when --pose is omitted (default 1): more than 0 (contact), at "
        "most the gel's thickness",
    )
    p.add_argument(
        "--shift",
        type=_args.real(),
        nargs=2,
        default=None,
        metavar=("DX", "DY"),
        help="in-plane shift (mm) of the object since the grasp, when --pose is omitted "
        "(default 0 0)",
    )
    p.add_argument(
        "--twist",
        type=_args.real(-180.0, 180.0, why="an angle in degrees"),
        default=None,
        help="in-plane rotation (deg) since the grasp, when --pose is omitted, in [-180, 180] "
        "(default 0)",
    )
    p.add_argument("--seed", type=_args.seed, default=0, help="noise seed")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default runs/render, or docs/img with --sheet)",
    )
    p.add_argument("--sheet", action="store_true", help="write rendered_vs_real.png instead")
    p.add_argument("--real-dir", type=Path, default=DEFAULT_REAL_DIR, help="folder of real frames")
    p.set_defaults(func=run)


def parse_pose(text: str) -> np.ndarray:
    """'x,y,z,roll,pitch,yaw' (mm, deg) -> [x, y, z, qw, qx, qy, qz] (m)."""
    from tactinsert.sim.transforms import pose_from_euler

    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--pose: expected 6 comma-separated numbers, got {text!r}") from None
    if len(v) != 6 or not np.isfinite(v).all():
        raise ValueError(f"--pose: expected 6 finite numbers x,y,z,roll,pitch,yaw, got {text!r}")
    x, y, z = (c * 1e-3 for c in v[:3])
    return pose_from_euler(x, y, z, *np.radians(v[3:]))


def pose_arg(text: str) -> np.ndarray:
    """An argparse type: :func:`parse_pose` of ``text``, its refusal as a UsageError."""
    try:
        return parse_pose(text)
    except ValueError as exc:
        raise UsageError(str(exc).removeprefix("--pose: ")) from None


def press_mm(text: str) -> float:
    """An argparse type: a press depth in mm, in (0, the gel's thickness]."""
    from tactinsert.tactile.sensor_model import SensorConfig

    gel_mm = 1e3 * SensorConfig().gel_thickness
    return _args.real(
        0.0,
        gel_mm,
        lo_open=True,
        why="0 or less is no contact; beyond the gel's thickness the object would press "
        "through the gel into its rigid backing",
    )(text)


def _png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError(f"could not encode {path}")
    atomic_io.write_bytes(path, buf.tobytes())


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = img.copy()
    cv2.rectangle(img, (0, 0), (9 * len(text) + 14, 26), (0, 0, 0), -1)
    cv2.putText(img, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _depth_image(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    d = depth / max(float(depth.max()), 1e-9)
    colored = cv2.applyColorMap((d * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    return cv2.resize(colored, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)


def _arrows(frame: np.ndarray, ref: np.ndarray, pos: np.ndarray, scale: float = 5.0) -> np.ndarray:
    import cv2

    img = (frame * 0.5).astype(np.uint8)
    for (x0, y0), (x1, y1) in zip(ref, pos, strict=True):
        tip = (int(round(x0 + scale * (x1 - x0))), int(round(y0 + scale * (y1 - y0))))
        cv2.arrowedLine(
            img, (int(round(x0)), int(round(y0))), tip, (255, 255, 0), 1, cv2.LINE_AA, tipLength=0.3
        )
    return img


def render_frame(args: argparse.Namespace) -> int:
    """Render one frame of ``args.object`` at the given pose (or side contact) and write it
    with its reference frame, ground truth and contact sheet into the output folder; return 0."""
    from tactinsert.sim.objects import get_object
    from tactinsert.tactile.sensor_model import GelSlimSim, SensorConfig, side_contact_pose

    get_object(args.object)
    out = atomic_io.check_writable(args.out or Path("runs/render"), folder=True)
    if args.pose is not None:
        pose = args.pose
        grasp = args.grasp_pose if args.grasp_pose is not None else pose
    else:
        grasp = side_contact_pose(args.object, args.press * 1e-3)
        pose = side_contact_pose(
            args.object,
            args.press * 1e-3,
            args.shift[0] * 1e-3,
            args.shift[1] * 1e-3,
            np.radians(args.twist),
        )
    cfg = SensorConfig()
    sim = GelSlimSim(cfg, seed=args.seed)
    ref = sim.reference_frame()
    a = sim.render_one(args.object, pose, grasp)
    frame = a.rgb[0, 0]
    _png(out / "frame.png", frame)
    _png(out / "reference.png", ref)

    def npz(f: object) -> None:
        np.savez_compressed(
            f,
            markers=a.markers[0, 0],
            reference_markers=a.reference_markers,
            depth=a.depth[0, 0],
            contact_mask=a.contact_mask[0, 0],
            shear=a.shear[0, 0],
        )

    atomic_io.write_with(out / "truth.npz", npz)
    h, w = sim.image_size
    truth = {
        "object": args.object,
        "pose": pose,
        "grasp_pose": grasp,
        "pose_format": "[x, y, z, qw, qx, qy, qz], object in pad frame, metres",
        "contact": bool(a.contact[0, 0]),
        "contact_area_m2": float(a.contact_area[0, 0]),
        "contact_centroid_m": a.contact_centroid[0, 0],
        "max_depth_m": float(a.max_depth[0, 0]),
        "normal_force_n": float(a.normal_force[0, 0]),
        "slip": bool(a.slip[0, 0]),
        "slip_fraction": float(a.slip_fraction[0, 0]),
        "max_marker_displacement_px": float(np.abs(a.markers[0, 0] - a.reference_markers).max()),
        "depth_grid": {"shape": sim.grid_shape, "step_px": cfg.grid_step},
        "shear_grid": {"shape": sim.shear_grid_shape, "step_px": cfg.shear_step, "units": "px"},
        "image_size": [h, w],
        "seed": args.seed,
        "config": dataclasses.asdict(cfg),
        "command": "tactinsert render",
    }
    atomic_io.write_json(out / "truth.json", truth)
    sheet = np.concatenate(
        [
            np.concatenate([_label(ref, "reference"), _label(frame, f"{args.object}")], 1),
            np.concatenate(
                [
                    _label(
                        _depth_image(a.depth[0, 0], (h, w)),
                        f"depth (max {1e3 * a.max_depth[0, 0]:.2f} mm)",
                    ),
                    _label(
                        _arrows(frame, a.reference_markers, a.markers[0, 0]),
                        "marker displacement x5",
                    ),
                ],
                1,
            ),
        ],
        0,
    )
    _png(out / "contact_sheet.png", sheet)
    print(
        f"{args.object}: contact area {1e6 * truth['contact_area_m2']:.1f} mm^2, "
        f"force {truth['normal_force_n']:.2f} N, slip {truth['slip']}; wrote {out}/"
    )
    return 0


def render_sheet(args: argparse.Namespace) -> int:
    """Write ``rendered_vs_real.png``: three real GelSlim 3.0 frames of ``args.real_dir`` above
    three rendered ones; return 0. FileNotFoundError if a real frame is missing."""
    import cv2

    from tactinsert.tactile.sensor_model import GelSlimSim, side_contact_pose

    out = atomic_io.check_writable(args.out or Path("docs/img"), folder=True)
    real_dir = args.real_dir / "gelslim3"
    names = [
        ("ref.jpg", "real: reference"),
        ("sample_20.jpg", "real: ball pressed"),
        ("insertion_frame.jpg", "real: insertion"),
    ]
    missing = [n for n, _ in names if not (real_dir / n).is_file()]
    if missing:
        raise FileNotFoundError(f"real GelSlim frames not found in {real_dir}: {missing}")
    sim = GelSlimSim(seed=args.seed)
    h, w = sim.image_size
    real = [
        _label(
            cv2.resize(
                cv2.imread(str(real_dir / n))[..., ::-1], (w, h), interpolation=cv2.INTER_CUBIC
            ),
            t,
        )
        for n, t in names
    ]
    ref = sim.reference_frame()
    cyl_g = side_contact_pose("cylinder", 0.0012)
    cyl = sim.render_one(
        "cylinder", side_contact_pose("cylinder", 0.0012, 0.0, 0.0003, np.radians(2.0)), cyl_g
    ).rgb[0, 0]
    hex_g = side_contact_pose("hexagon", 0.0012, 0.002, 0.0, np.radians(20))
    hexa = sim.render_one("hexagon", hex_g, hex_g).rgb[0, 0]
    rendered = [
        _label(ref, "rendered: reference"),
        _label(cyl, "rendered: cylinder, pressed + sheared"),
        _label(hexa, "rendered: hexagon edge, turned 20 deg"),
    ]
    sheet = np.concatenate([np.concatenate(real, 1), np.concatenate(rendered, 1)], 0)
    sheet = cv2.resize(
        sheet, (sheet.shape[1] * 2 // 3, sheet.shape[0] * 2 // 3), interpolation=cv2.INTER_AREA
    )
    _png(out / "rendered_vs_real.png", sheet)
    print(f"wrote {out / 'rendered_vs_real.png'} (top: real GelSlim 3.0, bottom: rendered)")
    return 0


def run(args: argparse.Namespace) -> int:
    """Check that the pose flags go together, then render the frame or the sheet; return 0."""
    if args.grasp_pose is not None and args.pose is None:
        raise UsageError(
            "--grasp-pose: needs --pose (without --pose the grasp is the side contact that "
            "--press, --shift and --twist describe)"
        )
    side = [
        f
        for f, v in (("--press", args.press), ("--shift", args.shift), ("--twist", args.twist))
        if v is not None
    ]
    if args.pose is not None and side:
        raise UsageError(
            f"{side[0]}: describes the side contact that --pose replaces; give one or the other"
        )
    if args.sheet and (args.pose is not None or side):
        raise UsageError(
            "--sheet: renders its own fixed poses; drop --pose, --press, --shift, --twist"
        )
    args.press = 1.0 if args.press is None else args.press
    args.shift = (0.0, 0.0) if args.shift is None else tuple(args.shift)
    args.twist = 0.0 if args.twist is None else args.twist
    return render_sheet(args) if args.sheet else render_frame(args)

"""``tactinsert scene``: write the MJCF of one insertion scene (opens in MuJoCo's viewer)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert scene`` on the subcommands ``sub``."""
    from tactinsert.sim.scenes import ENVIRONMENTS

    p = sub.add_parser(
        "scene",
        help="write the MuJoCo scene of an environment and object",
        description="Write the MJCF of a scene: table, fixture (walls or hole), gripper with two "
        "GelSlim pads and the object in a compliant grasp. View it with: "
        "python -m mujoco.viewer --mjcf OUT",
    )
    p.add_argument("--env", default="hole", choices=ENVIRONMENTS, help="environment (default hole)")
    p.add_argument("--object", default="cuboid", help="object name (default cuboid)")
    p.add_argument(
        "--out", type=Path, default=Path("scene.xml"), help="output file (default scene.xml)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the scene's MJCF to ``args.out``, after checking that MuJoCo compiles it; return 0."""
    import mujoco

    from tactinsert import atomic_io
    from tactinsert.sim import scenes

    atomic_io.check_writable(args.out, folder=False)
    xml = scenes.scene_xml(args.env, args.object)
    mujoco.MjModel.from_xml_string(xml)  # refuse to write a scene MuJoCo cannot compile
    atomic_io.write_text(args.out, xml)
    print(f"wrote {args.out} ({args.env}, {args.object})")
    return 0

"""Run a ``tactinsert`` command on a simulator whose MJCF options are changed:
``benches/with_physics.py --cone pyramidal -- probe --attempts 2000 --out runs/probe_pyramidal``.

For experiments on the physics itself (session 13: the friction cone, pyramidal until then)
with any command, without a physics option of its own; the change applies to every scene built
in this process. ``tactinsert.scenes.GraspPhysics`` holds the defaults.
"""

from __future__ import annotations

import argparse
import re
import sys

from tactinsert import scenes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cone", choices=("pyramidal", "elliptic"), default=None)
    p.add_argument("--no-multiccd", action="store_true")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- then a tactinsert command")
    args = p.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    build = scenes.mjcf

    def changed(spec: scenes.SceneSpec) -> str:
        xml = build(spec)
        if args.cone is not None:
            xml, n = re.subn(r'cone="[a-z]+"', f'cone="{args.cone}"', xml)
            if n != 1:
                raise SystemExit("with_physics: the scene's <option> names no cone to change")
        if args.no_multiccd:
            flag = '<flag multiccd="enable"/>'
            if flag not in xml:
                raise SystemExit("with_physics: the scene's <option> enables no multiccd to drop")
            xml = xml.replace(flag, "")
        return xml

    scenes.mjcf = changed
    from tactinsert.cli import main as cli

    sys.argv = ["tactinsert", *command]
    sys.exit(cli())


if __name__ == "__main__":
    main()

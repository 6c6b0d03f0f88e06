"""``tactinsert info``: versions of the native module and the main dependencies."""

from __future__ import annotations

import argparse
import platform


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="print versions and the native thread count")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import mujoco
    import numpy
    import torch

    from tactinsert import __version__, _native

    print(f"tactinsert        {__version__}")
    for crate, ver in _native.versions():
        print(f"{crate:<17} {ver}")
    print(f"python            {platform.python_version()}")
    print(f"numpy             {numpy.__version__}")
    print(f"mujoco            {mujoco.__version__}")
    print(f"torch             {torch.__version__} (cuda available: {torch.cuda.is_available()})")
    print(f"native threads    {_native.num_threads()}")
    print(f"torch threads     {torch.get_num_threads()}")
    return 0

"""``tactinsert info``: versions of the native module and the main dependencies."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert info`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "info",
        help="print versions and the native thread count",
        description=(
            "Print the versions of tactinsert, of its native crates and of the main Python "
            "dependencies (with whether CUDA is available to torch), and the number of threads "
            "the native code and torch use."
        ),
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the versions and thread counts; return 0."""
    import torch

    from tactinsert import _native
    from tactinsert.versions import software_versions

    versions = software_versions()
    print(f"{'tactinsert':<17} {versions.pop('tactinsert')}")
    for crate, ver in _native.versions():
        print(f"{crate:<17} {ver}")
    for name, ver in versions.items():
        cuda = f" (cuda available: {torch.cuda.is_available()})" if name == "torch" else ""
        print(f"{name:<17} {ver}{cuda}")
    print(f"native threads    {_native.num_threads()}")
    print(f"torch threads     {torch.get_num_threads()}")
    return 0

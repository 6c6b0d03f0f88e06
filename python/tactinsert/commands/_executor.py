"""The command line's flags for where work runs: ``--ray [ADDRESS]`` and ``--dashboard``.

``--ray`` alone starts a local Ray instance for the command (and ends it after); ``--ray auto``
joins the cluster started on this machine with ``ray start``; ``--ray HOST:PORT`` joins the
cluster whose head is there. Without ``--ray`` a command keeps its local processes
(``--workers``). Ray is the optional extra ``pip install tactinsert[ray]``.
"""

from __future__ import annotations

import argparse
from typing import Any

from tactinsert.commands._args import UsageError

LOCAL = "local"


def ray_address(text: str) -> str:
    """``auto``, ``local`` or ``HOST:PORT`` (an argparse type)."""
    t = text.strip()
    if t in ("auto", LOCAL):
        return t
    host, sep, port = t.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--ray: expected auto or HOST:PORT, got {text!r}")
    return t


def add_executor_flags(p: argparse.ArgumentParser) -> None:
    """Register ``--ray [ADDRESS]`` and ``--dashboard`` on ``p``."""
    p.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        default=None,
        type=ray_address,
        metavar="ADDRESS",
        help="run on Ray: alone, a local Ray instance; auto, the cluster started here with "
        "'ray start'; HOST:PORT, that cluster's head (needs: pip install tactinsert[ray])",
    )
    p.add_argument(
        "--dashboard",
        action="store_true",
        help="with a local Ray instance, start the Ray dashboard too (off by default)",
    )


def check_flags(args: argparse.Namespace) -> None:
    """Refuse ``--dashboard`` without ``--ray``, and ``--ray`` where Ray is not installed
    (UsageError naming the extra), before any work."""
    from tactinsert.execution.ray_backend import RayMissingError, import_ray

    if args.dashboard and args.ray is None:
        raise UsageError("--dashboard: is the Ray dashboard; add --ray")
    if args.ray is not None:
        try:
            import_ray()
        except RayMissingError as exc:
            raise UsageError(str(exc).removeprefix("--ray: ")) from None


def executor_from(args: argparse.Namespace, workers: int = 1) -> Any:
    """The executor the flags ask for (``tactinsert.execution.make_executor``), after
    ``check_flags``."""
    from tactinsert.execution import make_executor

    check_flags(args)
    return make_executor(workers=workers, ray=args.ray, dashboard=args.dashboard)

"""The ``tactinsert`` command line: one subcommand per job, each in the module that owns it.

Every subcommand module exposes ``add_parser(subparsers)`` that registers its parser and sets
``func`` to a callable taking the parsed arguments and returning an exit code.

SIGTERM (``kill``, a scheduler's stop, a CI timeout) is handled as Ctrl-C: a training stops
after its episode with a usable checkpoint, a reproduction records the wall time spent so far,
and the exit code is 130.

Errors reach the user as one line, ``tactinsert COMMAND: error: ...``, never a traceback: a
refused flag exits 2 (argparse's own, or ``UsageError`` from a check after parsing), an output
that cannot be written or an input that cannot be read (any OSError) exits 1 naming the path,
as does a refused value deeper down (ValueError).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from types import FrameType

from tactinsert import __version__

# Modules that own a subcommand, in the order ``tactinsert --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "tactinsert.commands.info",
    "tactinsert.commands.render",
    "tactinsert.commands.track",
    "tactinsert.commands.scene",
    "tactinsert.commands.probe",
    "tactinsert.commands.capture",
    "tactinsert.commands.train",
    "tactinsert.commands.calibrate",
    "tactinsert.commands.evaluate",
    "tactinsert.commands.reproduce",
    "tactinsert.commands.sweep",
    "tactinsert.commands.bench",
)


def build_parser() -> argparse.ArgumentParser:
    """The ``tactinsert`` parser with every subcommand of ``COMMAND_MODULES`` registered."""
    parser = argparse.ArgumentParser(
        prog="tactinsert",
        description="Tactile RL for peg insertion: simulate, track, train, evaluate.",
    )
    parser.add_argument("--version", action="version", version=f"tactinsert {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``) and return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version (0) or a refused flag (2), already printed
        return exc.code if isinstance(exc.code, int) else 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from tactinsert.commands._args import UsageError

    try:
        with sigterm_as_ctrl_c():
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except UsageError as exc:
        print(f"tactinsert {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        print(f"tactinsert {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line; an OSError names its path (``PATH: REASON``)."""
    from tactinsert.atomic_io import WriteError

    if isinstance(exc, OSError) and not isinstance(exc, WriteError) and exc.filename:
        text = f"{exc.filename}: {exc.strerror or exc}"
        if exc.filename2:
            text += f" ({exc.filename2})"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


@contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """Within the block, SIGTERM does what Ctrl-C does: it calls the Python SIGINT handler in
    place when it arrives (the trainer's stop flag during a training, else Python's, which
    raises KeyboardInterrupt), so that ``finally`` blocks run instead of the process dying
    mid-write. Where SIGINT is ignored (a job started in the background by a shell, ``nohup``)
    or not Python's, SIGTERM still raises KeyboardInterrupt: it is never ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        current = signal.getsignal(signal.SIGINT)
        if callable(current):
            current(signal.SIGINT, frame)
        else:  # SIG_IGN, SIG_DFL, or a handler installed outside Python
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())

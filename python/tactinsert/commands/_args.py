"""Argument types and checks shared by every subcommand.

Each type function checks a flag's value where it enters and, when it refuses one, says the
accepted range; argparse prefixes the flag's name and exits 2. A check that needs several flags
at once, or something loaded after parsing, raises ``UsageError``, which the CLI reports the
same way (one line, exit 2).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable

from tactinsert.evaluation.protocol import SEED_LIMIT


class UsageError(argparse.ArgumentTypeError, ValueError):
    """A refused flag value or combination. Raised by a type function, argparse reports it under
    the flag's name; raised after parsing, the message names the flag itself (exit 2 either
    way)."""


def integer(lo: int, hi: int | None = None, why: str = "") -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi] (no upper bound if ``hi`` is None); ``why`` is
    the reason of the bounds, said when a value is refused."""
    span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    reason = f" ({why})" if why else ""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise UsageError(f"expected an integer {span}, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise UsageError(f"expected an integer {span}{reason}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


def real(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    why: str = "",
) -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi] (``(lo, hi]`` if ``lo_open``; a bound that
    is None is not checked); NaN and infinities are always refused."""
    left = "(" if lo_open else "["
    if lo is None and hi is None:
        span = "a finite number"
    elif hi is None:
        span = f"a finite number {'>' if lo_open else '>='} {lo:g}"
    elif lo is None:
        span = f"a finite number <= {hi:g}"
    else:
        span = f"a number in {left}{lo:g}, {hi:g}]"
    reason = f" ({why})" if why else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise UsageError(f"expected {span}, got {text!r}") from None
        below = lo is not None and (v <= lo if lo_open else v < lo)
        if not math.isfinite(v) or below or (hi is not None and v > hi):
            raise UsageError(f"expected {span}{reason}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def cpu_count() -> int:
    return os.cpu_count() or 1


seed = integer(0, SEED_LIMIT - 1, "seeds are one 32-bit word")
seed.__name__ = "seed"

workers = integer(
    1, cpu_count(), "processes of one thread each: more than the cores only queue for them"
)
workers.__name__ = "workers"


def names(choices: tuple[str, ...], what: str) -> Callable[[str], tuple[str, ...]]:
    """An argparse type: a comma-separated, non-empty list of names from ``choices``."""

    def parse(text: str) -> tuple[str, ...]:
        got = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in got if n not in choices]
        if bad or not got:
            raise UsageError(
                f"unknown {what} {', '.join(bad) if bad else repr(text)}; expected a "
                f"comma-separated list from {', '.join(choices)}"
            )
        return got

    parse.__name__ = what
    return parse

"""Interval estimates and paired tests of success rates: Wilson intervals, McNemar's exact test."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: results imports this module
    from tactinsert.evaluation.results import TrialRecord


# --------------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (fractions in [0, 1]).

    Unlike the normal interval it stays inside [0, 1] and is sensible at 0 % and 100 %.
    """
    if n <= 0:
        return (math.nan, math.nan)
    if not 0 <= successes <= n:
        raise ValueError(f"successes: expected 0..{n}, got {successes}")
    z = _z_two_sided(confidence)
    p = successes / n
    z2n = z * z / n
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n)) / (1.0 + z2n)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends (no rounding)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def _z_two_sided(confidence: float) -> float:
    """The standard normal quantile at (1 + confidence) / 2 (1.959964 for 95 %)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected in (0, 1), got {confidence}")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for paired binary outcomes: ``b`` pairs where only the
    first succeeded, ``c`` where only the second did (binomial test of b against n=b+c, 1/2)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


@dataclass(frozen=True)
class PairedComparison:
    """Two policies on the same trials (common random numbers), paired trial by trial."""

    n: int  # paired trials
    a_success: float  # fraction
    b_success: float
    only_a: int  # trials only the first policy inserted
    only_b: int
    p_value: float  # exact McNemar

    @property
    def difference_points(self) -> float:
        """The first policy's success rate minus the second's, in percentage points."""
        return 100.0 * (self.a_success - self.b_success)


def paired_comparison(
    a: Sequence[TrialRecord], b: Sequence[TrialRecord], objects: Iterable[str] | None = None
) -> PairedComparison:
    """Pair the trials of two evaluations by (object, trial index) and compare their successes.

    Valid because the trials are common random numbers: trial i of object o had the same initial
    error and env seed for both policies. ``objects`` restricts the comparison.
    """
    keep = None if objects is None else set(objects)
    bmap = {(t.object, t.trial): t for t in b if keep is None or t.object in keep}
    pairs = [(t, bmap[(t.object, t.trial)]) for t in a if (t.object, t.trial) in bmap]
    for ta, tb in pairs:
        if (ta.x0, ta.y0, ta.theta0) != (tb.x0, tb.y0, tb.theta0):
            raise ValueError(
                f"paired_comparison: trial {ta.trial} of {ta.object} had different initial "
                "errors; the evaluations used different seeds or ranges"
            )
    n = len(pairs)
    only_a = sum(ta.success and not tb.success for ta, tb in pairs)
    only_b = sum(tb.success and not ta.success for ta, tb in pairs)
    return PairedComparison(
        n=n,
        a_success=sum(ta.success for ta, _ in pairs) / n if n else math.nan,
        b_success=sum(tb.success for _, tb in pairs) / n if n else math.nan,
        only_a=only_a,
        only_b=only_b,
        p_value=mcnemar_exact(only_a, only_b),
    )

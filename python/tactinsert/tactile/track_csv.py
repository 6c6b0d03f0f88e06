"""The CSV tables of a tracked recording, formatted with numpy a chunk at a time.

``markers.csv`` has one row per frame and marker (``frame,marker,row,col,x0,y0,x,y,tracked``,
positions in px to 3 decimals), ``slip.csv`` one row per frame
(``frame,contact,slip,deviating,rotation_deg``, degrees to 4 decimals). The text is exactly what
Python's ``f"{v:.3f}"`` and ``str(int)`` give, built as byte arrays instead of row by row: a
recording of 300 markers has 300 rows per frame, too many for per-row Python formatting to keep
up with the tracker.
"""

from __future__ import annotations

from typing import Any

import numpy as np

MARKERS_HEADER = ("frame", "marker", "row", "col", "x0", "y0", "x", "y", "tracked")
SLIP_HEADER = ("frame", "contact", "slip", "deviating", "rotation_deg")

_ZERO = ord("0")
_LUT3 = np.array(
    [[_ZERO + d // 100, _ZERO + d // 10 % 10, _ZERO + d % 10] for d in range(1000)], np.uint8
)
"""The three decimal digits of 0..999, as characters (a lookup instead of a division per
digit)."""


def _width(top: int) -> int:
    return max(1, len(str(int(top))))


class _Rows:
    """A text table being assembled: ``chars`` (N, L) uint8 and ``keep`` (N, L) bool, filled
    column by column from the left; the text is the kept characters, row by row."""

    def __init__(self, n: int, width: int) -> None:
        self.chars = np.empty((n, width), np.uint8)
        self.keep = np.ones((n, width), bool)
        self.at = 0

    def const(self, text: str) -> None:
        """The same ``text`` in every row."""
        b = np.frombuffer(text.encode(), np.uint8)
        self.chars[:, self.at : self.at + len(b)] = b
        self.at += len(b)

    def integer(self, v: np.ndarray, width: int) -> None:
        """Non-negative integers ``v`` (N,) without leading zeros, in ``width`` columns."""
        groups = -(-width // 3)
        digits = np.empty((len(v), 3 * groups), np.uint8)
        rest = v
        for g in range(groups - 1, -1, -1):
            rest, low = np.divmod(rest, 1000)
            digits[:, 3 * g : 3 * g + 3] = _LUT3[low]
        a = self.at
        self.chars[:, a : a + width] = digits[:, 3 * groups - width :]
        for j in range(width - 1):
            self.keep[:, a + j] = v >= 10 ** (width - 1 - j)
        self.at += width

    def sign(self, negative: np.ndarray) -> None:
        """A minus sign where ``negative`` (N,) bool."""
        self.chars[:, self.at] = ord("-")
        self.keep[:, self.at] = negative
        self.at += 1

    def fixed3(self, v: np.ndarray) -> None:
        """``f"{x:.3f}"`` of each finite float ``x`` of ``v`` (N,).

        The value is scaled by 1000 in float64 and rounded to the nearest integer. For float32
        input the product is exact (24 + 10 bits fit float64's 53), and a float32 never lies
        exactly halfway between two 3-decimal numbers (that needs a factor 5 in its
        denominator), so this is the correctly rounded value that Python prints."""
        scaled = np.rint(np.abs(v.astype(np.float64)) * 1000.0).astype(np.int64)
        ip, frac = np.divmod(scaled, 1000)
        self.sign(np.signbit(v))
        self.integer(ip, _width(ip.max()))
        self.const(".")
        self.chars[:, self.at : self.at + 3] = _LUT3[frac]
        self.at += 3

    @staticmethod
    def fixed3_width(v: np.ndarray) -> int:
        """Columns ``fixed3`` needs for ``v``."""
        top = float(np.abs(v).max()) if v.size else 0.0
        return 1 + _width(int(round(top * 1000.0)) // 1000) + 4

    def text(self) -> bytes:
        """The table's text."""
        return self.chars[:, : self.at][self.keep[:, : self.at]].tobytes()


def _finite(v: np.ndarray, what: str) -> np.ndarray:
    if not np.isfinite(v).all():
        raise ValueError(f"{what} positions hold non-finite values; cannot write markers.csv")
    return v


def header_line(header: tuple[str, ...]) -> str:
    """The CSV header line of ``header`` (comma-separated, newline-terminated)."""
    return ",".join(header) + "\n"


class MarkerTable:
    """Formats the rows of ``markers.csv`` for the markers of one reference ``MarkerSet``;
    the per-marker part (``marker,row,col,x0,y0,``) is formatted once."""

    def __init__(self, reference: Any) -> None:
        ref = _finite(np.asarray(reference.positions, dtype=np.float32), "reference")
        m = len(ref)
        self.n_markers = m
        idx = np.arange(m, dtype=np.int64)
        grid = [np.asarray(reference.row, np.int64), np.asarray(reference.col, np.int64)]
        wide = _width(max(m - 1, 0)) + 1 + 4 + 2 * 12 + 2 * (_Rows.fixed3_width(ref) + 1)
        t = _Rows(m, wide)
        if m:
            t.integer(idx, _width(m - 1))
            t.const(",")
            for v in grid:  # -1 where the grid walk placed no marker
                t.sign(v < 0)
                t.integer(np.abs(v), _width(np.abs(v).max()))
                t.const(",")
            for v in (ref[:, 0], ref[:, 1]):
                t.fixed3(v)
                t.const(",")
        self._chars = t.chars[:, : t.at].copy()
        self._keep = t.keep[:, : t.at].copy()

    def rows(self, result: Any, first: int = 0) -> bytes:
        """The rows of ``result`` (a TrackResult whose frame 0 is frame ``first`` of the
        recording), as UTF-8 bytes."""
        f = len(result)
        m = self.n_markers
        if f == 0 or m == 0:
            return b""
        pos = _finite(np.asarray(result.positions).reshape(f * m, 2), "tracked")
        tracked = np.asarray(result.tracked).reshape(f * m)
        frame_no = np.repeat(np.arange(first, first + f, dtype=np.int64), m)
        fw = _width(first + f - 1)
        ws = self._chars.shape[1]
        wide = fw + 1 + ws + _Rows.fixed3_width(pos[:, 0]) + _Rows.fixed3_width(pos[:, 1]) + 5
        t = _Rows(f * m, wide)
        t.integer(frame_no, fw)
        t.const(",")
        a = t.at
        t.chars.reshape(f, m, wide)[:, :, a : a + ws] = self._chars
        t.keep.reshape(f, m, wide)[:, :, a : a + ws] = self._keep
        t.at += ws
        t.fixed3(pos[:, 0])
        t.const(",")
        t.fixed3(pos[:, 1])
        t.const(",")
        t.chars[:, t.at] = tracked.astype(np.uint8) + _ZERO
        t.at += 1
        t.const("\n")
        return t.text()


def slip_rows(result: Any, first: int = 0) -> bytes:
    """The rows of ``slip.csv`` for ``result`` (frame 0 = frame ``first``), as UTF-8 bytes."""
    lines = [
        f"{first + k},{int(c)},{int(s)},{int(d)},{r:.4f}\n"
        for k, (c, s, d, r) in enumerate(
            zip(
                np.asarray(result.contact).tolist(),
                np.asarray(result.slip).tolist(),
                np.asarray(result.deviating).tolist(),
                np.asarray(result.rotation_deg).tolist(),
                strict=True,
            )
        )
    ]
    return "".join(lines).encode()

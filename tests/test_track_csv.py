"""The numpy CSV formatter of ``tactinsert track`` against Python's own formatting, row by row."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from tactinsert.tactile.track_csv import MarkerTable, slip_rows


class _Result(SimpleNamespace):
    """The fields of a TrackResult that markers.csv reads."""

    def __len__(self) -> int:
        return len(self.positions)


def _python_rows(ref, result, first: int) -> str:
    """markers.csv rows written the plain way: str(int) and f"{v:.3f}" of each value."""
    lines = []
    for k in range(len(result.positions)):
        for i in range(len(ref.positions)):
            x0, y0 = ref.positions[i]
            x, y = result.positions[k][i]
            lines.append(
                f"{first + k},{i},{int(ref.row[i])},{int(ref.col[i])},{x0:.3f},{y0:.3f},"
                f"{x:.3f},{y:.3f},{int(result.tracked[k][i])}\n"
            )
    return "".join(lines)


def _awkward_float32(rng: np.random.Generator, n: int) -> np.ndarray:
    """float32 values that stress rounding: near 3-decimal halfway points, negatives, -0.0,
    tiny magnitudes, integers, values around 10, 100, 1000 and 10000."""
    base = rng.uniform(-50, 2000, n)
    half = (np.round(base * 1000) + 0.5) / 1000  # float32 nearest to a halfway point
    special = np.array(
        [
            0.0,
            -0.0,
            -0.0004,
            0.0005,
            -0.0005,
            9.9995,
            99.9995,
            999.9995,
            1e-7,
            -1e-7,
            12345.678,
            1.0,
            640.0,
            -3.2,
        ],
        np.float64,
    )
    vals = np.concatenate([base, half, special])
    return vals[rng.permutation(len(vals))][:n].astype(np.float32)


def test_marker_rows_equal_python_formatting():
    rng = np.random.default_rng(5)
    m, f = 57, 9
    ref = SimpleNamespace(
        positions=_awkward_float32(rng, 2 * m).reshape(m, 2),
        row=rng.integers(-1, 30, m).astype(np.int32),
        col=rng.integers(-1, 40, m).astype(np.int32),
    )
    result = _Result(
        positions=np.stack([_awkward_float32(rng, 2 * m).reshape(m, 2) for _ in range(f)]),
        tracked=rng.random((f, m)) < 0.8,
    )
    table = MarkerTable(ref)
    for first in (0, 7, 998, 123456):
        assert table.rows(result, first).decode() == _python_rows(ref, result, first)


def test_slip_rows_equal_python_formatting():
    res = SimpleNamespace(
        contact=np.array([False, True, True]),
        slip=np.array([False, False, True]),
        deviating=np.array([0, 3, 12], np.int64),
        rotation_deg=np.array([0.0, -0.00004, 1.23456], np.float32),
    )
    want = "".join(
        f"{5 + k},{int(res.contact[k])},{int(res.slip[k])},{int(res.deviating[k])},"
        f"{float(res.rotation_deg[k]):.4f}\n"
        for k in range(3)
    )
    assert slip_rows(res, first=5).decode() == want


def test_non_finite_positions_are_refused():
    import pytest

    ref = SimpleNamespace(
        positions=np.array([[1.0, np.nan]], np.float32), row=np.zeros(1), col=np.zeros(1)
    )
    with pytest.raises(ValueError, match="non-finite"):
        MarkerTable(ref)

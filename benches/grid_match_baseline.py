"""An independent marker tracker written the way the public GelSight code does it, for
comparison with ours: detection as gsrobotics' ``MarkerTracker`` (the maximum over the colour
channels, high-passed by a wide Gaussian, thresholded, closed with a disk, connected
components with a size window, centroids) and matching as GelSight's ``find_marker``
(``Matching(N, M, fps, x0, y0, dx, dy)``): the markers sit on an N x M grid with spacings dx,
dy from (x0, y0); the reference frame's centres are recorded as the grid's rest positions O,
and every later frame's centres are assigned to grid nodes minimising

    K1 * sum |C - O|^2 + K2 * sum over grid neighbours |flow - flow_neighbour|^2

(K1 = 0.1, K2 = 1), with a node's motion limited to 2 dx and a neighbour's flow difference to
0.8 dx; a node left without a centre is inferred from its neighbours' flow and reported as not
occupied. ``find_marker`` minimises this by a depth-first search that stops after 1/fps
seconds, which for the 200-400 markers of a GelSlim frame ends long before the search space is
covered; here the same energy is minimised by iterated conditional modes from the
nearest-centre assignment, which converges in a few sweeps. The grid's N, M, x0, y0, dx, dy,
set by hand in ``find_marker``'s ``setting.py``, are measured here on the reference frame's
centres (axis-aligned lattice, as ``find_marker`` assumes), and rows and columns are assigned by
walking from marker to neighbour, which follows the lens's bending of the grid.

Nothing here uses tactinsert: it reads frames as numpy arrays and uses OpenCV and numpy only.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

K1, K2 = 0.1, 1.0
"""find_marker's weights of the motion and the neighbour-difference terms."""
MOVING_MAX = 2.0
"""Largest motion of a node, in spacings (find_marker's moving_max = 2 dx)."""
FLOW_DIFFERENCE = 0.8
"""Largest flow difference to a grid neighbour, in spacings (flow_difference_threshold)."""
BW_THRESHOLD = -0.05
"""gsrobotics' threshold of the high-passed channel maximum (image scaled to 0..1)."""
HIGHPASS_SIGMA_PER_SIDE = 20.0 / 240.0
"""gsrobotics' filter sigma (20 px on 320 x 240 frames) as a fraction of the short side."""


def detect(rgb: np.ndarray, spacing: float | None = None) -> np.ndarray:
    """Marker centres (K, 2) float64 (x, y) of one frame, gsrobotics style. ``spacing`` (px),
    where known, sets the closing disk (a quarter spacing, which fuses GelSlim 3.0's double
    dots into one marker) and the size window; without it they come from a first pass."""
    img = rgb.astype(np.float32) / 255.0
    mx = img.max(axis=2) if img.ndim == 3 else img
    sigma = HIGHPASS_SIGMA_PER_SIDE * min(mx.shape)
    hp = mx - cv2.GaussianBlur(mx, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    bw = (hp < BW_THRESHOLD).astype(np.uint8)
    if spacing is None:
        pts, areas = _components(bw, 2)
        if len(pts) < 4:
            return pts
        spacing = _spacing(pts)
    r = max(1, round(0.25 * spacing))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    bw = cv2.morphologyEx(bw, cv2.MORPH_CLOSE, disk)
    pts, areas = _components(bw, 2)
    if len(pts) == 0:
        return pts
    # gsrobotics keeps components of 20-500 px on its frames; here the window is set by the
    # frame's own markers: a quarter to four times the median component.
    med = np.median(areas)
    keep = (areas >= 0.25 * med) & (areas <= 4.0 * med)
    return pts[keep]


def _components(bw: np.ndarray, min_area: int) -> tuple[np.ndarray, np.ndarray]:
    n, _, stats, cent = cv2.connectedComponentsWithStats(bw, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    pts = cent[1:].astype(np.float64)
    ok = areas >= min_area
    return pts[ok], areas[ok]


def _spacing(pts: np.ndarray) -> float:
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(1)))


@dataclass
class Grid:
    """find_marker's grid: N rows, M columns, first node (x0, y0), spacings (dx, dy)."""

    n: int
    m: int
    x0: float
    y0: float
    dx: float
    dy: float


def fit_grid(pts: np.ndarray) -> tuple[Grid, np.ndarray, np.ndarray]:
    """The grid of the reference centres ``pts`` and each centre's (row, col) (-1: not on it),
    by a walk from the centre nearest the middle to neighbours one lattice step away."""
    k = len(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    s = float(np.median(d.min(1)))
    diff = pts[None] - pts[:, None]  # diff[i, j] = pts[j] - pts[i]
    near = (d > 0.5 * s) & (d < 1.5 * s)
    horiz = near & (np.abs(diff[..., 1]) < 0.5 * np.abs(diff[..., 0]))
    vert = near & (np.abs(diff[..., 0]) < 0.5 * np.abs(diff[..., 1]))
    dx = float(np.median(np.abs(diff[..., 0][horiz]))) if horiz.any() else s
    dy = float(np.median(np.abs(diff[..., 1][vert]))) if vert.any() else s
    row = np.zeros(k, np.int64)
    col = np.zeros(k, np.int64)
    on = np.zeros(k, bool)
    start = int(np.argmin(np.linalg.norm(pts - pts.mean(0), axis=1)))
    on[start] = True
    queue = deque([start])
    # Each step: the neighbour along +-x or +-y, predicted from the local step where known.
    steps = {(0, 1): np.array([dx, 0.0]), (0, -1): np.array([-dx, 0.0])}
    steps.update({(1, 0): np.array([0.0, dy]), (-1, 0): np.array([0.0, -dy])})
    # The start's own steps: its nearest centre in each axis direction (within 30 degrees).
    for key, step in list(steps.items()):
        v = diff[start]
        along = (v @ step) / np.linalg.norm(step)
        ok = (along > 0.5 * s) & (along > 1.7 * np.abs(v @ step[::-1]) / np.linalg.norm(step))
        if ok.any():
            j = int(np.flatnonzero(ok)[np.argmin(d[start][ok])])
            steps[key] = v[j]
    taken: dict[tuple[int, int], int] = {(0, 0): start}
    local: dict[int, dict[tuple[int, int], np.ndarray]] = {start: dict(steps)}
    while queue:
        i = queue.popleft()
        for key, step in local[i].items():
            want = pts[i] + step
            dist = np.linalg.norm(pts - want, axis=1)
            j = int(np.argmin(dist))
            if dist[j] > 0.35 * np.linalg.norm(step):
                continue
            rc = (int(row[i]) + key[0], int(col[i]) + key[1])
            if on[j] or rc in taken:
                continue
            row[j], col[j] = rc
            on[j] = True
            taken[rc] = j
            # The neighbour inherits the step it was reached by (the grid bends slowly).
            nxt = dict(local[i])
            nxt[key] = pts[j] - pts[i]
            nxt[(-key[0], -key[1])] = pts[i] - pts[j]
            local[j] = nxt
            queue.append(j)
    row[on] -= row[on].min()
    col[on] -= col[on].min()
    row[~on] = col[~on] = -1
    grid = Grid(
        n=int(row[on].max()) + 1,
        m=int(col[on].max()) + 1,
        x0=float(pts[on][col[on] == 0, 0].mean()),
        y0=float(pts[on][row[on] == 0, 1].mean()),
        dx=dx,
        dy=dy,
    )
    return grid, row, col


class GridMatchTracker:
    """find_marker-style tracking against a reference frame (see the module docstring)."""

    def __init__(self, reference_rgb: np.ndarray, sweeps: int = 6) -> None:
        pts = detect(reference_rgb)
        if len(pts) < 4:
            raise ValueError("fewer than 4 markers in the reference frame")
        self.grid, row, col = fit_grid(pts)
        g = self.grid
        self.spacing = 0.5 * (g.dx + g.dy)
        self.occupied_ref = np.zeros((g.n, g.m), bool)
        self.rest = np.full((g.n, g.m, 2), np.nan)
        on = row >= 0
        self.rest[row[on], col[on]] = pts[on]
        self.occupied_ref[row[on], col[on]] = True
        # The rest positions of the nodes (flag_record: the reference's matched centres).
        self.positions = self.rest[self.occupied_ref]
        self.sweeps = sweeps

    def track(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, 2) of the reference's K markers in ``rgb`` and whether each was
        matched to a detected centre (True) or inferred from its neighbours (False)."""
        c = detect(rgb, self.spacing)
        node = self.occupied_ref
        rest = self.rest
        s = self.spacing
        n, m = node.shape
        assign = np.full((n, m), -1, np.int64)
        if len(c):
            d = np.linalg.norm(rest[..., None, :] - c[None, None], axis=-1)  # (n, m, K)
            d[~node] = np.inf
        pred = rest.copy()
        flow = np.zeros_like(rest)
        for _ in range(self.sweeps):
            if len(c) == 0:
                break
            # Cost of each candidate: K1 |C - rest|^2 + K2 * n_nb |C - (rest + neighbour flow)|^2,
            # the node's own terms of the energy given its neighbours' flows.
            nb_flow, nb_count = self._neighbour_flow(flow, assign >= 0)
            pred = rest + nb_flow
            dp = np.linalg.norm(pred[..., None, :] - c[None, None], axis=-1)
            cost = K1 * d**2 + K2 * np.maximum(nb_count, 1)[..., None] * dp**2
            cost[d > MOVING_MAX * s] = np.inf
            new = _greedy_assignment(cost)
            if np.array_equal(new, assign):
                break
            assign = new
            flow = np.where((assign >= 0)[..., None], c[np.maximum(assign, 0)] - rest, 0.0)
        occ = assign >= 0
        # find_marker's gate: a flow that differs from a neighbour's by 0.8 dx or more is a
        # mismatch; such nodes are dropped and inferred.
        nb_flow, nb_count = self._neighbour_flow(flow, occ)
        bad = (
            occ & (nb_count > 0) & (np.linalg.norm(flow - nb_flow, axis=-1) >= FLOW_DIFFERENCE * s)
        )
        occ &= ~bad
        flow = np.where(occ[..., None], flow, 0.0)
        nb_flow, _ = self._neighbour_flow(flow, occ)
        pos = np.where(occ[..., None], rest + flow, rest + nb_flow)
        return pos[node], occ[node]

    @staticmethod
    def _neighbour_flow(flow: np.ndarray, occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean flow of each node's occupied 4-neighbours, and their count."""
        f = np.where(occ[..., None], flow, 0.0)
        total = np.zeros_like(f)
        count = np.zeros(occ.shape)
        for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            sf = np.zeros_like(f)
            so = np.zeros(occ.shape)
            rs = slice(max(dr, 0), occ.shape[0] + min(dr, 0))
            rd = slice(max(-dr, 0), occ.shape[0] + min(-dr, 0))
            cs = slice(max(dc, 0), occ.shape[1] + min(dc, 0))
            cd = slice(max(-dc, 0), occ.shape[1] + min(-dc, 0))
            sf[rd, cd] = f[rs, cs]
            so[rd, cd] = occ[rs, cs]
            total += sf
            count += so
        return total / np.maximum(count, 1)[..., None], count


def _greedy_assignment(cost: np.ndarray) -> np.ndarray:
    """Each node (n, m) its centre index or -1: pairs taken in order of increasing cost, each
    node and each centre at most once."""
    n, m, k = cost.shape
    flat = cost.reshape(-1)
    finite = np.flatnonzero(np.isfinite(flat))
    order = finite[np.argsort(flat[finite], kind="stable")]
    out = np.full(n * m, -1, np.int64)
    used = np.zeros(k, bool)
    for idx in order:
        node, cen = divmod(int(idx), k)
        if out[node] < 0 and not used[cen]:
            out[node] = cen
            used[cen] = True
    return out.reshape(n, m)

//! Dense flow on a regular grid and per-frame summaries of a displacement field.

use crate::knn::PointGrid;

/// Inverse-distance interpolation weights from reference markers to the cells of a regular
/// grid over the image: for each cell, `k` (marker index, weight) pairs.
#[derive(Debug, Clone)]
pub struct FlowInterp {
    pub rows: usize,
    pub cols: usize,
    pub k: usize,
    pub index: Vec<u32>,
    pub weight: Vec<f32>,
}

impl FlowInterp {
    /// Weights for a `rows x cols` grid whose cell centres tile a `width x height` image.
    pub fn new(
        pts: &[[f32; 2]],
        spacing: f32,
        width: usize,
        height: usize,
        rows: usize,
        cols: usize,
        k: usize,
    ) -> FlowInterp {
        let k = k.min(pts.len()).max(1);
        let mut index = vec![0u32; rows * cols * k];
        let mut weight = vec![0f32; rows * cols * k];
        if !pts.is_empty() {
            let grid = PointGrid::new(pts, spacing.max(1.0));
            let eps = (0.1 * spacing).powi(2).max(1e-3);
            for r in 0..rows {
                for c in 0..cols {
                    let q = cell_centre(r, c, rows, cols, width, height);
                    let near = grid.k_nearest(q, k, None);
                    let base = (r * cols + c) * k;
                    for (n, (i, d)) in near.into_iter().enumerate() {
                        index[base + n] = i as u32;
                        weight[base + n] = 1.0 / (d * d + eps);
                    }
                }
            }
        }
        FlowInterp {
            rows,
            cols,
            k,
            index,
            weight,
        }
    }

    /// Writes the flow `(rows, cols, 2)` of one frame; cells whose markers are all lost take
    /// the mean shift of the tracked ones.
    pub fn resample(
        &self,
        disp: &[[f32; 2]],
        tracked: &[bool],
        fallback: [f32; 2],
        out: &mut [f32],
    ) {
        for cell in 0..self.rows * self.cols {
            let (mut sw, mut sx, mut sy) = (0f32, 0f32, 0f32);
            for n in 0..self.k {
                let i = self.index[cell * self.k + n] as usize;
                if i < tracked.len() && tracked[i] {
                    let w = self.weight[cell * self.k + n];
                    sw += w;
                    sx += w * disp[i][0];
                    sy += w * disp[i][1];
                }
            }
            let v = if sw > 0.0 {
                [sx / sw, sy / sw]
            } else {
                fallback
            };
            out[2 * cell] = v[0];
            out[2 * cell + 1] = v[1];
        }
    }
}

/// Pixel position of the centre of cell (r, c) of a `rows x cols` grid over the image.
pub fn cell_centre(r: usize, c: usize, rows: usize, cols: usize, w: usize, h: usize) -> [f32; 2] {
    [
        (c as f32 + 0.5) * w as f32 / cols as f32 - 0.5,
        (r as f32 + 0.5) * h as f32 / rows as f32 - 0.5,
    ]
}

/// Per-frame summary of a displacement field.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    /// Mean displacement of the tracked markers (px).
    pub mean_shift: [f32; 2],
    /// Mean displacement magnitude of the tracked markers (px).
    pub mean_magnitude: f32,
    /// In-plane rotation of the best 2D rigid fit (Kabsch), degrees; positive turns +x toward
    /// +y (clockwise as the image is displayed, y down).
    pub rotation_deg: f32,
    /// Divergence of the best affine fit of displacement against position (trace of its
    /// gradient, dimensionless): positive when markers spread out.
    pub divergence: f32,
    /// Tracked markers used.
    pub count: u32,
}

/// Summary of the displacement of markers from `reference` to `current` (tracked only).
pub fn summarize(reference: &[[f32; 2]], current: &[[f32; 2]], tracked: &[bool]) -> Summary {
    let (mut n, mut sp, mut sq, mut mag) = (0f64, [0f64; 2], [0f64; 2], 0f64);
    for i in 0..reference.len() {
        if tracked[i] {
            n += 1.0;
            for a in 0..2 {
                sp[a] += reference[i][a] as f64;
                sq[a] += current[i][a] as f64;
            }
            let d = [
                (current[i][0] - reference[i][0]) as f64,
                (current[i][1] - reference[i][1]) as f64,
            ];
            mag += (d[0] * d[0] + d[1] * d[1]).sqrt();
        }
    }
    if n == 0.0 {
        return Summary::default();
    }
    let cp = [sp[0] / n, sp[1] / n];
    let cq = [sq[0] / n, sq[1] / n];
    let mut s = Summary {
        mean_shift: [(cq[0] - cp[0]) as f32, (cq[1] - cp[1]) as f32],
        mean_magnitude: (mag / n) as f32,
        count: n as u32,
        ..Summary::default()
    };
    if n < 3.0 {
        return s;
    }
    let (mut dot, mut cross) = (0f64, 0f64);
    let (mut pxx, mut pxy, mut pyy) = (0f64, 0f64, 0f64);
    let (mut dxpx, mut dxpy, mut dypx, mut dypy) = (0f64, 0f64, 0f64, 0f64);
    for i in 0..reference.len() {
        if !tracked[i] {
            continue;
        }
        let p = [
            reference[i][0] as f64 - cp[0],
            reference[i][1] as f64 - cp[1],
        ];
        let q = [current[i][0] as f64 - cq[0], current[i][1] as f64 - cq[1]];
        dot += p[0] * q[0] + p[1] * q[1];
        cross += p[0] * q[1] - p[1] * q[0];
        let d = [q[0] - p[0], q[1] - p[1]];
        pxx += p[0] * p[0];
        pxy += p[0] * p[1];
        pyy += p[1] * p[1];
        dxpx += d[0] * p[0];
        dxpy += d[0] * p[1];
        dypx += d[1] * p[0];
        dypy += d[1] * p[1];
    }
    s.rotation_deg = cross.atan2(dot).to_degrees() as f32;
    let det = pxx * pyy - pxy * pxy;
    if det.abs() > 1e-9 * (pxx * pyy).max(1e-12) {
        // A = [[dxpx, dxpy], [dypx, dypy]] * inv([[pxx, pxy], [pxy, pyy]])
        let a00 = (dxpx * pyy - dxpy * pxy) / det;
        let a11 = (-dypx * pxy + dypy * pxx) / det;
        s.divergence = (a00 + a11) as f32;
    }
    s
}

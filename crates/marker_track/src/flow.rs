//! Dense flow on a regular grid and per-frame summaries of a displacement field.

use crate::knn::PointGrid;
use crate::rigid::kabsch_sums;

/// Inverse-distance interpolation weights from reference markers to the cells of a regular
/// grid over the image: for each cell, `k` (marker index, weight) pairs.
#[derive(Debug, Clone)]
// The transposed copies serve the x86-64 AVX2 path only; elsewhere they are unread.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub struct FlowInterp {
    pub rows: usize,
    pub cols: usize,
    pub k: usize,
    pub index: Vec<u32>,
    pub weight: Vec<f32>,
    /// `index` and `weight` neighbour-major (`[n][cell]`), cells padded to a multiple of 8
    /// (padding: marker 0 with weight 0), for the vectorised [`FlowInterp::resample`].
    index_t: Vec<i32>,
    weight_t: Vec<f32>,
    padded: usize,
    /// The largest marker index in `index`.
    max_index: usize,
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
        let max_index = index.iter().map(|&i| i as usize).max().unwrap_or(0);
        let padded = (rows * cols).div_ceil(8) * 8;
        let mut index_t = vec![0i32; k * padded];
        let mut weight_t = vec![0f32; k * padded];
        for cell in 0..rows * cols {
            for n in 0..k {
                index_t[n * padded + cell] = index[cell * k + n] as i32;
                weight_t[n * padded + cell] = weight[cell * k + n];
            }
        }
        FlowInterp {
            rows,
            cols,
            k,
            index,
            weight,
            max_index,
            index_t,
            weight_t,
            padded,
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
        let m = disp.len().min(tracked.len());
        #[cfg(target_arch = "x86_64")]
        {
            if self.max_index < m && std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above); every index is below m.
                unsafe { self.resample_avx2(disp, tracked, fallback, out) };
                return;
            }
        }
        let _ = m;
        self.resample_scalar(disp, tracked, fallback, out)
    }

    /// [`FlowInterp::resample`], one cell at a time (the reference for the vectorised one).
    pub fn resample_scalar(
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

    /// [`FlowInterp::resample_scalar`] for 8 cells at a time with AVX2 gathers, bit for bit:
    /// the same products and sums in the same order (a lost marker adds an exact +0, which
    /// changes no sum: a sum of positive weights, or of products that start from +0, is never
    /// -0), no fused multiply-add.
    ///
    /// # Safety
    /// The CPU must support AVX2, and every index must be below `disp.len()` and
    /// `tracked.len()`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn resample_avx2(
        &self,
        disp: &[[f32; 2]],
        tracked: &[bool],
        fallback: [f32; 2],
        out: &mut [f32],
    ) {
        use std::arch::x86_64::*;
        let m = disp.len().min(tracked.len());
        // Per marker: weight factor (1 tracked, 0 lost) and displacement (0 where lost).
        let mut tw = vec![0f32; m];
        let mut dz = vec![0f32; 2 * m];
        for i in 0..m {
            if tracked[i] {
                tw[i] = 1.0;
                dz[2 * i] = disp[i][0];
                dz[2 * i + 1] = disp[i][1];
            }
        }
        let cells = self.rows * self.cols;
        let zero = _mm256_setzero_ps();
        let one = _mm256_set1_epi32(1);
        let fx = _mm256_set1_ps(fallback[0]);
        let fy = _mm256_set1_ps(fallback[1]);
        let mut vx = [0f32; 8];
        let mut vy = [0f32; 8];
        for b in (0..cells).step_by(8) {
            let (mut sw, mut sx, mut sy) = (zero, zero, zero);
            for n in 0..self.k {
                let o = n * self.padded + b;
                // SAFETY: o + 8 <= k * padded; the gathers read indices below m (caller).
                let iv = _mm256_loadu_si256(self.index_t.as_ptr().add(o) as *const __m256i);
                let w = _mm256_loadu_ps(self.weight_t.as_ptr().add(o));
                let t = _mm256_i32gather_ps::<4>(tw.as_ptr(), iv);
                let i2 = _mm256_slli_epi32(iv, 1);
                let dx = _mm256_i32gather_ps::<4>(dz.as_ptr(), i2);
                let dy = _mm256_i32gather_ps::<4>(dz.as_ptr(), _mm256_add_epi32(i2, one));
                let we = _mm256_mul_ps(w, t);
                sw = _mm256_add_ps(sw, we);
                sx = _mm256_add_ps(sx, _mm256_mul_ps(we, dx));
                sy = _mm256_add_ps(sy, _mm256_mul_ps(we, dy));
            }
            let pos = _mm256_cmp_ps::<_CMP_GT_OQ>(sw, zero);
            let x = _mm256_blendv_ps(fx, _mm256_div_ps(sx, sw), pos);
            let y = _mm256_blendv_ps(fy, _mm256_div_ps(sy, sw), pos);
            _mm256_storeu_ps(vx.as_mut_ptr(), x);
            _mm256_storeu_ps(vy.as_mut_ptr(), y);
            for j in 0..(cells - b).min(8) {
                out[2 * (b + j)] = vx[j];
                out[2 * (b + j) + 1] = vy[j];
            }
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
    let Some(k) = kabsch_sums(reference, current, tracked) else {
        return Summary::default();
    };
    let mut mag = 0f64;
    for i in 0..reference.len() {
        if tracked[i] {
            let d = [
                (current[i][0] - reference[i][0]) as f64,
                (current[i][1] - reference[i][1]) as f64,
            ];
            mag += (d[0] * d[0] + d[1] * d[1]).sqrt();
        }
    }
    let (n, cp, cq) = (k.n, k.cp, k.cq);
    let mut s = Summary {
        mean_shift: [(cq[0] - cp[0]) as f32, (cq[1] - cp[1]) as f32],
        mean_magnitude: (mag / n) as f32,
        count: n as u32,
        ..Summary::default()
    };
    if n < 3.0 {
        return s;
    }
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
        let d = [q[0] - p[0], q[1] - p[1]];
        pxx += p[0] * p[0];
        pxy += p[0] * p[1];
        pyy += p[1] * p[1];
        dxpx += d[0] * p[0];
        dxpy += d[0] * p[1];
        dypx += d[1] * p[0];
        dypy += d[1] * p[1];
    }
    s.rotation_deg = k.angle().to_degrees() as f32;
    let det = pxx * pyy - pxy * pxy;
    if det.abs() > 1e-9 * (pxx * pyy).max(1e-12) {
        // A = [[dxpx, dxpy], [dypx, dypy]] * inv([[pxx, pxy], [pxy, pyy]])
        let a00 = (dxpx * pyy - dxpy * pxy) / det;
        let a11 = (-dypx * pxy + dypy * pxx) / det;
        s.divergence = (a00 + a11) as f32;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorised resampling equals the scalar one (to rounding), for random markers,
    /// displacements and lost markers, grids of every size (padding), and all markers lost.
    #[test]
    fn resample_matches_scalar() {
        let mut rng = crate::synth::Rng::new(99);
        let mut next = move || rng.uniform();
        for (rows, cols, k, m) in [(24, 32, 6, 300), (5, 3, 4, 17), (1, 1, 1, 1), (7, 9, 6, 40)] {
            let pts: Vec<[f32; 2]> = (0..m).map(|_| [320.0 * next(), 240.0 * next()]).collect();
            let fi = FlowInterp::new(&pts, 32.0, 640, 480, rows, cols, k);
            for trial in 0..20 {
                let disp: Vec<[f32; 2]> = (0..m)
                    .map(|_| [10.0 * (next() - 1.0), 10.0 * (next() - 1.0)])
                    .collect();
                let tracked: Vec<bool> = (0..m).map(|_| trial > 0 && next() > 0.6).collect();
                let mut a = vec![0f32; rows * cols * 2];
                let mut b = vec![1f32; rows * cols * 2];
                fi.resample_scalar(&disp, &tracked, [0.25, -0.5], &mut a);
                fi.resample(&disp, &tracked, [0.25, -0.5], &mut b);
                // Two implementations (AVX2 gathers vs scalar loop): a weighted mean of k f32
                // products of displacements up to 10 px, so |error| <= (2k + 2) eps32 * 10 px.
                let tol = (2 * k + 2) as f32 * f32::EPSILON * 10.0;
                for (c, (x, y)) in a.iter().zip(&b).enumerate() {
                    assert!(
                        (x - y).abs() <= tol,
                        "{rows}x{cols} k {k} m {m} trial {trial} value {c}: {x} vs {y}"
                    );
                }
            }
        }
    }
}

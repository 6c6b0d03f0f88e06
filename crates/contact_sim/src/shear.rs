//! The gel surface's in-plane displacement field, with Coulomb stick/slip.
//!
//! Model (all per unit area, a Winkler layer of thickness h):
//! - Stick: inside the contact, the gel follows the object's rigid motion since the grasp,
//!   `u_stick(p) = (T p - p).xy` with `T = pose * grasp^-1` (translation and in-plane rotation;
//!   tilt only enters through the indentation).
//! - Coulomb: the tangential traction of a stuck cell is `G/h |u|`, the pressure `E/h d`; the
//!   cell slips where `|u| > mu (E/G) d` and then holds the friction limit, so
//!   `u = u_stick * min(1, mu (E/G) d / |u_stick|)`. A frame slips when more than
//!   `slip_area_fraction` of the contact area slips.
//! - Outside the contact, the displacement of the nearest contact point decays as
//!   `exp(-dist / shear_decay)` (a calibrated kernel in the spirit of FOTS).
//! - Normal pressing pushes gel outward: a radial dilation `u = -k sigma grad(G_sigma * d)`,
//!   which integrates to zero over the pad (no net shear).
//!
//! The decay and dilation are computed on a coarse shear grid (`shear_step` pixels); markers in
//! the contact get the stick/slip displacement evaluated exactly at their own position.

use crate::config::SensorConfig;
use crate::geometry::{CellBox, PadGrid, Pose};

/// The in-plane affine map of the rigid motion since the grasp: `u(p) = a p + b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    pub a: [[f64; 2]; 2],
    pub b: [f64; 2],
}

impl Motion {
    pub fn new(pose: &Pose, grasp: &Pose) -> Motion {
        let t = pose * grasp.inverse();
        let r = t.rotation.to_rotation_matrix();
        Motion {
            a: [[r[(0, 0)] - 1.0, r[(0, 1)]], [r[(1, 0)], r[(1, 1)] - 1.0]],
            b: [t.translation.vector.x, t.translation.vector.y],
        }
    }

    #[inline]
    pub fn at(&self, x: f64, y: f64) -> [f64; 2] {
        [
            self.a[0][0] * x + self.a[0][1] * y + self.b[0],
            self.a[1][0] * x + self.a[1][1] * y + self.b[1],
        ]
    }
}

/// Caps a stuck displacement at the friction limit; returns it and whether the point slips.
#[inline]
pub fn coulomb(u: [f64; 2], limit: f64) -> ([f64; 2], bool) {
    let n = (u[0] * u[0] + u[1] * u[1]).sqrt();
    if n <= limit {
        (u, false)
    } else {
        let s = limit.max(0.0) / n;
        ([u[0] * s, u[1] * s], true)
    }
}

/// Work buffers of the shear model, reused between frames.
#[derive(Clone, Debug)]
pub struct ShearGrids {
    /// Mean depth of each shear cell (m).
    pub mean_depth: Vec<f64>,
    /// Decayed stick/slip displacement (m), 2 per cell.
    pub field: Vec<[f64; 2]>,
    /// Dilation displacement (m), 2 per cell.
    pub dilation: Vec<[f64; 2]>,
    nearest: Vec<(f64, f64, f64)>,
    tmp: Vec<f64>,
    blurred: Vec<f64>,
    kernel: Vec<f64>,
    /// Per shear cell of a row: the sum and maximum of its fine cells' depths.
    sums: Vec<f64>,
    maxs: Vec<f64>,
}

impl ShearGrids {
    pub fn new(sgrid: &PadGrid, cfg: &SensorConfig) -> Self {
        let n = sgrid.nx * sgrid.ny;
        let sigma = cfg.dilation_sigma / sgrid.cell;
        let r = (3.0 * sigma).ceil().max(1.0) as i64;
        let mut kernel: Vec<f64> = (-r..=r)
            .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let s: f64 = kernel.iter().sum();
        kernel.iter_mut().for_each(|v| *v /= s);
        ShearGrids {
            mean_depth: vec![0.0; n],
            field: vec![[0.0; 2]; n],
            dilation: vec![[0.0; 2]; n],
            nearest: vec![(0.0, 0.0, f64::INFINITY); n],
            tmp: vec![0.0; n],
            blurred: vec![0.0; n],
            kernel,
            sums: Vec::with_capacity(sgrid.nx),
            maxs: Vec::with_capacity(sgrid.nx),
        }
    }

    pub fn clear(&mut self) {
        self.mean_depth.iter_mut().for_each(|v| *v = 0.0);
        self.field.iter_mut().for_each(|v| *v = [0.0; 2]);
        self.dilation.iter_mut().for_each(|v| *v = [0.0; 2]);
    }

    /// Fills the shear grids from the fine depth map. `ratio` = shear_step / grid_step.
    #[inline(always)]
    pub fn compute(
        &mut self,
        depth: &[f32],
        grid: &PadGrid,
        sgrid: &PadGrid,
        bbox: CellBox,
        motion: &Motion,
        cfg: &SensorConfig,
    ) {
        self.clear();
        let ratio = grid.nx / sgrid.nx;
        let (snx, sny) = (sgrid.nx, sgrid.ny);
        let limit_k = cfg.friction * cfg.stiffness_ratio;
        let inv = 1.0 / (ratio * ratio) as f64;
        for c in self.nearest.iter_mut() {
            *c = (0.0, 0.0, f64::INFINITY);
        }
        let (ci0, ci1, cj0, cj1) = (
            bbox.i0 / ratio,
            bbox.i1 / ratio,
            bbox.j0 / ratio,
            bbox.j1 / ratio,
        );
        let mut any = false;
        // Each shear cell's sum and maximum of its fine cells, row by row and left to right as
        // in a per-cell loop, but for a whole row of shear cells at once (independent chains).
        let wc = ci1 + 1 - ci0;
        let (mut sums, mut maxs) = (
            std::mem::take(&mut self.sums),
            std::mem::take(&mut self.maxs),
        );
        for cj in cj0..=cj1 {
            sums.clear();
            sums.resize(wc, 0.0);
            maxs.clear();
            maxs.resize(wc, 0.0);
            for j in cj * ratio..(cj + 1) * ratio {
                let row = &depth[j * grid.nx + ci0 * ratio..j * grid.nx + (ci1 + 1) * ratio];
                for t in 0..ratio {
                    for ((s, m), cell) in sums
                        .iter_mut()
                        .zip(maxs.iter_mut())
                        .zip(row.chunks_exact(ratio))
                    {
                        let d = cell[t] as f64;
                        *s += d;
                        *m = m.max(d);
                    }
                }
            }
            for ci in ci0..=ci1 {
                let (sum, mx) = (sums[ci - ci0], maxs[ci - ci0]);
                let k = cj * snx + ci;
                self.mean_depth[k] = sum * inv;
                if mx > 0.0 {
                    let (x, y) = sgrid.cell_centre(ci, cj);
                    let (u, _) = coulomb(motion.at(x, y), limit_k * mx);
                    self.field[k] = u;
                    self.nearest[k] = (x, y, 0.0);
                    any = true;
                }
            }
        }
        (self.sums, self.maxs) = (sums, maxs);
        if !any {
            return;
        }
        // Nearest contact cell by two-pass dead reckoning (8-neighbour propagation).
        let h = sgrid.cell;
        let pass = |near: &mut Vec<(f64, f64, f64)>,
                    field: &mut Vec<[f64; 2]>,
                    i: usize,
                    j: usize,
                    di: i64,
                    dj: i64| {
            let (ni, nj) = (i as i64 + di, j as i64 + dj);
            if ni < 0 || nj < 0 || ni >= snx as i64 || nj >= sny as i64 {
                return;
            }
            let src = nj as usize * snx + ni as usize;
            let (qx, qy, qd) = near[src];
            if !qd.is_finite() {
                return;
            }
            let (x, y) = (sgrid.x0 + i as f64 * h, sgrid.y0 + j as f64 * h);
            let d = ((x - qx).powi(2) + (y - qy).powi(2)).sqrt();
            let k = j * snx + i;
            if d < near[k].2 {
                near[k] = (qx, qy, d);
                field[k] = field[src];
            }
        };
        // `field` of non-contact cells temporarily holds the nearest contact cell's value.
        let mut near = std::mem::take(&mut self.nearest);
        let mut field = std::mem::take(&mut self.field);
        // A contact cell (distance 0) cannot get nearer: skipped (the same result).
        for j in 0..sny {
            for i in 0..snx {
                if near[j * snx + i].2 == 0.0 {
                    continue;
                }
                for (di, dj) in [(-1, 0), (-1, -1), (0, -1), (1, -1)] {
                    pass(&mut near, &mut field, i, j, di, dj);
                }
            }
        }
        for j in (0..sny).rev() {
            for i in (0..snx).rev() {
                if near[j * snx + i].2 == 0.0 {
                    continue;
                }
                for (di, dj) in [(1, 0), (1, 1), (0, 1), (-1, 1)] {
                    pass(&mut near, &mut field, i, j, di, dj);
                }
            }
        }
        for (f, n) in field.iter_mut().zip(&near) {
            if n.2 > 0.0 {
                let w = (-n.2 / cfg.shear_decay).exp();
                *f = [f[0] * w, f[1] * w];
            }
        }
        self.nearest = near;
        self.field = field;
        // Dilation: separable Gaussian blur of the mean depth, then its gradient.
        // The taps that fall inside the grid, in ascending order (the same sums as a loop
        // that skips the outside taps); the column pass as row axpys, so that it vectorises.
        let kr = self.kernel.len() / 2;
        let taps = |c: usize, n: usize| (kr.saturating_sub(c), (n + kr - c).min(self.kernel.len()));
        // Rows as axpys too: tap t adds to the outputs i that it reaches inside the grid, in
        // ascending t for every i (the same sums as a per-output loop over its taps).
        for j in 0..sny {
            let src = &self.mean_depth[j * snx..(j + 1) * snx];
            let out = &mut self.tmp[j * snx..(j + 1) * snx];
            out.iter_mut().for_each(|v| *v = 0.0);
            for (t, &w) in self.kernel.iter().enumerate() {
                // Output i reads src[i + t - kr]: i in [kr - t, snx + kr - t).
                let (i0, i1) = (kr.saturating_sub(t), (snx + kr).saturating_sub(t).min(snx));
                if i0 >= i1 {
                    continue;
                }
                let s0 = i0 + t - kr;
                for (o, &v) in out[i0..i1].iter_mut().zip(&src[s0..s0 + (i1 - i0)]) {
                    *o += w * v;
                }
            }
        }
        for j in 0..sny {
            let (t0, t1) = taps(j, sny);
            let out = &mut self.blurred[j * snx..(j + 1) * snx];
            out.iter_mut().for_each(|v| *v = 0.0);
            for t in t0..t1 {
                let w = self.kernel[t];
                let jj = j + t - kr;
                for (o, &v) in out.iter_mut().zip(&self.tmp[jj * snx..(jj + 1) * snx]) {
                    *o += w * v;
                }
            }
        }
        let g = cfg.dilation_gain * cfg.dilation_sigma;
        for j in 0..sny {
            let b = |ii: usize, jj: usize| self.blurred[jj * snx + ii];
            let (jl, jr) = (j.saturating_sub(1), (j + 1).min(sny - 1));
            let gy_div = (jr - jl) as f64 * h;
            let (up, row, down) = (
                &self.blurred[jl * snx..(jl + 1) * snx],
                &self.blurred[j * snx..(j + 1) * snx],
                &self.blurred[jr * snx..(jr + 1) * snx],
            );
            let out = &mut self.dilation[j * snx..(j + 1) * snx];
            // Central differences inside (divisor 2 h, as `(ir - il) as f64 * h`), one-sided at
            // the two ends; a loop over the inside that vectorises.
            let gx_in = 2.0 * h;
            for (i, o) in out.iter_mut().enumerate().take(snx - 1).skip(1) {
                let gx = (row[i + 1] - row[i - 1]) / gx_in;
                let gy = (down[i] - up[i]) / gy_div;
                *o = [-g * gx, -g * gy];
            }
            for i in [0, snx - 1] {
                let (il, ir) = (i.saturating_sub(1), (i + 1).min(snx - 1));
                let gx = (b(ir, j) - b(il, j)) / ((ir - il) as f64 * h);
                let gy = (b(i, jr) - b(i, jl)) / gy_div;
                self.dilation[j * snx + i] = [-g * gx, -g * gy];
            }
        }
    }
}

/// Bilinear interpolation weights on a grid: (i0, fx, j0, fy).
#[inline(always)]
pub fn bilinear_weights(grid: &PadGrid, x: f64, y: f64) -> (usize, f64, usize, f64) {
    let u = ((x - grid.x0) / grid.cell).clamp(0.0, (grid.nx - 1) as f64);
    let v = ((y - grid.y0) / grid.cell).clamp(0.0, (grid.ny - 1) as f64);
    // u, v >= 0 here, so truncation is the floor.
    let i0 = (u as usize).min(grid.nx.saturating_sub(2));
    let j0 = (v as usize).min(grid.ny.saturating_sub(2));
    (i0, u - i0 as f64, j0, v - j0 as f64)
}

#[inline(always)]
pub fn bilinear_f32(values: &[f32], grid: &PadGrid, x: f64, y: f64) -> f64 {
    let (i, fx, j, fy) = bilinear_weights(grid, x, y);
    let n = grid.nx;
    let v = |ii: usize, jj: usize| values[jj * n + ii] as f64;
    (v(i, j) * (1.0 - fx) + v(i + 1, j) * fx) * (1.0 - fy)
        + (v(i, j + 1) * (1.0 - fx) + v(i + 1, j + 1) * fx) * fy
}

#[inline(always)]
pub fn bilinear_vec(values: &[[f64; 2]], grid: &PadGrid, x: f64, y: f64) -> [f64; 2] {
    let (i, fx, j, fy) = bilinear_weights(grid, x, y);
    let n = grid.nx;
    let mut out = [0.0; 2];
    for (c, o) in out.iter_mut().enumerate() {
        let v = |ii: usize, jj: usize| values[jj * n + ii][c];
        *o = (v(i, j) * (1.0 - fx) + v(i + 1, j) * fx) * (1.0 - fy)
            + (v(i, j + 1) * (1.0 - fx) + v(i + 1, j + 1) * fx) * fy;
    }
    out
}

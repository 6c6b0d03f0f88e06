//! What a reference frame says about its sensor's marker grid: dot size, double or single dots,
//! spacing, orientation, and the lens's distortion of the grid. The distortion is a fit of the
//! markers' grid indices (row, column) to their positions: a projective map of the grid (the
//! sensor's perspective) followed by a radial term about the image centre,
//! `p = c + q (1 + k1 |q|^2 / R^2)` with `R` the half diagonal, so `k1 < 0` is barrel
//! distortion and `k1 * R` is the displacement it gives at the image's corner.

use crate::detect::DotModel;

/// The estimate of one reference frame's marker grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridEstimate {
    /// Frame width and height, pixels.
    pub image_size: (usize, usize),
    /// Markers of the reference, whole and cut by the border.
    pub n_markers: usize,
    /// Reference markers the frame's border cuts (their centres fitted to the visible arc).
    pub n_cut: usize,
    /// Grid rows and columns spanned by the markers placed on the grid.
    pub rows: usize,
    pub cols: usize,
    /// Fraction of the markers placed on the grid.
    pub placed_fraction: f32,
    /// Median nearest-neighbour distance, pixels.
    pub spacing: f32,
    /// Median step along a grid row (to the next column) and along a column, pixels.
    pub column_step: f32,
    pub row_step: f32,
    /// Direction of the grid's rows (the column step) from the image's x axis, degrees
    /// (positive turns +x toward +y).
    pub angle_deg: f32,
    /// Angle between the row and column directions, degrees (90 for a square grid).
    pub axes_angle_deg: f32,
    /// Two dots per marker (GelSlim 3.0), and their centre distance (0 for single dots).
    pub double_dots: bool,
    pub dot_gap: f32,
    /// Dot radius at the ink threshold, pixels.
    pub dot_radius: f32,
    /// Marker half extent (x, y) from the reference blobs, pixels.
    pub marker_half_size: (f32, f32),
    /// Radial distortion coefficient `k1` (negative: barrel) at the half diagonal.
    pub radial_k1: f32,
    /// `k1 * R`: the radial displacement at the image's corner, pixels.
    pub distortion_px: f32,
    /// RMS residual of the grid fit with the projective map only, and with the radial term too.
    pub fit_rms_projective: f32,
    pub fit_rms: f32,
}

/// Solves the square system `a x = b` by Gaussian elimination with partial pivoting (`a` is
/// overwritten); `None` when it is singular.
pub fn solve(a: &mut [Vec<f64>], b: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mut b = b.to_vec();
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        let scale = a.iter().map(|r| r[col].abs()).fold(0.0, f64::max);
        if a[piv][col].abs() <= 1e-12 * scale.max(1e-300) {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let (top, rest) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (k, row) in rest.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, &p) in row[col..n].iter_mut().zip(&pivot_row[col..n]) {
                *x -= f * p;
            }
            b[col + 1 + k] -= f * b[col];
        }
    }
    let mut x = vec![0f64; n];
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|j| a[i][j] * x[j]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The grid model: `h` maps (col, row, 1) projectively to undistorted coordinates about the
/// image centre (h[8] = 1), `k` the radial term, `r2` the squared half diagonal.
fn model(h: &[f64], k: f64, r2: f64, col: f64, row: f64) -> [f64; 2] {
    let w = h[6] * col + h[7] * row + 1.0;
    let qx = (h[0] * col + h[1] * row + h[2]) / w;
    let qy = (h[3] * col + h[4] * row + h[5]) / w;
    let s = 1.0 + k * (qx * qx + qy * qy) / r2;
    [qx * s, qy * s]
}

/// Gauss-Newton fit of the grid model to `(col, row, x, y)` (x, y about the image centre);
/// the radial term is fitted when `radial`. Returns the parameters and the RMS residual.
fn fit_grid(data: &[[f64; 4]], r2: f64, radial: bool) -> Option<(Vec<f64>, f64)> {
    // Affine start: least squares of x and y on (col, row, 1).
    let mut a = vec![vec![0f64; 3]; 3];
    let (mut bx, mut by) = ([0f64; 3], [0f64; 3]);
    for d in data {
        let row = [d[0], d[1], 1.0];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            bx[i] += row[i] * d[2];
            by[i] += row[i] * d[3];
        }
    }
    let sx = solve(&mut a.clone(), &bx)?;
    let sy = solve(&mut a, &by)?;
    // Parameters: h[0..8], k.
    let mut p = vec![sx[0], sx[1], sx[2], sy[0], sy[1], sy[2], 0.0, 0.0, 0.0];
    let np = if radial { 9 } else { 8 };
    let resid = |p: &[f64]| -> f64 {
        data.iter()
            .map(|d| {
                let m = model(&p[..8], p[8], r2, d[0], d[1]);
                (m[0] - d[2]).powi(2) + (m[1] - d[3]).powi(2)
            })
            .sum::<f64>()
    };
    let mut cost = resid(&p);
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let mut jtj = vec![vec![0f64; np]; np];
        let mut jtr = vec![0f64; np];
        for d in data {
            let m0 = model(&p[..8], p[8], r2, d[0], d[1]);
            let r = [m0[0] - d[2], m0[1] - d[3]];
            let mut jac = vec![[0f64; 2]; np];
            for (k, jk) in jac.iter_mut().enumerate() {
                let step = 1e-6 * p[k].abs().max(if k >= 6 { 1e-4 } else { 1.0 });
                let mut q = p.clone();
                q[k] += step;
                let m1 = model(&q[..8], q[8], r2, d[0], d[1]);
                *jk = [(m1[0] - m0[0]) / step, (m1[1] - m0[1]) / step];
            }
            for i in 0..np {
                for j in 0..np {
                    jtj[i][j] += jac[i][0] * jac[j][0] + jac[i][1] * jac[j][1];
                }
                jtr[i] += jac[i][0] * r[0] + jac[i][1] * r[1];
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for (i, row) in a.iter_mut().enumerate() {
                row[i] += lambda * jtj[i][i].max(1e-12);
            }
            let neg: Vec<f64> = jtr.iter().map(|v| -v).collect();
            let Some(delta) = solve(&mut a, &neg) else {
                lambda *= 10.0;
                continue;
            };
            let mut q = p.clone();
            for (k, dv) in delta.iter().enumerate() {
                q[k] += dv;
            }
            let c = resid(&q);
            if c.is_finite() && c < cost {
                let rel = (cost - c) / cost.max(1e-300);
                p = q;
                cost = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = rel > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some((p, (cost / data.len() as f64).sqrt()))
}

/// The angle of a 2D vector from +x, degrees.
fn angle_deg(v: [f32; 2]) -> f32 {
    v[1].atan2(v[0]).to_degrees()
}

/// Median of `v` (reorders it); 0 when empty.
fn median(v: &mut [f32]) -> f32 {
    crate::knn::median(v)
}

/// Estimates the grid of reference markers at `pts` with grid indices `rows`, `cols` (-1 where
/// not placed) and cut flags `cut`, in a `w x h` frame.
#[allow(clippy::too_many_arguments)]
pub fn estimate(
    pts: &[[f32; 2]],
    rows: &[i32],
    cols: &[i32],
    cut: &[bool],
    spacing: f32,
    half_size: (f32, f32),
    dots: &DotModel,
    (w, h): (usize, usize),
) -> GridEstimate {
    let n = pts.len();
    let placed: Vec<usize> = (0..n).filter(|&i| rows[i] >= 0 && cols[i] >= 0).collect();
    let span = |v: &[i32]| (v.iter().copied().max().unwrap_or(-1) + 1).max(0) as usize;
    let mut cell = std::collections::HashMap::new();
    for &i in &placed {
        cell.insert((rows[i], cols[i]), i);
    }
    // Steps to the next column and the next row.
    let (mut cstep, mut rstep) = (Vec::new(), Vec::new());
    for &i in &placed {
        if let Some(&j) = cell.get(&(rows[i], cols[i] + 1)) {
            cstep.push([pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]]);
        }
        if let Some(&j) = cell.get(&(rows[i] + 1, cols[i])) {
            rstep.push([pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]]);
        }
    }
    let med_vec = |v: &[[f32; 2]]| {
        let mut x: Vec<f32> = v.iter().map(|s| s[0]).collect();
        let mut y: Vec<f32> = v.iter().map(|s| s[1]).collect();
        [median(&mut x), median(&mut y)]
    };
    let cs = med_vec(&cstep);
    let rs = med_vec(&rstep);
    let len = |v: [f32; 2]| (v[0] * v[0] + v[1] * v[1]).sqrt();
    let axes = if len(cs) > 0.0 && len(rs) > 0.0 {
        ((cs[0] * rs[0] + cs[1] * rs[1]) / (len(cs) * len(rs)))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    } else {
        0.0
    };
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let r2 = cx * cx + cy * cy;
    let data: Vec<[f64; 4]> = placed
        .iter()
        .map(|&i| {
            [
                cols[i] as f64,
                rows[i] as f64,
                pts[i][0] as f64 - cx,
                pts[i][1] as f64 - cy,
            ]
        })
        .collect();
    let (mut k1, mut rms_p, mut rms) = (0f64, f64::NAN, f64::NAN);
    if data.len() >= 12 {
        if let Some((_, r)) = fit_grid(&data, r2, false) {
            rms_p = r;
        }
        if let Some((p, r)) = fit_grid(&data, r2, true) {
            k1 = p[8];
            rms = r;
        }
    }
    GridEstimate {
        image_size: (w, h),
        n_markers: n,
        n_cut: cut.iter().filter(|&&c| c).count(),
        rows: span(rows),
        cols: span(cols),
        placed_fraction: if n > 0 {
            placed.len() as f32 / n as f32
        } else {
            0.0
        },
        spacing,
        column_step: len(cs),
        row_step: len(rs),
        angle_deg: angle_deg(cs),
        axes_angle_deg: axes,
        double_dots: dots.pairs,
        dot_gap: if dots.pairs {
            2.0 * len(dots.offset)
        } else {
            0.0
        },
        dot_radius: dots.radius,
        marker_half_size: half_size,
        radial_k1: k1 as f32,
        distortion_px: (k1 * r2.sqrt()) as f32,
        fit_rms_projective: rms_p as f32,
        fit_rms: rms as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid rotated, seen in perspective and barrel-distorted: the fit recovers `k1`.
    #[test]
    fn recovers_radial_distortion() {
        let (w, h) = (640usize, 480usize);
        let (cx, cy) = (319.5f64, 239.5f64);
        let r2 = cx * cx + cy * cy;
        let k1 = -0.04f64;
        let (s, th) = (30f64, 0.05f64);
        let (mut pts, mut rows, mut cols) = (vec![], vec![], vec![]);
        for r in 0..15 {
            for c in 0..20 {
                let (u, v) = ((c as f64 - 9.5) * s, (r as f64 - 7.0) * s);
                let q = [u * th.cos() - v * th.sin(), u * th.sin() + v * th.cos()];
                let f = 1.0 + k1 * (q[0] * q[0] + q[1] * q[1]) / r2;
                pts.push([(cx + q[0] * f) as f32, (cy + q[1] * f) as f32]);
                rows.push(r);
                cols.push(c);
            }
        }
        let dots = DotModel {
            radius: 3.0,
            offset: [0.0, 0.0],
            pairs: false,
        };
        let cut = vec![false; pts.len()];
        let e = estimate(&pts, &rows, &cols, &cut, 30.0, (3.0, 3.0), &dots, (w, h));
        assert!((e.radial_k1 as f64 - k1).abs() < 1e-3, "{e:?}");
        assert!(e.fit_rms < 1e-3 && e.fit_rms_projective > 0.5, "{e:?}");
        assert!((e.angle_deg - th.to_degrees() as f32).abs() < 0.5, "{e:?}");
        assert_eq!((e.rows, e.cols), (15, 20));
    }
}

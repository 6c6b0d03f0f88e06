//! Markers cut by the frame's border: the centre of a marker of known shape (one dot, or two
//! side by side, each a disk of known radius at the ink threshold) fitted to the boundary of
//! its visible ink. The centroid of the visible part is biased toward the inside of the frame;
//! the boundary of the part that is visible lies on the dots' circles wherever it is.

use crate::frame::Frame;

/// The shape of one marker, measured on the whole markers of a reference frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DotModel {
    /// Radius of one dot where its intensity crosses the ink threshold, pixels.
    pub radius: f32,
    /// Offset of the right dot from the marker's centre (the left dot at minus it); zero for
    /// single dots.
    pub offset: [f32; 2],
    /// Two dots per marker.
    pub pairs: bool,
}

impl DotModel {
    /// Centres of the marker's dots for a marker centred at `c`.
    #[inline]
    pub fn dots(&self, c: [f32; 2]) -> ([f32; 2], Option<[f32; 2]>) {
        if self.pairs {
            let o = self.offset;
            ([c[0] - o[0], c[1] - o[1]], Some([c[0] + o[0], c[1] + o[1]]))
        } else {
            (c, None)
        }
    }

    /// Half extent (x, y) of the marker's ink, pixels.
    pub fn extent(&self) -> (f32, f32) {
        (
            self.offset[0].abs() + self.radius,
            self.offset[1].abs() + self.radius,
        )
    }
}

/// Sub-pixel points where the intensity crosses the ink threshold `thr(x, y)` (0..=765 scale)
/// between horizontally or vertically adjacent pixels of the window `[x0, x1] x [y0, y1]`
/// (inclusive, inside the frame), by linear interpolation; appended to `out`. The frame's
/// border is no boundary: a dot cut by it gives points on its visible arc only.
pub fn boundary_points(
    f: &Frame,
    (x0, x1, y0, y1): (usize, usize, usize, usize),
    thr: impl Fn(usize, usize) -> f32,
    out: &mut Vec<[f32; 2]>,
) {
    let nx = x1 + 1 - x0;
    let mut prev: Vec<f32> = Vec::with_capacity(nx);
    let mut cur: Vec<f32> = Vec::with_capacity(nx);
    for y in y0..=y1 {
        cur.clear();
        cur.extend((x0..=x1).map(|x| f.intensity(x, y) as f32 - thr(x, y)));
        for k in 0..nx.saturating_sub(1) {
            let (a, b) = (cur[k], cur[k + 1]);
            if (a < 0.0) != (b < 0.0) {
                out.push([(x0 + k) as f32 + a / (a - b), y as f32]);
            }
        }
        if y > y0 {
            for k in 0..nx {
                let (a, b) = (prev[k], cur[k]);
                if (a < 0.0) != (b < 0.0) {
                    out.push([(x0 + k) as f32, (y - 1) as f32 + a / (a - b)]);
                }
            }
        }
        std::mem::swap(&mut prev, &mut cur);
    }
}

/// A marker centre fitted to boundary points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeFit {
    /// The marker's centre (x, y), pixels.
    pub centre: [f32; 2],
    /// Boundary points within the inlier band of the fitted circles.
    pub inliers: usize,
    /// Inliers on the left (or only) dot and on the right dot.
    pub per_dot: [usize; 2],
    /// Root mean square distance of the inliers from their circle, pixels.
    pub rms: f32,
}

/// Half width of the band around a dot's circle in which a boundary point counts, pixels.
fn inlier_band(radius: f32) -> f32 {
    (0.4 * radius).max(1.0)
}

/// Least-squares centre of a marker of shape `m` whose dots' circles pass through `pts`
/// (Gauss-Newton from `start`, each point on its nearer dot; points off the band of
/// [`inlier_band`] are left out). `None` when fewer than 3 points remain or it diverges.
pub fn fit_centre(pts: &[[f32; 2]], m: &DotModel, start: [f32; 2]) -> Option<EdgeFit> {
    let mut c = [start[0] as f64, start[1] as f64];
    let r = m.radius as f64;
    let band = inlier_band(m.radius) as f64;
    // A wide band at first (the start may be a radius off), the inlier band after.
    let mut keep = r + band;
    let mut fit = None;
    for it in 0..10 {
        let (mut jtj, mut jtr) = ([0f64; 3], [0f64; 2]);
        let (mut n, mut ss, mut per) = (0usize, 0f64, [0usize; 2]);
        let (d0, d1) = m.dots([c[0] as f32, c[1] as f32]);
        for p in pts {
            let (px, py) = (p[0] as f64, p[1] as f64);
            let mut best = (f64::MAX, 0usize, 0f64, 0f64);
            for (k, d) in std::iter::once(d0).chain(d1).enumerate() {
                let (dx, dy) = (px - d[0] as f64, py - d[1] as f64);
                let e = (dx * dx + dy * dy).sqrt();
                if (e - r).abs() < best.0 {
                    best = ((e - r).abs(), k, dx, dy);
                }
            }
            let (err, k, dx, dy) = best;
            if err > keep {
                continue;
            }
            let e = (dx * dx + dy * dy).sqrt().max(1e-9);
            let res = e - r;
            // d res / d c = -(dx, dy) / e
            let (jx, jy) = (-dx / e, -dy / e);
            jtj[0] += jx * jx;
            jtj[1] += jx * jy;
            jtj[2] += jy * jy;
            jtr[0] += jx * res;
            jtr[1] += jy * res;
            n += 1;
            ss += res * res;
            per[k] += 1;
        }
        if n < 3 {
            return None;
        }
        let det = jtj[0] * jtj[2] - jtj[1] * jtj[1];
        if det.abs() < 1e-9 * (jtj[0] + jtj[2]).powi(2).max(1e-12) {
            return None;
        }
        let sx = -(jtj[2] * jtr[0] - jtj[1] * jtr[1]) / det;
        let sy = -(jtj[0] * jtr[1] - jtj[1] * jtr[0]) / det;
        c = [c[0] + sx, c[1] + sy];
        fit = Some(EdgeFit {
            centre: [c[0] as f32, c[1] as f32],
            inliers: n,
            per_dot: per,
            rms: (ss / n as f64).sqrt() as f32,
        });
        if !(c[0].is_finite() && c[1].is_finite()) {
            return None;
        }
        // Converged to a thousandth of a pixel, on the inlier band.
        if it >= 3 && sx * sx + sy * sy < 1e-6 {
            break;
        }
        if it >= 2 {
            keep = band;
        }
    }
    fit
}

/// Centre and radius of the circle through `pts` (algebraic least squares); `None` for fewer
/// than 5 points or a degenerate set.
pub fn fit_circle(pts: &[[f32; 2]]) -> Option<([f32; 2], f32)> {
    if pts.len() < 5 {
        return None;
    }
    // Centred coordinates for conditioning.
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p[0] as f64).sum::<f64>() / n;
    let my = pts.iter().map(|p| p[1] as f64).sum::<f64>() / n;
    // x^2 + y^2 + D x + E y + F = 0, least squares in (D, E, F).
    let mut a = [[0f64; 3]; 3];
    let mut b = [0f64; 3];
    for p in pts {
        let (x, y) = (p[0] as f64 - mx, p[1] as f64 - my);
        let row = [x, y, 1.0];
        let z = -(x * x + y * y);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * z;
        }
    }
    let s = crate::grid_estimate::solve(&mut a.iter().map(|r| r.to_vec()).collect::<Vec<_>>(), &b)?;
    let (cx, cy) = (-0.5 * s[0], -0.5 * s[1]);
    let r2 = cx * cx + cy * cy - s[2];
    if r2.is_finite() && r2 > 0.0 {
        Some(([(cx + mx) as f32, (cy + my) as f32], r2.sqrt() as f32))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(c: [f32; 2], r: f32, from: f32, to: f32, n: usize) -> Vec<[f32; 2]> {
        (0..n)
            .map(|k| {
                let a = from + (to - from) * k as f32 / (n - 1) as f32;
                [c[0] + r * a.cos(), c[1] + r * a.sin()]
            })
            .collect()
    }

    /// A half circle's centre is recovered from a start a radius off; two dots from one of them.
    #[test]
    fn fits_partial_circles() {
        let m = DotModel {
            radius: 3.0,
            offset: [0.0, 0.0],
            pairs: false,
        };
        let half = circle([1.3, 7.7], 3.0, -1.5, 1.5, 24);
        let f = fit_centre(&half, &m, [2.8, 7.0]).unwrap();
        assert!((f.centre[0] - 1.3).abs() < 1e-3 && (f.centre[1] - 7.7).abs() < 1e-3);
        let (c, r) = fit_circle(&circle([5.0, -2.0], 4.0, 0.0, 6.0, 30)).unwrap();
        assert!((c[0] - 5.0).abs() < 1e-3 && (c[1] + 2.0).abs() < 1e-3 && (r - 4.0).abs() < 1e-3);
        let pair = DotModel {
            radius: 2.0,
            offset: [3.0, 0.0],
            pairs: true,
        };
        // Only the right dot is visible (the left one beyond x < 0).
        let right = circle([4.0, 5.0], 2.0, -1.4, 1.4, 20);
        let f = fit_centre(&right, &pair, [1.6, 5.3]).unwrap();
        assert!((f.centre[0] - 1.0).abs() < 1e-3, "{:?}", f);
        assert_eq!(f.per_dot, [0, 20]);
    }
}

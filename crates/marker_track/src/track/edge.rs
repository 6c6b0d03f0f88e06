//! Markers the frame's border cuts: the dot shape measured on the reference's whole markers,
//! and a cut marker's centre fitted to the boundary of its visible ink
//! ([`crate::detect::edge`]). A marker counts as in view while at least half of one of its
//! dots is (its centre, for single dots, inside the frame); the fit is only tried where the
//! marker's window reaches the border, so markers inside the frame never pay for it.

use super::{Plane, Tracker};
use crate::detect::edge::{boundary_points, fit_centre, fit_circle, DotModel};
use crate::frame::Frame;
use crate::knn::median;

/// Pixels of boundary band around a marker's ink that its fit reads.
const FIT_MARGIN: f32 = 2.0;
/// Most whole reference markers the dot shape is measured on (spread over the frame).
const SHAPE_SAMPLE: usize = 64;

/// The ink threshold of `thr` at pixel (x, y), 0..=765 scale.
#[inline]
fn plane_at(thr: &Plane, x: usize, y: usize) -> f32 {
    (thr.base as f32 + thr.gx as f32 * (x as f32 - thr.x) + thr.gy as f32 * (y as f32 - thr.y))
        / 256.0
}

impl Tracker {
    /// The inclusive window of half extent (hx, hy) around `c`, clipped to the frame; `None`
    /// when it lies outside.
    fn clip_window(&self, c: [f32; 2], hx: f32, hy: f32) -> Option<(usize, usize, usize, usize)> {
        let (w, h) = (self.width as f32, self.height as f32);
        let x0 = (c[0] - hx).floor().max(0.0);
        let x1 = (c[0] + hx).ceil().min(w - 1.0);
        let y0 = (c[1] - hy).floor().max(0.0);
        let y1 = (c[1] + hy).ceil().min(h - 1.0);
        (x0 <= x1 && y0 <= y1 && x1 >= 0.0 && y1 >= 0.0).then_some((
            x0 as usize,
            x1 as usize,
            y0 as usize,
            y1 as usize,
        ))
    }

    /// Whether the ink of a marker centred at `p` (with the fit's margin) reaches the border.
    #[inline]
    pub(super) fn near_border(&self, p: [f32; 2]) -> bool {
        let (ex, ey) = self.dots.extent();
        let (ex, ey) = (ex + FIT_MARGIN, ey + FIT_MARGIN);
        p[0] - ex < 0.0
            || p[1] - ey < 0.0
            || p[0] + ex > (self.width - 1) as f32
            || p[1] + ey > (self.height - 1) as f32
    }

    /// The dot shape of the markers at `pts` (whole, inside the frame) with ink thresholds
    /// `thr`: per marker, one circle fitted to its boundary and two (split at the marker's
    /// centre, side by side); the two-dot shape wins where its circles follow the boundary
    /// clearly better (GelSlim 3.0 pairs whose dots touch make one blob), or where the
    /// detection merged pairs (`pairs`). Then medians of the radii and of the right dot's offset.
    pub(super) fn measure_dots(
        &self,
        f: &Frame,
        pts: &[[f32; 2]],
        thr: &[Plane],
        pairs: bool,
    ) -> DotModel {
        let (rx, ry) = self.reference.half_size;
        let step = pts.len().div_ceil(SHAPE_SAMPLE).max(1);
        let (mut r1, mut r2, mut ox, mut oy) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut e1, mut e2) = (Vec::new(), Vec::new());
        let rms = |pts: &[[f32; 2]], c: [f32; 2], r: f32| {
            let s: f32 = pts
                .iter()
                .map(|q| (((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2)).sqrt() - r).powi(2))
                .sum();
            (s / pts.len().max(1) as f32).sqrt()
        };
        let mut bp = Vec::new();
        for (p, t) in pts.iter().zip(thr).step_by(step) {
            let Some(win) = self.clip_window(*p, rx + FIT_MARGIN, ry + FIT_MARGIN) else {
                continue;
            };
            bp.clear();
            boundary_points(f, win, |x, y| plane_at(t, x, y), &mut bp);
            if let Some((c, r)) = fit_circle(&bp) {
                r1.push(r);
                e1.push(rms(&bp, c, r));
            }
            let (l, rt): (Vec<[f32; 2]>, Vec<[f32; 2]>) = bp.iter().partition(|q| q[0] < p[0]);
            if let (Some((cl, rl)), Some((cr, rr))) = (fit_circle(&l), fit_circle(&rt)) {
                r2.extend([rl, rr]);
                ox.push(0.5 * (cr[0] - cl[0]));
                oy.push(0.5 * (cr[1] - cl[1]));
                e2.push(0.5 * (rms(&l, cl, rl) + rms(&rt, cr, rr)));
            }
        }
        let two = !ox.is_empty()
            && (pairs || (e1.len() == e2.len() && median(&mut e2) < 0.6 * median(&mut e1)));
        if two {
            DotModel {
                radius: median(&mut r2).max(0.5),
                offset: [median(&mut ox), median(&mut oy)],
                pairs: true,
            }
        } else {
            let radius = if r1.is_empty() {
                0.5 * (rx + ry)
            } else {
                median(&mut r1)
            };
            DotModel {
                radius: radius.max(0.5),
                offset: [0.0, 0.0],
                pairs: false,
            }
        }
    }

    /// The centre of a marker cut by the border, near `start`, with ink threshold `thr`: the
    /// marker's shape fitted to the boundary of its visible ink from `start` (and, for double
    /// dots, from `start` a dot's offset either way, as the visible dot may be either one). A
    /// fit counts when at least half of one dot is in the frame, each of its dots whose centre
    /// lies in the frame has ink there and boundary points on its circle, and the boundary
    /// follows the circles closely; of those, the one with the most points wins (the first
    /// one where every dot of the model lies in the frame).
    pub(super) fn fit_cut(&self, f: &Frame, start: [f32; 2], thr: &Plane) -> Option<[f32; 2]> {
        let m = self.dots;
        let (ex, ey) = m.extent();
        let (ox, oy) = (m.offset[0].abs(), m.offset[1].abs());
        let win = self.clip_window(start, ex + ox + FIT_MARGIN, ey + oy + FIT_MARGIN)?;
        let mut bp = Vec::with_capacity(64);
        boundary_points(f, win, |x, y| plane_at(thr, x, y), &mut bp);
        if bp.len() < 5 {
            return None;
        }
        let (w, h) = ((self.width - 1) as f32, (self.height - 1) as f32);
        let in_frame = |d: [f32; 2], pad: f32| {
            d[0] >= -pad && d[1] >= -pad && d[0] <= w + pad && d[1] <= h + pad
        };
        let o = m.offset;
        let starts: &[[f32; 2]] = if m.pairs {
            &[
                start,
                [start[0] - o[0], start[1] - o[1]],
                [start[0] + o[0], start[1] + o[1]],
            ]
        } else {
            &[start]
        };
        let mut best: Option<(usize, f32, [f32; 2])> = None;
        let reach = (ex + ox + FIT_MARGIN).powi(2) + (ey + oy + FIT_MARGIN).powi(2);
        let max_rms = 0.3 + 0.3 * m.radius;
        for &s in starts {
            let Some(fit) = fit_centre(&bp, &m, s) else {
                continue;
            };
            let c = fit.centre;
            if fit.rms > max_rms
                || fit.inliers < 5
                || (c[0] - start[0]).powi(2) + (c[1] - start[1]).powi(2) > reach
            {
                continue;
            }
            let (d0, d1) = m.dots(c);
            let mut visible = false;
            let mut supported = true;
            for (k, d) in std::iter::once(d0).chain(d1).enumerate() {
                // Half a dot in view, with half a pixel to spare: the fit of a sliver
                // (less than half a dot) is not trusted.
                visible |= in_frame(d, -0.5);
                if in_frame(d, 0.0) {
                    let (x, y) = ((d[0] + 0.5) as usize, (d[1] + 0.5) as usize);
                    let (x, y) = (x.min(self.width - 1), y.min(self.height - 1));
                    let ink = (f.intensity(x, y) as f32) < plane_at(thr, x, y);
                    supported &= ink && fit.per_dot[k] >= 3;
                }
            }
            if !(visible && supported) {
                continue;
            }
            // Every dot of the model in the frame and supported: nothing to choose from.
            let all_in = in_frame(d0, 0.0) && d1.is_none_or(|d| in_frame(d, 0.0));
            if all_in && best.is_none() {
                return Some(c);
            }
            if best.is_none_or(|b| fit.inliers > b.0 || (fit.inliers == b.0 && fit.rms < b.1)) {
                best = Some((fit.inliers, fit.rms, c));
            }
        }
        best.map(|b| b.2)
    }
}

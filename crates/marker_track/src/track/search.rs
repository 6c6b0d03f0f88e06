//! One frame's tracking: each marker searched in a window around its prediction (its previous
//! position plus its neighbours' median motion), refined by mean shift of the dark-weighted
//! centroid, and checked against its neighbours.

use super::darkest::darkest;
use super::window_sums::{accumulate_dispatch, WindowSpec};
use super::{Plane, Tracker};
use crate::error::TrackError;
use crate::frame::Frame;

/// How many markers ahead the tracker prefetches window rows.
const PREFETCH_AHEAD: usize = 8;

/// Nearest integer, without a libm call (valid above -8192).
#[inline(always)]
fn iround(x: f32) -> i32 {
    (x + 8192.5) as i32 - 8192
}

pub(super) struct Window {
    pub(super) x: f32,
    pub(super) y: f32,
    pub(super) mass: f32,
}

#[inline]
fn med(v: &mut [f32]) -> f32 {
    // Few values: insertion sort.
    for i in 1..v.len() {
        let mut j = i;
        while j > 0 && v[j - 1] > v[j] {
            v.swap(j - 1, j);
            j -= 1;
        }
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median increment (x and y apart) of the markers of `list` that pass `use_it` (at most 8),
/// and how many were used; `None` when none passes.
#[inline]
fn median_increment(
    list: &[u32],
    inc: &[[f32; 2]],
    use_it: impl Fn(usize) -> bool,
) -> Option<([f32; 2], usize)> {
    let mut xs = [0f32; 8];
    let mut ys = [0f32; 8];
    let mut n = 0;
    for &j in list {
        let j = j as usize;
        if use_it(j) && n < 8 {
            xs[n] = inc[j][0];
            ys[n] = inc[j][1];
            n += 1;
        }
    }
    if n == 0 {
        None
    } else {
        Some(([med(&mut xs[..n]), med(&mut ys[..n])], n))
    }
}

impl Tracker {
    /// Dark-weighted centroid in the window of half size (hx, hy) centred on the pixel nearest
    /// to `c`: weights are `thr - intensity` where positive.
    #[inline]
    pub(super) fn centroid(&self, f: &Frame, c: [f32; 2], hx: i32, hy: i32, thr: Plane) -> Window {
        let (w, h) = (f.width() as i32, f.height() as i32);
        let ix = iround(c[0]);
        let iy = iround(c[1]);
        let x0 = (ix - hx).max(0);
        let x1 = (ix + hx).min(w - 1);
        let y0 = (iy - hy).max(0);
        let y1 = (iy + hy).min(h - 1);
        if x0 > x1 || y0 > y1 {
            return Window {
                x: c[0],
                y: c[1],
                mass: 0.0,
            };
        }
        // Threshold plane at the window's top-left pixel, in 1/256 units.
        let t00 = thr.base as f32
            + thr.gx as f32 * (x0 as f32 - thr.x)
            + thr.gy as f32 * (y0 as f32 - thr.y);
        let win = WindowSpec {
            x0: x0 as usize,
            x1: x1 as usize,
            y0: y0 as usize,
            y1: y1 as usize,
            t00: iround(t00),
            gx: thr.gx,
            gy: thr.gy,
        };
        let split = (ix - x0).max(0) as usize;
        let s = accumulate_dispatch(f, &win, split);
        let m = s.m[0] + s.m[1] + s.m[2];
        if m == 0 {
            return Window {
                x: c[0],
                y: c[1],
                mass: 0.0,
            };
        }
        let (sx, sy) = (s.sx[0] + s.sx[1] + s.sx[2], s.sy[0] + s.sy[1] + s.sy[2]);
        // Double dots side by side: the marker is the midpoint of its two dots, each dot
        // weighted equally, so that uneven lighting (one dot darker than the other) does not
        // pull the centre toward the darker dot. The centre column counts half to each side.
        let (ml, mr) = (
            s.m[0] as f64 + 0.5 * s.m[1] as f64,
            s.m[2] as f64 + 0.5 * s.m[1] as f64,
        );
        let x = if self.pairs && s.m[0] > 0 && s.m[2] > 0 {
            let xl = (s.sx[0] as f64 + 0.5 * s.sx[1] as f64) / ml;
            let xr = (s.sx[2] as f64 + 0.5 * s.sx[1] as f64) / mr;
            0.5 * (xl + xr)
        } else {
            sx as f64 / m as f64
        };
        let y = if self.pairs && s.m[0] > 0 && s.m[2] > 0 {
            let yl = (s.sy[0] as f64 + 0.5 * s.sy[1] as f64) / ml;
            let yr = (s.sy[2] as f64 + 0.5 * s.sy[1] as f64) / mr;
            0.5 * (yl + yr)
        } else {
            sy as f64 / m as f64
        };
        Window {
            x: x0 as f32 + x as f32,
            y: y0 as f32 + y as f32,
            mass: m as f32,
        }
    }

    /// Mean-shift from `pred` until the marker lies well inside the window (then its centroid
    /// no longer depends on the window's place) or the window stops moving; `None` without
    /// dark mass.
    #[inline]
    pub(super) fn locate(&self, f: &Frame, pred: [f32; 2], thr: Plane) -> Option<Window> {
        let mut p = pred;
        let mut cell = (iround(p[0]), iround(p[1]));
        let mut last = None;
        let (rx, ry) = self.reference.half_size;
        // Slack between the marker's extent and the window's edge.
        let sx = self.hx as f32 - rx - 1.0;
        let sy = self.hy as f32 - ry - 1.0;
        for _ in 0..self.cfg.max_iterations {
            let win = self.centroid(f, p, self.hx, self.hy, thr);
            if win.mass <= 0.0 || !win.x.is_finite() || !win.y.is_finite() {
                return None;
            }
            let settled =
                (win.x - cell.0 as f32).abs() <= sx && (win.y - cell.1 as f32).abs() <= sy;
            p = [win.x, win.y];
            let next = (iround(p[0]), iround(p[1]));
            last = Some(win);
            // With double dots the split between them must sit at the marker's centre: wait
            // until the window stops moving.
            if (settled && !self.pairs) || next == cell {
                break;
            }
            cell = next;
        }
        last
    }

    /// Wide search (half a spacing around `pred`): mean-shift from the darkest pixel.
    fn reacquire(&self, f: &Frame, pred: [f32; 2], thr: Plane) -> Option<Window> {
        let r = (0.5 * self.reference.spacing).ceil() as i32;
        let (w, h) = (f.width() as i32, f.height() as i32);
        let ix = iround(pred[0]);
        let iy = iround(pred[1]);
        let (x0, x1) = ((ix - r).max(0), (ix + r).min(w - 1));
        let (y0, y1) = ((iy - r).max(0), (iy + r).min(h - 1));
        let mut best = (0u32, ix, iy);
        if x0 <= x1 && y0 <= y1 {
            best = darkest(
                f,
                x0 as usize,
                x1 as usize,
                y0 as usize,
                y1 as usize,
                thr,
                best,
            );
        }
        if best.0 == 0 {
            return None;
        }
        self.locate(f, [best.1 as f32, best.2 as f32], thr)
    }

    /// Finds marker `i` near `pred`: its position when found (inside the view, with enough
    /// dark mass).
    #[inline]
    pub(super) fn find(&self, f: &Frame, i: usize, pred: [f32; 2], wide: bool) -> Option<[f32; 2]> {
        let min_mass = self.cfg.lost_mass_fraction * self.ref_mass[i];
        let ok = |w: &Window| w.mass >= min_mass && w.mass > 0.0 && self.inside([w.x, w.y]);
        let located = self.locate(f, pred, self.thr[i]);
        if let Some(w) = &located {
            if ok(w) {
                return Some([w.x, w.y]);
            }
        }
        // Not whole in view: where the marker reaches the border, its centre from the visible
        // part (markers inside the frame never come here while they are found).
        if self.cfg.edge_markers {
            let start = located.as_ref().map_or(pred, |w| [w.x, w.y]);
            if self.near_border(start) {
                if let Some(c) = self.fit_cut(f, start, &self.thr[i]) {
                    return Some(c);
                }
            }
        }
        if wide && self.inside(pred) {
            if let Some(w) = self.reacquire(f, pred, self.thr[i]) {
                if ok(&w) {
                    return Some([w.x, w.y]);
                }
            }
        }
        None
    }

    /// Asks the CPU to fetch the image rows of the window around `p` ahead of use: windows
    /// are small and spread over the frame, so tracking is bound by memory latency.
    #[inline(always)]
    fn prefetch(&self, f: &Frame, p: [f32; 2]) {
        #[cfg(target_arch = "x86_64")]
        {
            let (w, h) = (f.width() as i32, f.height() as i32);
            let (ix, iy) = (iround(p[0]), iround(p[1]));
            let x0 = (ix - self.hx).clamp(0, w - 1) as usize;
            let x1 = (ix + self.hx).clamp(0, w - 1) as usize;
            let y0 = (iy - self.hy).clamp(0, h - 1) as usize;
            let y1 = (iy + self.hy).clamp(0, h - 1) as usize;
            let c = f.channels();
            let stride = f.width() * c;
            let span = (x1 - x0) * c;
            // Pointer arithmetic only (a prefetch never faults); every address lies in the frame.
            let mut a = f.data().as_ptr().wrapping_add((y0 * f.width() + x0) * c) as *const i8;
            for _ in y0..=y1 {
                // SAFETY: a prefetch is only a hint.
                unsafe {
                    use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
                    _mm_prefetch::<_MM_HINT_T0>(a);
                    _mm_prefetch::<_MM_HINT_T0>(a.wrapping_add(span));
                }
                a = a.wrapping_add(stride);
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (f, p);
    }

    /// Median increment of the neighbours of `i` that pass `use_it`.
    #[inline]
    fn neighbor_increment(
        &self,
        i: usize,
        inc: &[[f32; 2]],
        use_it: impl Fn(usize) -> bool,
    ) -> Option<[f32; 2]> {
        median_increment(self.neighbors(i), inc, use_it).map(|(v, _)| v)
    }

    /// Tracks one frame given the previous positions and per-marker velocities; writes the
    /// new positions and tracked flags.
    pub fn track_frame(
        &self,
        f: &Frame,
        prev: &[[f32; 2]],
        vel: &[[f32; 2]],
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        self.check_frame(f)?;
        let m = self.n_markers();
        let mut inc = vec![[0f32; 2]; m];
        // Markers whose motion already agrees with the median of at least two neighbours found
        // before them need no second check.
        let mut agreed = vec![false; m];
        let max_dev = self.cfg.max_neighbor_deviation * self.reference.spacing;
        for (k, &i) in self.order.iter().enumerate() {
            if let Some(&j) = self.order.get(k + PREFETCH_AHEAD) {
                self.prefetch(f, prev[j as usize]);
            }
            let i = i as usize;
            // The neighbours found before `i` in this frame, where tracked.
            // A single neighbour is no consensus: one marker that jumped to its neighbour's
            // place (a smeared edge contact) would drag the whole grid line after it, so the
            // marker's own motion predicts instead.
            let (step, n_used) = median_increment(self.prior_neighbors(i), &inc, |j| tracked[j])
                .filter(|&(_, n)| n >= 2)
                .unwrap_or((vel[i], 0));
            let pred = [prev[i][0] + step[0], prev[i][1] + step[1]];
            match self.find(f, i, pred, true) {
                Some(p) => {
                    cur[i] = p;
                    tracked[i] = true;
                }
                None => {
                    cur[i] = pred;
                    tracked[i] = false;
                }
            }
            inc[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
            agreed[i] = tracked[i]
                && n_used >= 2
                && (inc[i][0] - step[0]).powi(2) + (inc[i][1] - step[1]).powi(2)
                    <= (0.5 * max_dev).powi(2);
        }
        // Neighbour consistency: a marker whose motion disagrees with its neighbours' median is
        // searched again at their prediction, and lost if it still disagrees (swaps, spurious
        // blobs).
        for &i in &self.order {
            let i = i as usize;
            if !tracked[i] || agreed[i] {
                continue;
            }
            let Some(mi) = self.neighbor_increment(i, &inc, |j| tracked[j]) else {
                continue;
            };
            let dev = |d: [f32; 2]| ((d[0] - mi[0]).powi(2) + (d[1] - mi[1]).powi(2)).sqrt();
            if dev(inc[i]) <= max_dev {
                continue;
            }
            let pred = [prev[i][0] + mi[0], prev[i][1] + mi[1]];
            match self.find(f, i, pred, false) {
                Some(p) if dev([p[0] - prev[i][0], p[1] - prev[i][1]]) <= max_dev => {
                    cur[i] = p;
                }
                _ => {
                    cur[i] = pred;
                    tracked[i] = false;
                }
            }
            inc[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
        }
        if self.cfg.edge_markers {
            self.follow_neighbors(prev, cur, tracked, &mut inc);
        }
        Ok(())
    }

    /// Lost markers (out of view, say) move with the median motion of all their tracked
    /// neighbours, found before or after them in the frame, and then with that of the lost
    /// ones moved so, ring by ring: a marker beyond the border rides along with the gel and
    /// comes back where the gel brings it.
    fn follow_neighbors(
        &self,
        prev: &[[f32; 2]],
        cur: &mut [[f32; 2]],
        tracked: &[bool],
        inc: &mut [[f32; 2]],
    ) {
        if tracked.iter().all(|&t| t) {
            return;
        }
        let mut moved = tracked.to_vec();
        for _ in 0..3 {
            let known = moved.clone();
            let mut any = false;
            for &i in &self.order {
                let i = i as usize;
                if known[i] {
                    continue;
                }
                if let Some(mi) = self.neighbor_increment(i, inc, |j| known[j]) {
                    cur[i] = [prev[i][0] + mi[0], prev[i][1] + mi[1]];
                    inc[i] = mi;
                    moved[i] = true;
                    any = true;
                }
            }
            if !any {
                break;
            }
        }
    }
}

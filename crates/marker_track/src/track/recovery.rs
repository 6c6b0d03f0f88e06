//! Recovery from a jump of the whole grid between two frames: the frame re-tracked from other
//! predictions, and the solution with the least motion kept.

use super::Tracker;
use crate::error::TrackError;
use crate::frame::Frame;

/// A frame is checked for a jump of the whole grid (see [`Tracker::recover_jump`]) when the
/// mean motion of its tracked markers, or the mean motion it was predicted with, exceeds this
/// many spacings per frame...
const JUMP_CHECK_STEP: f32 = 0.15;
/// ... or when more than this fraction of the markers is lost.
const JUMP_CHECK_LOST: f32 = 0.25;
/// Solutions that track fewer markers than the best one by at most this fraction of the
/// shortest grid line (row or column) are told apart by their motion: one that keeps a whole
/// line of the grid less in view loses.
const JUMP_EVIDENCE_TIE: f32 = 0.8;
/// Two solutions differ when more than [`JUMP_APART_SHARE`] of their common tracked markers
/// are farther apart than this many spacings (else the tracker's own one stays, bit for bit).
const JUMP_DIFFERENT: f32 = 0.25;
const JUMP_APART_SHARE: f32 = 0.01;

/// Mean length of the vectors of `v` that pass `use_it` (0 when none does).
#[inline]
fn mean_norm(v: &[[f32; 2]], use_it: impl Fn(usize) -> bool) -> f32 {
    let (mut s, mut n) = (0f32, 0usize);
    for (i, d) in v.iter().enumerate() {
        if use_it(i) {
            s += (d[0] * d[0] + d[1] * d[1]).sqrt();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        s / n as f32
    }
}

impl Tracker {
    /// Whether frame `cur` (tracked from `prev` with the motion `vel`) may have lost the grid
    /// to a jump: large motion, predicted or found, or many markers lost.
    pub(super) fn jump_suspected(
        &self,
        prev: &[[f32; 2]],
        vel: &[[f32; 2]],
        cur: &[[f32; 2]],
        tracked: &[bool],
    ) -> bool {
        let m = self.n_markers();
        let lost = tracked.iter().filter(|&&t| !t).count();
        if lost as f32 > JUMP_CHECK_LOST * m as f32 {
            return true;
        }
        let limit = JUMP_CHECK_STEP * self.reference.spacing;
        if mean_norm(vel, |_| true) > limit {
            return true;
        }
        let mut s = 0f32;
        let mut n = 0usize;
        for i in 0..m {
            if tracked[i] {
                let d = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
                s += (d[0] * d[0] + d[1] * d[1]).sqrt();
                n += 1;
            }
        }
        n > 0 && s / n as f32 > limit
    }

    /// The translation (up to a lattice vector) that best lays the markers at `prev` on the
    /// ink of frame `f`: the sum over a sample of the markers, away from the border, of the
    /// dark mass in the marker's search window (relative to its reference mass, at most 1),
    /// over shifts up to half a spacing either way in steps of the window's half height.
    fn grid_offset(&self, f: &Frame, prev: &[[f32; 2]]) -> [f32; 2] {
        let sp = self.reference.spacing;
        let r = (0.5 * sp).ceil() as i32;
        let step = self.hy.clamp(1, 8);
        let n = r / step;
        let (w, h) = (f.width() as f32, f.height() as f32);
        let sample: Vec<usize> = (0..prev.len())
            .filter(|&i| {
                let p = prev[i];
                p[0] >= sp && p[1] >= sp && p[0] <= w - 1.0 - sp && p[1] <= h - 1.0 - sp
            })
            .step_by(2)
            .collect();
        let mut best = (f32::NEG_INFINITY, [0f32; 2]);
        for dy in -n..=n {
            for dx in -n..=n {
                let t = [(dx * step) as f32, (dy * step) as f32];
                let mut score = 0f32;
                for &i in &sample {
                    let q = [prev[i][0] + t[0], prev[i][1] + t[1]];
                    let win = self.centroid(f, q, self.hx, self.hy, self.thr[i]);
                    score += (win.mass / self.ref_mass[i]).min(1.0);
                }
                // Ties (a flat score) go to the smaller shift.
                let score = score - 1e-3 * (t[0].abs() + t[1].abs());
                if score > best.0 {
                    best = (score, t);
                }
            }
        }
        best.1
    }

    /// Mean squared step from `prev` to `cur` of the tracked markers (infinite where none is):
    /// a region of the grid placed a spacing off weighs in with its share of the markers.
    fn jump_cost(&self, prev: &[[f32; 2]], cur: &[[f32; 2]], tracked: &[bool]) -> f32 {
        let (mut s, mut n) = (0f64, 0usize);
        for i in 0..cur.len() {
            if tracked[i] {
                s += ((cur[i][0] - prev[i][0]).powi(2) + (cur[i][1] - prev[i][1]).powi(2)) as f64;
                n += 1;
            }
        }
        if n == 0 {
            f32::INFINITY
        } else {
            (s / n as f64) as f32
        }
    }

    /// Recovery from a jump of the whole grid between two frames (a stuck gel springing back
    /// by most of a spacing): the lattice looks the same one spacing over, so a prediction off
    /// by half a spacing or more settles the markers on their neighbours' places, consistently
    /// (the neighbour check cannot see it), and the motion model then carries the error on, a
    /// spacing per frame. The frame is tracked again (the usual tracker, other predictions):
    /// from the previous positions moved by the grid's best translation ([`Tracker::grid_offset`])
    /// and by that translation plus each of the 8 lattice vectors around it, and from the
    /// reference grid (the gel at rest). Of these and the tracker's own solution, those that
    /// track nearly as many markers as the best (within [`JUMP_EVIDENCE_TIE`] of a grid line)
    /// compete, and the one with the least motion since the previous frame
    /// ([`Tracker::jump_cost`]) wins. The tracker's own solution stays, bit for bit, unless the
    /// winner differs from it (more than [`JUMP_APART_SHARE`] of the common markers over
    /// [`JUMP_DIFFERENT`] spacings apart).
    pub(super) fn recover_jump(
        &self,
        f: &Frame,
        prev: &[[f32; 2]],
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        let zero = vec![[0f32; 2]; m];
        // The grid's shift from the previous frame, up to a lattice vector, and the solutions
        // one lattice vector either way; and the gel at rest.
        let t = self.grid_offset(f, prev);
        let sp = self.reference.spacing;
        let mut cands: Vec<(Vec<[f32; 2]>, Vec<bool>)> = Vec::with_capacity(10);
        for ky in -1..=1 {
            for kx in -1..=1 {
                let v = [t[0] + kx as f32 * sp, t[1] + ky as f32 * sp];
                let vel = vec![v; m];
                let mut c = (vec![[0f32; 2]; m], vec![false; m]);
                self.track_frame(f, prev, &vel, &mut c.0, &mut c.1)?;
                cands.push(c);
            }
        }
        let mut c = (vec![[0f32; 2]; m], vec![false; m]);
        self.track_frame(f, &self.reference.positions, &zero, &mut c.0, &mut c.1)?;
        cands.push(c);
        let count = |t: &[bool]| t.iter().filter(|&&x| x).count() as f32;
        let own_e = count(tracked);
        let evid: Vec<f32> = cands.iter().map(|(_, t)| count(t)).collect();
        let top = evid.iter().copied().fold(own_e, f32::max);
        let tie = JUMP_EVIDENCE_TIE * self.line_len as f32;
        // The eligible solution with the least motion (the tracker's own first in a tie).
        let mut best: Option<usize> = None;
        let mut best_cost = if own_e >= top - tie {
            self.jump_cost(prev, cur, tracked)
        } else {
            f32::INFINITY
        };
        for (k, (cp, ct)) in cands.iter().enumerate() {
            if evid[k] < top - tie {
                continue;
            }
            let c = self.jump_cost(prev, cp, ct);
            if c < best_cost {
                best = Some(k);
                best_cost = c;
            }
        }
        // A winner that only repeats the tracker's own (eligible) solution leaves it as it is.
        if let Some(k) = best {
            let (cp, ct) = &cands[k];
            if own_e >= top - tie {
                let lim = (JUMP_DIFFERENT * self.reference.spacing).powi(2);
                let (mut common, mut apart) = (0usize, 0usize);
                for i in 0..m {
                    if tracked[i] && ct[i] {
                        common += 1;
                        let d2 = (cp[i][0] - cur[i][0]).powi(2) + (cp[i][1] - cur[i][1]).powi(2);
                        apart += (d2 > lim) as usize;
                    }
                }
                if common > 0 && apart as f32 <= JUMP_APART_SHARE * common as f32 {
                    best = None;
                }
            }
        }
        if let Some(k) = best {
            cur.copy_from_slice(&cands[k].0);
            tracked.copy_from_slice(&cands[k].1);
        }
        Ok(())
    }
}

//! Flow, summaries and slip of tracked positions, frame by frame (in parallel where asked).

use super::Tracker;
use crate::error::TrackError;
use crate::flow::summarize;
use crate::slip::detect_slip;

/// Everything tracked in one sequence, as flat row-major arrays (F frames, M markers).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackOutput {
    pub n_frames: usize,
    pub n_markers: usize,
    pub flow_grid: (usize, usize),
    /// `(F, M, 2)` positions, pixels; lost markers hold their predicted position.
    pub positions: Vec<f32>,
    /// `(F, M)` whether each marker was found: wholly in view, or cut by the frame's border
    /// with at least half of one of its dots in view.
    pub tracked: Vec<bool>,
    /// `(F, M)` tracked markers the frame's border cuts (centre fitted to the visible part).
    pub truncated: Vec<bool>,
    /// `(F, M, 2)` positions minus reference positions.
    pub displacement: Vec<f32>,
    /// `(F, rows, cols, 2)` dense flow, pixels.
    pub flow: Vec<f32>,
    /// `(F,)` contact decision.
    pub contact: Vec<bool>,
    /// `(F,)` slip decision.
    pub slip: Vec<bool>,
    /// `(F,)` markers deviating from the rigid fit.
    pub deviating: Vec<u32>,
    /// `(F, M)` residual from the rigid fit (NaN outside the moving region).
    pub residual: Vec<f32>,
    /// `(F, M)` markers of the stick region.
    pub stick: Vec<bool>,
    /// `(F,)` in-plane rotation, degrees.
    pub rotation_deg: Vec<f32>,
    /// `(F, 2)` mean displacement, pixels.
    pub mean_shift: Vec<f32>,
    /// `(F,)` divergence of the affine fit (dimensionless).
    pub divergence: Vec<f32>,
}

impl Tracker {
    /// Flow, summaries and slip of frame `k` of a tracked sequence, into `out`.
    fn analyse_frame(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        base: Option<(&[[f32; 2]], &[bool])>,
        out: FrameOut<'_>,
    ) {
        let refp = &self.reference.positions;
        let m = refp.len();
        let mut disp = vec![[0f32; 2]; m];
        for i in 0..m {
            disp[i] = [pos[i][0] - refp[i][0], pos[i][1] - refp[i][1]];
            out.positions[2 * i] = pos[i][0];
            out.positions[2 * i + 1] = pos[i][1];
            out.displacement[2 * i] = disp[i][0];
            out.displacement[2 * i + 1] = disp[i][1];
            out.tracked[i] = tracked[i];
            out.truncated[i] = tracked[i] && !self.inside(pos[i]);
        }
        let s = summarize(refp, pos, tracked);
        self.interp.resample(&disp, tracked, s.mean_shift, out.flow);
        // Contact from the displacement since the reference frame; slip from the displacement
        // since the slip base (the sequence's first frame by default, as Dong et al. measure
        // from the onset of contact, so that the indentation of the grasp is not slip).
        let contact = s.mean_magnitude > self.cfg.contact_threshold_px;
        let d = match base {
            Some((bp, bt)) => {
                let both: Vec<bool> = tracked.iter().zip(bt).map(|(&a, &b)| a && b).collect();
                detect_slip(bp, pos, &both, &self.cfg)
            }
            None => detect_slip(refp, pos, tracked, &self.cfg),
        };
        out.residual.copy_from_slice(&d.residual);
        out.stick.copy_from_slice(&d.stick);
        *out.contact = contact;
        *out.slip = contact && d.deviating as usize >= self.cfg.slip_count;
        *out.deviating = d.deviating;
        *out.rotation_deg = s.rotation_deg;
        out.mean_shift[0] = s.mean_shift[0];
        out.mean_shift[1] = s.mean_shift[1];
        *out.divergence = s.divergence;
    }

    /// Tracks a sequence and analyses every frame (flow, summaries, slip); frames are analysed
    /// in parallel when `parallel` is true.
    pub fn track(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
        parallel: bool,
    ) -> Result<TrackOutput, TrackError> {
        let (pos, tracked) = self.track_positions(frames, n_frames, channels)?;
        Ok(self.analyse(&pos, &tracked, n_frames, parallel))
    }

    /// Flow, summaries and slip of already tracked positions.
    pub fn analyse(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        n_frames: usize,
        parallel: bool,
    ) -> TrackOutput {
        let m = self.n_markers();
        let base = (self.cfg.slip_since_first && n_frames > 0).then(|| (&pos[..m], &tracked[..m]));
        self.analyse_with_base(pos, tracked, n_frames, parallel, base)
    }

    /// [`Tracker::analyse`] with the slip judged against `base` (positions and tracked flags
    /// of a frame), or against the reference where `None`.
    pub(super) fn analyse_with_base(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        n_frames: usize,
        parallel: bool,
        base: Option<(&[[f32; 2]], &[bool])>,
    ) -> TrackOutput {
        use rayon::prelude::*;
        let m = self.n_markers();
        let (gh, gw) = self.cfg.flow_grid;
        let mut o = TrackOutput {
            n_frames,
            n_markers: m,
            flow_grid: (gh, gw),
            positions: vec![0.0; n_frames * m * 2],
            tracked: vec![false; n_frames * m],
            truncated: vec![false; n_frames * m],
            displacement: vec![0.0; n_frames * m * 2],
            flow: vec![0.0; n_frames * gh * gw * 2],
            contact: vec![false; n_frames],
            slip: vec![false; n_frames],
            deviating: vec![0; n_frames],
            residual: vec![0.0; n_frames * m],
            stick: vec![false; n_frames * m],
            rotation_deg: vec![0.0; n_frames],
            mean_shift: vec![0.0; n_frames * 2],
            divergence: vec![0.0; n_frames],
        };
        let outs: Vec<FrameOut<'_>> = o
            .positions
            .chunks_mut(2 * m)
            .zip(o.tracked.chunks_mut(m).zip(o.truncated.chunks_mut(m)))
            .zip(o.displacement.chunks_mut(2 * m))
            .zip(o.flow.chunks_mut(2 * gh * gw))
            .zip(o.contact.iter_mut())
            .zip(o.slip.iter_mut())
            .zip(o.deviating.iter_mut())
            .zip(o.residual.chunks_mut(m))
            .zip(o.stick.chunks_mut(m))
            .zip(o.rotation_deg.iter_mut())
            .zip(o.mean_shift.chunks_mut(2))
            .zip(o.divergence.iter_mut())
            .map(
                |(((((((((((p, (t, tc)), d), f), c), s), dv), r), st), rot), ms), div)| FrameOut {
                    positions: p,
                    tracked: t,
                    truncated: tc,
                    displacement: d,
                    flow: f,
                    contact: c,
                    slip: s,
                    deviating: dv,
                    residual: r,
                    stick: st,
                    rotation_deg: rot,
                    mean_shift: ms,
                    divergence: div,
                },
            )
            .collect();
        let run = |(k, out): (usize, FrameOut<'_>)| {
            self.analyse_frame(
                &pos[k * m..(k + 1) * m],
                &tracked[k * m..(k + 1) * m],
                base,
                out,
            )
        };
        if parallel {
            outs.into_par_iter().enumerate().for_each(run);
        } else {
            outs.into_iter().enumerate().for_each(run);
        }
        o
    }
}

struct FrameOut<'a> {
    positions: &'a mut [f32],
    tracked: &'a mut [bool],
    truncated: &'a mut [bool],
    displacement: &'a mut [f32],
    flow: &'a mut [f32],
    contact: &'a mut bool,
    slip: &'a mut bool,
    deviating: &'a mut u32,
    residual: &'a mut [f32],
    stick: &'a mut [bool],
    rotation_deg: &'a mut f32,
    mean_shift: &'a mut [f32],
    divergence: &'a mut f32,
}

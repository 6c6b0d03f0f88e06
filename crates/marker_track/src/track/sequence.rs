//! Tracking from frame to frame: whole sequences, frame by frame, or chunk by chunk from a
//! [`TrackState`], with the same positions bit for bit.

use super::{TrackOutput, Tracker};
use crate::error::TrackError;
use crate::frame::Frame;

impl Tracker {
    /// Checks that a frame has the reference frame's size.
    pub fn check_frame(&self, f: &Frame) -> Result<(), TrackError> {
        if f.width() != self.width || f.height() != self.height {
            return Err(TrackError::ShapeMismatch(format!(
                "frame is {}x{}, the reference frame was {}x{}",
                f.width(),
                f.height(),
                self.width,
                self.height
            )));
        }
        Ok(())
    }

    /// Positions and tracked flags of a sequence of frames (`(F, H, W, C)` bytes), each frame
    /// tracked from the previous one starting at the reference.
    pub fn track_positions(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let fsize = self.width * self.height * channels;
        if frames.len() != n_frames * fsize {
            return Err(TrackError::ShapeMismatch(format!(
                "frames hold {} bytes, expected {n_frames} frames of {}x{}x{channels}",
                frames.len(),
                self.width,
                self.height
            )));
        }
        self.track_positions_with(n_frames, channels, |k| &frames[k * fsize..(k + 1) * fsize])
    }

    /// Like [`Tracker::track_positions`], with frame `k` given by `frame(k)` (a slice of
    /// `H * W * channels` bytes), so that interleaved layouts need no copy.
    pub fn track_positions_with<'a>(
        &self,
        n_frames: usize,
        channels: usize,
        frame: impl Fn(usize) -> &'a [u8],
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let mut state = self.new_state();
        self.track_positions_from(n_frames, channels, frame, &mut state)
    }

    /// Like [`Tracker::track_positions_with`], continuing from `state` (the previous frame's
    /// positions and motion) and leaving it at the last frame.
    fn track_positions_from<'a>(
        &self,
        n_frames: usize,
        channels: usize,
        frame: impl Fn(usize) -> &'a [u8],
        state: &mut TrackState,
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let m = self.n_markers();
        let mut pos = vec![[0f32; 2]; n_frames * m];
        let mut tracked = vec![false; n_frames * m];
        for k in 0..n_frames {
            let f = Frame::new(frame(k), self.width, self.height, channels)?;
            self.advance(
                &f,
                state,
                &mut pos[k * m..(k + 1) * m],
                &mut tracked[k * m..(k + 1) * m],
            )?;
        }
        Ok((pos, tracked))
    }

    /// Tracks the next frame of the sequence that `state` follows (from [`Tracker::new_state`]):
    /// its positions into `cur` and tracked flags into `tracked` (one per marker), and the state
    /// moves on to it. Frame by frame, the positions of [`Tracker::track_positions`] (bit for
    /// bit); the slip base and the frame count are the caller's (see [`Tracker::track_chunk`]).
    pub fn track_next(
        &self,
        f: &Frame,
        state: &mut TrackState,
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        if state.prev.len() != m || state.vel.len() != m || cur.len() != m || tracked.len() != m {
            return Err(TrackError::ShapeMismatch(format!(
                "state, positions and flags must hold {m} markers, hold {}, {} and {}",
                state.prev.len(),
                cur.len(),
                tracked.len()
            )));
        }
        if state.tracker_key != self.key() {
            return Err(TrackError::ShapeMismatch(
                "the state follows a sequence of another tracker (other reference markers)".into(),
            ));
        }
        self.advance(f, state, cur, tracked)
    }

    /// [`Tracker::track_next`] without its checks (the callers made them).
    fn advance(
        &self,
        f: &Frame,
        state: &mut TrackState,
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        let (prev, vel) = (&mut state.prev, &mut state.vel);
        self.track_frame(f, prev, vel, cur, tracked)?;
        if self.cfg.recover_jumps && self.jump_suspected(prev, vel, cur, tracked) {
            self.recover_jump(f, prev, cur, tracked)?;
        }
        for i in 0..m {
            vel[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
        }
        prev.copy_from_slice(cur);
        Ok(())
    }

    /// A fingerprint of the reference (frame size and marker positions), so that a state is
    /// only continued by the tracker that started it.
    fn key(&self) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |v: u64| {
            h ^= v;
            h = h.wrapping_mul(0x0100_0000_01b3);
        };
        eat(self.width as u64);
        eat(self.height as u64);
        for p in &self.reference.positions {
            eat(p[0].to_bits() as u64);
            eat(p[1].to_bits() as u64);
        }
        h
    }

    /// The state of a sequence before its first frame: every marker at its reference
    /// position, at rest.
    pub fn new_state(&self) -> TrackState {
        let m = self.n_markers();
        TrackState {
            n_markers: m,
            tracker_key: self.key(),
            frames_done: 0,
            prev: self.reference.positions.clone(),
            vel: vec![[0f32; 2]; m],
            base: None,
        }
    }

    /// Tracks and analyses the next `n_frames` frames of a sequence that `state` follows
    /// (from [`Tracker::new_state`]): a long recording tracked chunk by chunk gives the
    /// results of one [`Tracker::track`] call over all its frames, bit for bit (the slip base
    /// is the sequence's first frame, kept in the state).
    pub fn track_chunk(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
        state: &mut TrackState,
        parallel: bool,
    ) -> Result<TrackOutput, TrackError> {
        let m = self.n_markers();
        if state.n_markers != m || state.prev.len() != m || state.vel.len() != m {
            return Err(TrackError::ShapeMismatch(format!(
                "the state follows {} markers, this tracker has {m}",
                state.n_markers
            )));
        }
        if state.tracker_key != self.key() {
            return Err(TrackError::ShapeMismatch(
                "the state follows a sequence of another tracker (other reference markers)".into(),
            ));
        }
        let fsize = self.width * self.height * channels;
        if frames.len() != n_frames * fsize {
            return Err(TrackError::ShapeMismatch(format!(
                "frames hold {} bytes, expected {n_frames} frames of {}x{}x{channels}",
                frames.len(),
                self.width,
                self.height
            )));
        }
        let mut next = state.clone();
        let (pos, tracked) = self.track_positions_from(
            n_frames,
            channels,
            |k| &frames[k * fsize..(k + 1) * fsize],
            &mut next,
        )?;
        if next.base.is_none() && n_frames > 0 {
            next.base = Some((pos[..m].to_vec(), tracked[..m].to_vec()));
        }
        let base = if self.cfg.slip_since_first {
            next.base.as_ref().map(|(p, t)| (&p[..], &t[..]))
        } else {
            None
        };
        let out = self.analyse_with_base(&pos, &tracked, n_frames, parallel, base);
        next.frames_done += n_frames;
        *state = next;
        Ok(out)
    }
}

/// Where a sequence tracked chunk by chunk ([`Tracker::track_chunk`]) stands.
#[derive(Debug, Clone)]
pub struct TrackState {
    n_markers: usize,
    tracker_key: u64,
    /// Frames tracked so far.
    pub frames_done: usize,
    /// Positions in the last frame tracked (the reference before the first).
    prev: Vec<[f32; 2]>,
    /// Motion from the frame before the last to the last.
    vel: Vec<[f32; 2]>,
    /// Positions and tracked flags of the sequence's first frame (the slip base).
    base: Option<(Vec<[f32; 2]>, Vec<bool>)>,
}

//! A whole acquisition (frames x sensors) in one call, parallel across sensors and frames.

use crate::error::TrackError;
use crate::track::{TrackOutput, Tracker};
use rayon::prelude::*;

/// Tracks an acquisition laid out `(F, S, H, W, C)` (frame-major, as a camera pair records it)
/// with one tracker per sensor. Each sensor's sequence is tracked on its own thread (tracking is
/// sequential in time); flow, summaries and slip of all frames run in parallel.
pub fn track_acquisition(
    frames: &[u8],
    n_frames: usize,
    channels: usize,
    trackers: &[&Tracker],
) -> Result<Vec<TrackOutput>, TrackError> {
    let s = trackers.len();
    if s == 0 {
        return Err(TrackError::ShapeMismatch("no trackers given".into()));
    }
    let (w, h) = (trackers[0].width(), trackers[0].height());
    for (k, t) in trackers.iter().enumerate() {
        if t.width() != w || t.height() != h {
            return Err(TrackError::ShapeMismatch(format!(
                "tracker {k} is for {}x{} frames, tracker 0 for {w}x{h}",
                t.width(),
                t.height()
            )));
        }
    }
    let fsize = w * h * channels;
    if frames.len() != n_frames * s * fsize {
        return Err(TrackError::ShapeMismatch(format!(
            "frames hold {} bytes, expected {n_frames} frames x {s} sensors of {w}x{h}x{channels}",
            frames.len()
        )));
    }
    trackers
        .par_iter()
        .enumerate()
        .map(|(si, t)| {
            let (pos, tracked) = t.track_positions_with(n_frames, channels, |k| {
                let off = (k * s + si) * fsize;
                &frames[off..off + fsize]
            })?;
            Ok(t.analyse(&pos, &tracked, n_frames, true))
        })
        .collect()
}

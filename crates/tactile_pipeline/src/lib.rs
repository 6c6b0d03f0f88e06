//! A simulated GelSlim acquisition, rendered and tracked in one pass.
//!
//! [`render_and_track`] renders each frame of each pad with `contact_sim` into a buffer of one
//! frame and tracks it with `marker_track` at once, while it is still in cache; only the frames
//! asked for are copied out. The results are those of rendering the whole acquisition
//! (`Renderer::render_batch`) and then tracking it (`marker_track::track_acquisition`), bit for
//! bit, without writing 60 frames (55 MB) to memory and reading them back.

use contact_sim::{FrameOut, FrameStats, Pose, Renderer};
use marker_track::{Frame, TrackError, TrackOutput, Tracker};
use rayon::prelude::*;
use std::fmt;
use std::time::Instant;

/// Why an acquisition could not be made.
#[derive(Debug)]
pub enum PipelineError {
    /// Inputs and outputs of inconsistent sizes.
    Shape(String),
    /// The tracker refused a frame.
    Track(TrackError),
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PipelineError::Shape(s) => write!(f, "{s}"),
            PipelineError::Track(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for PipelineError {}

impl From<TrackError> for PipelineError {
    fn from(e: TrackError) -> Self {
        PipelineError::Track(e)
    }
}

/// Where an acquisition's outputs go, frame-major (`k * P + p` is frame `k` of pad `p`).
pub struct Outputs<'a> {
    /// `(F, P, M, 2)` the true marker positions of every frame (`Renderer::n_markers` each).
    pub markers: &'a mut [f32],
    /// `(F, P)` each frame's contact statistics.
    pub stats: &'a mut [FrameStats],
    /// Frames to copy out, increasing indices into the `F` frames.
    pub keep: &'a [usize],
    /// `(keep.len(), P, H, W, 3)` the kept frames' pixels, or empty (none).
    pub rgb: &'a mut [u8],
    /// `(keep.len(), P, H / f, W / f, 3)` the kept frames averaged over blocks of
    /// `small_factor` (f) pixels square ([`downsample_area`]), or empty (none).
    pub small: &'a mut [u8],
    pub small_factor: usize,
}

/// `dst` = `src` (`h x w x 3` bytes) averaged over `k x k` blocks (`h / k x w / k x 3`), rounded
/// as OpenCV's `cv2.resize(..., INTER_AREA)` does for an integer factor: the block's sum as f32
/// times `1 / k^2` in f32, rounded half to even. `k` must divide `w` and `h`.
pub fn downsample_area(src: &[u8], w: usize, h: usize, k: usize, dst: &mut [u8]) {
    let (sw, sh) = (w / k, h / k);
    assert!(k > 0 && sw * k == w && sh * k == h && src.len() == w * h * 3);
    assert_eq!(dst.len(), sw * sh * 3);
    let scale = 1.0f32 / (k * k) as f32;
    // Per output row: the k source rows summed column by column (a loop that vectorises),
    // then each block's k columns; integer sums, so the order does not matter.
    let mut acc = vec![0u32; w * 3];
    for (j, out) in dst.chunks_exact_mut(sw * 3).enumerate() {
        acc.fill(0);
        for row in src[j * k * w * 3..(j + 1) * k * w * 3].chunks_exact(w * 3) {
            add_row(&mut acc, row);
        }
        for (o, block) in out.chunks_exact_mut(3).zip(acc.chunks_exact(k * 3)) {
            let mut s = [0u32; 3];
            for px in block.chunks_exact(3) {
                s[0] += px[0];
                s[1] += px[1];
                s[2] += px[2];
            }
            for (o, s) in o.iter_mut().zip(s) {
                *o = (s as f32 * scale).round_ties_even().min(255.0) as u8;
            }
        }
    }
}

/// `acc[x] += row[x]`, with AVX2 where the CPU has it.
fn add_row(acc: &mut [u32], row: &[u8]) {
    #[inline(always)]
    fn plain(acc: &mut [u32], row: &[u8]) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v as u32;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(acc: &mut [u32], row: &[u8]) {
            plain(acc, row)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { avx2(acc, row) };
        }
    }
    plain(acc, row)
}

/// Checks the indices of the frames to copy out ([`Outputs::keep`]): increasing, each in
/// `[0, n_frames)`. Takes any integer type, so that callers with signed indices check them
/// before converting them to `usize`.
pub fn check_keep<T>(keep: &[T], n_frames: usize) -> Result<(), PipelineError>
where
    T: Copy + fmt::Display + TryInto<usize>,
{
    let mut prev = None;
    for (i, &k) in keep.iter().enumerate() {
        match k.try_into() {
            Ok(v) if v < n_frames && prev.is_none_or(|p| p < v) => prev = Some(v),
            _ => {
                return Err(PipelineError::Shape(format!(
                    "keep: expected increasing frame indices in [0, {n_frames}), got {k} at position {i}"
                )))
            }
        }
    }
    Ok(())
}

/// Renders `F x P` frames of `object` at `poses` (frame-major, `F * P` of them; each pad's
/// gel stuck since `grasps[p]`) with the noise of frame keys `key_base + k * P + p`, as
/// `Renderer::render_batch` does, and tracks pad `p`'s frames with `trackers[p]` from its
/// reference. Returns one [`TrackOutput`] per pad (slip judged from the first frame, as
/// `marker_track::track_acquisition`). With `parallel`, pads run on their own threads and
/// frames are analysed in parallel. Also returns where the time went.
#[allow(clippy::too_many_arguments)]
pub fn render_and_track(
    renderer: &Renderer,
    object: usize,
    poses: &[Pose],
    grasps: &[Pose],
    key_base: u64,
    trackers: &[&Tracker],
    out: Outputs<'_>,
    parallel: bool,
) -> Result<(Vec<TrackOutput>, Timings), PipelineError> {
    let n_pads = grasps.len();
    let shape = |s: String| Err(PipelineError::Shape(s));
    if n_pads == 0 || trackers.len() != n_pads {
        return shape(format!(
            "expected one tracker per pad, got {} trackers for {n_pads} pads",
            trackers.len()
        ));
    }
    if poses.len() % n_pads != 0 {
        return shape(format!(
            "{} poses do not make whole frames of {n_pads} pads",
            poses.len()
        ));
    }
    let n_frames = poses.len() / n_pads;
    let (m, flen) = (renderer.n_markers(), renderer.frame_len());
    let (w, h) = (
        renderer.config().image_width,
        renderer.config().image_height,
    );
    for (p, t) in trackers.iter().enumerate() {
        if (t.width(), t.height()) != (w, h) {
            return shape(format!(
                "tracker {p} expects {}x{} frames, the renderer makes {w}x{h}",
                t.width(),
                t.height()
            ));
        }
    }
    if out.markers.len() != poses.len() * m * 2 || out.stats.len() != poses.len() {
        return shape(format!(
            "markers and stats must hold {} frames of {m} markers, hold {} values and {} stats",
            poses.len(),
            out.markers.len(),
            out.stats.len()
        ));
    }
    check_keep(out.keep, n_frames)?;
    let n_kept = out.keep.len() * n_pads;
    if !out.rgb.is_empty() && out.rgb.len() != n_kept * flen {
        return shape(format!(
            "rgb must hold {n_kept} frames of {flen} bytes (or none), holds {} bytes",
            out.rgb.len()
        ));
    }
    let k = out.small_factor;
    let slen = match (w.checked_div(k), h.checked_div(k)) {
        (Some(sw), Some(sh)) => sw * sh * 3,
        _ => 0,
    };
    if !out.small.is_empty() && (k == 0 || w % k != 0 || h % k != 0) {
        return shape(format!(
            "small_factor: expected a divisor of the {w}x{h} frame, got {k}"
        ));
    }
    if !out.small.is_empty() && out.small.len() != n_kept * slen {
        return shape(format!(
            "small must hold {n_kept} frames of {slen} bytes (or none), holds {} bytes",
            out.small.len()
        ));
    }
    // Each pad's outputs, split off so that pads can run on their own threads.
    let mut pads: Vec<PadOut<'_>> = (0..n_pads).map(|_| PadOut::default()).collect();
    for (idx, st) in out.stats.iter_mut().enumerate() {
        pads[idx % n_pads].stats.push(st);
    }
    if m > 0 {
        for (idx, mk) in out.markers.chunks_exact_mut(2 * m).enumerate() {
            pads[idx % n_pads].markers.push(mk);
        }
    }
    for (j, img) in out.rgb.chunks_exact_mut(flen).enumerate() {
        pads[j % n_pads].rgb.push(img);
    }
    if slen > 0 {
        for (j, img) in out.small.chunks_exact_mut(slen).enumerate() {
            pads[j % n_pads].small.push(img);
        }
    }
    let small_factor = k;
    type PadResult = Result<(TrackOutput, Timings), PipelineError>;
    let job = |(p, mut po): (usize, PadOut<'_>)| -> PadResult {
        let t = trackers[p];
        let mut s = renderer.scratch();
        s.set_cached_output(true);
        let mut buf = vec![0u8; flen];
        let mut state = t.new_state();
        let tm = t.n_markers();
        let mut pos = vec![[0f32; 2]; n_frames * tm];
        let mut tracked = vec![false; n_frames * tm];
        let mut kept = out.keep.iter().enumerate().peekable();
        let mut empty: [f32; 0] = [];
        let mut time = Timings::default();
        for k in 0..n_frames {
            let t0 = Instant::now();
            let idx = k * n_pads + p;
            let markers: &mut [f32] = match po.markers.get_mut(k) {
                Some(mk) => mk,
                None => &mut empty, // a gel without markers
            };
            *po.stats[k] = renderer.render_frame(
                object,
                &poses[idx],
                &grasps[p],
                key_base.wrapping_add(idx as u64),
                &mut s,
                FrameOut {
                    rgb: &mut buf,
                    markers,
                    depth: None,
                    mask: None,
                    shear: None,
                },
            );
            let t1 = Instant::now();
            let f = Frame::new(&buf, w, h, 3)?;
            t.track_next(
                &f,
                &mut state,
                &mut pos[k * tm..(k + 1) * tm],
                &mut tracked[k * tm..(k + 1) * tm],
            )?;
            let t2 = Instant::now();
            if let Some((j, _)) = kept.next_if(|(_, &kk)| kk == k) {
                if let Some(dst) = po.rgb.get_mut(j) {
                    dst.copy_from_slice(&buf);
                }
                if let Some(dst) = po.small.get_mut(j) {
                    downsample_area(&buf, w, h, small_factor, dst);
                }
            }
            time.render_s += (t1 - t0).as_secs_f64();
            time.track_s += (t2 - t1).as_secs_f64();
        }
        let t0 = Instant::now();
        let analysed = t.analyse(&pos, &tracked, n_frames, parallel);
        time.track_s += t0.elapsed().as_secs_f64();
        Ok((analysed, time))
    };
    let per_pad: Vec<(TrackOutput, Timings)> = if parallel {
        pads.into_par_iter()
            .enumerate()
            .map(job)
            .collect::<Result<_, _>>()?
    } else {
        pads.into_iter()
            .enumerate()
            .map(job)
            .collect::<Result<_, _>>()?
    };
    let mut total = Timings::default();
    let outputs = per_pad
        .into_iter()
        .map(|(o, t)| {
            total.render_s += t.render_s;
            total.track_s += t.track_s;
            o
        })
        .collect();
    Ok((outputs, total))
}

/// Where an acquisition's time went, summed over the pads (CPU time where pads ran in
/// parallel): rendering, and tracking with the analysis of the tracked frames.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub render_s: f64,
    pub track_s: f64,
}

/// One pad's share of the outputs, in time order.
#[derive(Default)]
struct PadOut<'a> {
    markers: Vec<&'a mut [f32]>,
    stats: Vec<&'a mut FrameStats>,
    rgb: Vec<&'a mut [u8]>,
    small: Vec<&'a mut [u8]>,
}

/// This crate's version.
pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

#[cfg(test)]
mod tests {
    use super::check_keep;

    /// The first index that is out of range, negative or not above the one before it is named
    /// with its position; increasing indices in range pass.
    #[test]
    fn check_keep_names_the_first_bad_index() {
        assert!(check_keep::<i64>(&[], 0).is_ok());
        assert!(check_keep(&[0i64, 2, 4], 5).is_ok());
        assert!(check_keep(&[0usize, 1, 2, 3, 4], 5).is_ok());
        let cases: [(&[i64], usize); 6] = [
            (&[0, 0], 1),
            (&[1, -1], 1),
            (&[5, -1], 0),
            (&[2, 1], 1),
            (&[-3], 0),
            (&[0, 3, 5], 2),
        ];
        for (keep, pos) in cases {
            let e = check_keep(keep, 5).unwrap_err().to_string();
            let want = format!(
                "keep: expected increasing frame indices in [0, 5), got {} at position {pos}",
                keep[pos]
            );
            assert_eq!(e, want, "{keep:?}");
        }
    }
}

//! A two-pad acquisition like the env's blocked attempts: the cuboid's face over each whole
//! pad (a pose recorded from `InsertionEnv.step`), pushed up the pad by 20 um a frame.

use contact_sim::geometry::pose_from_array;
use contact_sim::{FrameOut, FrameStats, Pose, Renderer, SensorConfig};
use marker_track::{track_acquisition, Frame, TrackOutput, Tracker, TrackerConfig};
use nalgebra::Translation3;
use tactile_pipeline::{render_and_track, Outputs};

pub struct Scene {
    pub renderer: Renderer,
    pub object: usize,
    /// Frame-major, `n_frames * 2`.
    pub poses: Vec<Pose>,
    pub grasps: Vec<Pose>,
    pub trackers: Vec<Tracker>,
    /// Frame key of the acquisition's first frame (the references took keys 0 and 1).
    pub key_base: u64,
}

pub fn scene(n_frames: usize) -> Scene {
    let renderer = Renderer::new(SensorConfig::default(), 3).unwrap();
    let object = renderer.object_index("cuboid").unwrap();
    let grasp = pose_from_array(&[
        0.00026509891961972023,
        0.05633546331767369,
        0.014347336503191123,
        0.007732195901462777,
        -0.007732195901462777,
        -0.7070645042332004,
        0.7070645042332003,
    ])
    .unwrap();
    let pressed = pose_from_array(&[
        -0.0007976161961967705,
        0.05455796413555373,
        0.014542493256391842,
        0.0004728715200691323,
        0.0015223048616591097,
        -0.7077509841110252,
        0.7064601924173144,
    ])
    .unwrap();
    let grasps = vec![grasp, Translation3::new(0.0004, 0.0, 0.0) * grasp];
    let mut poses = Vec::new();
    for k in 0..n_frames {
        for g in &grasps {
            let up = Translation3::new(0.0, -2e-5 * k as f64, 0.0);
            poses.push(up * (g * grasp.inverse()) * pressed);
        }
    }
    let mut s = renderer.scratch();
    let mut markers = vec![0f32; 2 * renderer.n_markers()];
    let (w, h) = (
        renderer.config().image_width,
        renderer.config().image_height,
    );
    let trackers = grasps
        .iter()
        .enumerate()
        .map(|(p, g)| {
            let mut rgb = vec![0u8; renderer.frame_len()];
            let out = FrameOut {
                rgb: &mut rgb,
                markers: &mut markers,
                depth: None,
                mask: None,
                shear: None,
            };
            renderer.render_frame(object, g, g, p as u64, &mut s, out);
            Tracker::from_reference(
                &Frame::new(&rgb, w, h, 3).unwrap(),
                TrackerConfig::default(),
            )
            .unwrap()
        })
        .collect();
    Scene {
        renderer,
        object,
        poses,
        grasps,
        trackers,
        key_base: 2,
    }
}

/// The path `render_and_track` replaces: `Renderer::render_batch` of the whole acquisition
/// into `b` (frames `(F, P, H, W, 3)`), then `track_acquisition` over it.
pub fn batch(sc: &Scene, b: &mut Buffers) -> Vec<TrackOutput> {
    let (rgb, markers, stats) = (&mut b.rgb, &mut b.markers, &mut b.stats);
    let r = &sc.renderer;
    let (flen, m) = (r.frame_len(), r.n_markers());
    let outs = rgb
        .chunks_exact_mut(flen)
        .zip(markers.chunks_exact_mut(2 * m))
        .map(|(rgb, markers)| FrameOut {
            rgb,
            markers,
            depth: None,
            mask: None,
            shear: None,
        })
        .collect();
    r.render_batch(
        sc.object,
        &sc.poses,
        &sc.grasps,
        sc.key_base,
        outs,
        stats,
        false,
    );
    let trackers: Vec<_> = sc.trackers.iter().collect();
    let n_frames = sc.poses.len() / sc.grasps.len();
    track_acquisition(rgb, n_frames, 3, &trackers).unwrap()
}

/// Buffers for a whole acquisition of `sc`: frames, true markers, statistics.
pub struct Buffers {
    pub rgb: Vec<u8>,
    pub markers: Vec<f32>,
    pub stats: Vec<FrameStats>,
}

pub fn buffers(sc: &Scene) -> Buffers {
    let (n, r) = (sc.poses.len(), &sc.renderer);
    Buffers {
        rgb: vec![0u8; n * r.frame_len()],
        markers: vec![0f32; n * 2 * r.n_markers()],
        stats: vec![FrameStats::default(); n],
    }
}

/// `render_and_track` of `sc` into `b`'s markers and statistics, the frames at `keep` into
/// `kept` and, downsampled by `small.1`, into `small.0`.
pub fn fused(
    sc: &Scene,
    b: &mut Buffers,
    keep: &[usize],
    kept: &mut [u8],
    small: (&mut [u8], usize),
    parallel: bool,
) -> Vec<TrackOutput> {
    let trackers: Vec<_> = sc.trackers.iter().collect();
    let out = Outputs {
        markers: &mut b.markers,
        stats: &mut b.stats,
        keep,
        rgb: kept,
        small: small.0,
        small_factor: small.1,
    };
    let r = &sc.renderer;
    render_and_track(
        r,
        sc.object,
        &sc.poses,
        &sc.grasps,
        sc.key_base,
        &trackers,
        out,
        parallel,
    )
    .unwrap()
    .0
}

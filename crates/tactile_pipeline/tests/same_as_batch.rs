//! `render_and_track` gives what rendering the whole acquisition and then tracking it gives,
//! bit for bit: the same frames (where kept), true markers, statistics and tracker outputs.

mod scene;

use contact_sim::FrameStats;
use marker_track::TrackOutput;
use tactile_pipeline::{downsample_area, render_and_track, Outputs, PipelineError};

const FRAMES: usize = 30;

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Bit-identical: the fused loop and the batch run the same per-frame render and track kernels
/// in one process, only in another order.
fn assert_same(a: &TrackOutput, b: &TrackOutput) {
    assert_eq!(bits(&a.positions), bits(&b.positions));
    assert_eq!(a.tracked, b.tracked);
    assert_eq!(bits(&a.displacement), bits(&b.displacement));
    assert_eq!(bits(&a.flow), bits(&b.flow));
    assert_eq!(
        (&a.contact, &a.slip, &a.deviating),
        (&b.contact, &b.slip, &b.deviating)
    );
    assert_eq!(bits(&a.residual), bits(&b.residual));
    assert_eq!(a.stick, b.stick);
    assert_eq!(bits(&a.rotation_deg), bits(&b.rotation_deg));
    assert_eq!(bits(&a.mean_shift), bits(&b.mean_shift));
    assert_eq!(bits(&a.divergence), bits(&b.divergence));
}

#[test]
fn fused_equals_render_then_track() {
    let sc = scene::scene(FRAMES);
    let flen = sc.renderer.frame_len();
    let mut want = scene::buffers(&sc);
    let tracked = scene::batch(&sc, &mut want);
    // The grid moves (the check would be empty otherwise).
    assert!(tracked[0].mean_shift.iter().any(|v| v.abs() > 1.0));
    let keep = [0usize, 3, 29];
    for parallel in [false, true] {
        let mut got = scene::buffers(&sc);
        let mut kept = vec![0u8; keep.len() * 2 * flen];
        let slen = 48 * 64 * 3;
        let mut small = vec![0u8; keep.len() * 2 * slen];
        let outs = scene::fused(&sc, &mut got, &keep, &mut kept, (&mut small, 10), parallel);
        assert_eq!(bits(&got.markers), bits(&want.markers));
        assert_eq!(got.stats, want.stats);
        for (j, &k) in keep.iter().enumerate() {
            for p in 0..2 {
                let frame = &want.rgb[(k * 2 + p) * flen..(k * 2 + p + 1) * flen];
                assert!(
                    kept[(j * 2 + p) * flen..(j * 2 + p + 1) * flen] == *frame,
                    "frame {k}"
                );
                let mut want_small = vec![0u8; slen];
                downsample_area(frame, 640, 480, 10, &mut want_small);
                assert!(small[(j * 2 + p) * slen..(j * 2 + p + 1) * slen] == *want_small);
            }
        }
        assert_eq!(outs.len(), 2);
        for (a, b) in outs.iter().zip(&tracked) {
            assert_same(a, b);
        }
    }
}

#[test]
fn inconsistent_sizes_are_errors_not_panics() {
    let sc = scene::scene(2);
    let r = &sc.renderer;
    let m = r.n_markers();
    let trackers: Vec<_> = sc.trackers.iter().collect();
    let run = |keep: &[usize], n_mk: usize, n_rgb: usize, n_trackers: usize| {
        let mut mk = vec![0f32; n_mk];
        let mut st = vec![FrameStats::default(); sc.poses.len()];
        let mut rgb = vec![0u8; n_rgb];
        let out = Outputs {
            markers: &mut mk,
            stats: &mut st,
            keep,
            rgb: &mut rgb,
            small: &mut [],
            small_factor: 0,
        };
        render_and_track(
            r,
            sc.object,
            &sc.poses,
            &sc.grasps,
            0,
            &trackers[..n_trackers],
            out,
            false,
        )
    };
    let full = sc.poses.len() * 2 * m;
    let flen = r.frame_len();
    assert!(run(&[], full, 0, 2).is_ok());
    // A small output whose factor does not divide the frame, or of the wrong size.
    for (factor, n) in [(7usize, 2 * (480 / 7) * (640 / 7) * 3), (10, 48 * 64 * 3)] {
        let mut mk = vec![0f32; full];
        let mut st = vec![FrameStats::default(); sc.poses.len()];
        let mut small = vec![0u8; n];
        let out = Outputs {
            markers: &mut mk,
            stats: &mut st,
            keep: &[0],
            rgb: &mut [],
            small: &mut small,
            small_factor: factor,
        };
        let res = render_and_track(
            r, sc.object, &sc.poses, &sc.grasps, 0, &trackers, out, false,
        );
        assert!(
            matches!(res, Err(PipelineError::Shape(_))),
            "factor {factor}"
        );
    }
    for res in [
        run(&[], full, 0, 1),            // one tracker for two pads
        run(&[], full - 2, 0, 2),        // markers too short
        run(&[1, 0], full, 4 * flen, 2), // keep not increasing
        run(&[2], full, 2 * flen, 2),    // keep beyond the frames
        run(&[0], full, flen, 2),        // rgb too short
    ] {
        assert!(
            matches!(res, Err(PipelineError::Shape(_))),
            "{:?}",
            res.err()
        );
    }
}

/// The block mean with OpenCV's rounding: f32 sum times 1 / k^2, ties to even.
#[test]
fn downsample_area_rounds_as_opencv() {
    let (w, h, k) = (20usize, 10usize, 10usize);
    let mut src = vec![0u8; w * h * 3];
    // Left block: channel sums 50 (0.5 -> 0), 150 (1.5 -> 2), 25,500 (255); right block: 7 each.
    for y in 0..h {
        for x in 0..w {
            let px = &mut src[(y * w + x) * 3..(y * w + x) * 3 + 3];
            if x < k {
                let one = (y * k + x < 50) as u8;
                px.copy_from_slice(&[one, one * 3, 255]);
            } else {
                px.copy_from_slice(&[7, 7, 7]);
            }
        }
    }
    let mut dst = vec![0u8; 2 * 3];
    downsample_area(&src, w, h, k, &mut dst);
    assert_eq!(dst, [0, 2, 255, 7, 7, 7]);
}

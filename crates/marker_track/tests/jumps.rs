//! A whole grid that jumps by most of a spacing between two frames (a stuck gel springing
//! back, then dragged again): the tracker must keep every in-view marker on its own place.

use marker_track::synth::{fields, SynthConfig};
use marker_track::{Frame, Tracker, TrackerConfig};

mod common;
use common::{in_view, match_reference, render_sequence};

/// Tracks `seq` (true positions per frame) from the lattice's reference frame; per frame, the
/// largest error of the tracked in-view markers, the in-view markers lost, and those flagged
/// tracked although out of view.
fn track(cfg: &SynthConfig, seq: &[Vec<[f32; 2]>], tc: TrackerConfig) -> Vec<(f32, usize)> {
    let truth0 = cfg.lattice();
    let reference = cfg.frame(&truth0);
    let frame = Frame::new(&reference, cfg.width, cfg.height, 3).unwrap();
    let tracker = Tracker::from_reference(&frame, tc).unwrap();
    // The true marker of each reference marker (the reference finds them all within 0.5 px).
    let idx = match_reference(&tracker, &truth0);
    let frames = render_sequence(cfg, seq, 200);
    let out = tracker.track(&frames, seq.len(), 3, false).unwrap();
    let m = out.n_markers;
    let mut per_frame = vec![];
    for (k, pos) in seq.iter().enumerate() {
        let (mut worst, mut lost) = (0f32, 0usize);
        for i in 0..m {
            let t = pos[idx[i]];
            if !in_view(cfg, t) {
                continue;
            }
            if !out.tracked[k * m + i] {
                lost += 1;
                continue;
            }
            let p = [
                out.positions[(k * m + i) * 2],
                out.positions[(k * m + i) * 2 + 1],
            ];
            worst = worst.max(((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt());
        }
        per_frame.push((worst, lost));
    }
    per_frame
}

/// Dragged `d` (pixels, per frame `1/drag` of it) away from rest with a gentle shear, then
/// springing back to rest in one frame, held, dragged again and springing back again.
fn drag_and_spring(p0: &[[f32; 2]], d: [f32; 2], drag: usize) -> Vec<Vec<[f32; 2]>> {
    let mut seq = vec![];
    let at = |t: f32| {
        let q = fields::shear(p0, 0.01 * t, 240.0);
        fields::translate(&q, [d[0] * t, d[1] * t])
    };
    for _ in 0..2 {
        for k in 1..=drag {
            seq.push(at(k as f32 / drag as f32));
        }
        // The jump: the whole field back to rest in one frame, then at rest.
        for _ in 0..3 {
            seq.push(p0.to_vec());
        }
    }
    seq
}

fn check(name: &str, per_frame: &[(f32, usize)]) {
    for (k, &(worst, lost)) in per_frame.iter().enumerate() {
        eprintln!("{name} frame {k}: max error {worst:.3} px, {lost} in-view lost");
    }
    for (k, &(worst, lost)) in per_frame.iter().enumerate() {
        assert!(
            worst <= 0.5,
            "{name}: frame {k}: max error {worst} px > 0.5"
        );
        assert_eq!(lost, 0, "{name}: frame {k}: {lost} in-view markers lost");
    }
}

#[test]
fn grid_springing_back_by_most_of_a_spacing_is_kept() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let s = cfg.spacing;
    // Jumps of 0.7, 0.85 and 1.0 spacing, up (as a blocked object drags the gel) and
    // sideways.
    for (name, d) in [
        ("up 0.7", [0.0, -0.7 * s]),
        ("up 0.85", [0.1 * s, -0.85 * s]),
        ("up 1.0", [0.0, -s]),
        ("side 0.8", [0.8 * s, -0.2 * s]),
    ] {
        let seq = drag_and_spring(&p0, d, 6);
        check(name, &track(&cfg, &seq, TrackerConfig::default()));
    }
}

/// Without the recovery the same sequence loses the grid (so the test above tests it).
#[test]
fn without_recovery_the_grid_is_lost() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = drag_and_spring(&p0, [0.0, -0.85 * cfg.spacing], 6);
    let tc = TrackerConfig {
        recover_jumps: false,
        ..TrackerConfig::default()
    };
    let per_frame = track(&cfg, &seq, tc);
    assert!(per_frame.iter().any(|&(w, _)| w > 0.5 * cfg.spacing));
}

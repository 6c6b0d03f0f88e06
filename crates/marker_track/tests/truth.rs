//! Tracking against known marker positions on synthetic frames.

use marker_track::synth::{fields, SynthConfig};
use marker_track::{Frame, Tracker, TrackerConfig};

mod common;
use common::{in_view, match_reference, render_sequence};

struct Errors {
    mean: f32,
    max: f32,
    lost: usize,
    n: usize,
}

/// Renders `seq` (true positions per frame), tracks it, and compares tracked markers whose true
/// position lies fully inside the image with the truth; the flags say, per marker and frame,
/// whether "tracked wholly in view" agrees with the truth.
fn run(cfg: &SynthConfig, seq: &[Vec<[f32; 2]>]) -> (Errors, Vec<bool>) {
    let truth0 = cfg.lattice();
    let reference = cfg.frame(&truth0);
    let frame = Frame::new(&reference, cfg.width, cfg.height, 3).unwrap();
    let tracker = Tracker::from_reference(&frame, TrackerConfig::default()).unwrap();
    let idx = match_reference(&tracker, &truth0);
    let frames = render_sequence(cfg, seq, 100);
    let out = tracker.track(&frames, seq.len(), 3, false).unwrap();
    let m = out.n_markers;
    let (mut sum, mut max, mut n, mut lost) = (0f32, 0f32, 0usize, 0usize);
    let mut inside_tracked = vec![];
    for (k, pos) in seq.iter().enumerate() {
        for i in 0..m {
            let t = pos[idx[i]];
            let inside = in_view(cfg, t);
            let tracked = out.tracked[k * m + i];
            // Tracked and wholly in view (markers the border cuts are tracked too, flagged
            // truncated; tests/edges.rs checks them).
            let whole = tracked && !out.truncated[k * m + i];
            inside_tracked.push(whole == inside);
            if !inside {
                // A marker out of view must be flagged, never reported at a wrong place.
                continue;
            }
            if !tracked {
                lost += 1;
                continue;
            }
            let p = [
                out.positions[(k * m + i) * 2],
                out.positions[(k * m + i) * 2 + 1],
            ];
            let e = ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt();
            sum += e;
            max = max.max(e);
            n += 1;
        }
    }
    (
        Errors {
            mean: sum / n.max(1) as f32,
            max,
            lost,
            n,
        },
        inside_tracked,
    )
}

fn ramp(n: usize, f: impl Fn(f32) -> Vec<[f32; 2]>) -> Vec<Vec<[f32; 2]>> {
    (1..=n).map(|k| f(k as f32 / n as f32)).collect()
}

fn assert_accurate(name: &str, e: &Errors) {
    eprintln!(
        "{name}: mean {:.4} px, max {:.4} px, lost {} of {}",
        e.mean,
        e.max,
        e.lost,
        e.n + e.lost
    );
    assert!(e.mean <= 0.1, "{name}: mean error {} px > 0.1", e.mean);
    assert!(e.max <= 0.5, "{name}: max error {} px > 0.5", e.max);
    assert_eq!(e.lost, 0, "{name}: {} in-view markers lost", e.lost);
}

#[test]
fn translation_is_recovered() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = ramp(10, |t| fields::translate(&p0, [7.3 * t, -4.1 * t]));
    let (e, _) = run(&cfg, &seq);
    assert_accurate("translation", &e);
}

#[test]
fn rotation_is_recovered() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = ramp(10, |t| {
        fields::rotate(&p0, [320.0, 240.0], 4f32.to_radians() * t)
    });
    let (e, _) = run(&cfg, &seq);
    assert_accurate("rotation", &e);
}

#[test]
fn shear_is_recovered() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = ramp(10, |t| fields::shear(&p0, 0.03 * t, 240.0));
    let (e, _) = run(&cfg, &seq);
    assert_accurate("shear", &e);
}

#[test]
fn local_press_is_recovered() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = ramp(8, |t| fields::press(&p0, [300.0, 250.0], 9.0 * t, 70.0));
    let (e, _) = run(&cfg, &seq);
    assert_accurate("press", &e);
}

#[test]
fn markers_leaving_the_view_are_flagged() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    // 1.5 spacings to the right over 30 frames: the right column leaves the view.
    let seq = ramp(30, |t| fields::translate(&p0, [48.0 * t, 5.0 * t]));
    let (e, flags) = run(&cfg, &seq);
    assert_accurate("leaving view", &e);
    let agree = flags.iter().filter(|&&a| a).count() as f32 / flags.len() as f32;
    assert!(
        agree > 0.99,
        "tracked flag agrees with in-view truth for {agree}"
    );
}

#[test]
fn single_dots_and_grayscale_work() {
    let cfg = SynthConfig {
        double_gap: None,
        colored: false,
        dot_radius: 4.0,
        ..SynthConfig::default()
    };
    let p0 = cfg.lattice();
    let seq = ramp(6, |t| {
        fields::rotate(&p0, [300.0, 200.0], -3f32.to_radians() * t)
    });
    let (e, _) = run(&cfg, &seq);
    assert_accurate("single dots", &e);
}

#[test]
fn no_swaps_under_large_cumulative_shear() {
    // 0.8 spacing of cumulative shear over 30 frames: the top row moves +0.4 s, the bottom
    // row -0.4 s, and one corner translates 0.8 s relative to the centre.
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let s = cfg.spacing;
    let k = 0.8 * s / (cfg.height as f32 - 2.0 * s);
    let seq = ramp(30, |t| {
        let q = fields::shear(&p0, k * t, 240.0);
        fields::translate(&q, [0.4 * s * t, 0.0])
    });
    // The scenario defeats nearest-neighbour matching to the reference: in the last frame
    // many markers lie nearer to another marker's reference position than to their own.
    let last = seq.last().unwrap();
    let swapped = last
        .iter()
        .enumerate()
        .filter(|(i, q)| {
            let own = (q[0] - p0[*i][0]).powi(2) + (q[1] - p0[*i][1]).powi(2);
            p0.iter()
                .any(|r| (q[0] - r[0]).powi(2) + (q[1] - r[1]).powi(2) < own - 1e-3)
        })
        .count();
    assert!(swapped > p0.len() / 10, "only {swapped} markers would swap");
    let (e, _) = run(&cfg, &seq);
    // A swap would show as an error of about one spacing.
    assert_accurate("shear 0.8 spacing", &e);
}

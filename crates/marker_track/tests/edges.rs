//! Markers the frame's border cuts, on synthetic frames whose grid runs off every edge with
//! known sub-pixel centres: found in the reference with centres within 0.3 px of the truth,
//! tracked while at least half of one dot is in view, flagged while out of view, and picked up
//! with their own identity when the gel brings them back.

use marker_track::synth::SynthConfig;
use marker_track::{Frame, Tracker, TrackerConfig};

#[allow(dead_code)]
mod common;
use common::render_sequence;

/// Truncated centres must lie this close to the truth (px).
const CUT_TOL: f32 = 0.3;
/// A dot centre this far inside the frame (px) is clearly in view; this far outside, clearly out.
const CLEAR: f32 = 1.0;

/// A lattice of spacing `s` through a point 1.37 px from the left and 0.79 px from the top
/// border, rotated by `deg` about it, reaching two spacings beyond every edge: markers of the
/// edge rows and columns are cut at every depth.
fn lattice_off_edges(cfg: &SynthConfig, deg: f32) -> Vec<[f32; 2]> {
    let (w, h, s) = (cfg.width as f32, cfg.height as f32, cfg.spacing);
    let (o, t) = ([1.37f32, 0.79f32], deg.to_radians());
    let n = (w.max(h) / s) as i32 + 3;
    let mut v = Vec::new();
    for r in -3..=n {
        for k in -3..=n {
            let (u, q) = (k as f32 * s, r as f32 * s);
            let p = [
                o[0] + u * t.cos() - q * t.sin(),
                o[1] + u * t.sin() + q * t.cos(),
            ];
            if p[0] > -2.0 * s && p[1] > -2.0 * s && p[0] < w + 2.0 * s && p[1] < h + 2.0 * s {
                v.push(p);
            }
        }
    }
    v
}

/// Signed depth of the deepest dot of a marker at `p` inside the frame (px; negative: its
/// nearest dot centre lies outside by that much).
fn depth_in_view(cfg: &SynthConfig, p: [f32; 2]) -> f32 {
    let (w, h) = ((cfg.width - 1) as f32, (cfg.height - 1) as f32);
    let g = cfg.double_gap.map_or(0.0, |g| 0.5 * g);
    let dots: &[f32] = if g > 0.0 { &[-1.0, 1.0] } else { &[0.0] };
    dots.iter()
        .map(|&s| {
            let (x, y) = (p[0] + s * g, p[1]);
            x.min(w - x).min(y).min(h - y)
        })
        .fold(f32::MIN, f32::max)
}

fn configs() -> Vec<(&'static str, SynthConfig)> {
    vec![
        ("double dots 640x480", SynthConfig::default()),
        (
            "single dots 640x480",
            SynthConfig {
                double_gap: None,
                dot_radius: 4.0,
                ..SynthConfig::default()
            },
        ),
        (
            "small single dots 320x240",
            SynthConfig {
                width: 320,
                height: 240,
                spacing: 30.0,
                double_gap: None,
                dot_radius: 2.5,
                ..SynthConfig::default()
            },
        ),
    ]
}

/// Nearest truth index to `p` and its distance.
fn nearest(truth: &[[f32; 2]], p: [f32; 2]) -> (usize, f32) {
    truth
        .iter()
        .enumerate()
        .map(|(j, q)| (j, ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

#[test]
fn reference_finds_cut_markers_at_their_true_centres() {
    for (name, cfg) in configs() {
        let mut cut_total = 0;
        for deg in [0.0f32, 1.5, -2.5] {
            let truth = lattice_off_edges(&cfg, deg);
            let img = cfg.frame(&truth);
            let f = Frame::new(&img, cfg.width, cfg.height, 3).unwrap();
            let t = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
            let r = t.reference();
            let mut found = vec![false; truth.len()];
            let (mut n_cut, mut worst) = (0, 0f32);
            for (i, p) in r.positions.iter().enumerate() {
                let (j, d) = nearest(&truth, *p);
                assert!(
                    d < 0.5 * cfg.spacing,
                    "{name} {deg}: marker at {p:?} is no marker"
                );
                found[j] = true;
                if r.cut[i] {
                    n_cut += 1;
                    worst = worst.max(d);
                    assert!(
                        d <= CUT_TOL,
                        "{name} {deg}: cut marker at {p:?} is {d} px from its centre {:?}",
                        truth[j]
                    );
                } else {
                    assert!(d <= 0.2, "{name} {deg}: whole marker {d} px off");
                }
            }
            eprintln!(
                "{name} {deg} deg: {} markers, {n_cut} cut, worst cut {worst:.3} px",
                r.positions.len()
            );
            for (j, q) in truth.iter().enumerate() {
                let depth = depth_in_view(&cfg, *q);
                if depth >= CLEAR {
                    assert!(
                        found[j],
                        "{name} {deg}: marker at {q:?} ({depth} px in) missed"
                    );
                } else if depth <= -CLEAR {
                    assert!(!found[j], "{name} {deg}: marker at {q:?} is out of view");
                }
            }
            cut_total += n_cut;
        }
        assert!(cut_total >= 10, "{name}: only {cut_total} cut markers");
    }
}

#[test]
fn shear_across_the_border_keeps_every_marker() {
    for (name, cfg) in configs() {
        let truth0 = lattice_off_edges(&cfg, 1.0);
        let img = cfg.frame(&truth0);
        let f = Frame::new(&img, cfg.width, cfg.height, 3).unwrap();
        let t = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        let refp = t.reference().positions.clone();
        let idx: Vec<usize> = refp.iter().map(|p| nearest(&truth0, *p).0).collect();
        // A shear that carries the top rows right and the bottom rows left by up to 0.7
        // spacing, and everything down by 0.5 spacing, then back: markers cross every border
        // both ways.
        let (w, h, s) = (cfg.width as f32, cfg.height as f32, cfg.spacing);
        let n = 24;
        let seq: Vec<Vec<[f32; 2]>> = (1..=n)
            .map(|k| {
                let a = (std::f32::consts::PI * k as f32 / n as f32).sin();
                truth0
                    .iter()
                    .map(|p| {
                        let u = (0.5 * h - p[1]) / (0.5 * h);
                        [p[0] + 0.7 * s * a * u, p[1] + 0.5 * s * a * (p[0] / w)]
                    })
                    .collect()
            })
            .collect();
        let frames = render_sequence(&cfg, &seq, 300);
        let out = t.track(&frames, n, 3, false).unwrap();
        let m = out.n_markers;
        let (mut left, mut back, mut worst_cut, mut cut_n) = (0, 0, 0f32, 0);
        for (k, pos) in seq.iter().enumerate() {
            for i in 0..m {
                let q = pos[idx[i]];
                let depth = depth_in_view(&cfg, q);
                let tracked = out.tracked[k * m + i];
                let p = [
                    out.positions[(k * m + i) * 2],
                    out.positions[(k * m + i) * 2 + 1],
                ];
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                if depth >= CLEAR {
                    assert!(
                        tracked,
                        "{name} frame {k}: marker {i} at {q:?} ({depth:.1} px in view) lost"
                    );
                    let tol = if out.truncated[k * m + i] {
                        cut_n += 1;
                        worst_cut = worst_cut.max(d);
                        CUT_TOL
                    } else {
                        0.3
                    };
                    assert!(
                        d <= tol,
                        "{name} frame {k}: marker {i} {d} px from its truth {q:?}"
                    );
                } else if depth <= -CLEAR {
                    assert!(
                        !tracked,
                        "{name} frame {k}: marker {i} out of view ({depth:.1} px) tracked"
                    );
                    left += 1;
                }
            }
        }
        // Markers that left came back: in the last frames every marker clearly in view is
        // tracked at its own place (the checks above), among them those that were out.
        for i in 0..m {
            let was_out = (0..n).any(|k| !out.tracked[k * m + i]);
            if was_out && out.tracked[(n - 1) * m + i] {
                back += 1;
            }
        }
        eprintln!(
            "{name}: {m} markers, {left} marker-frames out of view, {back} markers back, \
             {cut_n} cut marker-frames, worst cut {worst_cut:.3} px"
        );
        assert!(
            left > 0 && back > 0 && cut_n > 0,
            "{name}: the shear crosses no border"
        );
    }
}

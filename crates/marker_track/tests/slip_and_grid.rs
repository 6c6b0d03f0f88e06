//! Detection, grid indices and slip decisions on synthetic frames with known fields.

use marker_track::slip::detect_slip;
use marker_track::synth::{fields, SynthConfig};
use marker_track::{detect, grid, Frame, Tracker, TrackerConfig};

fn reference(cfg: &SynthConfig) -> (Vec<[f32; 2]>, Vec<u8>) {
    let p0 = cfg.lattice();
    let img = cfg.frame(&p0);
    (p0, img)
}

#[test]
fn detection_finds_every_marker_and_merges_double_dots() {
    let cfg = SynthConfig::default();
    let (p0, img) = reference(&cfg);
    let f = Frame::new(&img, cfg.width, cfg.height, 3).unwrap();
    let det = detect(&f, &TrackerConfig::default()).unwrap();
    assert_eq!(det.markers.len(), p0.len(), "one marker per double dot");
    // Each marker spans both dots (merged as a pair, or fused by the threshold already).
    let gap = cfg.double_gap.unwrap();
    for b in &det.markers {
        assert!(
            (b.x1 - b.x0) as f32 >= gap,
            "marker at ({}, {}) holds one dot",
            b.x,
            b.y
        );
    }
    assert!(
        (det.spacing - cfg.spacing).abs() < 0.5,
        "spacing {}",
        det.spacing
    );
    // Without merging, the dots the threshold kept apart stay separate blobs.
    let single = TrackerConfig {
        double_dots: Some(false),
        ..TrackerConfig::default()
    };
    let det1 = detect(&f, &single).unwrap();
    assert_eq!(det1.markers.len(), p0.len() + det.merged_pairs);
}

#[test]
fn grid_rows_and_cols_match_the_lattice() {
    let cfg = SynthConfig::default();
    let (p0, img) = reference(&cfg);
    // A slightly rotated and curved lattice (barrel-like) keeps consistent indices.
    let c = [320.0, 240.0];
    let curved: Vec<[f32; 2]> = fields::rotate(&p0, c, 5f32.to_radians())
        .iter()
        .map(|p| {
            let d = [p[0] - c[0], p[1] - c[1]];
            let k = 1.0 - 2e-7 * (d[0] * d[0] + d[1] * d[1]);
            [c[0] + k * d[0], c[1] + k * d[1]]
        })
        .collect();
    for (pts, name) in [(p0.clone(), "regular"), (curved, "curved")] {
        let img2 = if name == "regular" {
            img.clone()
        } else {
            cfg.frame(&pts)
        };
        let f = Frame::new(&img2, cfg.width, cfg.height, 3).unwrap();
        let t = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        let r = t.reference();
        let ncols = ((cfg.width as f32 - cfg.spacing) / cfg.spacing) as i32 + 1;
        for (i, p) in r.positions.iter().enumerate() {
            // The true lattice index of the nearest true marker.
            let j = pts
                .iter()
                .enumerate()
                .min_by(|a, b| {
                    let da = (a.1[0] - p[0]).powi(2) + (a.1[1] - p[1]).powi(2);
                    let db = (b.1[0] - p[0]).powi(2) + (b.1[1] - p[1]).powi(2);
                    da.total_cmp(&db)
                })
                .unwrap()
                .0 as i32;
            let (tr, tc) = (j / ncols, j % ncols);
            assert!(
                r.rows[i] >= 0 && r.cols[i] >= 0,
                "{name}: marker {i} unplaced"
            );
            // Indices are defined up to an offset; compare differences to marker 0's.
            let j0 = pts
                .iter()
                .enumerate()
                .min_by(|a, b| {
                    let q = r.positions[0];
                    let da = (a.1[0] - q[0]).powi(2) + (a.1[1] - q[1]).powi(2);
                    let db = (b.1[0] - q[0]).powi(2) + (b.1[1] - q[1]).powi(2);
                    da.total_cmp(&db)
                })
                .unwrap()
                .0 as i32;
            assert_eq!(
                (r.rows[i] - r.rows[0], r.cols[i] - r.cols[0]),
                (tr - j0 / ncols, tc - j0 % ncols),
                "{name}: marker {i}"
            );
        }
    }
}

/// A GelSlim 2.0-like view: the lattice seen in perspective (a keystone: rows at the top 0.6
/// times as wide and as far apart as at the bottom, columns converging by up to 25 degrees),
/// plus spurious blobs off the grid. Every lattice marker gets its true (row, col) up to an
/// offset, and no grid cell is given twice.
#[test]
fn grid_follows_a_perspective_view() {
    let (nr, nc) = (18usize, 22usize);
    let mut pts = Vec::new();
    let mut truth = Vec::new();
    for r in 0..nr {
        for c in 0..nc {
            // v in [0, 1] down the view; the scale grows from 0.6 at the top to 1 at the bottom,
            // and rows are spaced by the local scale.
            let v = r as f32 / (nr - 1) as f32;
            let y = 20.0 + 12.0 * (0.6 * r as f32 + 0.2 * (r * r) as f32 / (nr - 1) as f32);
            let s = 0.6 + 0.4 * v;
            let x = 213.0 + s * 12.0 * (c as f32 - (nc - 1) as f32 / 2.0);
            pts.push([x, y]);
            truth.push((r as i32, c as i32));
        }
    }
    // Spurious blobs off the lattice (dust, the sensor's edge).
    for (k, q) in [[3.0f32, 5.0], [420.0, 300.0], [100.5, 26.0], [330.0, 150.3]]
        .iter()
        .enumerate()
    {
        pts.push([q[0] + k as f32 * 0.1, q[1]]);
        truth.push((-1, -1));
    }
    // The spacing the detector would measure: the median nearest-neighbour distance.
    let spacing = 10.0;
    let nbrs = grid::neighbors(&pts, spacing);
    let (rows, cols) = grid::rows_cols(&pts, &nbrs, spacing);
    let lattice = nr * nc;
    let i0 = (0..lattice).find(|&i| rows[i] >= 0).unwrap();
    let mut cells = std::collections::HashSet::new();
    for i in 0..pts.len() {
        if rows[i] >= 0 {
            assert!(
                cells.insert((rows[i], cols[i])),
                "cell of marker {i} given twice"
            );
        }
    }
    for i in 0..lattice {
        assert!(rows[i] >= 0, "lattice marker {i} at {:?} unplaced", pts[i]);
        assert_eq!(
            (rows[i] - rows[i0], cols[i] - cols[i0]),
            (truth[i].0 - truth[i0].0, truth[i].1 - truth[i0].1),
            "marker {i} at {:?}",
            pts[i]
        );
    }
}

fn track_field(cfg: &SynthConfig, seq: &[Vec<[f32; 2]>]) -> marker_track::TrackOutput {
    track_field_with(cfg, seq, TrackerConfig::default())
}

fn track_field_with(
    cfg: &SynthConfig,
    seq: &[Vec<[f32; 2]>],
    tc: TrackerConfig,
) -> marker_track::TrackOutput {
    let (_, img) = reference(cfg);
    let f = Frame::new(&img, cfg.width, cfg.height, 3).unwrap();
    let t = Tracker::from_reference(&f, tc).unwrap();
    let mut frames = Vec::new();
    for (k, p) in seq.iter().enumerate() {
        frames.extend(
            SynthConfig {
                seed: 7 + k as u64,
                ..cfg.clone()
            }
            .frame(p),
        );
    }
    t.track(&frames, seq.len(), 3, true).unwrap()
}

#[test]
fn rigid_motion_never_slips() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq: Vec<_> = (1..=15)
        .map(|k| {
            let t = k as f32 / 15.0;
            let q = fields::rotate(&p0, [250.0, 260.0], 3f32.to_radians() * t);
            fields::translate(&q, [6.0 * t, -3.0 * t])
        })
        .collect();
    let out = track_field(&cfg, &seq);
    assert!(out.contact[14], "a 6 px shift is contact");
    for k in 0..15 {
        assert!(
            !out.slip[k],
            "frame {k}: rigid motion reported as slip ({} deviating)",
            out.deviating[k]
        );
        assert!(
            out.deviating[k] < 3,
            "frame {k}: {} deviating",
            out.deviating[k]
        );
    }
    // The summaries recover the rigid motion.
    assert!(
        (out.rotation_deg[14] - 3.0).abs() < 0.05,
        "rotation {}",
        out.rotation_deg[14]
    );
}

#[test]
fn partial_slip_is_detected() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    // The object drags the gel 6 px to the right; the markers in the left third slip and keep
    // only 40% of the motion: that region deviates from the stick region's rigid fit by 3.6 px.
    let seq: Vec<_> = (1..=15)
        .map(|k| {
            let t = k as f32 / 15.0;
            p0.iter()
                .map(|p| {
                    let f = if p[0] < 213.0 { 0.4 } else { 1.0 };
                    [p[0] + 6.0 * t * f, p[1] + 1.0 * t * f]
                })
                .collect()
        })
        .collect();
    let out = track_field(&cfg, &seq);
    let m = out.n_markers;
    assert!(
        out.slip[14],
        "partial slip not detected ({} deviating)",
        out.deviating[14]
    );
    // The deviating markers are those of the slipping third.
    let slipping = p0.iter().filter(|p| p[0] < 213.0).count() as u32;
    assert!(
        out.deviating[14].abs_diff(slipping) <= 2,
        "{} deviating, {} slipping",
        out.deviating[14],
        slipping
    );
    // Early frames move less than the thresholds and are not slip.
    assert!(!out.slip[0]);
    let stick = out.stick[14 * m..15 * m].iter().filter(|&&s| s).count();
    assert!(stick as u32 + out.deviating[14] <= m as u32 && stick > m / 2);
}

#[test]
fn slip_decision_on_exact_positions() {
    let cfg = TrackerConfig::default();
    let p0 = SynthConfig::default().lattice();
    let tracked = vec![true; p0.len()];
    let rigid = fields::translate(&fields::rotate(&p0, [300.0, 200.0], 0.05), [2.0, 1.0]);
    let d = detect_slip(&p0, &rigid, &tracked, &cfg);
    assert!(d.contact && !d.slip && d.deviating == 0);
    assert!((d.fit.theta - 0.05).abs() < 1e-4);
    // Exactly slip_count markers off by 2 px: slip; one fewer: no slip.
    let mut moved = rigid.clone();
    for p in moved.iter_mut().take(cfg.slip_count) {
        p[0] += 2.0;
    }
    assert!(detect_slip(&p0, &moved, &tracked, &cfg).slip);
    moved[0][0] -= 2.0;
    let d = detect_slip(&p0, &moved, &tracked, &cfg);
    assert!(!d.slip && d.deviating as usize == cfg.slip_count - 1);
    // No motion: no contact.
    let d = detect_slip(&p0, &p0, &tracked, &cfg);
    assert!(!d.contact && !d.slip);
}

#[test]
fn flow_field_matches_a_translation() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let seq = vec![fields::translate(&p0, [2.5, -1.5])];
    let out = track_field(&cfg, &seq);
    let (gh, gw) = out.flow_grid;
    assert_eq!(out.flow.len(), gh * gw * 2);
    for c in out.flow.chunks(2) {
        assert!(
            (c[0] - 2.5).abs() < 0.1 && (c[1] + 1.5).abs() < 0.1,
            "flow {c:?}"
        );
    }
    assert!((out.mean_shift[0] - 2.5).abs() < 0.05);
    assert!(out.divergence[0].abs() < 1e-3);
}

#[test]
fn divergence_of_a_uniform_expansion() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let c = [319.5, 239.5];
    let seq = vec![p0
        .iter()
        .map(|p| [c[0] + 1.01 * (p[0] - c[0]), c[1] + 1.01 * (p[1] - c[1])])
        .collect::<Vec<_>>()];
    let out = track_field(&cfg, &seq);
    // x and y each stretch by 1 %: divergence 0.02.
    assert!(
        (out.divergence[0] - 0.02).abs() < 0.002,
        "{}",
        out.divergence[0]
    );
}

#[test]
fn grasp_indentation_is_not_slip_but_is_against_the_reference() {
    // The grasp presses the gel (a non-rigid radial field) from the first frame on; then the
    // object and the gel stuck to it translate rigidly by 4 px.
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let pressed = fields::press(&p0, [320.0, 240.0], 12.0, 60.0);
    let seq: Vec<_> = (0..10)
        .map(|k| fields::translate(&pressed, [0.4 * k as f32, 0.0]))
        .collect();
    let since_first = track_field(&cfg, &seq);
    assert!(since_first.contact.iter().all(|&c| c));
    assert!(
        !since_first.slip.iter().any(|&s| s),
        "{:?}",
        since_first.deviating
    );
    let vs_reference = track_field_with(
        &cfg,
        &seq,
        TrackerConfig {
            slip_since_first: false,
            ..TrackerConfig::default()
        },
    );
    assert!(vs_reference.slip[9], "{:?}", vs_reference.deviating);
}

#[test]
fn unequal_dots_of_a_pair_do_not_bias_the_centre() {
    // The right dot is 30 % lighter than the left one; the marker is still the midpoint.
    let cfg = SynthConfig {
        pair_ratio: 0.7,
        ..SynthConfig::default()
    };
    let (p0, img) = reference(&cfg);
    let f = Frame::new(&img, cfg.width, cfg.height, 3).unwrap();
    let err = |tc: TrackerConfig| -> f32 {
        let t = Tracker::from_reference(&f, tc).unwrap();
        let r = &t.reference().positions;
        r.iter()
            .map(|p| {
                p0.iter()
                    .map(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
                    .fold(f32::MAX, f32::min)
            })
            .sum::<f32>()
            / r.len() as f32
    };
    let equal = err(TrackerConfig::default());
    let by_mass = err(TrackerConfig {
        double_dots: Some(false),
        ..TrackerConfig::default()
    });
    assert!(equal < 0.1, "midpoint estimate is {equal} px off");
    assert!(
        by_mass > 0.3,
        "the mass-weighted centre should be biased, is {by_mass} px off"
    );
}

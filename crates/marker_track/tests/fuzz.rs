//! Property tests: odd inputs give a clear result or error, never a panic.

use marker_track::synth::{fields, Rng, SynthConfig};
use marker_track::{detect, Frame, TrackError, Tracker, TrackerConfig};
use proptest::prelude::*;

fn noise(w: usize, h: usize, c: usize, seed: u64) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    (0..w * h * c)
        .map(|_| (rng.next_u64() & 0xff) as u8)
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_noise_never_panics(w in 16usize..220, h in 16usize..180, gray in any::<bool>(), seed in any::<u64>()) {
        let c = if gray { 1 } else { 3 };
        let img = noise(w, h, c, seed);
        let f = Frame::new(&img, w, h, c).unwrap();
        let cfg = TrackerConfig::default();
        let det = detect(&f, &cfg).unwrap();
        prop_assert!(det.spacing.is_finite());
        match Tracker::from_reference(&f, cfg) {
            Ok(t) => {
                // Tracking more noise must give finite positions and a flag per marker.
                let frames: Vec<u8> = (0..3).flat_map(|k| noise(w, h, c, seed ^ (k + 1))).collect();
                let out = t.track(&frames, 3, c, false).unwrap();
                prop_assert!(out.positions.iter().all(|v| v.is_finite()));
                prop_assert!(out.flow.iter().all(|v| v.is_finite()));
                prop_assert_eq!(out.tracked.len(), 3 * t.n_markers());
            }
            Err(TrackError::NoMarkers(_)) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn constant_frames_have_no_markers(w in 16usize..300, h in 16usize..300, v in any::<u8>()) {
        let img = vec![v; w * h * 3];
        let f = Frame::new(&img, w, h, 3).unwrap();
        let det = detect(&f, &TrackerConfig::default()).unwrap();
        prop_assert_eq!(det.markers.len(), 0);
        let is_no_markers = matches!(
            Tracker::from_reference(&f, TrackerConfig::default()),
            Err(TrackError::NoMarkers(_))
        );
        prop_assert!(is_no_markers);
    }

    #[test]
    fn random_shifts_of_a_real_lattice_track_without_panic(dx in -40f32..40.0, dy in -40f32..40.0) {
        let cfg = SynthConfig { width: 200, height: 150, spacing: 20.0, dot_radius: 2.5, double_gap: Some(5.0), ..SynthConfig::default() };
        let p0 = cfg.lattice();
        let img = cfg.frame(&p0);
        let f = Frame::new(&img, 200, 150, 3).unwrap();
        let t = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        // A sudden jump (any size): markers are found or flagged lost, all finite.
        let frame = cfg.frame(&fields::translate(&p0, [dx, dy]));
        let out = t.track(&frame, 1, 3, false).unwrap();
        prop_assert!(out.positions.iter().all(|v| v.is_finite()));
        if dx.abs() < 3.0 && dy.abs() < 3.0 {
            // Small jumps stay within the search window: nearly all markers found.
            let found = out.tracked.iter().filter(|&&x| x).count();
            prop_assert!(found * 10 >= t.n_markers() * 8, "{} of {} found", found, t.n_markers());
        }
    }
}

#[test]
fn tiny_and_mismatched_frames_are_errors() {
    let one = [0u8; 3];
    assert!(matches!(
        Frame::new(&one, 1, 1, 3),
        Err(TrackError::InvalidFrame(_))
    ));
    let img = vec![0u8; 20 * 20 * 3];
    assert!(matches!(
        Frame::new(&img, 20, 20, 2),
        Err(TrackError::InvalidFrame(_))
    ));
    assert!(matches!(
        Frame::new(&img, 21, 20, 3),
        Err(TrackError::InvalidFrame(_))
    ));
    let cfg = SynthConfig {
        width: 160,
        height: 120,
        spacing: 16.0,
        dot_radius: 2.0,
        double_gap: None,
        ..SynthConfig::default()
    };
    let r = cfg.frame(&cfg.lattice());
    let t = Tracker::from_reference(
        &Frame::new(&r, 160, 120, 3).unwrap(),
        TrackerConfig::default(),
    )
    .unwrap();
    // Wrong byte count for the declared frames, and frames of another size.
    assert!(matches!(
        t.track(&r[..100], 1, 3, false),
        Err(TrackError::ShapeMismatch(_))
    ));
    let other = vec![128u8; 100 * 100 * 3];
    assert!(matches!(
        t.track(&other, 1, 3, false),
        Err(TrackError::ShapeMismatch(_))
    ));
    // Zero frames: an empty, valid result.
    let out = t.track(&[], 0, 3, false).unwrap();
    assert_eq!(out.n_frames, 0);
    // A bad config is an error, not a panic.
    let bad = TrackerConfig {
        dark_threshold: 1.5,
        ..TrackerConfig::default()
    };
    assert!(matches!(
        detect(&Frame::new(&r, 160, 120, 3).unwrap(), &bad),
        Err(TrackError::InvalidConfig(_))
    ));
    let bad = TrackerConfig {
        flow_grid: (0, 4),
        ..TrackerConfig::default()
    };
    assert!(matches!(
        Tracker::from_reference(&Frame::new(&r, 160, 120, 3).unwrap(), bad),
        Err(TrackError::InvalidConfig(_))
    ));
}

#[test]
fn smallest_and_largest_supported_sizes_track() {
    for (w, h, s) in [(160usize, 120usize, 12.0f32), (1280, 960, 64.0)] {
        let cfg = SynthConfig {
            width: w,
            height: h,
            spacing: s,
            dot_radius: s / 9.0,
            double_gap: Some(s / 4.0),
            ..SynthConfig::default()
        };
        let p0 = cfg.lattice();
        let r = cfg.frame(&p0);
        let t =
            Tracker::from_reference(&Frame::new(&r, w, h, 3).unwrap(), TrackerConfig::default())
                .unwrap();
        assert_eq!(t.n_markers(), p0.len(), "{w}x{h}: all markers found");
        let frame = cfg.frame(&fields::translate(&p0, [0.1 * s, 0.05 * s]));
        let out = t.track(&frame, 1, 3, false).unwrap();
        let found = out.tracked.iter().filter(|&&x| x).count();
        assert!(
            found + 2 * (w / s as usize) >= p0.len(),
            "{w}x{h}: {found} of {} found",
            p0.len()
        );
        assert!(
            (out.mean_shift[0] - 0.1 * s).abs() < 0.1,
            "{w}x{h}: mean shift {:?}",
            &out.mean_shift
        );
    }
}

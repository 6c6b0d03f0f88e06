//! A sequence tracked chunk by chunk gives the results of one call over all its frames.

use marker_track::synth::{fields, SynthConfig};
use marker_track::{Frame, TrackOutput, Tracker, TrackerConfig};

/// Every field of `o`, floats as bits (residuals hold NaN), for exact comparison.
fn bits(o: &TrackOutput) -> Vec<Vec<u64>> {
    let f = |v: &[f32]| v.iter().map(|x| x.to_bits() as u64).collect::<Vec<_>>();
    let b = |v: &[bool]| v.iter().map(|&x| x as u64).collect::<Vec<_>>();
    vec![
        f(&o.positions),
        b(&o.tracked),
        b(&o.truncated),
        f(&o.displacement),
        f(&o.flow),
        b(&o.contact),
        b(&o.slip),
        o.deviating.iter().map(|&x| x as u64).collect(),
        f(&o.residual),
        b(&o.stick),
        f(&o.rotation_deg),
        f(&o.mean_shift),
        f(&o.divergence),
    ]
}

/// Concatenates per-chunk outputs frame-wise.
fn concat(parts: &[TrackOutput]) -> TrackOutput {
    let mut o = TrackOutput {
        n_markers: parts[0].n_markers,
        flow_grid: parts[0].flow_grid,
        ..TrackOutput::default()
    };
    for p in parts {
        o.n_frames += p.n_frames;
        o.positions.extend(&p.positions);
        o.tracked.extend(&p.tracked);
        o.truncated.extend(&p.truncated);
        o.displacement.extend(&p.displacement);
        o.flow.extend(&p.flow);
        o.contact.extend(&p.contact);
        o.slip.extend(&p.slip);
        o.deviating.extend(&p.deviating);
        o.residual.extend(&p.residual);
        o.stick.extend(&p.stick);
        o.rotation_deg.extend(&p.rotation_deg);
        o.mean_shift.extend(&p.mean_shift);
        o.divergence.extend(&p.divergence);
    }
    o
}

#[test]
fn chunks_match_one_call() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let reference = cfg.frame(&p0);
    let f = Frame::new(&reference, cfg.width, cfg.height, 3).unwrap();
    // A press that grows, then a drag of part of the pad (slip against the first frame), and
    // markers pushed out of the view.
    let n = 17;
    let mut seq = Vec::new();
    for k in 0..n {
        let t = (k + 1) as f32 / n as f32;
        let q = fields::press(&p0, [300.0, 240.0], 5.0 * t, 60.0);
        let q: Vec<[f32; 2]> = q
            .iter()
            .map(|p| {
                let drag = if p[0] > 400.0 { 9.0 * t } else { 2.0 * t };
                [p[0] + drag, p[1] - 1.5 * t]
            })
            .collect();
        let c = SynthConfig {
            seed: 40 + k as u64,
            ..cfg.clone()
        };
        seq.extend(c.frame(&q));
    }
    for since_first in [true, false] {
        let tc = TrackerConfig {
            slip_since_first: since_first,
            ..TrackerConfig::default()
        };
        let tracker = Tracker::from_reference(&f, tc).unwrap();
        let whole = tracker.track(&seq, n, 3, false).unwrap();
        assert!(whole.slip.iter().any(|&s| s), "the scene slips");
        // Markers reach the border: some are cut by it (their centres fitted) or lost.
        let whole_in_view = |k: usize| whole.tracked[k] && !whole.truncated[k];
        assert!(
            (0..whole.tracked.len()).any(|k| !whole_in_view(k)),
            "markers leave the view"
        );
        let fsize = cfg.width * cfg.height * 3;
        for chunk in [1usize, 3, 7, n] {
            let mut state = tracker.new_state();
            let mut parts = Vec::new();
            for start in (0..n).step_by(chunk) {
                let end = (start + chunk).min(n);
                let part = tracker
                    .track_chunk(
                        &seq[start * fsize..end * fsize],
                        end - start,
                        3,
                        &mut state,
                        chunk % 2 == 1,
                    )
                    .unwrap();
                parts.push(part);
            }
            assert_eq!(state.frames_done, n);
            assert!(
                bits(&concat(&parts)) == bits(&whole),
                "chunks of {chunk} (slip since first {since_first}) differ from one call"
            );
        }
        // Frame by frame (`track_next`), then analysed: the same positions and outputs.
        let m = tracker.n_markers();
        let mut state = tracker.new_state();
        let (mut pos, mut tracked) = (vec![[0f32; 2]; n * m], vec![false; n * m]);
        for k in 0..n {
            let fk = Frame::new(&seq[k * fsize..(k + 1) * fsize], cfg.width, cfg.height, 3);
            tracker
                .track_next(
                    &fk.unwrap(),
                    &mut state,
                    &mut pos[k * m..(k + 1) * m],
                    &mut tracked[k * m..(k + 1) * m],
                )
                .unwrap();
        }
        let stepped = tracker.analyse(&pos, &tracked, n, false);
        assert!(
            bits(&stepped) == bits(&whole),
            "frame by frame differs from one call"
        );
    }
}

#[test]
fn chunk_errors() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let reference = cfg.frame(&p0);
    let f = Frame::new(&reference, cfg.width, cfg.height, 3).unwrap();
    let tracker = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
    let mut state = tracker.new_state();
    // A buffer that is not a whole number of frames.
    assert!(tracker
        .track_chunk(&reference[..100], 1, 3, &mut state, false)
        .is_err());
    // A state of another tracker (other marker count).
    let small = SynthConfig {
        width: 320,
        height: 240,
        spacing: 20.0,
        dot_radius: 2.5,
        double_gap: Some(5.0),
        ..SynthConfig::default()
    };
    let sref = small.frame(&small.lattice());
    let other = Tracker::from_reference(
        &Frame::new(&sref, 320, 240, 3).unwrap(),
        TrackerConfig::default(),
    )
    .unwrap();
    let mut foreign = other.new_state();
    assert!(tracker
        .track_chunk(&reference, 1, 3, &mut foreign, false)
        .is_err());
    // A state of another tracker with as many markers (a mirrored reference).
    let mirrored: Vec<u8> = (0..cfg.height)
        .flat_map(|y| {
            let row = &reference[y * cfg.width * 3..(y + 1) * cfg.width * 3];
            row.chunks_exact(3)
                .rev()
                .flatten()
                .copied()
                .collect::<Vec<u8>>()
        })
        .collect();
    let twin = Tracker::from_reference(
        &Frame::new(&mirrored, cfg.width, cfg.height, 3).unwrap(),
        TrackerConfig::default(),
    )
    .unwrap();
    assert_eq!(twin.n_markers(), tracker.n_markers());
    let mut theirs = twin.new_state();
    assert!(tracker
        .track_chunk(&reference, 1, 3, &mut theirs, false)
        .is_err());
    // The same refusals frame by frame, and positions of the wrong length.
    let m = tracker.n_markers();
    let (mut cur, mut tr) = (vec![[0f32; 2]; m], vec![false; m]);
    assert!(tracker
        .track_next(&f, &mut foreign, &mut cur, &mut tr)
        .is_err());
    assert!(tracker
        .track_next(&f, &mut theirs, &mut cur, &mut tr)
        .is_err());
    let mut fresh = tracker.new_state();
    assert!(tracker
        .track_next(&f, &mut fresh, &mut cur[..m - 1], &mut tr)
        .is_err());
    // Nothing was consumed by the failed calls.
    assert_eq!(state.frames_done, 0);
    let ok = tracker
        .track_chunk(&reference, 1, 3, &mut state, false)
        .unwrap();
    assert!(ok.tracked.iter().all(|&t| t));
    assert_eq!(state.frames_done, 1);
}

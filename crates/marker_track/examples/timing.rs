//! Quick timing of detection and tracking on synthetic 640x480 frames:
//! `cargo run --release -p marker_track --example timing [stream N | cached N]`
//! (`stream`: N passes over 30 uncached frames; `cached`: N frames, the same one; both for
//! comparing CPU time with `/usr/bin/time` on a shared machine). Criterion benches are in
//! `benches/`.

use marker_track::synth::{fields, SynthConfig};
use marker_track::{detect, Frame, Tracker, TrackerConfig};
use std::time::Instant;

fn main() {
    let cfg = SynthConfig::default();
    let p0 = cfg.lattice();
    let reference = cfg.frame(&p0);
    if std::env::args().nth(1).as_deref() == Some("stream") {
        // Tracking of 30 different frames (not in cache), for CPU-time comparisons.
        let f = Frame::new(&reference, 640, 480, 3).unwrap();
        let tracker = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        let mut frames = Vec::new();
        for k in 0..30 {
            let c = SynthConfig {
                seed: k,
                ..cfg.clone()
            };
            frames.extend(c.frame(&fields::translate(&p0, [0.2 * k as f32, 0.1 * k as f32])));
        }
        let n: usize = std::env::args()
            .nth(2)
            .and_then(|a| a.parse().ok())
            .unwrap_or(100);
        let t = Instant::now();
        for _ in 0..n {
            std::hint::black_box(tracker.track_positions(&frames, 30, 3).unwrap());
        }
        let dt = t.elapsed().as_secs_f64() / (n * 30) as f64;
        println!("stream: {:.1} us/frame wall", dt * 1e6);
        return;
    }
    if std::env::args().nth(1).as_deref() == Some("cached") {
        // Only tracking of one cached frame, for instruction counts (`perf stat`).
        let f = Frame::new(&reference, 640, 480, 3).unwrap();
        let tracker = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        let n: usize = std::env::args()
            .nth(2)
            .and_then(|a| a.parse().ok())
            .unwrap_or(2000);
        for _ in 0..n {
            std::hint::black_box(tracker.track_positions(&reference, 1, 3).unwrap());
        }
        return;
    }
    let f = Frame::new(&reference, 640, 480, 3).unwrap();
    let tc = TrackerConfig::default();
    let n = 200;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(detect(&f, &tc).unwrap());
    }
    println!(
        "detect: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(marker_track::detect::Background::estimate(&f, 8));
    }
    println!(
        "  background: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let bg = marker_track::detect::Background::estimate(&f, 8);
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(marker_track::detect::components(&f, &bg, 0.18));
    }
    println!(
        "  components: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t = Instant::now();
    let tracker = Tracker::from_reference(&f, tc.clone()).unwrap();
    println!("from_reference: {:.3} ms", t.elapsed().as_secs_f64() * 1e3);
    println!(
        "markers {} window {:?} half {:?}",
        tracker.n_markers(),
        tracker.window(),
        tracker.reference().half_size
    );
    let mut frames = Vec::new();
    for k in 0..30 {
        let c = SynthConfig {
            seed: k,
            ..cfg.clone()
        };
        frames.extend(c.frame(&fields::translate(&p0, [0.2 * k as f32, 0.1 * k as f32])));
    }
    let reps = 20;
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(tracker.track_positions(&frames[..921600], 1, 3).unwrap());
    }
    let dt = t.elapsed().as_secs_f64() / reps as f64;
    println!("same frame repeatedly (cached): {:.1} us/frame", dt * 1e6);
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(tracker.track_positions(&frames, 30, 3).unwrap());
    }
    let dt = t.elapsed().as_secs_f64() / (reps * 30) as f64;
    println!(
        "track positions: {:.1} us/frame = {:.0} fps",
        dt * 1e6,
        1.0 / dt
    );
    let (pos, tr) = tracker.track_positions(&frames, 30, 3).unwrap();
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(tracker.analyse(&pos, &tr, 30, false));
    }
    let dt = t.elapsed().as_secs_f64() / (reps * 30) as f64;
    println!("analyse: {:.1} us/frame", dt * 1e6);
}

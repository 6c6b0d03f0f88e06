//! Quick timing of detection and tracking on synthetic 640x480 frames:
//! `cargo run --release -p marker_track --example timing [MODE]`, MODE one of
//! `stream N` (N passes over 30 uncached frames), `cached N` (N tracks of the same frame),
//! `detect N` (N detections of the reference frame, wall and CPU time), `file PATH N` (N passes
//! of `track_acquisition` over a raw dump of 2 reference frames then 30 x 2 frames, 640x480 RGB,
//! as the env renders them; wall and CPU time) and `dump PATH` (positions and tracked flags of
//! 30 field frames as raw bytes, to compare two builds). CPU time is for comparisons on a shared
//! machine. Criterion benches are in `benches/`.

use marker_track::synth::{fields, SynthConfig};
use marker_track::{detect, Frame, Tracker, TrackerConfig};
use std::time::Instant;

/// CPU time of this process in seconds, all threads (Linux: `/proc/self/task/*/schedstat`),
/// for comparisons on a shared machine; 0 where unavailable.
fn cpu_s() -> f64 {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    dir.filter_map(|e| e.ok())
        .filter_map(|e| std::fs::read_to_string(e.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .sum::<f64>()
        * 1e-9
}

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
    if std::env::args().nth(1).as_deref() == Some("dump") {
        // Positions and tracked flags of 30 frames of a rotation, translation and press, as
        // raw f32 / u8 bytes in the file named by the next argument (to compare builds).
        let f = Frame::new(&reference, 640, 480, 3).unwrap();
        let tracker = Tracker::from_reference(&f, TrackerConfig::default()).unwrap();
        let mut frames = Vec::new();
        for k in 0..30 {
            let t = (k + 1) as f32 / 30.0;
            let q = fields::rotate(&p0, [320.0, 240.0], 2f32.to_radians() * t);
            let q = fields::press(
                &fields::translate(&q, [5.0 * t, -2.0 * t]),
                [300.0, 250.0],
                6.0 * t,
                70.0,
            );
            let c = SynthConfig {
                seed: 100 + k,
                ..cfg.clone()
            };
            frames.extend(c.frame(&q));
        }
        let (pos, tr) = tracker.track_positions(&frames, 30, 3).unwrap();
        let mut out: Vec<u8> = pos
            .iter()
            .flat_map(|p| [p[0].to_le_bytes(), p[1].to_le_bytes()])
            .flatten()
            .collect();
        out.extend(tr.iter().map(|&t| t as u8));
        std::fs::write(std::env::args().nth(2).expect("dump PATH"), out).unwrap();
        return;
    }
    if std::env::args().nth(1).as_deref() == Some("detect") {
        // Only detection of the reference frame, N times (for profiles).
        let f = Frame::new(&reference, 640, 480, 3).unwrap();
        let n: usize = std::env::args()
            .nth(2)
            .and_then(|a| a.parse().ok())
            .unwrap_or(200);
        let tc = TrackerConfig::default();
        let (t, c) = (Instant::now(), cpu_s());
        for _ in 0..n {
            std::hint::black_box(detect(&f, &tc).unwrap());
        }
        println!(
            "detect: {:.3} ms wall, {:.3} ms CPU",
            t.elapsed().as_secs_f64() * 1e3 / n as f64,
            (cpu_s() - c) * 1e3 / n as f64
        );
        return;
    }
    if std::env::args().nth(1).as_deref() == Some("file") {
        let path = std::env::args().nth(2).expect("file PATH N");
        let n: usize = std::env::args()
            .nth(3)
            .and_then(|a| a.parse().ok())
            .unwrap_or(100);
        let data = std::fs::read(path).expect("read the dump");
        let fsize = 640 * 480 * 3;
        let t0 = Tracker::from_reference(
            &Frame::new(&data[..fsize], 640, 480, 3).unwrap(),
            TrackerConfig::default(),
        )
        .unwrap();
        let t1 = Tracker::from_reference(
            &Frame::new(&data[fsize..2 * fsize], 640, 480, 3).unwrap(),
            TrackerConfig::default(),
        )
        .unwrap();
        let acq = &data[2 * fsize..];
        std::hint::black_box(marker_track::track_acquisition(acq, 30, 3, &[&t0, &t1]).unwrap());
        let (t, c) = (Instant::now(), cpu_s());
        for _ in 0..n {
            std::hint::black_box(marker_track::track_acquisition(acq, 30, 3, &[&t0, &t1]).unwrap());
        }
        let dt = t.elapsed().as_secs_f64() / n as f64;
        let dc = (cpu_s() - c) / n as f64;
        println!(
            "acquisition: {:.3} ms wall, {:.3} ms CPU",
            dt * 1e3,
            dc * 1e3
        );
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

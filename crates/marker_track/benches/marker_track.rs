//! Criterion benches on synthetic 640x480 GelSlim-like frames (300 double-dot markers):
//! full-frame detection, reference building, tracking one frame, and a 30-frame x 2-sensor
//! acquisition. Run with `cargo bench -p marker_track`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use marker_track::synth::{fields, SynthConfig};
use marker_track::{detect, track_acquisition, Frame, Tracker, TrackerConfig};
use std::hint::black_box;

fn frames(cfg: &SynthConfig, n: usize) -> (Vec<u8>, Vec<u8>) {
    let p0 = cfg.lattice();
    let reference = cfg.frame(&p0);
    let mut seq = Vec::new();
    for k in 0..n {
        let t = k as f32 / n as f32;
        let q = fields::rotate(&p0, [320.0, 240.0], 2f32.to_radians() * t);
        let c = SynthConfig {
            seed: 10 + k as u64,
            ..cfg.clone()
        };
        seq.extend(c.frame(&fields::translate(&q, [5.0 * t, -2.0 * t])));
    }
    (reference, seq)
}

fn bench(c: &mut Criterion) {
    let cfg = SynthConfig::default();
    let (reference, seq) = frames(&cfg, 30);
    let f = Frame::new(&reference, 640, 480, 3).unwrap();
    let tc = TrackerConfig::default();
    c.bench_function("detect_640x480", |b| {
        b.iter(|| detect(black_box(&f), &tc).unwrap())
    });
    c.bench_function("from_reference_640x480", |b| {
        b.iter(|| Tracker::from_reference(black_box(&f), tc.clone()).unwrap())
    });
    let tracker = Tracker::from_reference(&f, tc.clone()).unwrap();
    let mut g = c.benchmark_group("track");
    g.throughput(Throughput::Elements(30));
    g.bench_function("positions_30_frames_1_core", |b| {
        b.iter(|| tracker.track_positions(black_box(&seq), 30, 3).unwrap())
    });
    g.bench_function("full_30_frames_1_core", |b| {
        b.iter(|| tracker.track(black_box(&seq), 30, 3, false).unwrap())
    });
    g.finish();
    // Acquisition (F, S, H, W, 3): interleave the sequence with a copy for sensor 1.
    let fsize = 640 * 480 * 3;
    let mut acq = Vec::with_capacity(2 * seq.len());
    for k in 0..30 {
        acq.extend_from_slice(&seq[k * fsize..(k + 1) * fsize]);
        acq.extend_from_slice(&seq[k * fsize..(k + 1) * fsize]);
    }
    let trackers = [&tracker, &tracker];
    let mut g = c.benchmark_group("acquisition");
    g.throughput(Throughput::Elements(60));
    g.bench_function("30x2_parallel", |b| {
        b.iter(|| track_acquisition(black_box(&acq), 30, 3, &trackers).unwrap())
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);

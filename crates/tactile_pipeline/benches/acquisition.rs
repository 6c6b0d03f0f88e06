//! Criterion bench of one two-pad, 30-frame acquisition (the env's full-pad cuboid), rendered
//! then tracked (the batch path) and tracked in cache (`render_and_track`):
//! `cargo bench -p tactile_pipeline`. `cargo run --release -p tactile_pipeline --example fused`
//! times the two alternately, as a ratio.

#[path = "../tests/scene.rs"]
mod scene;

use contact_sim::FrameStats;
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use tactile_pipeline::{render_and_track, Outputs};

fn benches(c: &mut Criterion) {
    let sc = scene::scene(30);
    let r = &sc.renderer;
    let (flen, m) = (r.frame_len(), r.n_markers());
    let trackers: Vec<_> = sc.trackers.iter().collect();
    let mut rgb = vec![0u8; sc.poses.len() * flen];
    let mut markers = vec![0f32; sc.poses.len() * 2 * m];
    let mut stats = vec![FrameStats::default(); sc.poses.len()];
    let mut group = c.benchmark_group("acquisition_2x30_cuboid");
    group.sample_size(10);
    group.bench_function("render_then_track", |b| {
        b.iter(|| black_box(scene::batch(&sc, &mut rgb, &mut markers, &mut stats)))
    });
    group.bench_function("render_and_track", |b| {
        b.iter(|| {
            let out = Outputs {
                markers: &mut markers,
                stats: &mut stats,
                keep: &[],
                rgb: &mut [],
            };
            black_box(
                render_and_track(
                    r,
                    sc.object,
                    &sc.poses,
                    &sc.grasps,
                    sc.key_base,
                    &trackers,
                    out,
                    false,
                )
                .unwrap(),
            )
        })
    });
    group.finish();
}

criterion_group!(acquisition, benches);
criterion_main!(acquisition);

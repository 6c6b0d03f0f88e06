//! Criterion bench of one two-pad, 30-frame acquisition (the env's full-pad cuboid), rendered
//! then tracked (the batch path) and tracked in cache (`render_and_track`):
//! `cargo bench -p tactile_pipeline`. `cargo run --release -p tactile_pipeline --example fused`
//! times the two alternately, as a ratio.

#[path = "../tests/scene.rs"]
mod scene;

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let sc = scene::scene(30);
    let mut b = scene::buffers(&sc);
    let mut group = c.benchmark_group("acquisition_2x30_cuboid");
    group.sample_size(10);
    group.bench_function("render_then_track", |it| {
        it.iter(|| black_box(scene::batch(&sc, &mut b)))
    });
    group.bench_function("render_and_track", |it| {
        it.iter(|| black_box(scene::fused(&sc, &mut b, &[], &mut [], (&mut [], 0), false)))
    });
    group.finish();
}

criterion_group!(acquisition, benches);
criterion_main!(acquisition);

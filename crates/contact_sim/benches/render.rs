//! Criterion benches of the renderer: `cargo bench -p contact_sim`.

use contact_sim::geometry::rasterize_depth;
use contact_sim::{FrameOut, FrameStats, Pose, Renderer, SensorConfig};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::hint::black_box;

/// The cylinder on its side pressed 1 mm (a strip over the whole pad height), sheared.
fn poses() -> (Pose, Pose) {
    let q = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let grasp = Isometry3::from_parts(Translation3::new(0.0, -0.06, 0.0175 - 0.001), q);
    let pose = Isometry3::translation(0.0003, 0.0002, 0.0) * grasp;
    (pose, grasp)
}

fn benches(c: &mut Criterion) {
    let r = Renderer::new(SensorConfig::default(), 0).unwrap();
    let obj = r.object_index("cylinder").unwrap();
    let (pose, grasp) = poses();
    let mut s = r.scratch();
    let mut rgb = vec![0u8; r.frame_len()];
    let mut mk = vec![0f32; r.n_markers() * 2];
    // Two poses 1 nm apart in turn: a repeated pose would reuse the scratch's geometry.
    let two = [pose, Isometry3::translation(1e-9, 0.0, 0.0) * pose];
    c.bench_function("frame_640x480_cylinder_strip", |b| {
        let mut key = 0;
        b.iter(|| {
            key += 1;
            black_box(r.render_frame(
                obj,
                &two[key as usize % 2],
                &grasp,
                key,
                &mut s,
                FrameOut {
                    rgb: &mut rgb,
                    markers: &mut mk,
                    depth: None,
                    mask: None,
                    shear: None,
                },
            ))
        })
    });
    c.bench_function("reference_frame_640x480", |b| {
        b.iter(|| r.reference_frame(black_box(3), &mut rgb))
    });
    let mut d = vec![0f32; r.grid.nx * r.grid.ny];
    let mut z = d.clone();
    c.bench_function("depth_cylinder_strip", |b| {
        b.iter(|| {
            d.iter_mut().for_each(|v| *v = 0.0);
            black_box(rasterize_depth(
                r.model(obj),
                &pose,
                &r.grid,
                &mut d,
                &mut z,
            ))
        })
    });
    let all: Vec<Pose> = (0..60)
        .map(|k| Isometry3::translation(5e-6 * k as f64, 0.0, 0.0) * grasp)
        .collect();
    let grasps = [grasp, grasp];
    let mut big = vec![0u8; 60 * r.frame_len()];
    let mut bigm = vec![0f32; 60 * r.n_markers() * 2];
    let mut st = vec![FrameStats::default(); 60];
    let mut group = c.benchmark_group("acquisition_30x2");
    group.sample_size(10);
    for parallel in [false, true] {
        group.bench_function(if parallel { "parallel" } else { "one_core" }, |b| {
            b.iter(|| {
                let outs: Vec<FrameOut<'_>> = big
                    .chunks_mut(r.frame_len())
                    .zip(bigm.chunks_mut(r.n_markers() * 2))
                    .map(|(rgb, markers)| FrameOut {
                        rgb,
                        markers,
                        depth: None,
                        mask: None,
                        shear: None,
                    })
                    .collect();
                r.render_batch(obj, &all, &grasps, 0, outs, &mut st, parallel);
            })
        });
    }
    group.finish();
}

criterion_group!(render, benches);
criterion_main!(render);

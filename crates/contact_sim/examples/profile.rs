//! Times the stages of one frame: `cargo run --release -p contact_sim --example profile`.
//! `SCENE=cuboid` renders the env's typical frame instead of the strip: the cuboid's face over
//! the whole pad, slightly tilted and sheared (a pose recorded from `InsertionEnv.step`);
//! `SCENE=small` a small patch (the hexagon's edge). `BUFFERS=60` writes 60 output frames in turn.
use contact_sim::geometry::{patch_stats, pose_from_array, rasterize_depth};
use contact_sim::{FrameOut, Renderer, SensorConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::time::Instant;

/// This thread's CPU time (ns) from `/proc/thread-self/schedstat` (Linux), if available: on a
/// shared machine it is not inflated by time-slicing as wall time is.
fn cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn main() {
    let r = Renderer::new(SensorConfig::default(), 0).unwrap();
    let scene = std::env::var("SCENE").unwrap_or_default();
    let (cuboid, small) = (scene == "cuboid", scene == "small");
    let obj = r
        .object_index(if cuboid {
            "cuboid"
        } else if small {
            "hexagon"
        } else {
            "cylinder"
        })
        .unwrap();
    let q = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let (pose, grasp) = if cuboid {
        (
            pose_from_array(&[
                -0.0007976161961967705,
                0.05455796413555373,
                0.014542493256391842,
                0.0004728715200691323,
                0.0015223048616591097,
                -0.7077509841110252,
                0.7064601924173144,
            ])
            .unwrap(),
            pose_from_array(&[
                0.00026509891961972023,
                0.05633546331767369,
                0.014347336503191123,
                0.007732195901462777,
                -0.007732195901462777,
                -0.7070645042332004,
                0.7070645042332003,
            ])
            .unwrap(),
        )
    } else if small {
        // The hexagon's edge pressed 0.3 mm at 20 deg (20.8 mm^2), as in the Python bench.
        let p = pose_from_array(&[
            -0.020521208599540125,
            0.05638155724715452,
            0.019907259421636923,
            0.696364240320019,
            0.6963642403200189,
            0.12278780396897282,
            0.12278780396897285,
        ])
        .unwrap();
        (p, p)
    } else {
        (
            Isometry3::from_parts(Translation3::new(0.0003, -0.06, 0.0175 - 0.001), q),
            Isometry3::from_parts(Translation3::new(0.0, -0.06, 0.0175 - 0.001), q),
        )
    };
    let mut s = r.scratch();
    let mut rgb = vec![0u8; r.frame_len()];
    // BUFFERS=60: write each frame to the next of 60 output frames (55 MB, as an acquisition
    // does) instead of one that stays in cache.
    let nbuf: usize = std::env::var("BUFFERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let mut bufs = vec![0u8; r.frame_len() * nbuf.max(1)];
    let mut mk = vec![0f32; r.n_markers() * 2];
    let n: u64 = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let t = Instant::now();
    let c0 = cpu_ns();
    // Every frame a slightly different pose (0 or 1 nm apart), as in a real acquisition: a
    // repeated pose would reuse the scratch's geometry and time only the noise and markers.
    let poses = [pose, Isometry3::translation(1e-9, 0.0, 0.0) * pose];
    for k in 0..n {
        r.render_frame(
            obj,
            &poses[k as usize % 2],
            &grasp,
            k,
            &mut s,
            FrameOut {
                rgb: bufs
                    .chunks_exact_mut(r.frame_len())
                    .nth(k as usize % nbuf.max(1))
                    .unwrap(),
                markers: &mut mk,
                depth: None,
                mask: None,
                shear: None,
            },
        );
    }
    let wall = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    match (c0, cpu_ns()) {
        (Some(a), Some(b)) => println!(
            "frame: {:.3} ms wall, {:.3} CPU-ms",
            wall,
            (b - a) as f64 * 1e-6 / n as f64
        ),
        _ => println!("frame: {wall:.3} ms wall"),
    }
    if std::env::var("ONLY_FRAME").is_ok() {
        return;
    }
    let t = Instant::now();
    let _ = Renderer::new(SensorConfig::default(), 1).unwrap();
    println!("Renderer::new: {:.3} ms", t.elapsed().as_secs_f64() * 1e3);
    let t = Instant::now();
    let _models: Vec<_> = contact_sim::catalogue()
        .into_iter()
        .map(contact_sim::ObjectModel::new)
        .collect();
    println!(
        "of which the object models: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    let t = Instant::now();
    for k in 0..n {
        r.reference_frame(k, &mut rgb);
    }
    println!(
        "reference frame (background + noise + markers): {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t = Instant::now();
    for k in 0..n {
        r.copy_background(k, &mut rgb);
    }
    println!(
        "background + noise: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let pos: Vec<[f64; 2]> = r
        .ref_markers_px
        .iter()
        .map(|p| [p[0] as f64 + 0.3, p[1] as f64])
        .collect();
    let t = Instant::now();
    for _ in 0..n {
        r.draw_markers(&pos, &mut rgb);
    }
    println!(
        "markers: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let mut d = vec![0f32; r.grid.nx * r.grid.ny];
    let mut z = d.clone();
    let t = Instant::now();
    for _ in 0..n {
        d.iter_mut().for_each(|v| *v = 0.0);
        let b = rasterize_depth(r.model(obj), &pose, &r.grid, &mut d, &mut z);
        std::hint::black_box(patch_stats(&d, &r.grid, b, &r.cfg));
    }
    println!(
        "depth: {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}

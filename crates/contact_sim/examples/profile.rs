//! Times the stages of one frame: `cargo run --release -p contact_sim --example profile`.
use contact_sim::geometry::{patch_stats, rasterize_depth};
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
    let obj = r.object_index("cylinder").unwrap();
    let q = UnitQuaternion::from_euler_angles(-std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let pose = Isometry3::from_parts(Translation3::new(0.0003, -0.06, 0.0175 - 0.001), q);
    let grasp = Isometry3::from_parts(Translation3::new(0.0, -0.06, 0.0175 - 0.001), q);
    let mut s = r.scratch();
    let mut rgb = vec![0u8; r.frame_len()];
    let mut mk = vec![0f32; r.n_markers() * 2];
    let n: u64 = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let t = Instant::now();
    let c0 = cpu_ns();
    for k in 0..n {
        r.render_frame(
            obj,
            &pose,
            &grasp,
            k,
            &mut s,
            FrameOut {
                rgb: &mut rgb,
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

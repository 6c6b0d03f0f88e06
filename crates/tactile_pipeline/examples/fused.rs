//! Times one two-pad acquisition of 30 frames (the env's blocked cuboid), the batch path
//! (render 60 frames to memory, then track them) against `render_and_track` (each frame
//! tracked while in cache; none kept), interleaved so that the machine's drift cancels:
//! `cargo run --release -p tactile_pipeline --example fused` (`N=` rounds, default 40).

#[path = "../tests/scene.rs"]
mod scene;

use std::time::Instant;

fn main() {
    let n: usize = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let sc = scene::scene(30);
    let mut b = scene::buffers(&sc);
    let (mut t_batch, mut t_fused) = (Vec::new(), Vec::new());
    for _ in 0..n {
        let t = Instant::now();
        let a = scene::batch(&sc, &mut b);
        t_batch.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let f = scene::fused(&sc, &mut b, &[], &mut [], (&mut [], 0), false);
        t_fused.push(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(a[0].tracked, f[0].tracked);
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (b, f) = (med(&mut t_batch), med(&mut t_fused));
    println!("batch (render to memory, then track): {b:.2} ms per acquisition (median of {n})");
    println!(
        "render_and_track (tracked in cache):  {f:.2} ms ({:.2}x)",
        b / f
    );
}

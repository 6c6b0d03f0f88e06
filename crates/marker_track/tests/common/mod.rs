//! Shared scaffolding of the tracking tests on synthetic frames.

use marker_track::synth::SynthConfig;
use marker_track::Tracker;

/// Index of the true marker nearest to each reference marker (the reference must find them all).
pub fn match_reference(tracker: &Tracker, truth: &[[f32; 2]]) -> Vec<usize> {
    let refp = &tracker.reference().positions;
    refp.iter()
        .map(|p| {
            let (mut best, mut bd) = (0, f32::MAX);
            for (j, q) in truth.iter().enumerate() {
                let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                if d < bd {
                    bd = d;
                    best = j;
                }
            }
            assert!(
                bd.sqrt() < 0.5,
                "reference marker at {p:?} is {} px from truth",
                bd.sqrt()
            );
            best
        })
        .collect()
}

/// The frames of `seq` (true positions per frame), frame k with noise seed `seed0 + k`.
pub fn render_sequence(cfg: &SynthConfig, seq: &[Vec<[f32; 2]>], seed0: u64) -> Vec<u8> {
    let mut frames = Vec::new();
    for (k, pos) in seq.iter().enumerate() {
        let c = SynthConfig {
            seed: seed0 + k as u64,
            ..cfg.clone()
        };
        frames.extend(c.frame(pos));
    }
    frames
}

/// Whether a marker at true position `t` lies fully inside the image (with 1.5 px margin).
pub fn in_view(cfg: &SynthConfig, t: [f32; 2]) -> bool {
    let (hx, hy) = cfg.half_size();
    t[0] - hx - 1.5 >= 0.0
        && t[1] - hy - 1.5 >= 0.0
        && t[0] + hx + 1.5 <= (cfg.width - 1) as f32
        && t[1] + hy + 1.5 <= (cfg.height - 1) as f32
}

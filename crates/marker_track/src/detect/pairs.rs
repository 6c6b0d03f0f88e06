//! Pairing of double dots: GelSlim 3.0 prints each marker as two dots side by side.

use super::Blob;
use crate::knn::{median, PointGrid};

/// Merges mutual-nearest pairs of dots much closer than the lattice spacing and of similar size
/// (GelSlim 3.0 prints each marker as two dots). Returns the markers and the merged pair count.
pub fn merge_double_dots(blobs: &[Blob], w: usize, h: usize) -> (Vec<Blob>, usize) {
    if blobs.len() < 3 {
        return (blobs.to_vec(), 0);
    }
    let pts: Vec<[f32; 2]> = blobs.iter().map(|b| [b.x, b.y]).collect();
    let cell = ((w * h) as f32 / pts.len() as f32).sqrt().max(1.0);
    let grid = PointGrid::new(&pts, cell);
    let nn: Vec<Vec<(usize, f32)>> = (0..pts.len())
        .map(|i| grid.k_nearest(pts[i], 2, Some(i)))
        .collect();
    // Lattice spacing seen by a dot: the distance to its nearest dot other than its partner.
    let mut second: Vec<f32> = nn.iter().filter(|v| v.len() == 2).map(|v| v[1].1).collect();
    let lattice = median(&mut second);
    let mut used = vec![false; blobs.len()];
    let mut out = Vec::with_capacity(blobs.len());
    let mut pairs = 0;
    for i in 0..blobs.len() {
        if used[i] {
            continue;
        }
        let mut merged = false;
        if let Some(&(j, d)) = nn[i].first() {
            let mutual = nn[j].first().map(|x| x.0) == Some(i);
            let (ai, aj) = (blobs[i].area as f32, blobs[j].area as f32);
            if mutual && !used[j] && d < 0.45 * lattice && ai.max(aj) <= 3.0 * ai.min(aj) {
                let (a, b) = (blobs[i], blobs[j]);
                let m = a.mass + b.mass;
                out.push(Blob {
                    x: (a.x * a.mass + b.x * b.mass) / m,
                    y: (a.y * a.mass + b.y * b.mass) / m,
                    mass: m,
                    area: a.area + b.area,
                    x0: a.x0.min(b.x0),
                    y0: a.y0.min(b.y0),
                    x1: a.x1.max(b.x1),
                    y1: a.y1.max(b.y1),
                    border: a.border || b.border,
                    dots: 2,
                });
                used[i] = true;
                used[j] = true;
                pairs += 1;
                merged = true;
            }
        }
        if !merged {
            used[i] = true;
            out.push(blobs[i]);
        }
    }
    (out, pairs)
}

//! The marker lattice of a reference frame: neighbour lists and grid rows / columns.
//!
//! Rows and columns are found by walking the neighbour graph from the central marker: a step
//! along a vector close to the column direction (the lattice direction nearest the x axis)
//! adds one column, a step close to the other direction adds one row. Steps are classified
//! locally, so gently curved grids (lens distortion) keep consistent indices.

use crate::knn::PointGrid;

/// Neighbours of every marker: the up-to-8 nearest within `1.6 * spacing`.
pub fn neighbors(pts: &[[f32; 2]], spacing: f32) -> Vec<Vec<u32>> {
    let grid = PointGrid::new(pts, spacing.max(1.0));
    (0..pts.len())
        .map(|i| {
            let mut v: Vec<(usize, f32)> = Vec::new();
            grid.for_each_within(pts[i], 1.6 * spacing, |j, d2| {
                if j != i {
                    v.push((j, d2));
                }
            });
            v.sort_by(|a, b| a.1.total_cmp(&b.1));
            v.truncate(8);
            v.into_iter().map(|(j, _)| j as u32).collect()
        })
        .collect()
}

/// The two principal lattice directions (unit vectors): `(column step, row step)`; the column
/// step points to +x, the row step to +y. Falls back to the image axes.
pub fn lattice_directions(
    pts: &[[f32; 2]],
    nbrs: &[Vec<u32>],
    spacing: f32,
) -> ([f32; 2], [f32; 2]) {
    const BINS: usize = 180;
    let mut hist = [0f32; BINS];
    for (i, list) in nbrs.iter().enumerate() {
        for &j in list {
            let v = [
                pts[j as usize][0] - pts[i][0],
                pts[j as usize][1] - pts[i][1],
            ];
            let len = (v[0] * v[0] + v[1] * v[1]).sqrt();
            if len < 0.7 * spacing || len > 1.3 * spacing {
                continue;
            }
            let a = v[1].atan2(v[0]).rem_euclid(std::f32::consts::PI);
            hist[((a / std::f32::consts::PI * BINS as f32) as usize).min(BINS - 1)] += 1.0;
        }
    }
    let smooth: Vec<f32> = (0..BINS)
        .map(|b| (0..7).map(|k| hist[(b + BINS + k - 3) % BINS]).sum())
        .collect();
    let peak = |exclude: Option<usize>| -> Option<usize> {
        (0..BINS)
            .filter(|&b| match exclude {
                None => true,
                Some(e) => {
                    let d = (b as i32 - e as i32).rem_euclid(BINS as i32);
                    d.min(BINS as i32 - d) >= 30
                }
            })
            .max_by(|&a, &b| smooth[a].total_cmp(&smooth[b]))
            .filter(|&b| smooth[b] > 0.0)
    };
    let angle = |b: usize| (b as f32 + 0.5) / BINS as f32 * std::f32::consts::PI;
    let (Some(b1), Some(b2)) = (peak(None), peak(peak(None))) else {
        return ([1.0, 0.0], [0.0, 1.0]);
    };
    let mut d1 = [angle(b1).cos(), angle(b1).sin()];
    let mut d2 = [angle(b2).cos(), angle(b2).sin()];
    // Column step: the direction closer to the x axis.
    if d1[0].abs() < d2[0].abs() {
        std::mem::swap(&mut d1, &mut d2);
    }
    if d1[0] < 0.0 {
        d1 = [-d1[0], -d1[1]];
    }
    if d2[1] < 0.0 {
        d2 = [-d2[0], -d2[1]];
    }
    (d1, d2)
}

/// Grid (row, column) of every marker, both starting at 0; -1 for markers the walk from the
/// central marker does not reach.
pub fn rows_cols(pts: &[[f32; 2]], nbrs: &[Vec<u32>], spacing: f32) -> (Vec<i32>, Vec<i32>) {
    let n = pts.len();
    let mut row = vec![i32::MIN; n];
    let mut col = vec![i32::MIN; n];
    if n == 0 {
        return (vec![], vec![]);
    }
    let (ex, ey) = lattice_directions(pts, nbrs, spacing);
    let cx = pts.iter().map(|p| p[0]).sum::<f32>() / n as f32;
    let cy = pts.iter().map(|p| p[1]).sum::<f32>() / n as f32;
    let cos_tol = 25f32.to_radians().cos();
    let mut visited = vec![false; n];
    let mut queue = std::collections::VecDeque::new();
    // Walk every connected part, the one holding the central marker first.
    let mut seeds: Vec<usize> = (0..n).collect();
    seeds.sort_by(|&a, &b| {
        let da = (pts[a][0] - cx).powi(2) + (pts[a][1] - cy).powi(2);
        let db = (pts[b][0] - cx).powi(2) + (pts[b][1] - cy).powi(2);
        da.total_cmp(&db)
    });
    let mut first = true;
    for &seed in &seeds {
        if visited[seed] {
            continue;
        }
        if !first {
            // Isolated pieces keep -1: their indices cannot be tied to the main grid.
            visited[seed] = true;
            continue;
        }
        first = false;
        visited[seed] = true;
        row[seed] = 0;
        col[seed] = 0;
        queue.push_back(seed);
        while let Some(i) = queue.pop_front() {
            for &j in &nbrs[i] {
                let j = j as usize;
                if visited[j] {
                    continue;
                }
                let v = [pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]];
                let len = (v[0] * v[0] + v[1] * v[1]).sqrt();
                if len < 0.6 * spacing || len > 1.4 * spacing {
                    continue;
                }
                let cx_ = (v[0] * ex[0] + v[1] * ex[1]) / len;
                let cy_ = (v[0] * ey[0] + v[1] * ey[1]) / len;
                let step = if cx_ >= cos_tol {
                    (0, 1)
                } else if cx_ <= -cos_tol {
                    (0, -1)
                } else if cy_ >= cos_tol {
                    (1, 0)
                } else if cy_ <= -cos_tol {
                    (-1, 0)
                } else {
                    continue;
                };
                visited[j] = true;
                row[j] = row[i] + step.0;
                col[j] = col[i] + step.1;
                queue.push_back(j);
            }
        }
    }
    let rmin = row
        .iter()
        .filter(|&&r| r != i32::MIN)
        .min()
        .copied()
        .unwrap_or(0);
    let cmin = col
        .iter()
        .filter(|&&c| c != i32::MIN)
        .min()
        .copied()
        .unwrap_or(0);
    for r in row.iter_mut() {
        *r = if *r == i32::MIN { -1 } else { *r - rmin };
    }
    for c in col.iter_mut() {
        *c = if *c == i32::MIN { -1 } else { *c - cmin };
    }
    (row, col)
}

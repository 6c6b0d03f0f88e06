//! The marker lattice of a reference frame: neighbour lists and grid rows / columns.
//!
//! Rows and columns are found by walking the neighbour graph from the central marker: a step
//! close to the local column step (along the lattice direction nearest the x axis) adds one
//! column, a step close to the local row step adds one row. Each marker the walk reaches
//! carries its own pair of steps, those of the marker it was reached from with the step just
//! taken in place of the matching one, so the expected steps follow a grid whose spacing and
//! directions change across the image (lens curvature, the perspective of a GelSlim 2.0 view).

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

/// The step from marker `i` to the neighbour closest to `spacing` along the unit direction `d`
/// (within 25 degrees and 0.6 to 1.4 spacings), or `spacing * d` where there is none.
fn seed_step(pts: &[[f32; 2]], nbrs: &[u32], i: usize, d: [f32; 2], spacing: f32) -> [f32; 2] {
    let cos_tol = 25f32.to_radians().cos();
    let mut best: Option<(f32, [f32; 2])> = None;
    for &j in nbrs {
        let j = j as usize;
        let v = [pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]];
        let len = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if len < 0.6 * spacing || len > 1.4 * spacing {
            continue;
        }
        let c = (v[0] * d[0] + v[1] * d[1]) / len;
        for (sign, cc) in [(1f32, c), (-1.0, -c)] {
            if cc >= cos_tol {
                let err = (len - spacing).abs();
                if best.is_none_or(|b| err < b.0) {
                    best = Some((err, [sign * v[0], sign * v[1]]));
                }
            }
        }
    }
    best.map(|b| b.1)
        .unwrap_or([spacing * d[0], spacing * d[1]])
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
    // A step matches an expected step `e` when it differs from it by at most this fraction
    // of |e| (a 20 degree turn, or 35 % in length).
    const TOL: f32 = 0.35;
    // Per marker reached: the expected column step and row step there.
    let mut basis = vec![[[0f32; 2]; 2]; n];
    let mut visited = vec![false; n];
    // Grid cells taken: a step into a taken cell (a spurious blob, or a path that miscounted
    // where the grid breaks off) is not followed, so each (row, col) holds one marker.
    let mut taken = std::collections::HashSet::new();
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
        taken.insert((0, 0));
        basis[seed] = [
            seed_step(pts, &nbrs[seed], seed, ex, spacing),
            seed_step(pts, &nbrs[seed], seed, ey, spacing),
        ];
        queue.push_back(seed);
        while let Some(i) = queue.pop_front() {
            let [bx, by] = basis[i];
            for &j in &nbrs[i] {
                let j = j as usize;
                if visited[j] {
                    continue;
                }
                let v = [pts[j][0] - pts[i][0], pts[j][1] - pts[i][1]];
                // The expected step it is closest to, relative to that step's length.
                let mut best: Option<(f32, usize, f32)> = None;
                for (axis, e) in [bx, by].into_iter().enumerate() {
                    let len = (e[0] * e[0] + e[1] * e[1]).sqrt().max(1e-6);
                    for sign in [1f32, -1.0] {
                        let d = ((v[0] - sign * e[0]).powi(2) + (v[1] - sign * e[1]).powi(2))
                            .sqrt()
                            / len;
                        if d <= TOL && best.is_none_or(|b| d < b.0) {
                            best = Some((d, axis, sign));
                        }
                    }
                }
                let Some((_, axis, sign)) = best else {
                    continue;
                };
                let step = sign as i32;
                let cell = if axis == 0 {
                    (row[i], col[i] + step)
                } else {
                    (row[i] + step, col[i])
                };
                if !taken.insert(cell) {
                    continue;
                }
                visited[j] = true;
                (row[j], col[j]) = cell;
                let mut b = basis[i];
                b[axis] = [sign * v[0], sign * v[1]];
                basis[j] = b;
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

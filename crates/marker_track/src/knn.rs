//! Nearest-neighbour queries on a few thousand 2D points with a uniform bucket grid.

/// Points bucketed in square cells for radius and k-nearest queries.
pub struct PointGrid<'a> {
    pts: &'a [[f32; 2]],
    cell: f32,
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl<'a> PointGrid<'a> {
    /// Buckets `pts` in cells of side `cell` (clamped so that the grid stays small).
    pub fn new(pts: &'a [[f32; 2]], cell: f32) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in pts {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        if pts.is_empty() {
            (x0, y0, x1, y1) = (0.0, 0.0, 1.0, 1.0);
        }
        let span = (x1 - x0).max(y1 - y0).max(1.0);
        let cell = cell.max(span / 512.0).max(1e-3);
        let nx = ((x1 - x0) / cell) as usize + 1;
        let ny = ((y1 - y0) / cell) as usize + 1;
        let mut count = vec![0u32; nx * ny + 1];
        let key = |p: &[f32; 2]| {
            let cx = (((p[0] - x0) / cell) as usize).min(nx - 1);
            let cy = (((p[1] - y0) / cell) as usize).min(ny - 1);
            cy * nx + cx
        };
        for p in pts {
            count[key(p) + 1] += 1;
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let start = count.clone();
        let mut fill = count;
        let mut items = vec![0u32; pts.len()];
        for (i, p) in pts.iter().enumerate() {
            let k = key(p);
            items[fill[k] as usize] = i as u32;
            fill[k] += 1;
        }
        PointGrid {
            pts,
            cell,
            x0,
            y0,
            nx,
            ny,
            start,
            items,
        }
    }

    /// Calls `f(index, squared distance)` for every point within `radius` of `q`.
    pub fn for_each_within(&self, q: [f32; 2], radius: f32, mut f: impl FnMut(usize, f32)) {
        let r2 = radius * radius;
        let cx0 = ((q[0] - radius - self.x0) / self.cell).floor().max(0.0) as usize;
        let cy0 = ((q[1] - radius - self.y0) / self.cell).floor().max(0.0) as usize;
        let cx1f = ((q[0] + radius - self.x0) / self.cell).floor();
        let cy1f = ((q[1] + radius - self.y0) / self.cell).floor();
        if cx1f < 0.0 || cy1f < 0.0 {
            return;
        }
        let cx1 = (cx1f as usize).min(self.nx - 1);
        let cy1 = (cy1f as usize).min(self.ny - 1);
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                let k = cy * self.nx + cx;
                for &i in &self.items[self.start[k] as usize..self.start[k + 1] as usize] {
                    let p = self.pts[i as usize];
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                    if d2 <= r2 {
                        f(i as usize, d2);
                    }
                }
            }
        }
    }

    /// The `k` nearest points to `q` (excluding index `skip`), nearest first, as
    /// (index, distance); grows the search radius until enough are found or all are seen.
    pub fn k_nearest(&self, q: [f32; 2], k: usize, skip: Option<usize>) -> Vec<(usize, f32)> {
        let mut radius = self.cell;
        let total = self.pts.len() - usize::from(skip.is_some());
        let k = k.min(total);
        let mut found: Vec<(usize, f32)> = Vec::new();
        loop {
            found.clear();
            self.for_each_within(q, radius, |i, d2| {
                if Some(i) != skip {
                    found.push((i, d2));
                }
            });
            if found.len() >= k || found.len() >= total {
                break;
            }
            radius *= 2.0;
        }
        found.sort_by(|a, b| a.1.total_cmp(&b.1));
        found.truncate(k);
        for f in found.iter_mut() {
            f.1 = f.1.sqrt();
        }
        found
    }
}

/// Median of a slice (reorders it); 0 for an empty slice.
pub fn median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    let m = *m;
    if v.len() % 2 == 1 {
        m
    } else {
        let lo = v[..mid].iter().cloned().fold(f32::MIN, f32::max);
        0.5 * (lo + m)
    }
}

//! Footprints (exact offset outlines) and closed convex meshes built from an object's spec.

use std::f64::consts::PI;

use super::{Core, ObjectSpec};

fn push_arc(out: &mut Vec<[f64; 2]>, c: [f64; 2], r: f64, a0: f64, a1: f64, n: usize) {
    // Samples the arc from a0 to a1 (counter-clockwise), both ends included.
    let n = n.max(1);
    for k in 0..=n {
        let a = a0 + (a1 - a0) * k as f64 / n as f64;
        out.push([c[0] + r * a.cos(), c[1] + r * a.sin()]);
    }
}

impl ObjectSpec {
    /// Radius the core is grown by (0 for sharp polygons and the ellipse).
    fn core_radius(&self) -> f64 {
        match self.core {
            Core::Point => self.width / 2.0,
            Core::Polygon(_) => self.corner_radius,
            Core::Ellipse { .. } => 0.0,
        }
    }

    /// The convex outline of the footprint grown outward by `offset` (may be negative down to
    /// minus the core radius), counter-clockwise, about `n` points for curved outlines.
    pub fn footprint(&self, offset: f64, n: usize) -> Vec<[f64; 2]> {
        let n = n.max(8);
        let r = self.core_radius() + offset;
        match &self.core {
            Core::Point => {
                let r = r.max(0.0);
                (0..n)
                    .map(|k| {
                        let a = 2.0 * PI * k as f64 / n as f64;
                        [r * a.cos(), r * a.sin()]
                    })
                    .collect()
            }
            Core::Ellipse { a, b } => (0..n)
                .map(|k| {
                    let t = 2.0 * PI * k as f64 / n as f64;
                    let (p, d) = ([a * t.cos(), b * t.sin()], [-a * t.sin(), b * t.cos()]);
                    let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
                    // Outward normal of a CCW curve is (dy, -dx).
                    [p[0] + offset * d[1] / len, p[1] - offset * d[0] / len]
                })
                .collect(),
            Core::Polygon(v) => {
                if r <= 1e-12 {
                    return v.clone();
                }
                let m = v.len();
                let mut out = Vec::new();
                let per_corner = (n / m).max(2);
                for i in 0..m {
                    let prev = v[(i + m - 1) % m];
                    let cur = v[i];
                    let next = v[(i + 1) % m];
                    let e0 = [cur[0] - prev[0], cur[1] - prev[1]];
                    let e1 = [next[0] - cur[0], next[1] - cur[1]];
                    let a0 = e0[1].atan2(e0[0]) - PI / 2.0;
                    let mut a1 = e1[1].atan2(e1[0]) - PI / 2.0;
                    while a1 < a0 {
                        a1 += 2.0 * PI;
                    }
                    push_arc(&mut out, cur, r, a0, a1, per_corner);
                }
                out
            }
        }
    }

    /// A closed convex triangle mesh of the object: vertices (m) and CCW (outward) triangles.
    /// Curved outlines use `n` segments; the chamfer is a second ring at height `chamfer`.
    pub fn mesh_with(&self, n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let top = self.footprint(0.0, n);
        let mut rings: Vec<(Vec<[f64; 2]>, f64)> = Vec::new();
        if self.chamfer > 0.0 {
            let bottom = self.footprint(-self.chamfer, n);
            debug_assert_eq!(bottom.len(), top.len());
            rings.push((bottom, 0.0));
            rings.push((top.clone(), self.chamfer));
        } else {
            rings.push((top.clone(), 0.0));
        }
        rings.push((top, self.height));
        let k = rings[0].0.len();
        let mut verts = Vec::new();
        for (ring, z) in &rings {
            for p in ring {
                verts.push([p[0], p[1], *z]);
            }
        }
        let bottom_c = verts.len() as u32;
        verts.push([0.0, 0.0, 0.0]);
        let top_c = verts.len() as u32;
        verts.push([0.0, 0.0, self.height]);
        let mut faces = Vec::new();
        let nr = rings.len();
        for i in 0..k {
            let j = (i + 1) % k;
            // Bottom cap (normal -z): clockwise seen from above.
            faces.push([bottom_c, j as u32, i as u32]);
            // Top cap (normal +z).
            let t = ((nr - 1) * k) as u32;
            faces.push([top_c, t + i as u32, t + j as u32]);
            for r in 0..nr - 1 {
                let (a, b) = ((r * k) as u32, ((r + 1) * k) as u32);
                faces.push([a + i as u32, a + j as u32, b + j as u32]);
                faces.push([a + i as u32, b + j as u32, b + i as u32]);
            }
        }
        (verts, faces)
    }

    /// The default mesh (128 segments on curved outlines).
    pub fn mesh(&self) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        self.mesh_with(128)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{catalogue, get_object};
    use super::*;

    fn polygon_area(p: &[[f64; 2]]) -> f64 {
        let n = p.len();
        (0..n)
            .map(|i| {
                let (a, b) = (p[i], p[(i + 1) % n]);
                a[0] * b[1] - a[1] * b[0]
            })
            .sum::<f64>()
            / 2.0
    }

    #[test]
    fn footprint_extents_match_spec() {
        for o in catalogue() {
            let f = o.footprint(0.0, 256);
            let (mut xmin, mut xmax, mut ymin, mut ymax) = (1.0f64, -1.0f64, 1.0f64, -1.0f64);
            for p in &f {
                xmin = xmin.min(p[0]);
                xmax = xmax.max(p[0]);
                ymin = ymin.min(p[1]);
                ymax = ymax.max(p[1]);
            }
            assert!(((xmax - xmin) - o.width).abs() < 2e-5, "{} width", o.name);
            assert!(((ymax - ymin) - o.depth).abs() < 2e-5, "{} depth", o.name);
            assert!(
                polygon_area(&f) > 0.0,
                "{} must be counter-clockwise",
                o.name
            );
        }
    }

    #[test]
    fn offset_grows_area_like_the_parallel_curve() {
        // Area of a convex shape grown by r: A + P r + pi r^2 (Steiner formula).
        let o = get_object("cuboid").unwrap();
        let r = 0.003;
        let a = polygon_area(&o.footprint(r, 2048));
        let expect = 0.04 * 0.03 + 2.0 * (0.04 + 0.03) * r + PI * r * r;
        assert!((a - expect).abs() / expect < 1e-4, "{a} vs {expect}");
        let c = get_object("cylinder").unwrap();
        let a = polygon_area(&c.footprint(r, 4096));
        let expect = PI * (0.0175 + r) * (0.0175 + r);
        assert!((a - expect).abs() / expect < 1e-5);
    }

    #[test]
    fn charger_corner_radius_is_exact() {
        let o = get_object("charger").unwrap();
        // Points near the +x+y corner lie 6 mm from the corner centre (15, 7) mm.
        for p in o.footprint(0.0, 256) {
            if p[0] > 0.015 && p[1] > 0.007 {
                let d = ((p[0] - 0.015).powi(2) + (p[1] - 0.007).powi(2)).sqrt();
                assert!((d - 0.006).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn mesh_is_closed_and_outward() {
        for o in catalogue() {
            let (v, f) = o.mesh();
            // Closed: every edge is shared by exactly two faces, in opposite directions.
            let mut edges = std::collections::HashMap::new();
            for t in &f {
                for e in 0..3 {
                    *edges.entry((t[e], t[(e + 1) % 3])).or_insert(0) += 1;
                }
            }
            for (&(a, b), &c) in &edges {
                assert_eq!(c, 1, "{}", o.name);
                assert_eq!(edges.get(&(b, a)), Some(&1), "{} open edge", o.name);
            }
            // Volume by the divergence theorem: positive (outward) and close to area * height.
            let vol: f64 = f
                .iter()
                .map(|t| {
                    let (a, b, c) = (v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]);
                    (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                        + a[2] * (b[0] * c[1] - b[1] * c[0]))
                        / 6.0
                })
                .sum();
            let area = polygon_area(&o.footprint(0.0, 128));
            let expect = area * o.height;
            assert!(
                vol > 0.0 && (vol - expect).abs() / expect < 0.02,
                "{} {vol} {expect}",
                o.name
            );
        }
    }

    #[test]
    fn big_bottle_has_its_chamfer() {
        let o = get_object("big_bottle").unwrap();
        let (v, _) = o.mesh();
        let rmax_bottom = v
            .iter()
            .filter(|p| p[2] == 0.0)
            .map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt())
            .fold(0.0, f64::max);
        assert!((rmax_bottom - 0.0175).abs() < 1e-9);
    }
}

//! Geometric capture: does an object's footprint, moved by a pose error, lie inside a fixture's
//! opening? Exact, from the catalogue's footprint description.
//!
//! Above 500 lines with its unit tests, which check it against hand geometry beside the code.
//!
//! A footprint is a convex core (a point, a convex polygon or an ellipse) grown by a radius
//! (see [`super`]). The test takes the footprint shrunk (eroded) by `erode` (a chamfer, the
//! rounding of the object's bottom edge) and the opening grown by `grow` (the rounding of the
//! rim: at the top of a rounded rim the opening is wider by the rounding radius).
//!
//! - Erosion of a core grown by `r >= erode` is the core grown by `r - erode`; of a sharp convex
//!   polygon, the intersection of its edges' half-planes each moved inward by `erode`; of an
//!   ellipse, its inner parallel body, exact while `erode` is at most the smallest radius of
//!   curvature `b^2 / a` (its support function is then the ellipse's less `erode`).
//! - Containment in the hole (the footprint grown by the side gap: `core (+) disc(r + gap)`) of
//!   a body `core' (+) disc(r')`: every point of the moved `core'` lies within `r + gap - r'` of
//!   `core`. The distance to a convex set is convex, so for a polygon or a point it is enough
//!   to test the vertices (exactly). For the ellipse, by support functions (`A` in `B`, both
//!   convex, iff `h_A <= h_B` in every direction): the largest of a smooth periodic function of
//!   the direction, sampled densely and refined by golden section to rounding error.
//! - Containment in half-planes `n . p <= d` (the walls): `h(n) <= d` for each, exactly.

use std::f64::consts::PI;

use super::{Core, ObjectSpec};

/// A fixture's opening, in the target frame (the object's frame at zero error).
#[derive(Clone, Debug, PartialEq)]
pub enum Opening {
    /// The object's own footprint grown by `gap` on every side (the hole).
    Grown { gap: f64 },
    /// The intersection of half-planes `normal . p <= offset` (unit normals; the walls).
    HalfPlanes(Vec<([f64; 2], f64)>),
}

/// Why a capture question cannot be answered.
#[derive(Clone, Debug, PartialEq)]
pub enum CaptureError {
    /// `erode` beyond what this footprint can be shrunk by (the message says the limit).
    ErodeTooLarge {
        object: String,
        erode: f64,
        limit: f64,
    },
    /// A negative or non-finite erosion, growth or gap, or a non-unit normal.
    BadArgument(String),
}

impl std::fmt::Display for CaptureError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CaptureError::ErodeTooLarge {
                object,
                erode,
                limit,
            } => write!(
                f,
                "erode {erode} m is beyond what the footprint of {object} can be shrunk by \
                 ({limit} m)"
            ),
            CaptureError::BadArgument(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for CaptureError {}

/// A footprint after erosion, in the object frame.
#[derive(Clone, Debug)]
enum Body {
    /// A disc of this radius about the origin.
    Disc(f64),
    /// A convex polygon (counter-clockwise) grown by a radius.
    Polygon(Vec<[f64; 2]>, f64),
    /// An ellipse (semi-axes a, b) shrunk by its inner parallel distance.
    Ellipse { a: f64, b: f64, shrink: f64 },
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn rot(theta: f64, p: [f64; 2]) -> [f64; 2] {
    let (s, c) = theta.sin_cos();
    [c * p[0] - s * p[1], s * p[0] + c * p[1]]
}

/// Clips a convex counter-clockwise polygon to the half-plane `n . p <= d`.
fn clip(poly: &[[f64; 2]], n: [f64; 2], d: f64) -> Vec<[f64; 2]> {
    let m = poly.len();
    let mut out = Vec::with_capacity(m + 1);
    for i in 0..m {
        let (p, q) = (poly[i], poly[(i + 1) % m]);
        let (fp, fq) = (dot(n, p) - d, dot(n, q) - d);
        if fp <= 0.0 {
            out.push(p);
        }
        if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
            let t = fp / (fp - fq);
            out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
        }
    }
    out
}

/// The inward offset of a sharp convex polygon (counter-clockwise) by `e`: its edges'
/// half-planes each moved inward by `e`, intersected. Empty when nothing is left.
pub fn inset_polygon(poly: &[[f64; 2]], e: f64) -> Vec<[f64; 2]> {
    let m = poly.len();
    let mut out = poly.to_vec();
    for i in 0..m {
        let (p, q) = (poly[i], poly[(i + 1) % m]);
        let t = sub(q, p);
        let len = (t[0] * t[0] + t[1] * t[1]).sqrt();
        let n = [t[1] / len, -t[0] / len]; // outward for a counter-clockwise outline
        out = clip(&out, n, dot(n, p) - e);
        if out.is_empty() {
            break;
        }
    }
    out
}

/// Distance from `p` to a convex counter-clockwise polygon (0 inside or on it).
pub fn distance_to_polygon(poly: &[[f64; 2]], p: [f64; 2]) -> f64 {
    let m = poly.len();
    if m == 1 {
        let d = sub(p, poly[0]);
        return d[0].hypot(d[1]);
    }
    let inside = (0..m).all(|i| cross(sub(poly[(i + 1) % m], poly[i]), sub(p, poly[i])) >= 0.0);
    if inside {
        return 0.0;
    }
    (0..m)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % m]);
            let ab = sub(b, a);
            let t = (dot(sub(p, a), ab) / dot(ab, ab)).clamp(0.0, 1.0);
            let c = [a[0] + t * ab[0], a[1] + t * ab[1]];
            let d = sub(p, c);
            d[0].hypot(d[1])
        })
        .fold(f64::INFINITY, f64::min)
}

fn ellipse_support(a: f64, b: f64, u: [f64; 2]) -> f64 {
    ((a * u[0]).powi(2) + (b * u[1]).powi(2)).sqrt()
}

impl Body {
    /// Support function in the object frame (`u` a unit vector).
    fn support(&self, u: [f64; 2]) -> f64 {
        match self {
            Body::Disc(r) => *r,
            Body::Polygon(v, r) => v.iter().map(|p| dot(*p, u)).fold(f64::MIN, f64::max) + r,
            Body::Ellipse { a, b, shrink } => ellipse_support(*a, *b, u) - shrink,
        }
    }

    /// Support function of the body moved by the error (x, y, theta).
    fn moved_support(&self, err: [f64; 3], u: [f64; 2]) -> f64 {
        self.support(rot(-err[2], u)) + err[0] * u[0] + err[1] * u[1]
    }
}

impl ObjectSpec {
    /// The largest `erode` that [`ObjectSpec::fits`] takes for this object: the radius for a
    /// disc; for a polygon grown by a radius, its radius plus its inradius-limited inset (the
    /// polygon shrinks to nothing at its inradius; the limit here keeps a non-empty polygon);
    /// the smallest radius of curvature for the ellipse.
    pub fn max_erode(&self) -> f64 {
        match &self.core {
            Core::Point => self.width / 2.0,
            Core::Polygon(v) => {
                // inradius by bisection on the inset (convex polygon): the largest e that
                // leaves a polygon
                let (mut lo, mut hi) = (0.0, self.width.max(self.depth));
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    if inset_polygon(v, mid).len() >= 3 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                self.corner_radius + lo
            }
            Core::Ellipse { a, b } => a.min(*b).powi(2) / a.max(*b),
        }
    }

    fn eroded(&self, erode: f64) -> Result<Body, CaptureError> {
        let limit = self.max_erode();
        if erode > limit {
            return Err(CaptureError::ErodeTooLarge {
                object: self.name.to_string(),
                erode,
                limit,
            });
        }
        Ok(match &self.core {
            Core::Point => Body::Disc(self.width / 2.0 - erode),
            Core::Polygon(v) => {
                let r = self.corner_radius;
                if erode <= r {
                    Body::Polygon(v.clone(), r - erode)
                } else {
                    Body::Polygon(inset_polygon(v, erode - r), 0.0)
                }
            }
            Core::Ellipse { a, b } => Body::Ellipse {
                a: *a,
                b: *b,
                shrink: erode,
            },
        })
    }

    /// Whether the footprint shrunk by `erode` (m), moved by `err` = (x m, y m, theta rad) (its
    /// frame's pose in the target frame), lies inside `opening` grown by `grow` (m). Touching
    /// the boundary counts as inside.
    pub fn fits(
        &self,
        opening: &Opening,
        erode: f64,
        grow: f64,
        err: [f64; 3],
    ) -> Result<bool, CaptureError> {
        for (what, v) in [("erode", erode), ("grow", grow)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(CaptureError::BadArgument(format!(
                    "{what}: expected a finite value >= 0, got {v}"
                )));
            }
        }
        if !err.iter().all(|v| v.is_finite()) {
            return Err(CaptureError::BadArgument(format!(
                "err: expected finite values, got {err:?}"
            )));
        }
        let body = self.eroded(erode)?;
        match opening {
            Opening::HalfPlanes(planes) => {
                for (n, d) in planes {
                    let len = n[0].hypot(n[1]);
                    if !(d.is_finite() && (len - 1.0).abs() < 1e-9) {
                        return Err(CaptureError::BadArgument(format!(
                            "opening: expected unit normals and finite offsets, got {n:?}, {d}"
                        )));
                    }
                    if body.moved_support(err, *n) > d + grow {
                        return Ok(false);
                    }
                }
                Ok(true)
            }
            Opening::Grown { gap } => {
                if !(gap.is_finite() && *gap >= 0.0) {
                    return Err(CaptureError::BadArgument(format!(
                        "gap: expected a finite value >= 0, got {gap}"
                    )));
                }
                Ok(self.fits_grown(&body, gap + grow, err))
            }
        }
    }

    /// Containment of the moved body in the footprint grown by `extra` (>= 0).
    fn fits_grown(&self, body: &Body, extra: f64, err: [f64; 3]) -> bool {
        let moved = |p: [f64; 2]| {
            let q = rot(err[2], p);
            [q[0] + err[0], q[1] + err[1]]
        };
        match (&self.core, body) {
            (Core::Point, Body::Disc(r)) => err[0].hypot(err[1]) <= self.width / 2.0 + extra - r,
            (Core::Polygon(core), Body::Polygon(v, r)) => {
                let reach = self.corner_radius + extra - r;
                v.iter()
                    .all(|p| distance_to_polygon(core, moved(*p)) <= reach)
            }
            (Core::Ellipse { a, b }, Body::Ellipse { .. }) => {
                let g = |phi: f64| {
                    let u = [phi.cos(), phi.sin()];
                    body.moved_support(err, u) - ellipse_support(*a, *b, u)
                };
                max_periodic(g) <= extra
            }
            _ => unreachable!("a body is eroded from its own core"),
        }
    }
}

/// The largest value of a smooth 2 pi-periodic function: dense samples, then golden-section
/// refinement around every sampled local maximum.
fn max_periodic(g: impl Fn(f64) -> f64) -> f64 {
    const N: usize = 720;
    let step = 2.0 * PI / N as f64;
    let vals: Vec<f64> = (0..N).map(|i| g(i as f64 * step)).collect();
    let mut best = vals.iter().copied().fold(f64::MIN, f64::max);
    for i in 0..N {
        let (l, c, r) = (vals[(i + N - 1) % N], vals[i], vals[(i + 1) % N]);
        if c >= l && c >= r {
            let (mut lo, mut hi) = ((i as f64 - 1.0) * step, (i as f64 + 1.0) * step);
            let gr = (5f64.sqrt() - 1.0) / 2.0;
            let (mut x1, mut x2) = (hi - gr * (hi - lo), lo + gr * (hi - lo));
            let (mut f1, mut f2) = (g(x1), g(x2));
            for _ in 0..60 {
                if f1 < f2 {
                    lo = x1;
                    x1 = x2;
                    f1 = f2;
                    x2 = lo + gr * (hi - lo);
                    f2 = g(x2);
                } else {
                    hi = x2;
                    x2 = x1;
                    f2 = f1;
                    x1 = hi - gr * (hi - lo);
                    f1 = g(x1);
                }
            }
            best = best.max(f1).max(f2);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::super::{catalogue, get_object};
    use super::*;

    const MM: f64 = 1e-3;
    const HOLE: Opening = Opening::Grown { gap: 1.5 * MM };

    #[test]
    fn every_catalogue_core_is_convex_and_counter_clockwise() {
        for o in catalogue() {
            if let Core::Polygon(v) = &o.core {
                let m = v.len();
                for i in 0..m {
                    let t = cross(
                        sub(v[(i + 1) % m], v[i]),
                        sub(v[(i + 2) % m], v[(i + 1) % m]),
                    );
                    assert!(t > 0.0, "{}: vertex {i} not convex", o.name);
                }
            }
        }
    }

    #[test]
    fn circle_fits_within_the_gap_exactly() {
        // A circle of radius R in a hole of radius R + g: fits iff |t| <= g, any yaw.
        let o = get_object("cylinder").unwrap();
        for k in 0..64 {
            let a = k as f64 * 0.1;
            let (c, s) = (a.cos(), a.sin());
            for (d, want) in [(1.5 * MM - 1e-9, true), (1.5 * MM + 1e-9, false)] {
                let err = [d * c, d * s, 0.1 * a.sin()];
                assert_eq!(o.fits(&HOLE, 0.0, 0.0, err).unwrap(), want, "{err:?}");
            }
            // shrunk by 1 mm: fits up to 2.5 mm; grown rim 0.5 mm: 3 mm
            let err = [2.5 * MM * c, 2.5 * MM * s, 0.0];
            assert!(o.fits(&HOLE, 1.0 * MM, 0.0, err).unwrap());
            assert!(o.fits(&HOLE, 0.5 * MM, 0.5 * MM, err).unwrap());
            let err = [2.51 * MM * c, 2.51 * MM * s, 0.0];
            assert!(!o.fits(&HOLE, 0.5 * MM, 0.5 * MM, err).unwrap());
        }
    }

    #[test]
    fn rectangle_largest_yaw_by_hand_geometry() {
        // A 40 x 30 mm rectangle centred in its hole (the rectangle grown by g = 1.5 mm, rounded
        // corners of radius g about its corners). Rotated by theta, its corner (20, 15) mm moves
        // to R(theta)(20, 15); it fits while that point stays within the grown outline: in the
        // +x band |x| <= 20 + g while its y <= 15, else within g of the corner (20, 15).
        let o = get_object("cuboid").unwrap();
        let g = 1.5 * MM;
        let corner = [20.0 * MM, 15.0 * MM];
        let inside = |th: f64| {
            // all four corners, by the same formula (the rectangle's symmetry)
            [[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]]
                .iter()
                .all(|s: &[f64; 2]| {
                    let p = rot(th, [s[0] * corner[0], s[1] * corner[1]]);
                    let (x, y) = (p[0].abs(), p[1].abs());
                    let dx = (x - corner[0]).max(0.0);
                    let dy = (y - corner[1]).max(0.0);
                    dx.hypot(dy) <= g
                })
        };
        // bisection on the hand formula for the largest yaw
        let (mut lo, mut hi) = (0.0, 0.3);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if inside(mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        // the closed form: the corner (20, 15) rotated by theta has y = 20 sin + 15 cos, and it
        // leaves through the top face (y = 15 + g, while its x = 20 cos - 15 sin < 20) first
        let closed = {
            // 20 sin t + 15 cos t = 15 + g  =>  R sin(t + phi) = 15 + g, R = 25, phi = atan(15/20)
            let r = 25.0 * MM;
            let phi = (15.0f64).atan2(20.0);
            ((15.0 * MM + g) / r).asin() - phi
        };
        assert!((lo - closed).abs() < 1e-9, "{lo} vs {closed}");
        assert!(
            (closed.to_degrees() - 4.43).abs() < 0.005,
            "{}",
            closed.to_degrees()
        );
        for (th, want) in [(closed - 1e-6, true), (closed + 1e-6, false)] {
            assert_eq!(o.fits(&HOLE, 0.0, 0.0, [0.0, 0.0, th]).unwrap(), want);
            assert_eq!(o.fits(&HOLE, 0.0, 0.0, [0.0, 0.0, -th]).unwrap(), want);
        }
    }

    #[test]
    fn mirror_images_fit_alike() {
        // Every catalogue footprint is symmetric in x and in y: (x, y, t), (-x, y, -t),
        // (x, -y, -t) and (-x, -y, t) are mirror images and fit alike.
        let mut k = 0u64;
        for o in catalogue() {
            let e = o.chamfer + 0.5 * MM;
            for _ in 0..400 {
                k = k
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = |s: u64| ((k >> s) & 0xFFFF) as f64 / 65535.0 * 2.0 - 1.0;
                let err = [u(0) * 5.0 * MM, u(16) * 5.0 * MM, u(32) * 0.17];
                for (er, gr) in [(0.0, 0.0), (e, 0.5 * MM)] {
                    let a = o.fits(&HOLE, er, gr, err).unwrap();
                    for m in [
                        [-err[0], err[1], -err[2]],
                        [err[0], -err[1], -err[2]],
                        [-err[0], -err[1], err[2]],
                    ] {
                        assert_eq!(o.fits(&HOLE, er, gr, m).unwrap(), a, "{} {err:?}", o.name);
                    }
                }
            }
        }
    }

    #[test]
    fn ellipse_by_support_matches_a_dense_point_test() {
        // Independent check: the moved ellipse's boundary points sampled densely, each tested
        // against the grown outline by the distance to the sampled ellipse (a fine polygon).
        let o = get_object("ellipse").unwrap();
        let (a, b) = (20.0 * MM, 15.0 * MM);
        let ring: Vec<[f64; 2]> = (0..2000)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / 2000.0;
                [a * t.cos(), b * t.sin()]
            })
            .collect();
        let mut disagree = 0;
        let mut k = 7u64;
        for _ in 0..300 {
            k = k
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = |s: u64| ((k >> s) & 0xFFFF) as f64 / 65535.0 * 2.0 - 1.0;
            let err = [u(0) * 2.0 * MM, u(16) * 2.0 * MM, u(32) * 0.12];
            let points_in = (0..360).all(|j| {
                let t = 2.0 * PI * j as f64 / 360.0;
                let p = rot(err[2], [a * t.cos(), b * t.sin()]);
                let q = [p[0] + err[0], p[1] + err[1]];
                distance_to_polygon(&ring, q) <= 1.5 * MM
            });
            if points_in != o.fits(&HOLE, 0.0, 0.0, err).unwrap() {
                disagree += 1;
            }
        }
        // the sampled check errs only within its sampling (about 1 um: the chords' sag) of the
        // boundary
        assert!(disagree <= 2, "{disagree}");
    }

    #[test]
    fn inset_of_a_rectangle_is_the_smaller_rectangle() {
        let r = [[-2.0, -1.0], [2.0, -1.0], [2.0, 1.0], [-2.0, 1.0]];
        let s = inset_polygon(&r, 0.25);
        let mut xs: Vec<f64> = s.iter().map(|p| p[0]).collect();
        xs.sort_by(f64::total_cmp);
        assert_eq!(s.len(), 4);
        assert!((xs[0] + 1.75).abs() < 1e-12 && (xs[3] - 1.75).abs() < 1e-12);
        assert!(s.iter().all(|p| (p[1].abs() - 0.75).abs() < 1e-12));
        assert!(inset_polygon(&r, 1.01).is_empty());
        let o = get_object("cuboid").unwrap();
        assert!((o.max_erode() - 15.0 * MM).abs() < 1e-9);
    }

    #[test]
    fn walls_fit_by_their_faces() {
        // A slot 3 mm wider than the cuboid in y and a wall 1.5 mm beyond +x: x up to 1.5 mm,
        // any -x; y within +-1.5 mm.
        let o = get_object("cuboid").unwrap();
        let slot = Opening::HalfPlanes(vec![
            ([1.0, 0.0], 21.5 * MM),
            ([0.0, 1.0], 16.5 * MM),
            ([0.0, -1.0], 16.5 * MM),
        ]);
        assert!(o
            .fits(&slot, 0.0, 0.0, [-30.0 * MM, 1.5 * MM, 0.0])
            .unwrap());
        assert!(!o.fits(&slot, 0.0, 0.0, [1.6 * MM, 0.0, 0.0]).unwrap());
        assert!(!o.fits(&slot, 0.0, 0.0, [0.0, -1.6 * MM, 0.0]).unwrap());
        assert!(o
            .fits(&slot, 0.5 * MM, 0.5 * MM, [0.0, -2.4 * MM, 0.0])
            .unwrap());
        // yaw: the corner's y, 20 sin t + 15 cos t, reaches 16.5 mm
        let th = ((16.5f64 / 25.0).asin() - 15f64.atan2(20.0)) - 1e-6;
        assert!(o.fits(&slot, 0.0, 0.0, [-10.0 * MM, 0.0, th]).unwrap());
        assert!(!o
            .fits(&slot, 0.0, 0.0, [-10.0 * MM, 0.0, th + 2e-6])
            .unwrap());
    }

    #[test]
    fn bad_arguments_are_errors() {
        let o = get_object("cylinder").unwrap();
        assert!(o.fits(&HOLE, -1.0, 0.0, [0.0; 3]).is_err());
        assert!(o.fits(&HOLE, 0.0, f64::NAN, [0.0; 3]).is_err());
        assert!(o.fits(&HOLE, 0.02, 0.0, [0.0; 3]).is_err());
        assert!(o.fits(&HOLE, 0.0, 0.0, [f64::INFINITY, 0.0, 0.0]).is_err());
        let bad = Opening::HalfPlanes(vec![([2.0, 0.0], 0.0)]);
        assert!(o.fits(&bad, 0.0, 0.0, [0.0; 3]).is_err());
    }
}

//! Contact geometry between a convex object and the gel pad.
//!
//! Above 500 lines with its unit tests; the depth, mask and contact-frame code share their
//! pad-frame conventions and stay together.
//!
//! Pad frame: origin at the centre of the undeformed gel surface, +z the gel's outward normal
//! (toward the object), +x along image columns, +y along image rows. The object indents the gel
//! where its surface lies below the gel surface. The depth map lives on a grid of cells of
//! `grid_step` pixels; cell (i, j) has its centre at pixel (i * step + (step - 1) / 2, ...).
//!
//! The depth is exact for the object's convex mesh: every triangle that faces the gel
//! (outward normal with negative z) is clipped to z < 0 and scan-converted onto the grid, so the
//! cost is proportional to the contact patch, not to the pad. The same mesh is a parry3d
//! `ConvexPolyhedron`, used for the bounding box and for the ray-cast reference depth.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{ConvexPolyhedron, TriMesh};

use crate::config::SensorConfig;
use crate::objects::ObjectSpec;

/// A rigid pose of the object in a pad's frame.
pub type Pose = Isometry3<f64>;

/// Builds a pose from `[x, y, z, qw, qx, qy, qz]` (metres, quaternion normalised here).
pub fn pose_from_array(a: &[f64]) -> Result<Pose, String> {
    if a.len() != 7 {
        return Err(format!(
            "a pose has 7 values [x, y, z, qw, qx, qy, qz], got {}",
            a.len()
        ));
    }
    let q = Quaternion::new(a[3], a[4], a[5], a[6]);
    let n = q.norm();
    if !(n.is_finite() && n > 1e-9) {
        return Err(format!(
            "the pose's quaternion has norm {n}; expected a unit quaternion"
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(a[0], a[1], a[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// An object ready for contact queries: its mesh with face normals, and the parry3d shape.
#[derive(Clone)]
pub struct ObjectModel {
    pub spec: ObjectSpec,
    pub vertices: Vec<Point3<f64>>,
    pub faces: Vec<[u32; 3]>,
    pub normals: Vec<Vector3<f64>>,
    pub shape: ConvexPolyhedron,
    /// The same mesh as a parry3d `TriMesh` (BVH ray casts, exact per triangle).
    pub trimesh: TriMesh,
}

impl ObjectModel {
    pub fn new(spec: ObjectSpec) -> Self {
        let (v, faces) = spec.mesh();
        let vertices: Vec<Point3<f64>> = v.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
        let normals = faces
            .iter()
            .map(|f| {
                let (a, b, c) = (
                    vertices[f[0] as usize],
                    vertices[f[1] as usize],
                    vertices[f[2] as usize],
                );
                (b - a).cross(&(c - a)).normalize()
            })
            .collect();
        let pts32: Vec<parry3d::math::Point<f32>> = vertices
            .iter()
            .map(|p| parry3d::math::Point::new(p.x as f32, p.y as f32, p.z as f32))
            .collect();
        let shape = ConvexPolyhedron::from_convex_mesh(pts32, &faces)
            .or_else(|| {
                let pts: Vec<_> = vertices
                    .iter()
                    .map(|p| parry3d::math::Point::new(p.x as f32, p.y as f32, p.z as f32))
                    .collect();
                ConvexPolyhedron::from_convex_hull(&pts)
            })
            .expect("catalogue meshes are convex");
        let pts32: Vec<parry3d::math::Point<f32>> = vertices
            .iter()
            .map(|p| parry3d::math::Point::new(p.x as f32, p.y as f32, p.z as f32))
            .collect();
        let trimesh = TriMesh::new(pts32, faces.clone()).expect("catalogue meshes are valid");
        ObjectModel {
            spec,
            vertices,
            faces,
            normals,
            shape,
            trimesh,
        }
    }

    /// parry3d ray cast along +z from below the pad at pad point (x, y): the z of the object's
    /// lower surface there, or None. The reference the rasteriser is tested against.
    /// (The triangle mesh is used: `ConvexPolyhedron`'s GJK ray cast in f32 proved inaccurate
    /// by millimetres at this scale.)
    pub fn lower_surface_z(&self, pose: &Pose, x: f64, y: f64) -> Option<f64> {
        let iso = to_f32(pose);
        let start = -0.2f32;
        let ray = Ray::new(
            parry3d::math::Point::new(x as f32, y as f32, start),
            parry3d::math::Vector::new(0.0, 0.0, 1.0),
        );
        self.trimesh
            .cast_ray(&iso, &ray, 1.0, false)
            .map(|t| (start + t) as f64)
    }

    /// Axis-aligned bounds of the object in the pad frame (parry3d).
    pub fn aabb(&self, pose: &Pose) -> ([f64; 3], [f64; 3]) {
        use parry3d::shape::Shape;
        let bb = self.shape.compute_aabb(&to_f32(pose));
        (
            [bb.mins.x as f64, bb.mins.y as f64, bb.mins.z as f64],
            [bb.maxs.x as f64, bb.maxs.y as f64, bb.maxs.z as f64],
        )
    }
}

fn to_f32(p: &Pose) -> parry3d::math::Isometry<f32> {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    parry3d::math::Isometry::from_parts(
        parry3d::math::Translation::new(t.x as f32, t.y as f32, t.z as f32),
        parry3d::na::UnitQuaternion::new_normalize(parry3d::na::Quaternion::new(
            q.w as f32, q.i as f32, q.j as f32, q.k as f32,
        )),
    )
}

/// The depth grid's geometry: `nx` x `ny` cells of `cell` metres.
#[derive(Clone, Debug)]
pub struct PadGrid {
    pub nx: usize,
    pub ny: usize,
    pub cell: f64,
    /// Pad coordinates of the centre of cell (0, 0).
    pub x0: f64,
    pub y0: f64,
    /// Curvature 1/R of the gel surface (0 for flat).
    pub curvature: f64,
}

impl PadGrid {
    pub fn new(cfg: &SensorConfig, step: usize) -> Self {
        let mpp = cfg.metres_per_pixel();
        let nx = cfg.image_width / step;
        let ny = cfg.image_height / step;
        let c = (step as f64 - 1.0) / 2.0;
        PadGrid {
            nx,
            ny,
            cell: step as f64 * mpp,
            x0: (c - (cfg.image_width as f64 - 1.0) / 2.0) * mpp,
            y0: (c - (cfg.image_height as f64 - 1.0) / 2.0) * mpp,
            curvature: if cfg.pad_curvature_radius > 0.0 {
                1.0 / cfg.pad_curvature_radius
            } else {
                0.0
            },
        }
    }

    #[inline]
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        (
            self.x0 + i as f64 * self.cell,
            self.y0 + j as f64 * self.cell,
        )
    }

    /// Height of the undeformed gel surface (<= 0 away from the centre when curved).
    #[inline]
    pub fn gel_z(&self, x: f64, y: f64) -> f64 {
        -0.5 * self.curvature * (x * x + y * y)
    }
}

/// Inclusive cell bounds of a contact patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellBox {
    pub i0: usize,
    pub i1: usize,
    pub j0: usize,
    pub j1: usize,
}

impl CellBox {
    pub fn grow(&self, m: usize, nx: usize, ny: usize) -> CellBox {
        CellBox {
            i0: self.i0.saturating_sub(m),
            i1: (self.i1 + m).min(nx - 1),
            j0: self.j0.saturating_sub(m),
            j1: (self.j1 + m).min(ny - 1),
        }
    }
}

/// Summary of a contact patch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PatchStats {
    /// Contact area (m^2).
    pub area: f64,
    /// Area centroid in the pad frame (m); NaN-free: (0, 0) without contact.
    pub centroid: [f64; 2],
    /// Largest indentation (m).
    pub max_depth: f64,
    /// Winkler estimate of the normal force: sum of E * depth / thickness * cell area (N).
    pub normal_force: f64,
}

/// An edge of a clipped triangle in cell coordinates, lower end first: the rows it spans
/// (with a tolerance) and its crossing `u0 + du (v - v0) / dv` of row v. (For the columns of a
/// polygon rasterised by columns, u and v swap roles.)
#[derive(Clone, Copy, Debug, Default)]
struct Edge {
    v_min: f64,
    v_max: f64,
    u0: f64,
    v0: f64,
    du: f64,
    dv: f64,
    /// Horizontal (dv ~ 0): the edge covers `u_min..=u_max` on its row.
    flat: bool,
    u_min: f64,
    u_max: f64,
}

/// The edges of a convex polygon (cell coordinates u, v; a third value ignored).
#[inline(always)]
fn edges_of(poly: &[[f64; 3]]) -> [Edge; 8] {
    let k = poly.len();
    let mut edges = [Edge::default(); 8];
    for e in 0..k {
        let (s, t) = (poly[e], poly[if e + 1 == k { 0 } else { e + 1 }]);
        let (lo, hi) = if s[1] <= t[1] { (s, t) } else { (t, s) };
        edges[e] = Edge {
            v_min: lo[1] - 1e-9,
            v_max: hi[1] + 1e-9,
            u0: lo[0],
            v0: lo[1],
            du: hi[0] - lo[0],
            dv: hi[1] - lo[1],
            flat: (hi[1] - lo[1]).abs() < 1e-12,
            u_min: lo[0].min(hi[0]),
            u_max: lo[0].max(hi[0]),
        };
    }
    edges
}

/// The cells `i_start..=i_end` (clipped to `0..n`) whose centres lie in the convex polygon
/// of `edges` on line v, within 1e-9 of a cell; None when there are none.
#[inline(always)]
fn crossing(edges: &[Edge], v: f64, n: usize) -> Option<(usize, usize)> {
    let (mut ul, mut ur) = (f64::INFINITY, f64::NEG_INFINITY);
    for e in edges {
        if v < e.v_min || v > e.v_max {
            continue;
        }
        if e.flat {
            ul = ul.min(e.u_min);
            ur = ur.max(e.u_max);
            continue;
        }
        let u = e.u0 + e.du * (v - e.v0) / e.dv;
        ul = ul.min(u);
        ur = ur.max(u);
    }
    if ur < ul {
        return None;
    }
    let i_start = ((ul - 1e-9).ceil().max(0.0)) as usize;
    let i_end_f = (ur + 1e-9).floor().min(n as f64 - 1.0);
    if i_end_f < i_start as f64 {
        return None;
    }
    Some((i_start, i_end_f as usize))
}

/// Writes the indentation depth (m, >= 0) of `model` at `pose` into `depth` (nx * ny, row-major;
/// it must be zero on entry) and `surf_z` (the object's surface z where depth > 0). Returns the
/// bounding box of the cells written, None without contact.
#[inline(always)]
pub fn rasterize_depth(
    model: &ObjectModel,
    pose: &Pose,
    grid: &PadGrid,
    depth: &mut [f32],
    surf_z: &mut [f32],
) -> Option<CellBox> {
    debug_assert_eq!(depth.len(), grid.nx * grid.ny);
    let rot = pose.rotation.to_rotation_matrix();
    let tv: Vec<Vector3<f64>> = model.vertices.iter().map(|p| (pose * p).coords).collect();
    // Cell coordinates: u = (x - x0) / cell, v = (y - y0) / cell.
    let inv = 1.0 / grid.cell;
    let mut bbox: Option<CellBox> = None;
    let mut poly = [[0.0f64; 3]; 8];
    for (f, n_obj) in model.faces.iter().zip(&model.normals) {
        let nz = rot[(2, 0)] * n_obj.x + rot[(2, 1)] * n_obj.y + rot[(2, 2)] * n_obj.z;
        if nz > -1e-9 {
            continue;
        }
        let p = [tv[f[0] as usize], tv[f[1] as usize], tv[f[2] as usize]];
        if p[0].z >= 0.0 && p[1].z >= 0.0 && p[2].z >= 0.0 {
            continue;
        }
        // Plane of the triangle in cell coordinates: z = a + b u + c v.
        let n_pad = rot * n_obj;
        let (b, c) = (
            -n_pad.x / n_pad.z * grid.cell,
            -n_pad.y / n_pad.z * grid.cell,
        );
        let u0 = (p[0].x - grid.x0) * inv;
        let v0 = (p[0].y - grid.y0) * inv;
        let a = p[0].z - b * u0 - c * v0;
        // Clip the triangle to z <= 0 (Sutherland-Hodgman with one plane).
        let mut k = 0;
        for e in 0..3 {
            let (s, t) = (p[e], p[(e + 1) % 3]);
            if s.z <= 0.0 {
                poly[k] = [(s.x - grid.x0) * inv, (s.y - grid.y0) * inv, s.z];
                k += 1;
            }
            if (s.z <= 0.0) != (t.z <= 0.0) {
                let w = s.z / (s.z - t.z);
                let q = s + (t - s) * w;
                poly[k] = [(q.x - grid.x0) * inv, (q.y - grid.y0) * inv, 0.0];
                k += 1;
            }
        }
        if k < 3 {
            continue;
        }
        let poly = &poly[..k];
        let (umin, umax) = poly
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                (a.min(q[0]), b.max(q[0]))
            });
        let (vmin, vmax) = poly
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                (a.min(q[1]), b.max(q[1]))
            });
        let curved = grid.curvature > 0.0;
        // Depth of cell (i, j) from this triangle's plane (`v` = j), kept where it is deeper.
        let cell = |i: f64, v: f64, dp: &mut f32, sp: &mut f32| -> bool {
            let z = a + b * i + c * v;
            let gz = if curved {
                grid.gel_z(grid.x0 + i * grid.cell, grid.y0 + v * grid.cell)
            } else {
                0.0
            };
            let d = (gz - z) as f32;
            let up = d > *dp;
            *dp = if up { d } else { *dp };
            *sp = if up { z as f32 } else { *sp };
            up
        };
        let mut grow = |i0: usize, i1: usize, j0: usize, j1: usize| {
            bbox = Some(match bbox {
                None => CellBox { i0, i1, j0, j1 },
                Some(bx) => CellBox {
                    i0: bx.i0.min(i0),
                    i1: bx.i1.max(i1),
                    j0: bx.j0.min(j0),
                    j1: bx.j1.max(j1),
                },
            });
        };
        // Rows or columns, whichever an estimate says is cheaper: a line's set-up costs about
        // six cells of a column, a cell of a row (vectorised) 0.4 of one (strided), so columns
        // win when height - width > area / 10 (in cells).
        let area = (0..k)
            .map(|e| {
                let (p, q) = (poly[e], poly[if e + 1 == k { 0 } else { e + 1 }]);
                p[0] * q[1] - q[0] * p[1]
            })
            .sum::<f64>()
            .abs()
            / 2.0;
        if (vmax - vmin) - (umax - umin) > area / 10.0 {
            // A tall, thin polygon (a facet of a round object lying along the columns): by
            // columns, each crossing found once for many cells instead of once for the few
            // cells of each row.
            let i_start = (umin.ceil().max(0.0)) as usize;
            let i_end_f = umax.floor().min(grid.nx as f64 - 1.0);
            if i_end_f < i_start as f64 {
                continue;
            }
            let mut swapped = [[0.0f64; 3]; 8];
            for (w, q) in swapped.iter_mut().zip(poly) {
                *w = [q[1], q[0], q[2]];
            }
            let edges = edges_of(&swapped[..k]);
            for i in i_start..=i_end_f as usize {
                let u = i as i32 as f64;
                let Some((j0, j1)) = crossing(&edges[..k], u, grid.ny) else {
                    continue;
                };
                let mut any = false;
                for j in j0..=j1 {
                    let k = j * grid.nx + i;
                    any |= cell(u, j as f64, &mut depth[k], &mut surf_z[k]);
                }
                if any {
                    grow(i, i, j0, j1);
                }
            }
            continue;
        }
        let j_start = (vmin.ceil().max(0.0)) as usize;
        let j_end_f = vmax.floor().min(grid.ny as f64 - 1.0);
        if j_end_f < j_start as f64 {
            continue;
        }
        let edges = edges_of(poly);
        for j in j_start..=j_end_f as usize {
            let v = j as f64;
            // Span of the convex polygon on this row.
            let Some((i_start, i_end)) = crossing(&edges[..k], v, grid.nx) else {
                continue;
            };
            let row = j * grid.nx;
            // Branch-free (selects, so that it vectorises); indices through i32, whose
            // conversion to f64 vectorises on x86-64 (the same values).
            let mut any = false;
            let dep = &mut depth[row + i_start..=row + i_end];
            let sur = &mut surf_z[row + i_start..=row + i_end];
            for (t, (dp, sp)) in dep.iter_mut().zip(sur.iter_mut()).enumerate() {
                any |= cell((i_start + t) as i32 as f64, v, dp, sp);
            }
            if any {
                grow(i_start, i_end, j, j);
            }
        }
    }
    bbox
}

/// Area, centroid, maximum depth and normal-force estimate of the patch inside `bbox`.
#[inline(always)]
pub fn patch_stats(
    depth: &[f32],
    grid: &PadGrid,
    bbox: Option<CellBox>,
    cfg: &SensorConfig,
) -> PatchStats {
    let Some(b) = bbox else {
        return PatchStats::default();
    };
    // Branch-free. The index sums are integers (the same values as summing them in f64, which
    // is exact below 2^53); the depth sum keeps its row-major order (adding 0.0 for cells
    // outside the contact changes nothing), so the result is bit-identical to a plain loop.
    let (mut n, mut sxi, mut syi, mut sd, mut md) = (0usize, 0usize, 0usize, 0.0f64, 0.0f64);
    for j in b.j0..=b.j1 {
        let row = &depth[j * grid.nx + b.i0..j * grid.nx + b.i1 + 1];
        let (mut rn, mut rx) = (0usize, 0usize);
        for (t, &d) in row.iter().enumerate() {
            let c = (d > 0.0) as usize;
            rn += c;
            rx += c * (b.i0 + t);
        }
        for &d in row {
            let d = d as f64;
            sd += if d > 0.0 { d } else { 0.0 };
        }
        // Positive floats order as their bit patterns: an integer maximum (it vectorises) over
        // the cells with d > 0 gives the same value as `max` in f64.
        let mb = row
            .iter()
            .fold(0u32, |m, &d| m.max(d.to_bits() * (d > 0.0) as u32));
        md = md.max(f32::from_bits(mb) as f64);
        n += rn;
        sxi += rx;
        syi += rn * j;
    }
    if n == 0 {
        return PatchStats::default();
    }
    let (sx, sy) = (sxi as f64, syi as f64);
    let ca = grid.cell * grid.cell;
    PatchStats {
        area: n as f64 * ca,
        centroid: [
            grid.x0 + sx / n as f64 * grid.cell,
            grid.y0 + sy / n as f64 * grid.cell,
        ],
        max_depth: md,
        normal_force: cfg.gel_modulus / cfg.gel_thickness * sd * ca,
    }
}

/// A pose from position (m) and roll, pitch, yaw (rad), R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn pose_from_euler(x: f64, y: f64, z: f64, roll: f64, pitch: f64, yaw: f64) -> Pose {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::get_object;
    use std::f64::consts::FRAC_PI_2;

    fn setup(name: &str) -> (ObjectModel, PadGrid, SensorConfig) {
        let cfg = SensorConfig::default();
        let grid = PadGrid::new(&cfg, cfg.grid_step);
        (ObjectModel::new(get_object(name).unwrap()), grid, cfg)
    }

    fn depth_of(m: &ObjectModel, pose: &Pose, g: &PadGrid) -> (Vec<f32>, Option<CellBox>) {
        let mut d = vec![0.0f32; g.nx * g.ny];
        let mut z = vec![0.0f32; g.nx * g.ny];
        let b = rasterize_depth(m, pose, g, &mut d, &mut z);
        (d, b)
    }

    #[test]
    fn flat_face_pressed_d_gives_depth_d_over_its_footprint() {
        // The cylinder's bottom face (normal -z in the object frame) faces the gel when the
        // object is flipped upside down: Rx(pi). Centre at x = 12 mm so the circle's edge crosses.
        let (m, g, cfg) = setup("cylinder");
        let d = 0.0008;
        let pose = pose_from_euler(0.012, 0.0, -d, 0.0, 0.0, 0.0);
        // Unflipped, the bottom face is at z = -d and faces -z: exactly a flat punch.
        let (depth, bbox) = depth_of(&m, &pose, &g);
        assert!(bbox.is_some());
        let r = 0.0175;
        let mut inside = 0;
        for j in 0..g.ny {
            for i in 0..g.nx {
                let (x, y) = g.cell_centre(i, j);
                let rho = ((x - 0.012).powi(2) + y * y).sqrt();
                let v = depth[j * g.nx + i] as f64;
                if rho < r - 0.0002 {
                    assert!((v - d).abs() < 1e-7, "inside at ({x}, {y}): {v}");
                    inside += 1;
                } else if rho > r + 0.0002 {
                    assert_eq!(v, 0.0, "outside at ({x}, {y})");
                }
            }
        }
        assert!(inside > 1000);
        let s = patch_stats(&depth, &g, bbox, &cfg);
        // The circle segment inside the pad: compare the area with a fine numerical count.
        let mut expect = 0.0;
        let h = 2e-5;
        let (hw, hh) = (cfg.pad_width / 2.0, cfg.pad_height / 2.0);
        let mut y = -hh + h / 2.0;
        while y < hh {
            let mut x = -hw + h / 2.0;
            while x < hw {
                if (x - 0.012).powi(2) + y * y < r * r {
                    expect += h * h;
                }
                x += h;
            }
            y += h;
        }
        assert!(
            (s.area - expect).abs() / expect < 0.01,
            "{} vs {expect}",
            s.area
        );
        assert!((s.max_depth - d).abs() < 1e-7);
        let f = cfg.gel_modulus / cfg.gel_thickness * d * expect;
        assert!((s.normal_force - f).abs() / f < 0.01);
    }

    /// The cylinder lying on its side: axis along pad y (roll = -90 deg), side pressed by d.
    fn side_pose(r: f64, d: f64, x: f64, yaw: f64) -> Pose {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
            * UnitQuaternion::from_euler_angles(-FRAC_PI_2, 0.0, 0.0);
        Isometry3::from_parts(Translation3::new(x, -0.06, r - d), q)
    }

    #[test]
    fn cylinder_side_gives_a_strip_of_width_2_sqrt_2rd() {
        let (m, g, _) = setup("cylinder");
        let r = 0.0175;
        for d in [0.0003, 0.001, 0.0015] {
            let (depth, _) = depth_of(&m, &side_pose(r, d, 0.0, 0.0), &g);
            let expect = 2.0 * (2.0 * r * d - d * d).sqrt();
            for j in [10, 60, 110] {
                let n = (0..g.nx).filter(|&i| depth[j * g.nx + i] > 0.0).count();
                let w = n as f64 * g.cell;
                assert!(
                    (w - expect).abs() <= 1.01 * g.cell,
                    "d={d}: {w} vs {expect}"
                );
                // Depth profile is the circle: d - x^2 / (2R) approximately.
                let (x, _) = g.cell_centre(g.nx / 2, j);
                let v = depth[j * g.nx + g.nx / 2] as f64;
                let exact = d - (r - (r * r - x * x).sqrt());
                assert!((v - exact).abs() < 2e-5, "{v} vs {exact}");
            }
        }
    }

    #[test]
    fn a_strip_along_the_columns_is_the_strip_along_the_rows_turned() {
        // The cylinder along the columns (its facets rasterised by columns) and turned 90 deg
        // about the pad normal (along the rows: by rows) give the same depth, cell for cell.
        let (m, g, _) = setup("cylinder");
        let along_cols = side_pose(0.0175, 0.001, 0.0005, 0.0);
        let turn = Isometry3::rotation(Vector3::new(0.0, 0.0, FRAC_PI_2));
        let (a, _) = depth_of(&m, &along_cols, &g);
        let (b, _) = depth_of(&m, &(turn * along_cols), &g);
        // Cell (i, j) at (x, y) turns to (-y, x): cell (nx - 1 - (j + (nx - ny) / 2), i - (nx - ny) / 2).
        let off = (g.nx - g.ny) / 2;
        let mut inside = 0;
        for j in 0..g.ny {
            for i in off..off + g.ny {
                let (da, db) = (a[j * g.nx + i], b[(i - off) * g.nx + (g.nx - 1 - off - j)]);
                // Two rasterisations (by columns, by rows) of depths <= 1 mm stored as float32:
                // 4 ulps of 1 mm.
                let tol = 4.0 * f32::EPSILON * 1e-3;
                assert!((da - db).abs() <= tol, "cell ({i}, {j}): {da} vs {db}");
                inside += (da > 0.0) as usize;
            }
        }
        assert!(inside > 3000, "{inside} contact cells compared");
    }

    #[test]
    fn in_plane_rotation_moves_the_patch_where_geometry_says() {
        let (m, g, cfg) = setup("cylinder");
        let r = 0.0175;
        let d = 0.001;
        let yaw = 30f64.to_radians();
        // Rotate the strip by yaw about the pad normal: the pose is rotated about the pad origin.
        let base = side_pose(r, d, 0.003, 0.0);
        let rot = Isometry3::rotation(Vector3::new(0.0, 0.0, yaw));
        let pose = rot * base;
        let (depth, bbox) = depth_of(&m, &pose, &g);
        let s = patch_stats(&depth, &g, bbox, &cfg);
        // Every contact cell lies within the half-width of the rotated axis line through
        // (3 mm, 0) rotated by yaw, direction (-sin yaw, cos yaw).
        let c = (0.003 * yaw.cos(), 0.003 * yaw.sin());
        let n = (yaw.cos(), yaw.sin());
        let half = (2.0 * r * d - d * d).sqrt();
        let mut count = 0;
        for j in 0..g.ny {
            for i in 0..g.nx {
                let (x, y) = g.cell_centre(i, j);
                let dist = (x - c.0) * n.0 + (y - c.1) * n.1;
                let v = depth[j * g.nx + i];
                if v > 0.0 {
                    count += 1;
                    assert!(dist.abs() <= half + g.cell, "cell at distance {dist}");
                } else if dist.abs() < half - g.cell {
                    panic!("missing contact at ({x}, {y})");
                }
            }
        }
        assert!(count > 500);
        // The centroid is that of the ideal strip clipped by the pad.
        let (mut ex, mut ey, mut en) = (0.0, 0.0, 0.0);
        for j in 0..g.ny {
            for i in 0..g.nx {
                let (x, y) = g.cell_centre(i, j);
                if (((x - c.0) * n.0 + (y - c.1) * n.1).abs()) < half {
                    ex += x;
                    ey += y;
                    en += 1.0;
                }
            }
        }
        let (ex, ey) = (ex / en, ey / en);
        assert!(
            (s.centroid[0] - ex).abs() < 5e-5 && (s.centroid[1] - ey).abs() < 5e-5,
            "{:?} vs ({ex}, {ey})",
            s.centroid
        );
        assert!((s.area - en * g.cell * g.cell).abs() / s.area < 0.02);
    }

    #[test]
    fn rasterised_depth_matches_parry_ray_casts() {
        for name in ["hexagon", "big_bottle", "charger", "ellipse"] {
            let (m, g, _) = setup(name);
            let pose = pose_from_euler(0.002, -0.001, 0.0, 0.3, -0.4 + FRAC_PI_2, 0.5);
            // Push the object down until its lowest point is 1.2 mm below the gel.
            let (mins, _) = m.aabb(&pose);
            let pose = Isometry3::translation(0.0, 0.0, -mins[2] - 0.0012) * pose;
            let (depth, _) = depth_of(&m, &pose, &g);
            let mut checked = 0;
            for j in (0..g.ny).step_by(3) {
                for i in (0..g.nx).step_by(3) {
                    let (x, y) = g.cell_centre(i, j);
                    let z = m.lower_surface_z(&pose, x, y);
                    let expect = z.map(|z| (-z).max(0.0)).unwrap_or(0.0);
                    let v = depth[j * g.nx + i] as f64;
                    // The rasteriser against parry's ray casts, another algorithm whose own
                    // accuracy is far coarser than float32 rounding: the bound is a
                    // twentieth of a 39 um pixel instead, 2 um.
                    let tol = 2e-6;
                    assert!(
                        (v - expect).abs() <= tol,
                        "{name} ({i},{j}): {v} vs {expect}"
                    );
                    if expect > 0.0 {
                        checked += 1;
                    }
                }
            }
            assert!(checked > 5, "{name}: {checked}");
        }
    }

    #[test]
    fn no_contact_above_the_gel() {
        let (m, g, cfg) = setup("cuboid");
        let pose = side_pose(0.015, -0.0001, 0.0, 0.0);
        let (depth, bbox) = depth_of(&m, &pose, &g);
        assert!(bbox.is_none() && depth.iter().all(|&v| v == 0.0));
        assert_eq!(patch_stats(&depth, &g, bbox, &cfg).area, 0.0);
    }

    #[test]
    fn pose_from_array_normalises_and_rejects_zero() {
        let p = pose_from_array(&[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]).unwrap();
        assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
        assert!(pose_from_array(&[0.0; 7]).is_err());
        assert!(pose_from_array(&[0.0; 6]).is_err());
    }
}

//! The object catalogue: the single source of truth for every object's geometry.
//!
//! Object frame: origin at the centre of the bottom face, +z up along the object's axis, the
//! footprint in the xy plane. Every footprint is convex and is described as a convex core
//! (a point, a polygon or an ellipse) grown by a radius: a circle is a point grown by R, the
//! charger is a rectangle grown by its corner radius. Growing by `offset` adds to that radius,
//! which gives the exact outward offset curve (used for the hole's clearance).
//! The closed convex triangle mesh that MuJoCo collides with is the same mesh the gel feels.

use std::f64::consts::PI;

/// The surface texture the renderer imprints inside the contact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Texture {
    /// Diamond knurl (crossed helical grooves), pitch about 1.2 mm.
    Knurl,
    /// Horizontal ribs (rings around the axis), pitch about 1.5 mm.
    Ribs,
    /// Printed label: blocky raised ink glyphs, a few micrometres high in reality, exaggerated.
    Print,
    /// Corrugated cardboard: flutes along the axis plus fibre noise.
    Cardboard,
    /// Fine random grain of moulded plastic.
    Grain,
}

impl Texture {
    pub fn name(self) -> &'static str {
        match self {
            Texture::Knurl => "knurl",
            Texture::Ribs => "ribs",
            Texture::Print => "print",
            Texture::Cardboard => "cardboard",
            Texture::Grain => "grain",
        }
    }
}

/// The convex core of a footprint (before growing by the radius).
#[derive(Clone, Debug, PartialEq)]
pub enum Core {
    /// A single point (circle footprints).
    Point,
    /// A convex polygon, counter-clockwise vertices (metres).
    Polygon(Vec<[f64; 2]>),
    /// An ellipse with semi-axes a (x) and b (y).
    Ellipse { a: f64, b: f64 },
}

/// One object of the catalogue (all lengths in metres).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSpec {
    pub name: &'static str,
    /// "cylinder", "hexagonal_prism", "elliptical_cylinder", "cuboid", "chamfered_cylinder",
    /// "rounded_box".
    pub kind: &'static str,
    pub novel: bool,
    /// Extent along x.
    pub width: f64,
    /// Extent along y.
    pub depth: f64,
    pub height: f64,
    /// Height of the grasp centre above the bottom face.
    pub grasp_height: f64,
    pub texture: Texture,
    /// 45-degree chamfer of the bottom edge (0 for none).
    pub chamfer: f64,
    /// Radius of the vertical edges (corner radius of the footprint; R for circles).
    pub corner_radius: f64,
    /// Texture relief amplitude (m).
    pub texture_amplitude: f64,
    pub core: Core,
}

pub const TRAINING_OBJECTS: [&str; 4] = ["cylinder", "hexagon", "ellipse", "cuboid"];
pub const NOVEL_OBJECTS: [&str; 4] = ["big_bottle", "small_bottle", "charger", "paper_box"];

fn rect(w: f64, d: f64) -> Core {
    let (x, y) = (w / 2.0, d / 2.0);
    Core::Polygon(vec![[-x, -y], [x, -y], [x, y], [-x, y]])
}

fn hexagon(across_flats: f64) -> Core {
    // Flats face +-x, corners at +-y: width (x) = across flats, depth (y) = across corners.
    let r = across_flats / 2.0 / (PI / 6.0).cos();
    Core::Polygon(
        (0..6)
            .map(|i| {
                let a = PI / 6.0 + i as f64 * PI / 3.0 - PI / 3.0;
                [r * a.cos(), r * a.sin()]
            })
            .collect(),
    )
}

/// The full catalogue, training objects first.
pub fn catalogue() -> Vec<ObjectSpec> {
    let mm = 1e-3;
    let hex_depth = 35.0 * mm / (PI / 6.0).cos();
    vec![
        ObjectSpec {
            name: "cylinder",
            kind: "cylinder",
            novel: false,
            width: 35.0 * mm,
            depth: 35.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Knurl,
            chamfer: 0.0,
            corner_radius: 17.5 * mm,
            texture_amplitude: 0.06 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "hexagon",
            kind: "hexagonal_prism",
            novel: false,
            width: 35.0 * mm,
            depth: hex_depth,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Ribs,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.05 * mm,
            core: hexagon(35.0 * mm),
        },
        ObjectSpec {
            name: "ellipse",
            kind: "elliptical_cylinder",
            novel: false,
            width: 40.0 * mm,
            depth: 30.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Print,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.04 * mm,
            core: Core::Ellipse {
                a: 20.0 * mm,
                b: 15.0 * mm,
            },
        },
        ObjectSpec {
            name: "cuboid",
            kind: "cuboid",
            novel: false,
            width: 40.0 * mm,
            depth: 30.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Cardboard,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.05 * mm,
            core: rect(40.0 * mm, 30.0 * mm),
        },
        ObjectSpec {
            name: "big_bottle",
            kind: "chamfered_cylinder",
            novel: true,
            width: 45.0 * mm,
            depth: 45.0 * mm,
            height: 120.0 * mm,
            grasp_height: 70.0 * mm,
            texture: Texture::Ribs,
            chamfer: 5.0 * mm,
            corner_radius: 22.5 * mm,
            texture_amplitude: 0.06 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "small_bottle",
            kind: "cylinder",
            novel: true,
            width: 30.0 * mm,
            depth: 30.0 * mm,
            height: 90.0 * mm,
            grasp_height: 55.0 * mm,
            texture: Texture::Print,
            chamfer: 0.0,
            corner_radius: 15.0 * mm,
            texture_amplitude: 0.04 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "charger",
            kind: "rounded_box",
            novel: true,
            width: 42.0 * mm,
            depth: 26.0 * mm,
            height: 70.0 * mm,
            grasp_height: 45.0 * mm,
            texture: Texture::Grain,
            chamfer: 0.0,
            corner_radius: 6.0 * mm,
            texture_amplitude: 0.03 * mm,
            core: rect(30.0 * mm, 14.0 * mm),
        },
        ObjectSpec {
            name: "paper_box",
            kind: "cuboid",
            novel: true,
            width: 45.0 * mm,
            depth: 32.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Cardboard,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.06 * mm,
            core: rect(45.0 * mm, 32.0 * mm),
        },
    ]
}

/// Names of all objects, training first.
pub fn object_names() -> Vec<&'static str> {
    TRAINING_OBJECTS
        .iter()
        .chain(NOVEL_OBJECTS.iter())
        .copied()
        .collect()
}

/// Error for an unknown object name; its message lists the valid names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownObject(pub String);

impl std::fmt::Display for UnknownObject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown object {:?}; valid names: {}",
            self.0,
            object_names().join(", ")
        )
    }
}

impl std::error::Error for UnknownObject {}

/// Looks an object up by name.
pub fn get_object(name: &str) -> Result<ObjectSpec, UnknownObject> {
    catalogue()
        .into_iter()
        .find(|o| o.name == name)
        .ok_or_else(|| UnknownObject(name.to_string()))
}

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

    /// Texture relief (m, >= 0) at a point of the object's surface, object frame.
    /// Procedural solid textures: no parametrisation of the surface is needed.
    #[inline(always)]
    pub fn texture_height(&self, p: [f64; 3]) -> f64 {
        self.texture_height_memo(p, &mut HashMemo::default())
    }

    /// [`Self::texture_height`], reusing the last hash in `memo` when neighbouring points fall
    /// in the same texture cell (texture cells span several depth cells). The same value.
    #[inline(always)]
    pub fn texture_height_memo(&self, p: [f64; 3], memo: &mut HashMemo) -> f64 {
        let a = self.texture_amplitude;
        let (x, y, z) = (p[0] * 1e3, p[1] * 1e3, p[2] * 1e3); // millimetres
        match self.texture {
            Texture::Knurl => {
                // Crossed helical grooves: ridges where both families are high.
                let s = x + y;
                let u = wave((s + z) / 1.2);
                let v = wave((s - z) / 1.2);
                a * (0.5 + 0.25 * (u + v)).clamp(0.0, 1.0)
            }
            Texture::Ribs => {
                let c = wave(z / 1.5);
                a * (c.max(0.0)).powi(2)
            }
            Texture::Print => {
                // Glyph-like blocks on a 0.8 mm grid in lines of text.
                let line = fast_floor(z / 2.4);
                let in_line = (z - line * 2.4) < 1.6;
                if !in_line {
                    return 0.0;
                }
                let col = fast_floor((x + y) / 0.8);
                let row = fast_floor(z / 0.8);
                if memo.get(col as i64, row as i64 + 97 * line as i64) > 0.45 {
                    a
                } else {
                    0.0
                }
            }
            Texture::Cardboard => {
                let flutes = 0.5 + 0.5 * wave((x + y) / 3.5);
                let fibre = memo.get(fast_floor(x * 4.0) as i64, fast_floor(z * 4.0) as i64);
                a * (0.7 * flutes + 0.3 * fibre)
            }
            Texture::Grain => {
                let g = memo.get(fast_floor((x + y) * 3.0) as i64, fast_floor(z * 3.0) as i64);
                a * g
            }
        }
    }
}

/// Work buffers of [`ObjectSpec::texture_row`] (one value per cell of a row).
#[derive(Clone, Debug, Default)]
pub struct TextureRow {
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    fade: Vec<f64>,
}

/// `floor(x)` for |x| < 2^51 without a libm call or an integer conversion, so that it
/// vectorises: the same value as `x.floor()` and [`fast_floor`] there.
#[inline(always)]
fn floor_exact(x: f64) -> f64 {
    const C: f64 = 4_503_599_627_370_496.0; // 2^52
    let r = if x >= 0.0 { (x + C) - C } else { (x - C) + C };
    if r > x {
        r - 1.0
    } else {
        r
    }
}

/// [`wave`] with [`floor_exact`] (the same value for |t| < 2^51).
#[inline(always)]
fn wave_v(t: f64) -> f64 {
    let f = t - floor_exact(t);
    let tri = 4.0 * (f - 0.5).abs() - 1.0;
    tri * (1.5 - 0.5 * tri * tri)
}

impl ObjectSpec {
    /// The texture term of cells `first..first + out.len()` of a row of depth cells, written
    /// to `out` (`depth`, `surf` and `out` hold those cells): for cell n with depth
    /// `depth[n - first] > 0`, `texture_height(p) * gain * min(depth / fade, 1)` at the
    /// object-frame point `p = (p0 + dx * n) + dz * surf[n - first]`, else 0. Bit-identical to calling
    /// [`Self::texture_height`] per cell: a branch-free pass that vectorises computes every
    /// floating-point term, a scalar pass only the hashes (reused along the row).
    /// Coordinates beyond 2^51 texture periods (about 10^12 m) are outside its exact range.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub fn texture_row(
        &self,
        p0: [f64; 3],
        dx: [f64; 3],
        dz: [f64; 3],
        first: usize,
        depth: &[f32],
        surf: &[f32],
        gain: f64,
        fade: f64,
        buf: &mut TextureRow,
        out: &mut [f32],
    ) {
        let n = out.len();
        debug_assert!(depth.len() == n && surf.len() == n);
        for v in [&mut buf.a, &mut buf.b, &mut buf.c, &mut buf.fade] {
            v.clear();
            v.resize(n, 0.0);
        }
        let amp = self.texture_amplitude;
        // Pass 1, branch-free: the point in millimetres, its float terms and the fade factor.
        for (f, &d) in buf.fade.iter_mut().zip(depth) {
            *f = (d as f64 / fade).min(1.0);
        }
        // One loop per texture (each vectorises); `body(x, y, z) -> (a, b, c)`.
        #[inline(always)]
        fn run(
            p0: [f64; 3],
            dx: [f64; 3],
            dz: [f64; 3],
            first: usize,
            surf: &[f32],
            buf: &mut TextureRow,
            body: impl Fn(f64, f64, f64) -> (f64, f64, f64),
        ) {
            let n = surf.len();
            let (a, b, c) = (&mut buf.a[..n], &mut buf.b[..n], &mut buf.c[..n]);
            let first = first as i32;
            for k in 0..n {
                // Through i32: converting usize to f64 does not vectorise on x86-64.
                let (kf, sz) = ((first + k as i32) as f64, surf[k] as f64);
                let x = (p0[0] + dx[0] * kf + dz[0] * sz) * 1e3;
                let y = (p0[1] + dx[1] * kf + dz[1] * sz) * 1e3;
                let z = (p0[2] + dx[2] * kf + dz[2] * sz) * 1e3;
                (a[k], b[k], c[k]) = body(x, y, z);
            }
        }
        match self.texture {
            Texture::Knurl => run(p0, dx, dz, first, surf, buf, |x, y, z| {
                let s = x + y;
                let u = wave_v((s + z) / 1.2);
                let v = wave_v((s - z) / 1.2);
                (amp * (0.5 + 0.25 * (u + v)).clamp(0.0, 1.0), 0.0, 0.0)
            }),
            Texture::Ribs => run(p0, dx, dz, first, surf, buf, |_, _, z| {
                let c = wave_v(z / 1.5).max(0.0);
                (amp * (c * c), 0.0, 0.0)
            }),
            // a: in a line of text (1) or not (0); b, c: the glyph cell.
            Texture::Print => run(p0, dx, dz, first, surf, buf, |x, y, z| {
                let line = floor_exact(z / 2.4);
                (
                    if (z - line * 2.4) < 1.6 { 1.0 } else { 0.0 },
                    floor_exact((x + y) / 0.8),
                    floor_exact(z / 0.8) + 97.0 * line,
                )
            }),
            Texture::Cardboard => run(p0, dx, dz, first, surf, buf, |x, y, z| {
                (
                    0.5 + 0.5 * wave_v((x + y) / 3.5),
                    floor_exact(x * 4.0),
                    floor_exact(z * 4.0),
                )
            }),
            Texture::Grain => run(p0, dx, dz, first, surf, buf, |x, y, z| {
                (0.0, floor_exact((x + y) * 3.0), floor_exact(z * 3.0))
            }),
        }
        // Pass 2: the hashes and the masked product: 4 cells at a time with AVX2 for the
        // textures that hash, then (or else) scalar with a memo of the last hash.
        #[allow(unused_mut)]
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if matches!(
            self.texture,
            Texture::Print | Texture::Cardboard | Texture::Grain
        ) && std::arch::is_x86_feature_detected!("avx2")
        {
            // SAFETY: AVX2 detected just above; every buffer holds `n` values.
            done = unsafe { self.hashed_cells_avx2(depth, buf, gain, out) };
        }
        let mut memo = HashMemo::default();
        let cells = out
            .iter_mut()
            .zip(depth)
            .zip(&buf.a)
            .zip(buf.b.iter().zip(&buf.c));
        for ((((o, &d), &a), (&b, &c)), &f) in cells.zip(&buf.fade).skip(done) {
            if d <= 0.0 {
                *o = 0.0;
                continue;
            }
            let h = match self.texture {
                Texture::Knurl | Texture::Ribs => a,
                Texture::Print => {
                    if a > 0.0 && memo.get(b as i64, c as i64) > 0.45 {
                        amp
                    } else {
                        0.0
                    }
                }
                Texture::Cardboard => amp * (0.7 * a + 0.3 * memo.get(b as i64, c as i64)),
                Texture::Grain => amp * memo.get(b as i64, c as i64),
            };
            *o = (h * gain * f) as f32;
        }
    }
}

impl ObjectSpec {
    /// Pass 2 of [`Self::texture_row`] for the hashing textures, 4 cells at a time: the same
    /// values as the scalar pass (the hash in exact 64-bit integer arithmetic, the products in
    /// the same order). Returns the number of cells done (a multiple of 4).
    ///
    /// Safety: the CPU must support AVX2; `buf`'s rows and `depth` hold `out.len()` values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn hashed_cells_avx2(
        &self,
        depth: &[f32],
        buf: &TextureRow,
        gain: f64,
        out: &mut [f32],
    ) -> usize {
        use std::arch::x86_64::*;
        let n = out.len() / 4 * 4;
        assert!(depth.len() >= n && buf.a.len() >= n && buf.b.len() >= n && buf.c.len() >= n);
        assert!(buf.fade.len() >= n);
        let amp = _mm256_set1_pd(self.texture_amplitude);
        let (vgain, zero) = (_mm256_set1_pd(gain), _mm256_setzero_pd());
        let (c07, c03, c045) = (
            _mm256_set1_pd(0.7),
            _mm256_set1_pd(0.3),
            _mm256_set1_pd(0.45),
        );
        for k in (0..n).step_by(4) {
            let ld = |v: &[f64]| _mm256_loadu_pd(v.as_ptr().add(k));
            let (a, h) = (ld(&buf.a), hash2_avx2(ld(&buf.b), ld(&buf.c)));
            let ht = match self.texture {
                Texture::Print => {
                    let on = _mm256_and_pd(
                        _mm256_cmp_pd(a, zero, _CMP_GT_OQ),
                        _mm256_cmp_pd(h, c045, _CMP_GT_OQ),
                    );
                    _mm256_and_pd(on, amp)
                }
                Texture::Cardboard => _mm256_mul_pd(
                    amp,
                    _mm256_add_pd(_mm256_mul_pd(c07, a), _mm256_mul_pd(c03, h)),
                ),
                _ => _mm256_mul_pd(amp, h),
            };
            let v = _mm256_cvtpd_ps(_mm256_mul_pd(_mm256_mul_pd(ht, vgain), ld(&buf.fade)));
            // 0 where `d <= 0.0` (outside the contact), the value elsewhere (NaN included).
            let d = _mm_loadu_ps(depth.as_ptr().add(k));
            let inside = _mm_cmp_ps(d, _mm_setzero_ps(), _CMP_NLE_UQ);
            _mm_storeu_ps(out.as_mut_ptr().add(k), _mm_and_ps(v, inside));
        }
        n
    }
}

/// [`hash2`] of 4 lanes of integral floats (|x| < 2^51), in AVX2's 32-bit multiplies: the
/// same 64-bit values and the same float. Safety: the CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn hash2_avx2(
    a: std::arch::x86_64::__m256d,
    b: std::arch::x86_64::__m256d,
) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::*;
    // Integral |x| < 2^51 to i64: x + 1.5 * 2^52 holds x in its low mantissa bits.
    let magic = _mm256_set1_pd(6_755_399_441_055_744.0);
    let to_i64 = |x: __m256d| {
        _mm256_sub_epi64(
            _mm256_castpd_si256(_mm256_add_pd(x, magic)),
            _mm256_castpd_si256(magic),
        )
    };
    // The low 64 bits of x * k.
    let mul = |x: __m256i, k: u64| {
        let (klo, khi) = (
            _mm256_set1_epi64x(k as u32 as i64),
            _mm256_set1_epi64x((k >> 32) as i64),
        );
        let lo = _mm256_mul_epu32(x, klo);
        let cross = _mm256_add_epi64(
            _mm256_mul_epu32(_mm256_srli_epi64(x, 32), klo),
            _mm256_mul_epu32(x, khi),
        );
        _mm256_add_epi64(lo, _mm256_slli_epi64(cross, 32))
    };
    let mut h = _mm256_xor_si256(
        mul(to_i64(a), 0x9E37_79B9_7F4A_7C15),
        mul(to_i64(b), 0xC2B2_AE3D_27D4_EB4F),
    );
    h = _mm256_xor_si256(h, _mm256_srli_epi64(h, 33));
    h = mul(h, 0xFF51_AFD7_ED55_8CCD);
    h = _mm256_xor_si256(h, _mm256_srli_epi64(h, 33));
    // v < 2^53 to f64 exactly: its high 21 and low 32 bits, each through 2^52's mantissa.
    let v = _mm256_srli_epi64(h, 11);
    let two52 = _mm256_set1_pd(4_503_599_627_370_496.0);
    let half = |x: __m256i| {
        _mm256_sub_pd(
            _mm256_castsi256_pd(_mm256_or_si256(x, _mm256_castpd_si256(two52))),
            two52,
        )
    };
    let lo = half(_mm256_and_si256(v, _mm256_set1_epi64x(0xFFFF_FFFF)));
    let hi = half(_mm256_srli_epi64(v, 32));
    let f = _mm256_add_pd(_mm256_mul_pd(hi, _mm256_set1_pd(4_294_967_296.0)), lo);
    _mm256_mul_pd(f, _mm256_set1_pd(1.0 / 9_007_199_254_740_992.0))
}

/// The last `hash2` computed: its arguments and value.
#[derive(Clone, Copy, Debug)]
pub struct HashMemo {
    key: (i64, i64),
    value: f64,
}

impl Default for HashMemo {
    fn default() -> Self {
        HashMemo {
            key: (i64::MIN, i64::MIN),
            value: hash2(i64::MIN, i64::MIN),
        }
    }
}

impl HashMemo {
    /// `hash2(a, b)`, from the memo when the arguments are the last ones.
    #[inline(always)]
    pub fn get(&mut self, a: i64, b: i64) -> f64 {
        if self.key != (a, b) {
            self.key = (a, b);
            self.value = hash2(a, b);
        }
        self.value
    }
}

/// `x.floor()` without a libm call (the x86-64 baseline has no SSE4.1 rounding instruction).
#[inline]
pub fn fast_floor(x: f64) -> f64 {
    let f = x as i64 as f64;
    if f > x {
        f - 1.0
    } else {
        f
    }
}

/// A cheap cosine-like wave of period 1: 1 at integers, -1 at half-integers.
#[inline]
pub fn wave(t: f64) -> f64 {
    let f = t - fast_floor(t);
    let tri = 4.0 * (f - 0.5).abs() - 1.0;
    tri * (1.5 - 0.5 * tri * tri)
}

/// A hash of two integers to [0, 1).
#[inline]
pub fn hash2(a: i64, b: i64) -> f64 {
    let mut h = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    // Below 2^53, through i64: the same value as `u64 as f64`, in one instruction.
    ((h >> 11) as i64) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_exact_is_floor() {
        let mut xs = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.5, -2.5, 1e-300, -1e-300];
        xs.extend([
            1e15 + 0.5,
            -1e15 - 0.5,
            2f64.powi(51) - 1.0,
            -(2f64.powi(51) - 1.0),
        ]);
        for k in -2000..2000 {
            let x = k as f64 * 0.37 + 1e-3 * (k % 7) as f64;
            xs.push(x);
            if x != 0.0 {
                // The neighbouring floats (toward and away from zero).
                xs.extend([
                    f64::from_bits(x.to_bits() + 1),
                    f64::from_bits(x.to_bits() - 1),
                ]);
            }
        }
        // floor is exact in IEEE arithmetic, so every implementation gives the same float, and
        // wave_v and wave then run the same operations on it: exact comparisons.
        for x in xs {
            assert_eq!(floor_exact(x), x.floor(), "{x}");
            assert_eq!(floor_exact(x), fast_floor(x), "{x}");
            assert_eq!(wave_v(x), wave(x), "{x}");
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    #[cfg_attr(not(host_avx2), ignore = "needs a CPU with AVX2")]
    fn hash2_avx2_is_hash2() {
        use std::arch::x86_64::*;
        // Ignored where the build found no AVX2; run anyway (--ignored), it stops here
        // instead of executing AVX2 instructions.
        assert!(
            std::arch::is_x86_feature_detected!("avx2"),
            "this CPU has no AVX2"
        );
        let big = (1i64 << 51) - 1;
        let mut vals: Vec<i64> = vec![
            0,
            1,
            -1,
            2,
            -2,
            97,
            -97,
            123_456_789,
            -987_654_321,
            big,
            -big,
        ];
        vals.extend((-300..300).map(|k| k * 7919 + k * k * 31));
        for w in vals.windows(8) {
            let (a, b) = (&w[..4], &w[4..]);
            let f = |v: &[i64]| [v[0] as f64, v[1] as f64, v[2] as f64, v[3] as f64];
            let mut got = [0.0f64; 4];
            // SAFETY: AVX2 detected above.
            unsafe {
                let h = hash2_avx2(
                    _mm256_loadu_pd(f(a).as_ptr()),
                    _mm256_loadu_pd(f(b).as_ptr()),
                );
                _mm256_storeu_pd(got.as_mut_ptr(), h);
            }
            // 64-bit integer arithmetic converted once to f64: nothing rounds differently, so
            // the bits must agree.
            for l in 0..4 {
                assert_eq!(
                    got[l].to_bits(),
                    hash2(a[l], b[l]).to_bits(),
                    "{} {}",
                    a[l],
                    b[l]
                );
            }
        }
    }

    #[test]
    fn texture_row_is_texture_height_per_cell() {
        // Every texture, a tilted row through the object, some cells outside the contact; far
        // from the origin too (10^7 m).
        for (spec, far) in catalogue()
            .into_iter()
            .flat_map(|s| [(s.clone(), false), (s, true)])
        {
            let n = 97;
            let (mut p0, dx, dz) = (
                [0.0031, -0.0127, 0.0214],
                [1.5e-4, 2e-5, -3e-5],
                [0.1, 0.3, 0.95],
            );
            if far {
                p0 = [1.0e7, -3.0e6, 2.5e6];
            }
            let depth: Vec<f32> = (0..n)
                .map(|k| {
                    if k % 11 == 3 {
                        0.0
                    } else {
                        1e-6 * (k as f32 + 1.0)
                    }
                })
                .collect();
            let surf: Vec<f32> = (0..n).map(|k| -1e-5 * k as f32).collect();
            let (gain, fade) = (1.3, 5e-5);
            let mut out = vec![f32::NAN; n];
            spec.texture_row(
                p0,
                dx,
                dz,
                0,
                &depth,
                &surf,
                gain,
                fade,
                &mut TextureRow::default(),
                &mut out,
            );
            // A part of the row gives the same cells.
            let mut part = vec![f32::NAN; n - 30];
            spec.texture_row(
                p0,
                dx,
                dz,
                20,
                &depth[20..n - 10],
                &surf[20..n - 10],
                gain,
                fade,
                &mut TextureRow::default(),
                &mut part,
            );
            // The same kernel on a part of the row: exact.
            for (k, v) in part.iter().enumerate() {
                assert_eq!(
                    v.to_bits(),
                    out[20 + k].to_bits(),
                    "{} part cell {k}",
                    spec.name
                );
            }
            let mut nonzero = 0;
            for k in 0..n {
                let (kf, sz) = (k as f64, surf[k] as f64);
                let p = [
                    p0[0] + dx[0] * kf + dz[0] * sz,
                    p0[1] + dx[1] * kf + dz[1] * sz,
                    p0[2] + dx[2] * kf + dz[2] * sz,
                ];
                let d = depth[k] as f64;
                let want = if d > 0.0 {
                    (spec.texture_height(p) * gain * (d / fade).min(1.0)) as f32
                } else {
                    0.0
                };
                // Exact although the row pass is another implementation: it runs the per-cell
                // float operations in the same order (Rust contracts nothing into FMA), and the
                // texture hashes floor(p), which one ulp can change entirely, so a tolerance
                // would hide a real mismatch rather than absorb rounding.
                assert_eq!(out[k].to_bits(), want.to_bits(), "{} cell {k}", spec.name);
                nonzero += (want != 0.0) as usize;
            }
            assert!(nonzero > 10, "{}: {nonzero}", spec.name);
        }
    }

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
    fn fast_floor_is_floor() {
        for k in -400..400 {
            let x = k as f64 * 0.37 - 0.001;
            assert_eq!(fast_floor(x), x.floor(), "{x}");
        }
        assert_eq!(fast_floor(-2.0), -2.0);
        assert_eq!(fast_floor(3.0), 3.0);
    }

    #[test]
    fn wave_is_a_cosine_lookalike() {
        for k in 0..100 {
            let t = k as f64 / 37.0 - 1.0;
            assert!((wave(t) - (2.0 * PI * t).cos()).abs() < 0.03, "{t}");
        }
    }

    #[test]
    fn unknown_name_lists_valid_names() {
        let e = get_object("teapot").unwrap_err().to_string();
        assert!(e.contains("teapot") && e.contains("paper_box") && e.contains("cylinder"));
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

//! Procedural surface textures: the relief the renderer imprints inside the contact, per point
//! and per row of depth cells (scalar and AVX2 paths giving the same floats).
//!
//! Above 500 lines with its unit tests (the scalar and AVX2 paths compared beside the code).

use super::{ObjectSpec, Texture};

impl ObjectSpec {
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
    use super::super::catalogue;
    use super::*;
    use std::f64::consts::PI;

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
}

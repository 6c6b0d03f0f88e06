//! The renderer's pixel loops, each with the scalar arithmetic and, where the CPU has AVX2, a
//! vectorised path that gives the same bytes.

/// Horizontal weights (eighths) of the 4 pixel columns between two cell centres for
/// `grid_step` 4, and per interleaved RGB value of those columns.
pub(super) const FULL_RUN: [i16; 4] = [1, 3, 5, 7];
pub(super) const FULL_WB: [i16; 12] = [1, 1, 1, 3, 3, 3, 5, 5, 5, 7, 7, 7];
pub(super) const FULL_WA: [i16; 12] = [7, 7, 7, 5, 5, 5, 3, 3, 3, 1, 1, 1];

/// `clamp(src + noise, 0, 255)`: the background plus its noise. Biased by 128 into i8, one
/// saturating signed add (a single instruction per 32 pixels when vectorised).
#[inline(always)]
pub(super) fn noisy_add(s: u8, n: i8) -> u8 {
    (((s ^ 0x80) as i8).saturating_add(n) as u8) ^ 0x80
}

#[inline(always)]
pub(super) fn noisy_copy(dst: &mut [u8], src: &[u8], noise: &[i8]) {
    for ((d, &s), &n) in dst.iter_mut().zip(src).zip(noise) {
        *d = noisy_add(s, n);
    }
}

/// The horizontal expansion of `runs` full runs (grid_step 4) of one cell row: run q reads
/// the 3 + 3 values of cells q and q + 1 at `delta[3 q..]` and writes the 12 values
/// `(a * wa + b * wb + 4) >> 3` of its 4 pixel columns at `out[12 q..]` (weights 1, 3, 5, 7
/// eighths), the same i16 arithmetic as the scalar loop. Each run is one 16-lane store
/// (the 4 extra lanes are overwritten by the next run or fall in the slack).
///
/// Safety: the CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn expand_full_runs_avx2(delta: &[i16], runs: usize, out: &mut [i16]) {
    use std::arch::x86_64::*;
    if runs == 0 {
        return;
    }
    // Bounds of the unaligned 8-lane loads and 16-lane stores.
    assert!(delta.len() >= 3 * (runs - 1) + 8 && out.len() >= 12 * (runs - 1) + 16);
    // Byte shuffles (within each 128-bit half): lane q takes a[q % 3] (or b[q % 3]) for
    // q < 12, zero above.
    let sel = |off: i8| {
        let mut m = [-1i8; 32];
        for q in 0..12 {
            let src = off + (q % 3) as i8;
            let pos = if q < 8 { 2 * q } else { 16 + 2 * (q - 8) };
            m[pos] = 2 * src;
            m[pos + 1] = 2 * src + 1;
        }
        m
    };
    let (ma, mb) = (sel(0), sel(3));
    let ma = _mm256_loadu_si256(ma.as_ptr() as *const __m256i);
    let mb = _mm256_loadu_si256(mb.as_ptr() as *const __m256i);
    let mut wa = [0i16; 16];
    let mut wb = [0i16; 16];
    wa[..12].copy_from_slice(&FULL_WA);
    wb[..12].copy_from_slice(&FULL_WB);
    let wa = _mm256_loadu_si256(wa.as_ptr() as *const __m256i);
    let wb = _mm256_loadu_si256(wb.as_ptr() as *const __m256i);
    let four = _mm256_set1_epi16(4);
    let (src, dst) = (delta.as_ptr(), out.as_mut_ptr());
    for q in 0..runs {
        let v = _mm_loadu_si128(src.add(3 * q) as *const __m128i);
        let vv = _mm256_broadcastsi128_si256(v);
        let x = _mm256_mullo_epi16(_mm256_shuffle_epi8(vv, ma), wa);
        let y = _mm256_mullo_epi16(_mm256_shuffle_epi8(vv, mb), wb);
        let r = _mm256_srai_epi16(_mm256_add_epi16(_mm256_add_epi16(x, y), four), 3);
        _mm256_storeu_si256(dst.add(12 * q) as *mut __m256i, r);
    }
}

/// A marker sprite's row: `d = (d * (g + 1)) >> 8` for every byte, 32 at a time (the same
/// arithmetic as the scalar loop). Safety: the CPU must support AVX2; `dst` and `g` have the
/// same length, a multiple of 32.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn stamp_row_avx2(dst: &mut [u8], g: &[u8]) {
    use std::arch::x86_64::*;
    assert!(dst.len() == g.len() && dst.len() % 32 == 0);
    let one = _mm256_set1_epi16(1);
    for k in (0..dst.len()).step_by(32) {
        let d = _mm256_loadu_si256(dst.as_ptr().add(k) as *const __m256i);
        let f = _mm256_loadu_si256(g.as_ptr().add(k) as *const __m256i);
        let half = |v: __m256i, hi: bool| {
            _mm256_cvtepu8_epi16(if hi {
                _mm256_extracti128_si256(v, 1)
            } else {
                _mm256_castsi256_si128(v)
            })
        };
        // d * (g + 1) <= 255 * 256 fits in u16; the shift is logical.
        let lo = _mm256_mullo_epi16(half(d, false), _mm256_add_epi16(half(f, false), one));
        let hi = _mm256_mullo_epi16(half(d, true), _mm256_add_epi16(half(f, true), one));
        let (lo, hi) = (_mm256_srli_epi16(lo, 8), _mm256_srli_epi16(hi, 8));
        let packed = _mm256_permute4x64_epi64(_mm256_packus_epi16(lo, hi), 0b11_01_10_00);
        _mm256_storeu_si256(dst.as_mut_ptr().add(k) as *mut __m256i, packed);
    }
}

/// The shading change of a row of cells as interleaved i16 RGB: `c as i16` of each channel
/// (Rust's saturating cast: NaN gives 0), 0 where the cell is flat (both slopes 0: a flat cell
/// changes nothing, exactly, whatever the rounding of the lights). 8 cells at a time with AVX2.
#[inline(always)]
pub(super) fn levels(out: &mut [i16], g: [&[f32]; 2], dc: [&[f32]; 3]) {
    let n = out.len() / 3;
    assert!(g.iter().all(|v| v.len() >= n) && dc.iter().all(|v| v.len() >= n));
    #[allow(unused_mut)]
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 detected just above; the lengths are checked above.
        done = unsafe { levels_avx2(out, g, dc) };
    }
    for k in done..n {
        let flat = g[0][k] == 0.0 && g[1][k] == 0.0;
        for c in 0..3 {
            out[3 * k + c] = if flat { 0 } else { dc[c][k] as i16 };
        }
    }
}

/// [`levels`] for the first `8 * (n / 8)` cells; returns that count. Values are within
/// +-2040 or NaN (clamped by the caller), so truncation then a saturating pack is the cast.
/// Safety: the CPU must support AVX2; every input holds at least `out.len() / 3` values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn levels_avx2(out: &mut [i16], g: [&[f32]; 2], dc: [&[f32]; 3]) -> usize {
    use std::arch::x86_64::*;
    let n = out.len() / 3 / 8 * 8;
    // Byte shuffles of the interleave: output vector k (8 i16) takes value q = 8 k + p from
    // channel q % 3, cell q / 3 (of the 8).
    let mut masks = [[-1i8; 16]; 9];
    for k in 0..3 {
        for p in 0..8 {
            let q = 8 * k + p;
            let (c, e) = (q % 3, q / 3);
            masks[3 * k + c][2 * p] = 2 * e as i8;
            masks[3 * k + c][2 * p + 1] = 2 * e as i8 + 1;
        }
    }
    let masks = masks.map(|m| _mm_loadu_si128(m.as_ptr() as *const __m128i));
    let zero = _mm256_setzero_ps();
    for k in (0..n).step_by(8) {
        let gx = _mm256_loadu_ps(g[0].as_ptr().add(k));
        let gy = _mm256_loadu_ps(g[1].as_ptr().add(k));
        let keep = _mm256_or_ps(
            _mm256_cmp_ps(gx, zero, _CMP_NEQ_UQ),
            _mm256_cmp_ps(gy, zero, _CMP_NEQ_UQ),
        );
        let ch = [0, 1, 2].map(|c| {
            let v = _mm256_loadu_ps(dc[c].as_ptr().add(k));
            // NaN and flat cells to 0.0, then truncate and pack with saturation.
            let v = _mm256_and_ps(v, _mm256_and_ps(keep, _mm256_cmp_ps(v, v, _CMP_ORD_Q)));
            let i = _mm256_cvttps_epi32(v);
            _mm_packs_epi32(_mm256_castsi256_si128(i), _mm256_extracti128_si256(i, 1))
        });
        let dst = out.as_mut_ptr().add(3 * k) as *mut __m128i;
        for o in 0..3 {
            let v = _mm_or_si128(
                _mm_or_si128(
                    _mm_shuffle_epi8(ch[0], masks[3 * o]),
                    _mm_shuffle_epi8(ch[1], masks[3 * o + 1]),
                ),
                _mm_shuffle_epi8(ch[2], masks[3 * o + 2]),
            );
            _mm_storeu_si128(dst.add(o), v);
        }
    }
    n
}

/// `dst.copy_from_slice(src)`, with non-temporal stores where AVX2 is available: the frame
/// goes to memory without first being read into the cache (the copy's bytes are visible to
/// later loads of this thread as usual; the fence orders them before any later store).
#[inline(always)]
pub(super) fn stream_copy(dst: &mut [u8], src: &[u8]) {
    assert_eq!(dst.len(), src.len());
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected just above; lengths are equal (asserted).
        unsafe { stream_copy_avx2(dst, src) };
        return;
    }
    dst.copy_from_slice(src);
}

/// Safety: the CPU must support AVX2 and `dst.len() == src.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stream_copy_avx2(dst: &mut [u8], src: &[u8]) {
    use std::arch::x86_64::*;
    let n = dst.len();
    // Head: up to the first 32-byte aligned destination byte.
    let head = (dst.as_ptr().align_offset(32)).min(n);
    dst[..head].copy_from_slice(&src[..head]);
    let body = (n - head) / 32 * 32;
    let (d, s) = (dst.as_mut_ptr().add(head), src.as_ptr().add(head));
    let mut k = 0;
    while k < body {
        let v = _mm256_loadu_si256(s.add(k) as *const __m256i);
        _mm256_stream_si256(d.add(k) as *mut __m256i, v);
        k += 32;
    }
    _mm_sfence();
    dst[head + body..].copy_from_slice(&src[head + body..]);
}

/// The fused pixel pass over whole 32-byte blocks of a patch row:
/// `d = clamp(clamp(bg + noise) + ((a * wa + b * wb + 32) >> 6), 0, 255)`, the same integer
/// arithmetic as the scalar loop (no intermediate overflows i16). Returns the number of bytes
/// written: the whole row when it has at least 32 (the last block overlaps the one before it:
/// each output byte depends on the inputs alone), else none; the caller does the rest.
///
/// Safety: the CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn blend_row_avx2(
    dst: &mut [u8],
    src: &[u8],
    nz: &[i8],
    ra: &[i16],
    rb: &[i16],
    wa: i16,
    wb: i16,
) -> usize {
    use std::arch::x86_64::*;
    let len = dst
        .len()
        .min(src.len())
        .min(nz.len())
        .min(ra.len())
        .min(rb.len());
    if len < 32 {
        return 0;
    }
    let (vwa, vwb) = (_mm256_set1_epi16(wa), _mm256_set1_epi16(wb));
    let (bias, round) = (_mm256_set1_epi8(-128), _mm256_set1_epi16(32));
    let mut block = |k: usize| {
        let bg = _mm256_loadu_si256(src.as_ptr().add(k) as *const __m256i);
        let no = _mm256_loadu_si256(nz.as_ptr().add(k) as *const __m256i);
        // clamp(bg + noise, 0, 255): biased into i8, one saturating add, unbiased.
        let base = _mm256_xor_si256(_mm256_adds_epi8(_mm256_xor_si256(bg, bias), no), bias);
        let lo = _mm256_cvtepu8_epi16(_mm256_castsi256_si128(base));
        let hi = _mm256_cvtepu8_epi16(_mm256_extracti128_si256(base, 1));
        let blend = |off: usize| {
            let a = _mm256_loadu_si256(ra.as_ptr().add(k + off) as *const __m256i);
            let b = _mm256_loadu_si256(rb.as_ptr().add(k + off) as *const __m256i);
            let t = _mm256_add_epi16(_mm256_mullo_epi16(a, vwa), _mm256_mullo_epi16(b, vwb));
            _mm256_srai_epi16(_mm256_add_epi16(t, round), 6)
        };
        let lo = _mm256_add_epi16(lo, blend(0));
        let hi = _mm256_add_epi16(hi, blend(16));
        // Saturating pack to u8 (= the clamp), lanes back in order.
        let packed = _mm256_permute4x64_epi64(_mm256_packus_epi16(lo, hi), 0b11_01_10_00);
        _mm256_storeu_si256(dst.as_mut_ptr().add(k) as *mut __m256i, packed);
    };
    for k in (0..len - 31).step_by(32) {
        block(k);
    }
    if len % 32 != 0 {
        block(len - 32);
    }
    len
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator for test data.
    fn lcg(state: &mut u64) -> u64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        *state >> 33
    }

    #[test]
    fn noisy_add_is_the_clamped_sum() {
        for s in 0..=255u8 {
            for n in -128..=127i8 {
                let want = (s as i16 + n as i16).clamp(0, 255) as u8;
                assert_eq!(noisy_add(s, n), want, "{s} + {n}");
            }
        }
    }

    #[test]
    fn stream_copy_copies_every_byte_at_any_alignment() {
        let mut st = 3u64;
        let src: Vec<u8> = (0..4096).map(|_| lcg(&mut st) as u8).collect();
        let mut dst = vec![0u8; 4096 + 64];
        for off in [0usize, 1, 7, 31, 32, 33] {
            for n in [0usize, 1, 31, 32, 33, 100, 1920, 4000] {
                dst.iter_mut().for_each(|d| *d = 0xAA);
                stream_copy(&mut dst[off..off + n], &src[..n]);
                assert_eq!(&dst[off..off + n], &src[..n], "offset {off}, {n} bytes");
                assert!(
                    dst[..off].iter().all(|&d| d == 0xAA),
                    "before, offset {off}"
                );
                assert!(
                    dst[off + n..].iter().all(|&d| d == 0xAA),
                    "after, offset {off}"
                );
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    #[cfg_attr(not(host_avx2), ignore = "needs a CPU with AVX2")]
    fn simd_kernels_match_the_scalar_arithmetic() {
        // Ignored where the build found no AVX2; run anyway (--ignored), it stops here
        // instead of executing AVX2 instructions.
        assert!(
            std::arch::is_x86_feature_detected!("avx2"),
            "this CPU has no AVX2"
        );
        let mut st = 7u64;
        for runs in [1usize, 2, 5, 159] {
            // Shading changes within +-2040 (1/8 levels), the extremes included.
            let delta: Vec<i16> = (0..3 * runs + 8)
                .map(|k| match k % 7 {
                    0 => 2040,
                    1 => -2040,
                    _ => (lcg(&mut st) % 4081) as i16 - 2040,
                })
                .collect();
            let mut out = vec![0i16; 12 * runs + 16];
            // SAFETY: AVX2 detected above.
            unsafe { expand_full_runs_avx2(&delta, runs, &mut out) };
            for q in 0..runs {
                for p in 0..12 {
                    let (a, b) = (delta[3 * q + p % 3], delta[3 * q + 3 + p % 3]);
                    let want = (a * FULL_WA[p] + b * FULL_WB[p] + 4) >> 3;
                    assert_eq!(out[12 * q + p], want, "run {q} lane {p}");
                }
            }
        }
        for n in [0usize, 7, 8, 9, 96, 161] {
            // Cells: random slopes (some exactly flat), levels within +-2040, NaN included.
            let g: Vec<Vec<f32>> = (0..2)
                .map(|_| {
                    (0..n)
                        .map(|k| {
                            if k % 3 == 0 {
                                0.0
                            } else {
                                (lcg(&mut st) % 200) as f32 - 100.0
                            }
                        })
                        .collect()
                })
                .collect();
            let dc: Vec<Vec<f32>> = (0..3)
                .map(|_| {
                    (0..n)
                        .map(|k| match k % 11 {
                            5 => f32::NAN,
                            6 => 2040.0,
                            7 => -2040.0,
                            _ => (lcg(&mut st) % 408_000) as f32 / 100.0 - 2040.0,
                        })
                        .collect()
                })
                .collect();
            let mut out = vec![7i16; 3 * n];
            // SAFETY: AVX2 detected above; every input holds n values.
            let done = unsafe { levels_avx2(&mut out, [&g[0], &g[1]], [&dc[0], &dc[1], &dc[2]]) };
            assert_eq!(done, n / 8 * 8);
            // Float-to-i16 truncation of the same inputs, no arithmetic: exact.
            for k in 0..done {
                let flat = g[0][k] == 0.0 && g[1][k] == 0.0;
                for c in 0..3 {
                    let want = if flat { 0 } else { dc[c][k] as i16 };
                    assert_eq!(out[3 * k + c], want, "cell {k} channel {c}");
                }
            }
        }
        for n in [32usize, 96, 1920] {
            let d0: Vec<u8> = (0..n).map(|_| lcg(&mut st) as u8).collect();
            // Factors 255 (the padding: unchanged) and 0 (black) included.
            let g: Vec<u8> = (0..n)
                .map(|k| match k % 5 {
                    0 => 255,
                    1 => 0,
                    _ => lcg(&mut st) as u8,
                })
                .collect();
            let mut dst = d0.clone();
            // SAFETY: AVX2 detected above; equal lengths, multiples of 32.
            unsafe { stamp_row_avx2(&mut dst, &g) };
            for k in 0..n {
                let want = ((d0[k] as u16 * (g[k] as u16 + 1)) >> 8) as u8;
                assert_eq!(dst[k], want, "stamp byte {k}");
                if g[k] == 255 {
                    assert_eq!(dst[k], d0[k]);
                }
            }
        }
        for n in [0usize, 31, 32, 100, 1920] {
            let src: Vec<u8> = (0..n).map(|_| lcg(&mut st) as u8).collect();
            let nz: Vec<i8> = (0..n).map(|_| lcg(&mut st) as i8).collect();
            let ra: Vec<i16> = (0..n)
                .map(|_| (lcg(&mut st) % 4081) as i16 - 2040)
                .collect();
            let rb: Vec<i16> = (0..n)
                .map(|_| (lcg(&mut st) % 4081) as i16 - 2040)
                .collect();
            for wb in 0..=8i16 {
                let mut dst = vec![0u8; n];
                // SAFETY: AVX2 detected above.
                let done = unsafe { blend_row_avx2(&mut dst, &src, &nz, &ra, &rb, 8 - wb, wb) };
                assert_eq!(done, if n >= 32 { n } else { 0 });
                for k in 0..done {
                    let base = noisy_add(src[k], nz[k]) as i16;
                    let t = (ra[k] * (8 - wb) + rb[k] * wb + 32) >> 6;
                    assert_eq!(dst[k], (base + t).clamp(0, 255) as u8, "byte {k}");
                }
            }
        }
    }
}

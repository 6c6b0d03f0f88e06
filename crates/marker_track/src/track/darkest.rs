//! The darkest pixel of a window against the ink-threshold plane, portable and with AVX2 (the
//! same f32 operations): where the wide search of a lost marker starts.

use super::Plane;
use crate::frame::Frame;

/// `(weight, x, y)` of the first pixel (row by row) whose weight
/// `max(0, thr(x, y) - 256 I(x, y))` (f32, truncated) exceeds the weight of `best` and every
/// pixel before it; `best` when none does. The same f32 operations as pixel by pixel, row
/// by row (the plane's x part once per window), in loops that vectorise with AVX2.
pub(super) fn darkest(
    f: &Frame,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    thr: Plane,
    best: (u32, i32, i32),
) -> (u32, i32, i32) {
    #[cfg(target_arch = "x86_64")]
    {
        if f.channels() == 3 && std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { darkest_rgb_avx2(f, x0, x1, y0, y1, thr, best) };
        }
    }
    darkest_generic(f, x0, x1, y0, y1, thr, best)
}

/// [`darkest`] of an RGB frame with AVX2, 8 pixels at a time (channels summed by a byte
/// shuffle and two multiply-adds, then the same f32 operations); rows whose loads would run
/// past the frame, and weights of 2^31 or more, go the generic way.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn darkest_rgb_avx2(
    f: &Frame,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    thr: Plane,
    mut best: (u32, i32, i32),
) -> (u32, i32, i32) {
    use std::arch::x86_64::*;
    let n = x1 + 1 - x0;
    let (data, width) = (f.data(), f.width());
    let tx: Vec<f32> = (x0..=x1)
        .map(|x| thr.base as f32 + thr.gx as f32 * (x as f32 - thr.x))
        .collect();
    let shuf = _mm256_setr_epi8(
        0, 1, 2, -128, 3, 4, 5, -128, 6, 7, 8, -128, 9, 10, 11, -128, 0, 1, 2, -128, 3, 4, 5, -128,
        6, 7, 8, -128, 9, 10, 11, -128,
    );
    let ones8 = _mm256_set1_epi8(1);
    let ones16 = _mm256_set1_epi16(1);
    let k256 = _mm256_set1_ps(256.0);
    let zero = _mm256_setzero_ps();
    let big = _mm256_set1_ps(2147483648.0);
    let mut v = vec![0u32; n.div_ceil(8) * 8];
    let full = n / 8 * 8;
    for y in y0..=y1 {
        let start = 3 * (y * width + x0);
        // The last 8-pixel load of the row reads 28 bytes from 3 (full - 8) past its start.
        if full == 0 || start + 3 * full + 4 > data.len() {
            best = darkest_generic(f, x0, x1, y, y, thr, best);
            continue;
        }
        let ty = _mm256_set1_ps(thr.gy as f32 * (y as f32 - thr.y));
        let mut mx = _mm256_setzero_si256();
        let mut over = _mm256_setzero_ps();
        let p0 = data.as_ptr().add(start);
        for k in (0..full).step_by(8) {
            let p = p0.add(3 * k);
            // SAFETY: the two 16-byte loads end at 3 k + 28 <= 3 full + 4 bytes past `start`.
            let raw = _mm256_loadu2_m128i(p.add(12) as *const __m128i, p as *const __m128i);
            let b = _mm256_shuffle_epi8(raw, shuf);
            let i = _mm256_cvtepi32_ps(_mm256_madd_epi16(_mm256_maddubs_epi16(b, ones8), ones16));
            let t = _mm256_add_ps(_mm256_loadu_ps(tx.as_ptr().add(k)), ty);
            let w = _mm256_max_ps(_mm256_sub_ps(t, _mm256_mul_ps(k256, i)), zero);
            over = _mm256_or_ps(over, _mm256_cmp_ps::<_CMP_GE_OQ>(w, big));
            let q = _mm256_cvttps_epi32(w);
            mx = _mm256_max_epu32(mx, q);
            _mm256_storeu_si256(v.as_mut_ptr().add(k) as *mut __m256i, q);
        }
        if _mm256_movemask_ps(over) != 0 {
            best = darkest_generic(f, x0, x1, y, y, thr, best);
            continue;
        }
        let mut lanes = [0u32; 8];
        _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, mx);
        let tyf = thr.gy as f32 * (y as f32 - thr.y);
        for k in full..n {
            let p = &data[start + 3 * k..start + 3 * k + 3];
            let i = (p[0] as u32 + p[1] as u32 + p[2] as u32) as f32;
            v[k] = (tx[k] + tyf - 256.0 * i).max(0.0) as u32;
        }
        let top = lanes
            .iter()
            .copied()
            .chain(v[full..n].iter().copied())
            .max()
            .unwrap_or(0);
        if top > best.0 {
            let k = v[..n].iter().position(|&q| q == top).unwrap_or(0);
            best = (top, (x0 + k) as i32, y as i32);
        }
    }
    best
}

#[inline(always)]
fn darkest_generic(
    f: &Frame,
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    thr: Plane,
    mut best: (u32, i32, i32),
) -> (u32, i32, i32) {
    let n = x1 + 1 - x0;
    let (data, width, c) = (f.data(), f.width(), f.channels());
    // thr.base + gx (x - x_ref), then + gy (y - y_ref): the order of the pixel-wise sum.
    let tx: Vec<f32> = (x0..=x1)
        .map(|x| thr.base as f32 + thr.gx as f32 * (x as f32 - thr.x))
        .collect();
    let mut inten = vec![0f32; n];
    let mut v = vec![0u32; n];
    for y in y0..=y1 {
        let start = y * width + x0;
        if c == 3 {
            for (o, p) in inten
                .iter_mut()
                .zip(data[3 * start..3 * (start + n)].chunks_exact(3))
            {
                *o = (p[0] as u32 + p[1] as u32 + p[2] as u32) as f32;
            }
        } else {
            for (o, &p) in inten.iter_mut().zip(&data[start..start + n]) {
                *o = (3 * p as u32) as f32;
            }
        }
        let ty = thr.gy as f32 * (y as f32 - thr.y);
        for ((o, &t), &i) in v.iter_mut().zip(&tx).zip(&inten) {
            *o = (t + ty - 256.0 * i).max(0.0) as u32;
        }
        let top = v.iter().copied().max().unwrap_or(0);
        if top > best.0 {
            let k = v.iter().position(|&q| q == top).unwrap_or(0);
            best = (top, (x0 + k) as i32, y as i32);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorised darkest-pixel search gives the pixel-by-pixel one's answer, for windows
    /// of every width, clipped at every edge, with random threshold planes.
    #[test]
    fn darkest_matches_pixel_by_pixel() {
        let (w, h) = (83usize, 47usize);
        let mut rng = crate::synth::Rng::new(777);
        let mut next = move || (rng.next_u64() >> 32) as u32;
        for c in [1usize, 3] {
            let data: Vec<u8> = (0..w * h * c).map(|_| next() as u8).collect();
            let f = Frame::new(&data, w, h, c).unwrap();
            for _ in 0..2000 {
                let r = 1 + (next() % 30) as i32;
                let (ix, iy) = ((next() % w as u32) as i32, (next() % h as u32) as i32);
                let (x0, x1) = (
                    (ix - r).max(0) as usize,
                    (ix + r).min(w as i32 - 1) as usize,
                );
                let (y0, y1) = (
                    (iy - r).max(0) as usize,
                    (iy + r).min(h as i32 - 1) as usize,
                );
                let thr = Plane {
                    base: (next() % 400_000) as i32,
                    gx: (next() % 4001) as i32 - 2000,
                    gy: (next() % 4001) as i32 - 2000,
                    x: ix as f32 + 0.3,
                    y: iy as f32 - 0.7,
                };
                let mut want = (0u32, ix, iy);
                for y in y0..=y1 {
                    for x in x0..=x1 {
                        let t = thr.base as f32
                            + thr.gx as f32 * (x as f32 - thr.x)
                            + thr.gy as f32 * (y as f32 - thr.y);
                        let v = (t - 256.0 * f.intensity(x, y) as f32).max(0.0) as u32;
                        if v > want.0 {
                            want = (v, x as i32, y as i32);
                        }
                    }
                }
                assert_eq!(
                    darkest(&f, x0, x1, y0, y1, thr, (0, ix, iy)),
                    want,
                    "c {c} r {r}"
                );
            }
        }
    }
}

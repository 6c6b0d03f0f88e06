//! Sums of a marker's search window: dark weight, weight x column and weight x row, against the
//! ink-threshold plane, in the general, fixed-lane and AVX2 variants (the same integer sums).

use crate::frame::Frame;

/// Column offsets 0..128 as i16, for the centroid's multiply-add.
const DX: [i16; 128] = {
    let mut a = [0i16; 128];
    let mut i = 0;
    while i < 128 {
        a[i] = i as i16;
        i += 1;
    }
    a
};

/// A clipped window and its ink-threshold plane (1/256 intensity units).
pub(super) struct WindowSpec {
    pub(super) x0: usize,
    pub(super) x1: usize,
    pub(super) y0: usize,
    pub(super) y1: usize,
    pub(super) t00: i32,
    pub(super) gx: i32,
    pub(super) gy: i32,
}

/// Sums of dark weight, weight x column offset and weight x row offset over the three parts
/// of a window: columns left of `split`, the column `split`, and columns right of it.
#[derive(Default, Clone, Copy)]
pub(super) struct Sums {
    pub(super) m: [u64; 3],
    pub(super) sx: [u64; 3],
    pub(super) sy: [u64; 3],
}

#[inline(always)]
fn accumulate(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    let data = f.data();
    let width = f.width();
    let mut s = Sums::default();
    for (dy, y) in (w.y0..=w.y1).enumerate() {
        let start = y * width + w.x0;
        let end = y * width + w.x1 + 1;
        let trow = w.t00 + w.gy * dy as i32;
        let n = (end - start).min(128);
        // Intensity and ink threshold of the window's row as u16, then a saturating subtract
        // and multiply-add reductions, which vectorise.
        let mut v = [0u16; 128];
        let mut tt = [0u16; 128];
        if f.channels() == 3 {
            for (o, p) in v[..n]
                .iter_mut()
                .zip(data[3 * start..3 * end].chunks_exact(3))
            {
                *o = p[0] as u16 + p[1] as u16 + p[2] as u16;
            }
        } else {
            for (o, &p) in v[..n].iter_mut().zip(&data[start..end]) {
                *o = 3 * p as u16;
            }
        }
        let mut acc = trow + 128;
        for o in tt[..n].iter_mut() {
            *o = (acc >> 8).clamp(0, 765) as u16;
            acc += w.gx;
        }
        let split = split.min(n);
        let parts = [
            (0, split),
            (split, (split + 1).min(n)),
            ((split + 1).min(n), n),
        ];
        for (k, &(lo, hi)) in parts.iter().enumerate() {
            let (mut m16, mut x16) = (0i32, 0i32);
            for dx in lo..hi {
                // Weights fit i16 (at most 765), so the products map to multiply-add.
                let wgt = tt[dx].saturating_sub(v[dx]) as i16;
                m16 += wgt as i32;
                x16 += wgt as i32 * DX[dx] as i32;
            }
            s.m[k] += m16 as u64;
            s.sx[k] += x16 as u64;
            s.sy[k] += m16 as u64 * dy as u64;
        }
    }
    s
}

/// Like [`accumulate`] (the same integer sums, bit for bit) for windows at most `L` columns
/// wide, in fixed-width lanes that vectorise: each row's weights are added into per-column
/// profiles of mass and mass x row offset, and the three parts are split off the profiles
/// once at the end.
#[inline(always)]
fn accumulate_fixed<const L: usize>(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    let data = f.data();
    let width = f.width();
    let c = f.channels();
    let n = w.x1 + 1 - w.x0;
    debug_assert!(n <= L);
    let mut cm = [0u32; L];
    let mut cy = [0u32; L];
    let mut v = [0u16; L];
    for (dy, y) in (w.y0..=w.y1).enumerate() {
        let start = (y * width + w.x0) * c;
        if c == 3 {
            let r = &data[start..start + 3 * n];
            for (o, p) in v.iter_mut().zip(r.chunks_exact(3)) {
                *o = p[0] as u16 + p[1] as u16 + p[2] as u16;
            }
        } else {
            for (o, &p) in v.iter_mut().zip(&data[start..start + n]) {
                *o = 3 * p as u16;
            }
        }
        let acc0 = w.t00 + w.gy * dy as i32 + 128;
        let dyu = dy as u32;
        for i in 0..L {
            let t = ((acc0 + w.gx * i as i32) >> 8).clamp(0, 765) as u16;
            // Lanes beyond the window's last column count nothing.
            let wt = if i < n { t.saturating_sub(v[i]) } else { 0 } as u32;
            cm[i] += wt;
            cy[i] += wt * dyu;
        }
    }
    split_profiles(&cm[..n], &cy[..n], split)
}

/// The three parts (left of `split`, at it, right of it) of column profiles of mass `cm` and
/// mass x row offset `cy`.
#[inline(always)]
fn split_profiles(cm: &[u32], cy: &[u32], split: usize) -> Sums {
    let mut s = Sums::default();
    for (i, (&m, &y)) in cm.iter().zip(cy).enumerate() {
        let k = if i < split {
            0
        } else if i == split {
            1
        } else {
            2
        };
        s.m[k] += m as u64;
        s.sx[k] += m as u64 * i as u64;
        s.sy[k] += y as u64;
    }
    s
}

/// [`accumulate_fixed`] for RGB windows at most 32 columns wide, with AVX2: 8 pixels at a
/// time, their channels summed by a byte shuffle and two multiply-adds. `None` where the
/// loads would run past the end of the frame (the caller then takes the portable path).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_rgb_avx2(f: &Frame, w: &WindowSpec, split: usize) -> Option<Sums> {
    let n = w.x1 + 1 - w.x0;
    if f.channels() != 3 {
        return None;
    }
    // SAFETY: the caller guarantees AVX2.
    unsafe {
        match n.div_ceil(8) {
            1 => rgb_groups_avx2::<1>(f, w, split),
            2 => rgb_groups_avx2::<2>(f, w, split),
            3 => rgb_groups_avx2::<3>(f, w, split),
            4 => rgb_groups_avx2::<4>(f, w, split),
            _ => None,
        }
    }
}

/// [`accumulate_rgb_avx2`] for windows of `8 * (G - 1) + 1 ..= 8 * G` columns.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rgb_groups_avx2<const G: usize>(f: &Frame, w: &WindowSpec, split: usize) -> Option<Sums> {
    use std::arch::x86_64::*;
    let data = f.data();
    let width = f.width();
    let n = w.x1 + 1 - w.x0;
    let groups = G;
    // The last load of a row reads bytes [24 g - 12, 24 g + 4) past the row's start.
    let last = (w.y1 * width + w.x0) * 3 + 24 * groups + 4;
    if last > data.len() {
        return None;
    }
    let shuf = _mm256_setr_epi8(
        0, 1, 2, -128, 3, 4, 5, -128, 6, 7, 8, -128, 9, 10, 11, -128, 0, 1, 2, -128, 3, 4, 5, -128,
        6, 7, 8, -128, 9, 10, 11, -128,
    );
    let ones8 = _mm256_set1_epi8(1);
    let ones16 = _mm256_set1_epi16(1);
    let zero = _mm256_setzero_si256();
    let top = _mm256_set1_epi32(765);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let gx = _mm256_set1_epi32(w.gx);
    let gy = _mm256_set1_epi32(w.gy);
    // Per lane: the threshold accumulator (1/256 units, advanced by gy each row), the column
    // mass and the running sum of the column mass after each row (sum_k S_k), from which the
    // mass x row offset follows without a multiply: sum_dy wt dy = R S_(R-1) - sum_k S_k.
    let mut tacc = [zero; G];
    let mut cm = [zero; G];
    let mut cs = [zero; G];
    let mut idx = [zero; G];
    let t0 = _mm256_set1_epi32(w.t00 + 128);
    for g in 0..groups {
        idx[g] = _mm256_add_epi32(lane, _mm256_set1_epi32(8 * g as i32));
        tacc[g] = _mm256_add_epi32(t0, _mm256_mullo_epi32(gx, idx[g]));
    }
    let base = data.as_ptr();
    let stride = 3 * width;
    let mut row = base.add((w.y0 * width + w.x0) * 3);
    for _ in w.y0..=w.y1 {
        for g in 0..groups {
            let p = row.add(24 * g);
            // SAFETY: both 16-byte loads end at or before `last` (checked above).
            let raw = _mm256_loadu2_m128i(p.add(12) as *const __m128i, p as *const __m128i);
            let b = _mm256_shuffle_epi8(raw, shuf);
            let v = _mm256_madd_epi16(_mm256_maddubs_epi16(b, ones8), ones16);
            // min(thr, 765) - v, floored at 0: a negative threshold gives 0 as the clamp at
            // 0 would.
            let t = _mm256_min_epi32(_mm256_srai_epi32(tacc[g], 8), top);
            let wt = _mm256_max_epi32(_mm256_sub_epi32(t, v), zero);
            cm[g] = _mm256_add_epi32(cm[g], wt);
            cs[g] = _mm256_add_epi32(cs[g], cm[g]);
            tacc[g] = _mm256_add_epi32(tacc[g], gy);
        }
        row = row.wrapping_add(stride);
    }
    // The three parts by lane masks (lanes at or beyond the window's width count nothing),
    // summed over the groups, then across the lanes.
    let rows = _mm256_set1_epi32((w.y1 + 1 - w.y0) as i32);
    let nn = _mm256_set1_epi32(n as i32);
    let sp = _mm256_set1_epi32(split as i32);
    let (mut ml, mut mc, mut mt) = (zero, zero, zero);
    let (mut xl, mut xt) = (zero, zero);
    let (mut yl, mut yc, mut yt) = (zero, zero, zero);
    for g in 0..groups {
        let keep = _mm256_cmpgt_epi32(nn, idx[g]);
        let lt = _mm256_and_si256(_mm256_cmpgt_epi32(sp, idx[g]), keep);
        let eq = _mm256_and_si256(_mm256_cmpeq_epi32(sp, idx[g]), keep);
        let m = _mm256_and_si256(cm[g], keep);
        let x = _mm256_mullo_epi32(m, idx[g]);
        let y = _mm256_and_si256(
            _mm256_sub_epi32(_mm256_mullo_epi32(cm[g], rows), cs[g]),
            keep,
        );
        ml = _mm256_add_epi32(ml, _mm256_and_si256(m, lt));
        mc = _mm256_add_epi32(mc, _mm256_and_si256(m, eq));
        mt = _mm256_add_epi32(mt, m);
        xl = _mm256_add_epi32(xl, _mm256_and_si256(x, lt));
        xt = _mm256_add_epi32(xt, x);
        yl = _mm256_add_epi32(yl, _mm256_and_si256(y, lt));
        yc = _mm256_add_epi32(yc, _mm256_and_si256(y, eq));
        yt = _mm256_add_epi32(yt, y);
    }
    let hsum = |v: __m256i| -> u64 {
        let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
        _mm_cvtsi128_si32(s) as u32 as u64
    };
    let (ml, mc, mt) = (hsum(ml), hsum(mc), hsum(mt));
    let (xl, xt) = (hsum(xl), hsum(xt));
    let (yl, yc, yt) = (hsum(yl), hsum(yc), hsum(yt));
    let xc = mc * split as u64;
    Some(Sums {
        m: [ml, mc, mt - ml - mc],
        sx: [xl, xc, xt - xl - xc],
        sy: [yl, yc, yt - yl - yc],
    })
}

/// The accumulator for the window's width: fixed lanes up to 64 columns, else the general one.
#[inline(always)]
fn accumulate_any(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    let n = w.x1 + 1 - w.x0;
    if n <= 16 {
        accumulate_fixed::<16>(f, w, split)
    } else if n <= 32 {
        accumulate_fixed::<32>(f, w, split)
    } else if n <= 64 {
        accumulate_fixed::<64>(f, w, split)
    } else {
        accumulate(f, w, split)
    }
}

/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_avx2(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    // SAFETY: the caller guarantees AVX2.
    if let Some(s) = unsafe { accumulate_rgb_avx2(f, w, split) } {
        return s;
    }
    accumulate_any(f, w, split)
}

/// [`accumulate_any`], with the AVX2 paths where the CPU has them (checked once, then cached
/// by std).
#[inline]
pub(super) fn accumulate_dispatch(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { accumulate_avx2(f, w, split) };
        }
    }
    accumulate_any(f, w, split)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast accumulators (fixed lanes, AVX2) give the general one's sums exactly, for
    /// windows of every width, clipped at every edge, in RGB and grayscale frames.
    #[test]
    fn fast_accumulators_match_the_general_one() {
        let (w, h) = (97usize, 61usize);
        let mut rng = crate::synth::Rng::new(12345);
        let mut next = move || (rng.next_u64() >> 32) as u32;
        for c in [1usize, 3] {
            let data: Vec<u8> = (0..w * h * c).map(|_| next() as u8).collect();
            let f = Frame::new(&data, w, h, c).unwrap();
            for _ in 0..3000 {
                let hx = 1 + (next() % 40) as i32;
                let hy = 1 + (next() % 12) as i32;
                let ix = (next() % w as u32) as i32;
                let iy = (next() % h as u32) as i32;
                let x0 = (ix - hx).max(0) as usize;
                let x1 = (ix + hx).min(w as i32 - 1) as usize;
                let y0 = (iy - hy).max(0) as usize;
                let y1 = (iy + hy).min(h as i32 - 1) as usize;
                let spec = WindowSpec {
                    x0,
                    x1,
                    y0,
                    y1,
                    t00: (next() % 200_000) as i32 - 20_000,
                    gx: (next() % 2001) as i32 - 1000,
                    gy: (next() % 2001) as i32 - 1000,
                };
                let split = (ix as usize - x0).min(x1 - x0);
                let a = accumulate(&f, &spec, split);
                for b in [
                    accumulate_any(&f, &spec, split),
                    accumulate_dispatch(&f, &spec, split),
                ] {
                    assert_eq!(
                        (a.m, a.sx, a.sy),
                        (b.m, b.sx, b.sy),
                        "c {c} window {hx}x{hy}"
                    );
                }
            }
        }
    }
}

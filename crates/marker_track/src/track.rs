//! The reference marker set and the per-frame tracker.

use crate::config::TrackerConfig;
use crate::detect::{detect, Detection};
use crate::error::TrackError;
use crate::flow::{summarize, FlowInterp};
use crate::frame::Frame;
use crate::grid;
use crate::slip::detect_slip;

/// Markers of the reference (no-contact) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerSet {
    /// Subpixel positions (x, y) in pixels.
    pub positions: Vec<[f32; 2]>,
    /// Grid row of each marker (0 at the top), -1 where the grid walk did not reach it.
    pub rows: Vec<i32>,
    /// Grid column of each marker (0 at the left), -1 where not reached.
    pub cols: Vec<i32>,
    /// Lattice spacing, pixels.
    pub spacing: f32,
    /// Marker half extent (x, y), pixels.
    pub half_size: (f32, f32),
    /// Number of dot pairs merged into single markers at detection.
    pub merged_pairs: usize,
}

/// Tracks the markers of one reference frame through sequences of frames of the same size.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    width: usize,
    height: usize,
    reference: MarkerSet,
    /// Per marker: the plane below which a pixel counts as ink, in 1/256 intensity units
    /// (0..=765 scale): `base + gx * (x - x_ref) + gy * (y - y_ref)`, from the background
    /// around the marker's reference position, so that steep vignetting does not pull the
    /// centroid toward the dark edge of the sensor.
    thr: Vec<Plane>,
    /// Per marker: dark mass in the reference frame.
    ref_mass: Vec<f32>,
    hx: i32,
    hy: i32,
    /// Markers are double dots side by side: each dot weighs equally in the centre.
    pairs: bool,
    /// Processing order: breadth-first from the central marker over the neighbour graph.
    order: Vec<u32>,
    nbr_start: Vec<u32>,
    nbr: Vec<u32>,
    /// Per marker: its neighbours that come before it in `order` (found earlier in the same
    /// frame), as ranges of `prior`.
    prior_start: Vec<u32>,
    prior: Vec<u32>,
    /// Markers on the shortest grid line (the fewer of the grid's rows and columns).
    line_len: usize,
    interp: FlowInterp,
}

/// Everything tracked in one sequence, as flat row-major arrays (F frames, M markers).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackOutput {
    pub n_frames: usize,
    pub n_markers: usize,
    pub flow_grid: (usize, usize),
    /// `(F, M, 2)` positions, pixels; lost markers hold their predicted position.
    pub positions: Vec<f32>,
    /// `(F, M)` whether each marker was found.
    pub tracked: Vec<bool>,
    /// `(F, M, 2)` positions minus reference positions.
    pub displacement: Vec<f32>,
    /// `(F, rows, cols, 2)` dense flow, pixels.
    pub flow: Vec<f32>,
    /// `(F,)` contact decision.
    pub contact: Vec<bool>,
    /// `(F,)` slip decision.
    pub slip: Vec<bool>,
    /// `(F,)` markers deviating from the rigid fit.
    pub deviating: Vec<u32>,
    /// `(F, M)` residual from the rigid fit (NaN outside the moving region).
    pub residual: Vec<f32>,
    /// `(F, M)` markers of the stick region.
    pub stick: Vec<bool>,
    /// `(F,)` in-plane rotation, degrees.
    pub rotation_deg: Vec<f32>,
    /// `(F, 2)` mean displacement, pixels.
    pub mean_shift: Vec<f32>,
    /// `(F,)` divergence of the affine fit (dimensionless).
    pub divergence: Vec<f32>,
}

#[derive(Debug, Clone, Copy)]
struct Plane {
    base: i32,
    gx: i32,
    gy: i32,
    x: f32,
    y: f32,
}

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
struct WindowSpec {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
    t00: i32,
    gx: i32,
    gy: i32,
}

/// Sums of dark weight, weight x column offset and weight x row offset over the three parts
/// of a window: columns left of `split`, the column `split`, and columns right of it.
#[derive(Default, Clone, Copy)]
struct Sums {
    m: [u64; 3],
    sx: [u64; 3],
    sy: [u64; 3],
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
fn accumulate_dispatch(f: &Frame, w: &WindowSpec, split: usize) -> Sums {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { accumulate_avx2(f, w, split) };
        }
    }
    accumulate_any(f, w, split)
}

/// How many markers ahead the tracker prefetches window rows.
const PREFETCH_AHEAD: usize = 8;

/// Nearest integer, without a libm call (valid above -8192).
#[inline(always)]
fn iround(x: f32) -> i32 {
    (x + 8192.5) as i32 - 8192
}

struct Window {
    x: f32,
    y: f32,
    mass: f32,
}

#[inline]
fn med(v: &mut [f32]) -> f32 {
    // Few values: insertion sort.
    for i in 1..v.len() {
        let mut j = i;
        while j > 0 && v[j - 1] > v[j] {
            v.swap(j - 1, j);
            j -= 1;
        }
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The darkest pixel of the window `[x0, x1] x [y0, y1]` against the ink threshold plane:
/// `(weight, x, y)` of the first pixel (row by row) whose weight
/// `max(0, thr(x, y) - 256 I(x, y))` (f32, truncated) exceeds the weight of `best` and every
/// pixel before it; `best` when none does. The same f32 operations as pixel by pixel, row
/// by row (the plane's x part once per window), in loops that vectorise with AVX2.
fn darkest(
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

/// Median increment (x and y apart) of the markers of `list` that pass `use_it` (at most 8),
/// and how many were used; `None` when none passes.
#[inline]
fn median_increment(
    list: &[u32],
    inc: &[[f32; 2]],
    use_it: impl Fn(usize) -> bool,
) -> Option<([f32; 2], usize)> {
    let mut xs = [0f32; 8];
    let mut ys = [0f32; 8];
    let mut n = 0;
    for &j in list {
        let j = j as usize;
        if use_it(j) && n < 8 {
            xs[n] = inc[j][0];
            ys[n] = inc[j][1];
            n += 1;
        }
    }
    if n == 0 {
        None
    } else {
        Some(([med(&mut xs[..n]), med(&mut ys[..n])], n))
    }
}

/// A frame is checked for a jump of the whole grid (see [`Tracker::recover_jump`]) when the
/// mean motion of its tracked markers, or the mean motion it was predicted with, exceeds this
/// many spacings per frame...
const JUMP_CHECK_STEP: f32 = 0.15;
/// ... or when more than this fraction of the markers is lost.
const JUMP_CHECK_LOST: f32 = 0.25;
/// Solutions that track fewer markers than the best one by at most this fraction of the
/// shortest grid line (row or column) are told apart by their motion: one that keeps a whole
/// line of the grid less in view loses.
const JUMP_EVIDENCE_TIE: f32 = 0.8;
/// Two solutions differ when more than [`JUMP_APART_SHARE`] of their common tracked markers
/// are farther apart than this many spacings (else the tracker's own one stays, bit for bit).
const JUMP_DIFFERENT: f32 = 0.25;
const JUMP_APART_SHARE: f32 = 0.01;

/// Mean length of the vectors of `v` that pass `use_it` (0 when none does).
#[inline]
fn mean_norm(v: &[[f32; 2]], use_it: impl Fn(usize) -> bool) -> f32 {
    let (mut s, mut n) = (0f32, 0usize);
    for (i, d) in v.iter().enumerate() {
        if use_it(i) {
            s += (d[0] * d[0] + d[1] * d[1]).sqrt();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        s / n as f32
    }
}

impl Tracker {
    /// Builds a tracker from a no-contact frame: detection, grid, neighbours, flow weights.
    pub fn from_reference(frame: &Frame, cfg: TrackerConfig) -> Result<Tracker, TrackError> {
        let det = detect(frame, &cfg)?;
        Self::from_detection(frame, cfg, &det)
    }

    /// Builds a tracker from an existing detection of `frame`.
    pub fn from_detection(
        frame: &Frame,
        cfg: TrackerConfig,
        det: &Detection,
    ) -> Result<Tracker, TrackError> {
        cfg.validate()?;
        let (w, h) = (frame.width(), frame.height());
        let spacing = det.spacing;
        let inner: Vec<_> = det.markers.iter().filter(|b| !b.border).collect();
        if inner.len() < 4 || spacing.is_nan() || spacing < 3.0 {
            return Err(TrackError::NoMarkers(format!(
                "found {} markers (spacing {spacing:.1} px) in the {w}x{h} reference frame; \
                 at least 4 are needed",
                inner.len()
            )));
        }
        let (rx, ry) = det.half_size;
        let margin_auto = (0.06 * spacing).max(1.5);
        let margin = cfg.search_margin.unwrap_or(margin_auto);
        // The window reaches rx + margin but never the nearest neighbour's ink.
        let cap = |r: f32| (spacing - r - 1.0).max(r + 1.0);
        let hx = (rx + margin).min(cap(rx)).ceil().clamp(1.0, 63.0) as i32;
        let hy = (ry + margin).min(cap(ry)).ceil().clamp(1.0, 63.0) as i32;
        let keep = 1.0 - cfg.dark_threshold;
        let bg = det.background.refine(frame, cfg.dark_threshold);
        let mut t = Tracker {
            cfg: cfg.clone(),
            width: w,
            height: h,
            reference: MarkerSet {
                positions: vec![],
                rows: vec![],
                cols: vec![],
                spacing,
                half_size: det.half_size,
                merged_pairs: det.merged_pairs,
            },
            thr: vec![],
            ref_mass: vec![],
            hx,
            hy,
            pairs: cfg.double_dots != Some(false)
                && (det.merged_pairs * 3 >= inner.len() || rx >= 1.6 * ry),
            order: vec![],
            nbr_start: vec![],
            nbr: vec![],
            prior_start: vec![],
            prior: vec![],
            line_len: 1,
            interp: FlowInterp::new(&[], 1.0, w, h, 1, 1, 1),
        };
        // Refine every detection with the tracker's own estimator, so that reference and
        // tracked positions share its (small) biases.
        let mut positions = Vec::new();
        for b in inner {
            let g = bg.gradient(b.x, b.y, (hx as f32).max(2.0));
            let thr = Plane {
                base: (256.0 * keep * bg.at(b.x, b.y)).round() as i32,
                gx: (256.0 * keep * g[0]).round() as i32,
                gy: (256.0 * keep * g[1]).round() as i32,
                x: b.x,
                y: b.y,
            };
            if let Some(win) = t.locate(frame, [b.x, b.y], thr) {
                // Two detections that settle on the same marker (the dots of a pair the merge
                // left apart at the border) make one marker.
                let twin = positions.iter().any(|q: &[f32; 2]| {
                    (q[0] - win.x).powi(2) + (q[1] - win.y).powi(2) < (0.3 * spacing).powi(2)
                });
                if t.inside([win.x, win.y]) && win.mass > 0.0 && !twin {
                    positions.push([win.x, win.y]);
                    t.thr.push(thr);
                    t.ref_mass.push(win.mass);
                }
            }
        }
        if positions.len() < 4 {
            return Err(TrackError::NoMarkers(format!(
                "only {} markers lie fully inside the {w}x{h} reference frame; at least 4 are needed",
                positions.len()
            )));
        }
        let nbrs = grid::neighbors(&positions, spacing);
        let (rows, cols) = grid::rows_cols(&positions, &nbrs, spacing);
        // Raster order over the grid (row by row, left to right): each marker's prediction can
        // use its left and upper neighbours, found earlier in the same frame, and the windows
        // of consecutive markers share image rows, so memory is read nearly sequentially.
        // Markers the grid walk did not place follow, by position.
        let n = positions.len();
        let mut order: Vec<u32> = (0..n as u32).collect();
        order.sort_by(|&a, &b| {
            let (a, b) = (a as usize, b as usize);
            let key = |i: usize| (rows[i] < 0, rows[i], cols[i]);
            key(a).cmp(&key(b)).then_with(|| {
                let pa = (positions[a][1] / spacing).round();
                let pb = (positions[b][1] / spacing).round();
                pa.total_cmp(&pb)
                    .then(positions[a][0].total_cmp(&positions[b][0]))
            })
        });
        let mut nbr_start = vec![0u32];
        let mut nbr = Vec::new();
        for list in &nbrs {
            nbr.extend_from_slice(list);
            nbr_start.push(nbr.len() as u32);
        }
        t.interp = FlowInterp::new(
            &positions,
            spacing,
            w,
            h,
            cfg.flow_grid.0,
            cfg.flow_grid.1,
            cfg.flow_neighbors,
        );
        let span = |v: &[i32]| {
            let hi = v.iter().copied().max().unwrap_or(-1);
            (hi + 1).max(1) as usize
        };
        t.line_len = span(&rows).min(span(&cols));
        t.reference.positions = positions;
        t.reference.rows = rows;
        t.reference.cols = cols;
        let mut rank = vec![0usize; n];
        for (k, &i) in order.iter().enumerate() {
            rank[i as usize] = k;
        }
        let mut prior_start = vec![0u32];
        let mut prior = Vec::new();
        for (i, list) in nbrs.iter().enumerate() {
            prior.extend(list.iter().filter(|&&j| rank[j as usize] < rank[i]));
            prior_start.push(prior.len() as u32);
        }
        t.nbr_start = nbr_start;
        t.nbr = nbr;
        t.prior_start = prior_start;
        t.prior = prior;
        t.order = order;
        Ok(t)
    }

    pub fn reference(&self) -> &MarkerSet {
        &self.reference
    }
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn n_markers(&self) -> usize {
        self.reference.positions.len()
    }
    /// Half sizes (x, y) of the search window, pixels.
    pub fn window(&self) -> (i32, i32) {
        (self.hx, self.hy)
    }

    fn neighbors(&self, i: usize) -> &[u32] {
        &self.nbr[self.nbr_start[i] as usize..self.nbr_start[i + 1] as usize]
    }

    /// The neighbours of `i` found before it in each frame (see `order`).
    fn prior_neighbors(&self, i: usize) -> &[u32] {
        &self.prior[self.prior_start[i] as usize..self.prior_start[i + 1] as usize]
    }

    /// Whether a marker centred at `p` lies fully inside the image.
    #[inline]
    fn inside(&self, p: [f32; 2]) -> bool {
        let (rx, ry) = self.reference.half_size;
        p[0] - rx >= 0.0
            && p[1] - ry >= 0.0
            && p[0] + rx <= (self.width - 1) as f32
            && p[1] + ry <= (self.height - 1) as f32
    }

    /// Dark-weighted centroid in the window of half size (hx, hy) centred on the pixel nearest
    /// to `c`: weights are `thr - intensity` where positive.
    #[inline]
    fn centroid(&self, f: &Frame, c: [f32; 2], hx: i32, hy: i32, thr: Plane) -> Window {
        let (w, h) = (f.width() as i32, f.height() as i32);
        let ix = iround(c[0]);
        let iy = iround(c[1]);
        let x0 = (ix - hx).max(0);
        let x1 = (ix + hx).min(w - 1);
        let y0 = (iy - hy).max(0);
        let y1 = (iy + hy).min(h - 1);
        if x0 > x1 || y0 > y1 {
            return Window {
                x: c[0],
                y: c[1],
                mass: 0.0,
            };
        }
        // Threshold plane at the window's top-left pixel, in 1/256 units.
        let t00 = thr.base as f32
            + thr.gx as f32 * (x0 as f32 - thr.x)
            + thr.gy as f32 * (y0 as f32 - thr.y);
        let win = WindowSpec {
            x0: x0 as usize,
            x1: x1 as usize,
            y0: y0 as usize,
            y1: y1 as usize,
            t00: iround(t00),
            gx: thr.gx,
            gy: thr.gy,
        };
        let split = (ix - x0).max(0) as usize;
        let s = accumulate_dispatch(f, &win, split);
        let m = s.m[0] + s.m[1] + s.m[2];
        if m == 0 {
            return Window {
                x: c[0],
                y: c[1],
                mass: 0.0,
            };
        }
        let (sx, sy) = (s.sx[0] + s.sx[1] + s.sx[2], s.sy[0] + s.sy[1] + s.sy[2]);
        // Double dots side by side: the marker is the midpoint of its two dots, each dot
        // weighted equally, so that uneven lighting (one dot darker than the other) does not
        // pull the centre toward the darker dot. The centre column counts half to each side.
        let (ml, mr) = (
            s.m[0] as f64 + 0.5 * s.m[1] as f64,
            s.m[2] as f64 + 0.5 * s.m[1] as f64,
        );
        let x = if self.pairs && s.m[0] > 0 && s.m[2] > 0 {
            let xl = (s.sx[0] as f64 + 0.5 * s.sx[1] as f64) / ml;
            let xr = (s.sx[2] as f64 + 0.5 * s.sx[1] as f64) / mr;
            0.5 * (xl + xr)
        } else {
            sx as f64 / m as f64
        };
        let y = if self.pairs && s.m[0] > 0 && s.m[2] > 0 {
            let yl = (s.sy[0] as f64 + 0.5 * s.sy[1] as f64) / ml;
            let yr = (s.sy[2] as f64 + 0.5 * s.sy[1] as f64) / mr;
            0.5 * (yl + yr)
        } else {
            sy as f64 / m as f64
        };
        Window {
            x: x0 as f32 + x as f32,
            y: y0 as f32 + y as f32,
            mass: m as f32,
        }
    }

    /// Mean-shift from `pred` until the marker lies well inside the window (then its centroid
    /// no longer depends on the window's place) or the window stops moving; `None` without
    /// dark mass.
    #[inline]
    fn locate(&self, f: &Frame, pred: [f32; 2], thr: Plane) -> Option<Window> {
        let mut p = pred;
        let mut cell = (iround(p[0]), iround(p[1]));
        let mut last = None;
        let (rx, ry) = self.reference.half_size;
        // Slack between the marker's extent and the window's edge.
        let sx = self.hx as f32 - rx - 1.0;
        let sy = self.hy as f32 - ry - 1.0;
        for _ in 0..self.cfg.max_iterations {
            let win = self.centroid(f, p, self.hx, self.hy, thr);
            if win.mass <= 0.0 || !win.x.is_finite() || !win.y.is_finite() {
                return None;
            }
            let settled =
                (win.x - cell.0 as f32).abs() <= sx && (win.y - cell.1 as f32).abs() <= sy;
            p = [win.x, win.y];
            let next = (iround(p[0]), iround(p[1]));
            last = Some(win);
            // With double dots the split between them must sit at the marker's centre: wait
            // until the window stops moving.
            if (settled && !self.pairs) || next == cell {
                break;
            }
            cell = next;
        }
        last
    }

    /// Wide search (half a spacing around `pred`): mean-shift from the darkest pixel.
    fn reacquire(&self, f: &Frame, pred: [f32; 2], thr: Plane) -> Option<Window> {
        let r = (0.5 * self.reference.spacing).ceil() as i32;
        let (w, h) = (f.width() as i32, f.height() as i32);
        let ix = iround(pred[0]);
        let iy = iround(pred[1]);
        let (x0, x1) = ((ix - r).max(0), (ix + r).min(w - 1));
        let (y0, y1) = ((iy - r).max(0), (iy + r).min(h - 1));
        let mut best = (0u32, ix, iy);
        if x0 <= x1 && y0 <= y1 {
            best = darkest(
                f,
                x0 as usize,
                x1 as usize,
                y0 as usize,
                y1 as usize,
                thr,
                best,
            );
        }
        if best.0 == 0 {
            return None;
        }
        self.locate(f, [best.1 as f32, best.2 as f32], thr)
    }

    /// Finds marker `i` near `pred`: its position when found (inside the view, with enough
    /// dark mass).
    #[inline]
    fn find(&self, f: &Frame, i: usize, pred: [f32; 2], wide: bool) -> Option<[f32; 2]> {
        let min_mass = self.cfg.lost_mass_fraction * self.ref_mass[i];
        let ok = |w: &Window| w.mass >= min_mass && w.mass > 0.0 && self.inside([w.x, w.y]);
        if let Some(w) = self.locate(f, pred, self.thr[i]) {
            if ok(&w) {
                return Some([w.x, w.y]);
            }
        }
        if wide && self.inside(pred) {
            if let Some(w) = self.reacquire(f, pred, self.thr[i]) {
                if ok(&w) {
                    return Some([w.x, w.y]);
                }
            }
        }
        None
    }

    /// Asks the CPU to fetch the image rows of the window around `p` ahead of use: windows
    /// are small and spread over the frame, so tracking is bound by memory latency.
    #[inline(always)]
    fn prefetch(&self, f: &Frame, p: [f32; 2]) {
        #[cfg(target_arch = "x86_64")]
        {
            let (w, h) = (f.width() as i32, f.height() as i32);
            let (ix, iy) = (iround(p[0]), iround(p[1]));
            let x0 = (ix - self.hx).clamp(0, w - 1) as usize;
            let x1 = (ix + self.hx).clamp(0, w - 1) as usize;
            let y0 = (iy - self.hy).clamp(0, h - 1) as usize;
            let y1 = (iy + self.hy).clamp(0, h - 1) as usize;
            let c = f.channels();
            let stride = f.width() * c;
            let span = (x1 - x0) * c;
            // Pointer arithmetic only (a prefetch never faults); every address lies in the frame.
            let mut a = f.data().as_ptr().wrapping_add((y0 * f.width() + x0) * c) as *const i8;
            for _ in y0..=y1 {
                // SAFETY: a prefetch is only a hint.
                unsafe {
                    use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
                    _mm_prefetch::<_MM_HINT_T0>(a);
                    _mm_prefetch::<_MM_HINT_T0>(a.wrapping_add(span));
                }
                a = a.wrapping_add(stride);
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (f, p);
    }

    /// Median increment of the neighbours of `i` that pass `use_it`.
    #[inline]
    fn neighbor_increment(
        &self,
        i: usize,
        inc: &[[f32; 2]],
        use_it: impl Fn(usize) -> bool,
    ) -> Option<[f32; 2]> {
        median_increment(self.neighbors(i), inc, use_it).map(|(v, _)| v)
    }

    /// Tracks one frame given the previous positions and per-marker velocities; writes the
    /// new positions and tracked flags.
    pub fn track_frame(
        &self,
        f: &Frame,
        prev: &[[f32; 2]],
        vel: &[[f32; 2]],
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        self.check_frame(f)?;
        let m = self.n_markers();
        let mut inc = vec![[0f32; 2]; m];
        // Markers whose motion already agrees with the median of at least two neighbours found
        // before them need no second check.
        let mut agreed = vec![false; m];
        let max_dev = self.cfg.max_neighbor_deviation * self.reference.spacing;
        for (k, &i) in self.order.iter().enumerate() {
            if let Some(&j) = self.order.get(k + PREFETCH_AHEAD) {
                self.prefetch(f, prev[j as usize]);
            }
            let i = i as usize;
            // The neighbours found before `i` in this frame, where tracked.
            // A single neighbour is no consensus: one marker that jumped to its neighbour's
            // place (a smeared edge contact) would drag the whole grid line after it, so the
            // marker's own motion predicts instead.
            let (step, n_used) = median_increment(self.prior_neighbors(i), &inc, |j| tracked[j])
                .filter(|&(_, n)| n >= 2)
                .unwrap_or((vel[i], 0));
            let pred = [prev[i][0] + step[0], prev[i][1] + step[1]];
            match self.find(f, i, pred, true) {
                Some(p) => {
                    cur[i] = p;
                    tracked[i] = true;
                }
                None => {
                    cur[i] = pred;
                    tracked[i] = false;
                }
            }
            inc[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
            agreed[i] = tracked[i]
                && n_used >= 2
                && (inc[i][0] - step[0]).powi(2) + (inc[i][1] - step[1]).powi(2)
                    <= (0.5 * max_dev).powi(2);
        }
        // Neighbour consistency: a marker whose motion disagrees with its neighbours' median is
        // searched again at their prediction, and lost if it still disagrees (swaps, spurious
        // blobs).
        for &i in &self.order {
            let i = i as usize;
            if !tracked[i] || agreed[i] {
                continue;
            }
            let Some(mi) = self.neighbor_increment(i, &inc, |j| tracked[j]) else {
                continue;
            };
            let dev = |d: [f32; 2]| ((d[0] - mi[0]).powi(2) + (d[1] - mi[1]).powi(2)).sqrt();
            if dev(inc[i]) <= max_dev {
                continue;
            }
            let pred = [prev[i][0] + mi[0], prev[i][1] + mi[1]];
            match self.find(f, i, pred, false) {
                Some(p) if dev([p[0] - prev[i][0], p[1] - prev[i][1]]) <= max_dev => {
                    cur[i] = p;
                }
                _ => {
                    cur[i] = pred;
                    tracked[i] = false;
                }
            }
            inc[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
        }
        Ok(())
    }

    /// Whether frame `cur` (tracked from `prev` with the motion `vel`) may have lost the grid
    /// to a jump: large motion, predicted or found, or many markers lost.
    fn jump_suspected(
        &self,
        prev: &[[f32; 2]],
        vel: &[[f32; 2]],
        cur: &[[f32; 2]],
        tracked: &[bool],
    ) -> bool {
        let m = self.n_markers();
        let lost = tracked.iter().filter(|&&t| !t).count();
        if lost as f32 > JUMP_CHECK_LOST * m as f32 {
            return true;
        }
        let limit = JUMP_CHECK_STEP * self.reference.spacing;
        if mean_norm(vel, |_| true) > limit {
            return true;
        }
        let mut s = 0f32;
        let mut n = 0usize;
        for i in 0..m {
            if tracked[i] {
                let d = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
                s += (d[0] * d[0] + d[1] * d[1]).sqrt();
                n += 1;
            }
        }
        n > 0 && s / n as f32 > limit
    }

    /// The translation (up to a lattice vector) that best lays the markers at `prev` on the
    /// ink of frame `f`: the sum over a sample of the markers, away from the border, of the
    /// dark mass in the marker's search window (relative to its reference mass, at most 1),
    /// over shifts up to half a spacing either way in steps of the window's half height.
    fn grid_offset(&self, f: &Frame, prev: &[[f32; 2]]) -> [f32; 2] {
        let sp = self.reference.spacing;
        let r = (0.5 * sp).ceil() as i32;
        let step = self.hy.clamp(1, 8);
        let n = r / step;
        let (w, h) = (f.width() as f32, f.height() as f32);
        let sample: Vec<usize> = (0..prev.len())
            .filter(|&i| {
                let p = prev[i];
                p[0] >= sp && p[1] >= sp && p[0] <= w - 1.0 - sp && p[1] <= h - 1.0 - sp
            })
            .step_by(2)
            .collect();
        let mut best = (f32::NEG_INFINITY, [0f32; 2]);
        for dy in -n..=n {
            for dx in -n..=n {
                let t = [(dx * step) as f32, (dy * step) as f32];
                let mut score = 0f32;
                for &i in &sample {
                    let q = [prev[i][0] + t[0], prev[i][1] + t[1]];
                    let win = self.centroid(f, q, self.hx, self.hy, self.thr[i]);
                    score += (win.mass / self.ref_mass[i]).min(1.0);
                }
                // Ties (a flat score) go to the smaller shift.
                let score = score - 1e-3 * (t[0].abs() + t[1].abs());
                if score > best.0 {
                    best = (score, t);
                }
            }
        }
        best.1
    }

    /// Mean squared step from `prev` to `cur` of the tracked markers (infinite where none is):
    /// a region of the grid placed a spacing off weighs in with its share of the markers.
    fn jump_cost(&self, prev: &[[f32; 2]], cur: &[[f32; 2]], tracked: &[bool]) -> f32 {
        let (mut s, mut n) = (0f64, 0usize);
        for i in 0..cur.len() {
            if tracked[i] {
                s += ((cur[i][0] - prev[i][0]).powi(2) + (cur[i][1] - prev[i][1]).powi(2)) as f64;
                n += 1;
            }
        }
        if n == 0 {
            f32::INFINITY
        } else {
            (s / n as f64) as f32
        }
    }

    /// Recovery from a jump of the whole grid between two frames (a stuck gel springing back
    /// by most of a spacing): the lattice looks the same one spacing over, so a prediction off
    /// by half a spacing or more settles the markers on their neighbours' places, consistently
    /// (the neighbour check cannot see it), and the motion model then carries the error on, a
    /// spacing per frame. The frame is tracked again (the usual tracker, other predictions):
    /// from the previous positions moved by the grid's best translation ([`Tracker::grid_offset`])
    /// and by that translation plus each of the 8 lattice vectors around it, and from the
    /// reference grid (the gel at rest). Of these and the tracker's own solution, those that
    /// track nearly as many markers as the best (within [`JUMP_EVIDENCE_TIE`] of a grid line)
    /// compete, and the one with the least motion since the previous frame
    /// ([`Tracker::jump_cost`]) wins. The tracker's own solution stays, bit for bit, unless the
    /// winner differs from it (more than [`JUMP_APART_SHARE`] of the common markers over
    /// [`JUMP_DIFFERENT`] spacings apart).
    fn recover_jump(
        &self,
        f: &Frame,
        prev: &[[f32; 2]],
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        let zero = vec![[0f32; 2]; m];
        // The grid's shift from the previous frame, up to a lattice vector, and the solutions
        // one lattice vector either way; and the gel at rest.
        let t = self.grid_offset(f, prev);
        let sp = self.reference.spacing;
        let mut cands: Vec<(Vec<[f32; 2]>, Vec<bool>)> = Vec::with_capacity(10);
        for ky in -1..=1 {
            for kx in -1..=1 {
                let v = [t[0] + kx as f32 * sp, t[1] + ky as f32 * sp];
                let vel = vec![v; m];
                let mut c = (vec![[0f32; 2]; m], vec![false; m]);
                self.track_frame(f, prev, &vel, &mut c.0, &mut c.1)?;
                cands.push(c);
            }
        }
        let mut c = (vec![[0f32; 2]; m], vec![false; m]);
        self.track_frame(f, &self.reference.positions, &zero, &mut c.0, &mut c.1)?;
        cands.push(c);
        let count = |t: &[bool]| t.iter().filter(|&&x| x).count() as f32;
        let own_e = count(tracked);
        let evid: Vec<f32> = cands.iter().map(|(_, t)| count(t)).collect();
        let top = evid.iter().copied().fold(own_e, f32::max);
        let tie = JUMP_EVIDENCE_TIE * self.line_len as f32;
        // The eligible solution with the least motion (the tracker's own first in a tie).
        let mut best: Option<usize> = None;
        let mut best_cost = if own_e >= top - tie {
            self.jump_cost(prev, cur, tracked)
        } else {
            f32::INFINITY
        };
        for (k, (cp, ct)) in cands.iter().enumerate() {
            if evid[k] < top - tie {
                continue;
            }
            let c = self.jump_cost(prev, cp, ct);
            if c < best_cost {
                best = Some(k);
                best_cost = c;
            }
        }
        // A winner that only repeats the tracker's own (eligible) solution leaves it as it is.
        if let Some(k) = best {
            let (cp, ct) = &cands[k];
            if own_e >= top - tie {
                let lim = (JUMP_DIFFERENT * self.reference.spacing).powi(2);
                let (mut common, mut apart) = (0usize, 0usize);
                for i in 0..m {
                    if tracked[i] && ct[i] {
                        common += 1;
                        let d2 = (cp[i][0] - cur[i][0]).powi(2) + (cp[i][1] - cur[i][1]).powi(2);
                        apart += (d2 > lim) as usize;
                    }
                }
                if common > 0 && apart as f32 <= JUMP_APART_SHARE * common as f32 {
                    best = None;
                }
            }
        }
        if let Some(k) = best {
            cur.copy_from_slice(&cands[k].0);
            tracked.copy_from_slice(&cands[k].1);
        }
        Ok(())
    }

    /// Checks that a frame has the reference frame's size.
    pub fn check_frame(&self, f: &Frame) -> Result<(), TrackError> {
        if f.width() != self.width || f.height() != self.height {
            return Err(TrackError::ShapeMismatch(format!(
                "frame is {}x{}, the reference frame was {}x{}",
                f.width(),
                f.height(),
                self.width,
                self.height
            )));
        }
        Ok(())
    }

    /// Positions and tracked flags of a sequence of frames (`(F, H, W, C)` bytes), each frame
    /// tracked from the previous one starting at the reference.
    pub fn track_positions(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let fsize = self.width * self.height * channels;
        if frames.len() != n_frames * fsize {
            return Err(TrackError::ShapeMismatch(format!(
                "frames hold {} bytes, expected {n_frames} frames of {}x{}x{channels}",
                frames.len(),
                self.width,
                self.height
            )));
        }
        self.track_positions_with(n_frames, channels, |k| &frames[k * fsize..(k + 1) * fsize])
    }

    /// Like [`Tracker::track_positions`], with frame `k` given by `frame(k)` (a slice of
    /// `H * W * channels` bytes), so that interleaved layouts need no copy.
    pub fn track_positions_with<'a>(
        &self,
        n_frames: usize,
        channels: usize,
        frame: impl Fn(usize) -> &'a [u8],
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let mut state = self.new_state();
        self.track_positions_from(n_frames, channels, frame, &mut state)
    }

    /// Like [`Tracker::track_positions_with`], continuing from `state` (the previous frame's
    /// positions and motion) and leaving it at the last frame.
    fn track_positions_from<'a>(
        &self,
        n_frames: usize,
        channels: usize,
        frame: impl Fn(usize) -> &'a [u8],
        state: &mut TrackState,
    ) -> Result<(Vec<[f32; 2]>, Vec<bool>), TrackError> {
        let m = self.n_markers();
        let mut pos = vec![[0f32; 2]; n_frames * m];
        let mut tracked = vec![false; n_frames * m];
        for k in 0..n_frames {
            let f = Frame::new(frame(k), self.width, self.height, channels)?;
            self.advance(
                &f,
                state,
                &mut pos[k * m..(k + 1) * m],
                &mut tracked[k * m..(k + 1) * m],
            )?;
        }
        Ok((pos, tracked))
    }

    /// Tracks the next frame of the sequence that `state` follows (from [`Tracker::new_state`]):
    /// its positions into `cur` and tracked flags into `tracked` (one per marker), and the state
    /// moves on to it. Frame by frame, the positions of [`Tracker::track_positions`] (bit for
    /// bit); the slip base and the frame count are the caller's (see [`Tracker::track_chunk`]).
    pub fn track_next(
        &self,
        f: &Frame,
        state: &mut TrackState,
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        if state.prev.len() != m || state.vel.len() != m || cur.len() != m || tracked.len() != m {
            return Err(TrackError::ShapeMismatch(format!(
                "state, positions and flags must hold {m} markers, hold {}, {} and {}",
                state.prev.len(),
                cur.len(),
                tracked.len()
            )));
        }
        if state.tracker_key != self.key() {
            return Err(TrackError::ShapeMismatch(
                "the state follows a sequence of another tracker (other reference markers)".into(),
            ));
        }
        self.advance(f, state, cur, tracked)
    }

    /// [`Tracker::track_next`] without its checks (the callers made them).
    fn advance(
        &self,
        f: &Frame,
        state: &mut TrackState,
        cur: &mut [[f32; 2]],
        tracked: &mut [bool],
    ) -> Result<(), TrackError> {
        let m = self.n_markers();
        let (prev, vel) = (&mut state.prev, &mut state.vel);
        self.track_frame(f, prev, vel, cur, tracked)?;
        if self.cfg.recover_jumps && self.jump_suspected(prev, vel, cur, tracked) {
            self.recover_jump(f, prev, cur, tracked)?;
        }
        for i in 0..m {
            vel[i] = [cur[i][0] - prev[i][0], cur[i][1] - prev[i][1]];
        }
        prev.copy_from_slice(cur);
        Ok(())
    }

    /// A fingerprint of the reference (frame size and marker positions), so that a state is
    /// only continued by the tracker that started it.
    fn key(&self) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |v: u64| {
            h ^= v;
            h = h.wrapping_mul(0x0100_0000_01b3);
        };
        eat(self.width as u64);
        eat(self.height as u64);
        for p in &self.reference.positions {
            eat(p[0].to_bits() as u64);
            eat(p[1].to_bits() as u64);
        }
        h
    }

    /// The state of a sequence before its first frame: every marker at its reference
    /// position, at rest.
    pub fn new_state(&self) -> TrackState {
        let m = self.n_markers();
        TrackState {
            n_markers: m,
            tracker_key: self.key(),
            frames_done: 0,
            prev: self.reference.positions.clone(),
            vel: vec![[0f32; 2]; m],
            base: None,
        }
    }

    /// Tracks and analyses the next `n_frames` frames of a sequence that `state` follows
    /// (from [`Tracker::new_state`]): a long recording tracked chunk by chunk gives the
    /// results of one [`Tracker::track`] call over all its frames, bit for bit (the slip base
    /// is the sequence's first frame, kept in the state).
    pub fn track_chunk(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
        state: &mut TrackState,
        parallel: bool,
    ) -> Result<TrackOutput, TrackError> {
        let m = self.n_markers();
        if state.n_markers != m || state.prev.len() != m || state.vel.len() != m {
            return Err(TrackError::ShapeMismatch(format!(
                "the state follows {} markers, this tracker has {m}",
                state.n_markers
            )));
        }
        if state.tracker_key != self.key() {
            return Err(TrackError::ShapeMismatch(
                "the state follows a sequence of another tracker (other reference markers)".into(),
            ));
        }
        let fsize = self.width * self.height * channels;
        if frames.len() != n_frames * fsize {
            return Err(TrackError::ShapeMismatch(format!(
                "frames hold {} bytes, expected {n_frames} frames of {}x{}x{channels}",
                frames.len(),
                self.width,
                self.height
            )));
        }
        let mut next = state.clone();
        let (pos, tracked) = self.track_positions_from(
            n_frames,
            channels,
            |k| &frames[k * fsize..(k + 1) * fsize],
            &mut next,
        )?;
        if next.base.is_none() && n_frames > 0 {
            next.base = Some((pos[..m].to_vec(), tracked[..m].to_vec()));
        }
        let base = if self.cfg.slip_since_first {
            next.base.as_ref().map(|(p, t)| (&p[..], &t[..]))
        } else {
            None
        };
        let out = self.analyse_with_base(&pos, &tracked, n_frames, parallel, base);
        next.frames_done += n_frames;
        *state = next;
        Ok(out)
    }

    /// Flow, summaries and slip of frame `k` of a tracked sequence, into `out`.
    fn analyse_frame(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        base: Option<(&[[f32; 2]], &[bool])>,
        out: FrameOut<'_>,
    ) {
        let refp = &self.reference.positions;
        let m = refp.len();
        let mut disp = vec![[0f32; 2]; m];
        for i in 0..m {
            disp[i] = [pos[i][0] - refp[i][0], pos[i][1] - refp[i][1]];
            out.positions[2 * i] = pos[i][0];
            out.positions[2 * i + 1] = pos[i][1];
            out.displacement[2 * i] = disp[i][0];
            out.displacement[2 * i + 1] = disp[i][1];
            out.tracked[i] = tracked[i];
        }
        let s = summarize(refp, pos, tracked);
        self.interp.resample(&disp, tracked, s.mean_shift, out.flow);
        // Contact from the displacement since the reference frame; slip from the displacement
        // since the slip base (the sequence's first frame by default, as Dong et al. measure
        // from the onset of contact, so that the indentation of the grasp is not slip).
        let contact = s.mean_magnitude > self.cfg.contact_threshold_px;
        let d = match base {
            Some((bp, bt)) => {
                let both: Vec<bool> = tracked.iter().zip(bt).map(|(&a, &b)| a && b).collect();
                detect_slip(bp, pos, &both, &self.cfg)
            }
            None => detect_slip(refp, pos, tracked, &self.cfg),
        };
        out.residual.copy_from_slice(&d.residual);
        out.stick.copy_from_slice(&d.stick);
        *out.contact = contact;
        *out.slip = contact && d.deviating as usize >= self.cfg.slip_count;
        *out.deviating = d.deviating;
        *out.rotation_deg = s.rotation_deg;
        out.mean_shift[0] = s.mean_shift[0];
        out.mean_shift[1] = s.mean_shift[1];
        *out.divergence = s.divergence;
    }

    /// Tracks a sequence and analyses every frame (flow, summaries, slip); frames are analysed
    /// in parallel when `parallel` is true.
    pub fn track(
        &self,
        frames: &[u8],
        n_frames: usize,
        channels: usize,
        parallel: bool,
    ) -> Result<TrackOutput, TrackError> {
        let (pos, tracked) = self.track_positions(frames, n_frames, channels)?;
        Ok(self.analyse(&pos, &tracked, n_frames, parallel))
    }

    /// Flow, summaries and slip of already tracked positions.
    pub fn analyse(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        n_frames: usize,
        parallel: bool,
    ) -> TrackOutput {
        let m = self.n_markers();
        let base = (self.cfg.slip_since_first && n_frames > 0).then(|| (&pos[..m], &tracked[..m]));
        self.analyse_with_base(pos, tracked, n_frames, parallel, base)
    }

    /// [`Tracker::analyse`] with the slip judged against `base` (positions and tracked flags
    /// of a frame), or against the reference where `None`.
    fn analyse_with_base(
        &self,
        pos: &[[f32; 2]],
        tracked: &[bool],
        n_frames: usize,
        parallel: bool,
        base: Option<(&[[f32; 2]], &[bool])>,
    ) -> TrackOutput {
        use rayon::prelude::*;
        let m = self.n_markers();
        let (gh, gw) = self.cfg.flow_grid;
        let mut o = TrackOutput {
            n_frames,
            n_markers: m,
            flow_grid: (gh, gw),
            positions: vec![0.0; n_frames * m * 2],
            tracked: vec![false; n_frames * m],
            displacement: vec![0.0; n_frames * m * 2],
            flow: vec![0.0; n_frames * gh * gw * 2],
            contact: vec![false; n_frames],
            slip: vec![false; n_frames],
            deviating: vec![0; n_frames],
            residual: vec![0.0; n_frames * m],
            stick: vec![false; n_frames * m],
            rotation_deg: vec![0.0; n_frames],
            mean_shift: vec![0.0; n_frames * 2],
            divergence: vec![0.0; n_frames],
        };
        let outs: Vec<FrameOut<'_>> = o
            .positions
            .chunks_mut(2 * m)
            .zip(o.tracked.chunks_mut(m))
            .zip(o.displacement.chunks_mut(2 * m))
            .zip(o.flow.chunks_mut(2 * gh * gw))
            .zip(o.contact.iter_mut())
            .zip(o.slip.iter_mut())
            .zip(o.deviating.iter_mut())
            .zip(o.residual.chunks_mut(m))
            .zip(o.stick.chunks_mut(m))
            .zip(o.rotation_deg.iter_mut())
            .zip(o.mean_shift.chunks_mut(2))
            .zip(o.divergence.iter_mut())
            .map(
                |(((((((((((p, t), d), f), c), s), dv), r), st), rot), ms), div)| FrameOut {
                    positions: p,
                    tracked: t,
                    displacement: d,
                    flow: f,
                    contact: c,
                    slip: s,
                    deviating: dv,
                    residual: r,
                    stick: st,
                    rotation_deg: rot,
                    mean_shift: ms,
                    divergence: div,
                },
            )
            .collect();
        let run = |(k, out): (usize, FrameOut<'_>)| {
            self.analyse_frame(
                &pos[k * m..(k + 1) * m],
                &tracked[k * m..(k + 1) * m],
                base,
                out,
            )
        };
        if parallel {
            outs.into_par_iter().enumerate().for_each(run);
        } else {
            outs.into_iter().enumerate().for_each(run);
        }
        o
    }
}

/// Where a sequence tracked chunk by chunk ([`Tracker::track_chunk`]) stands.
#[derive(Debug, Clone)]
pub struct TrackState {
    n_markers: usize,
    tracker_key: u64,
    /// Frames tracked so far.
    pub frames_done: usize,
    /// Positions in the last frame tracked (the reference before the first).
    prev: Vec<[f32; 2]>,
    /// Motion from the frame before the last to the last.
    vel: Vec<[f32; 2]>,
    /// Positions and tracked flags of the sequence's first frame (the slip base).
    base: Option<(Vec<[f32; 2]>, Vec<bool>)>,
}

struct FrameOut<'a> {
    positions: &'a mut [f32],
    tracked: &'a mut [bool],
    displacement: &'a mut [f32],
    flow: &'a mut [f32],
    contact: &'a mut bool,
    slip: &'a mut bool,
    deviating: &'a mut u32,
    residual: &'a mut [f32],
    stick: &'a mut [bool],
    rotation_deg: &'a mut f32,
    mean_shift: &'a mut [f32],
    divergence: &'a mut f32,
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

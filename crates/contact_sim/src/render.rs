//! GelSlim 3.0-style RGB rendering with ground truth.
//!
//! Precomputed once per sensor config: the lit, vignetted background (three coloured lights
//! from different sides plus ambient), each light's intensity at the shading-grid cells, a
//! noise tile, and anti-aliased marker sprites at 16 x 16 sub-pixel phases.
//! Per frame: copy the background with noise from the tile at a seeded offset, re-shade only
//! the contact patch's bounding box (normals of the indentation plus the object's texture on
//! the coarse grid, bilinearly interpolated to pixels), then stamp each marker sprite at its
//! displaced position. The image is composed in bands of rows in a cached scratch buffer and
//! each band streamed to the output with non-temporal stores. Cost: one pass over the image
//! plus work proportional to the patch.

use rayon::prelude::*;

use crate::config::{ConfigError, MarkerStyle, SensorConfig};
use crate::geometry::{patch_stats, rasterize_depth, CellBox, ObjectModel, PadGrid, Pose};
use crate::objects::{catalogue, TextureRow, UnknownObject};
use crate::shear::{bilinear_f32, bilinear_vec, coulomb, Motion, ShearGrids};

const PHASES: usize = 16;
/// Rows per band of the frame's final pass (a band, 61 KB at 640 px, stays in cache).
const BAND: usize = 32;
const NOISE_ROWS: usize = 97;
const NOISE_SHIFT: usize = 61;
/// Horizontal weights (eighths) of the 4 pixel columns between two cell centres for
/// `grid_step` 4, and per interleaved RGB value of those columns.
const FULL_RUN: [i16; 4] = [1, 3, 5, 7];
const FULL_WB: [i16; 12] = [1, 1, 1, 3, 3, 3, 5, 5, 5, 7, 7, 7];
const FULL_WA: [i16; 12] = [7, 7, 7, 5, 5, 5, 3, 3, 3, 1, 1, 1];

/// Per-frame summary, all in SI units.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameStats {
    pub contact: bool,
    pub area: f64,
    pub centroid: [f64; 2],
    pub max_depth: f64,
    pub normal_force: f64,
    /// Fraction of the contact area where the gel slips (Coulomb).
    pub slip_fraction: f64,
    /// The frame's slip flag: `slip_fraction > slip_area_fraction`.
    pub slip: bool,
}

/// Where one frame's image and ground truth go. `depth` and `mask` are (ny, nx) on the shading
/// grid, `shear` is (sny, snx, 2) pixels on the shear grid; each is optional.
pub struct FrameOut<'a> {
    pub rgb: &'a mut [u8],
    pub markers: &'a mut [f32],
    pub depth: Option<&'a mut [f32]>,
    pub mask: Option<&'a mut [u8]>,
    pub shear: Option<&'a mut [f32]>,
}

/// What a frame's geometry depends on: the renderer, the object, the pose and the grasp.
#[derive(Clone, Copy, Debug, PartialEq)]
struct FrameKey {
    renderer: u64,
    object: usize,
    pose: Pose,
    grasp: Pose,
}

/// The scratch's last frame: its key, patch box and statistics (its depth, shear grids,
/// marker positions and shading change are still in the scratch).
#[derive(Clone, Copy, Debug)]
struct LastFrame {
    key: FrameKey,
    bbox: Option<CellBox>,
    stats: FrameStats,
}

/// A marker sprite's place in the image: its top-left pixel and sub-pixel phase.
#[derive(Clone, Copy, Debug)]
struct Placement {
    x0: i32,
    y0: i32,
    phase: u32,
}

/// Distinct ids of renderers (a scratch's cached frame belongs to one).
static RENDERER_IDS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Reusable per-thread buffers. They also remember the last frame rendered with them, so that a
/// frame with the same pose as the previous one only redraws the noise and markers.
pub struct Scratch {
    last: Option<LastFrame>,
    /// `emit_patch` takes the AVX2 path (x86-64 only; always false elsewhere).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    emit_simd: bool,
    /// The frame is written with ordinary stores (it is read again at once, from cache)
    /// instead of streamed to memory (`Scratch::set_cached_output`).
    cached_output: bool,
    pos: Vec<[f64; 2]>,
    placed: Vec<Placement>,
    band: Vec<u8>,
    depth: Vec<f32>,
    surf: Vec<f32>,
    rdepth: Vec<f32>,
    tex: Vec<f32>,
    tmp: Vec<f32>,
    pad: Vec<f32>,
    acc: Vec<f32>,
    delta: Vec<i16>,
    row_a: Vec<i16>,
    row_b: Vec<i16>,
    col_i: Vec<u32>,
    col_f: Vec<i16>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    dc0: Vec<f32>,
    dc1: Vec<f32>,
    dc2: Vec<f32>,
    runs: Vec<(u32, u32, u32)>,
    /// Start of each blur tap's source row (`weighted_rows`).
    taps: Vec<usize>,
    texrow: TextureRow,
    shear: ShearGrids,
}

impl Scratch {
    /// Write frames with ordinary stores, for an output that is read again at once (a frame
    /// tracked while it is still in cache), instead of streaming them to memory (the default,
    /// for acquisitions of many frames). The pixels are the same either way.
    pub fn set_cached_output(&mut self, cached: bool) {
        self.cached_output = cached;
    }
}

/// The renderer of one sensor configuration.
#[derive(Clone)]
pub struct Renderer {
    pub cfg: SensorConfig,
    /// Shading/depth grid (cells of `grid_step` px) and shear grid (`shear_step` px).
    pub grid: PadGrid,
    pub sgrid: PadGrid,
    /// Reference marker positions: pad frame (m) and pixels.
    pub ref_markers: Vec<[f64; 2]>,
    pub ref_markers_px: Vec<[f32; 2]>,
    background: Vec<u8>,
    /// Each light's intensity at the shading-grid cells, one array per light.
    light_soa: [Vec<f32>; 3],
    light_dirs: [[f64; 3]; 3],
    light_rgb: [[f64; 3]; 3],
    /// Noise tile (signed levels), added with saturation.
    noise: Vec<i8>,
    noise_stride: usize,
    /// Marker sprites: per image byte, the factor (g + 1) / 256; per sprite row, the span of
    /// columns the marker touches.
    sprite_bytes: Vec<u8>,
    sprite_spans: Vec<(u16, u16)>,
    /// The same factors, each sprite row padded with 255 (factor 1: the pixel unchanged) to
    /// `sprite_row` bytes, a multiple of 32, for the fixed-width SIMD stamp (x86-64 only).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    sprite_rows: Vec<u8>,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    sprite_row: usize,
    sprite_w: usize,
    sprite_h: usize,
    sprite_hx: i64,
    sprite_hy: i64,
    models: Vec<ObjectModel>,
    /// Normalised Gaussian taps of the gel smoothing (shading grid cells).
    blur: Vec<f32>,
    seed: u64,
    id: u64,
}

#[inline]
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `clamp(src + noise, 0, 255)`: the background plus its noise. Biased by 128 into i8, one
/// saturating signed add (a single instruction per 32 pixels when vectorised).
#[inline(always)]
fn noisy_add(s: u8, n: i8) -> u8 {
    (((s ^ 0x80) as i8).saturating_add(n) as u8) ^ 0x80
}

#[inline(always)]
fn noisy_copy(dst: &mut [u8], src: &[u8], noise: &[i8]) {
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
unsafe fn expand_full_runs_avx2(delta: &[i16], runs: usize, out: &mut [i16]) {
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
unsafe fn stamp_row_avx2(dst: &mut [u8], g: &[u8]) {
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
fn levels(out: &mut [i16], g: [&[f32]; 2], dc: [&[f32]; 3]) {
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
fn stream_copy(dst: &mut [u8], src: &[u8]) {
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
unsafe fn blend_row_avx2(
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

/// The noise tile of a seed (signed levels): NOISE_ROWS rows, each a full image row plus
/// NOISE_SHIFT pixels of slack, Box-Muller Gaussians of `noise_std` rounded to levels; and its
/// row stride in bytes.
fn noise_tile(cfg: &SensorConfig, seed: u64) -> (Vec<i8>, usize) {
    let noise_stride = (cfg.image_width + NOISE_SHIFT) * 3;
    let mut noise = vec![0i8; NOISE_ROWS * noise_stride];
    let mut state = splitmix(seed ^ 0x005E_ED0F_401E);
    for v in noise.chunks_mut(2) {
        state = splitmix(state);
        let u1 = ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        state = splitmix(state);
        let u2 = (state >> 11) as f64 / (1u64 << 53) as f64;
        let r = (-2.0 * u1.ln()).sqrt() * cfg.noise_std;
        let a = 2.0 * std::f64::consts::PI * u2;
        v[0] = (r * a.cos()).round().clamp(-127.0, 127.0) as i8;
        if v.len() > 1 {
            v[1] = (r * a.sin()).round().clamp(-127.0, 127.0) as i8;
        }
    }
    (noise, noise_stride)
}

/// `out[i] = sum over taps t, in ascending order, of w[t] * src[offs[t] + i]`, starting from
/// 0.0: the same sums as one axpy per tap, accumulated in registers 32 (then 8, then 1)
/// outputs at a time instead of in memory.
#[inline(always)]
fn weighted_rows(out: &mut [f32], w: &[f32], src: &[f32], offs: &[usize]) {
    let n = out.len();
    assert!(offs.len() == w.len() && offs.iter().all(|&o| o + n <= src.len()));
    #[inline(always)]
    fn block<const L: usize>(out: &mut [f32], i: usize, w: &[f32], src: &[f32], offs: &[usize]) {
        let mut acc = [0.0f32; L];
        for (&wt, &o) in w.iter().zip(offs) {
            let v: &[f32; L] = src[o + i..o + i + L].try_into().unwrap();
            for l in 0..L {
                acc[l] += wt * v[l];
            }
        }
        out[i..i + L].copy_from_slice(&acc);
    }
    let mut i = 0;
    while i + 32 <= n {
        block::<32>(out, i, w, src, offs);
        i += 32;
    }
    while i + 8 <= n {
        block::<8>(out, i, w, src, offs);
        i += 8;
    }
    while i < n {
        block::<1>(out, i, w, src, offs);
        i += 1;
    }
}

impl Renderer {
    #[allow(clippy::needless_range_loop)] // index loops over the 3 lights x 3 channels
    pub fn new(cfg: SensorConfig, seed: u64) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let (w, h) = (cfg.image_width, cfg.image_height);
        let grid = PadGrid::new(&cfg, cfg.grid_step);
        let sgrid = PadGrid::new(&cfg, cfg.shear_step);
        let mpp = cfg.metres_per_pixel();
        // Markers: a centred rectangular grid of pitch `marker_pitch`.
        let ncols = ((cfg.pad_width / cfg.marker_pitch).floor() as usize).max(1);
        let nrows = ((cfg.pad_height / cfg.marker_pitch).floor() as usize).max(1);
        let mut ref_markers = Vec::with_capacity(ncols * nrows);
        for r in 0..nrows {
            for c in 0..ncols {
                ref_markers.push([
                    (c as f64 - (ncols as f64 - 1.0) / 2.0) * cfg.marker_pitch,
                    (r as f64 - (nrows as f64 - 1.0) / 2.0) * cfg.marker_pitch,
                ]);
            }
        }
        let to_px = |p: &[f64; 2]| {
            [
                (p[0] / mpp + (w as f64 - 1.0) / 2.0) as f32,
                (p[1] / mpp + (h as f64 - 1.0) / 2.0) as f32,
            ]
        };
        let ref_markers_px = ref_markers.iter().map(to_px).collect();
        // Lights.
        let el = cfg.light_elevation_deg.to_radians();
        let mut light_dirs = [[0.0; 3]; 3];
        let mut light_rgb = [[0.0; 3]; 3];
        let mut centres = [[0.0; 2]; 3];
        for l in 0..3 {
            let az = cfg.light_azimuth_deg[l].to_radians();
            light_dirs[l] = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            centres[l] = [cfg.light_distance * az.cos(), cfg.light_distance * az.sin()];
            for c in 0..3 {
                light_rgb[l][c] = cfg.light_colors[l][c];
            }
        }
        let hd = ((w * w + h * h) as f64).sqrt() / 2.0;
        let spread2 = 2.0 * cfg.light_spread * cfg.light_spread;
        // Intensity of light l at pixel (x, y), vignette included, and the ambient term.
        let light_at = |x: f64, y: f64| -> ([f64; 3], f64) {
            let (xn, yn) = (
                (x - (w as f64 - 1.0) / 2.0) / hd,
                (y - (h as f64 - 1.0) / 2.0) / hd,
            );
            let r2 = xn * xn + yn * yn;
            let vig = (1.0 - cfg.vignette * r2).max(0.0).powi(2);
            let mut s = [0.0; 3];
            for l in 0..3 {
                let d2 = (xn - centres[l][0]).powi(2) + (yn - centres[l][1]).powi(2);
                s[l] = vig * cfg.light_gains[l] * (-d2 / spread2).exp();
            }
            (s, vig)
        };
        let mut background = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                let (s, vig) = light_at(x as f64, y as f64);
                for c in 0..3 {
                    let v =
                        vig * cfg.ambient[c] + (0..3).map(|l| s[l] * light_rgb[l][c]).sum::<f64>();
                    background[(y * w + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        let mut light_cells = vec![[0.0f32; 3]; grid.nx * grid.ny];
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let px = i as f64 * cfg.grid_step as f64 + (cfg.grid_step as f64 - 1.0) / 2.0;
                let py = j as f64 * cfg.grid_step as f64 + (cfg.grid_step as f64 - 1.0) / 2.0;
                let (s, _) = light_at(px, py);
                light_cells[j * grid.nx + i] = [s[0] as f32, s[1] as f32, s[2] as f32];
            }
        }
        let (noise, noise_stride) = noise_tile(&cfg, seed);
        // Marker sprites: factor (256 - 256 * darkness * alpha) for each sub-pixel phase.
        let (rad, edge) = (cfg.marker_dot_radius, cfg.marker_edge);
        let half_sep = match cfg.marker_style {
            MarkerStyle::Double => cfg.marker_dot_spacing / 2.0,
            MarkerStyle::Single => 0.0,
        };
        let sprite_hx = (half_sep + rad + edge).ceil() as i64 + 1;
        let sprite_hy = (rad + edge).ceil() as i64 + 1;
        let (sprite_w, sprite_h) = ((2 * sprite_hx + 2) as usize, (2 * sprite_hy + 2) as usize);
        let mut sprites = vec![256u16; PHASES * PHASES * sprite_w * sprite_h];
        let dot = |dx: f64, dy: f64| {
            let d = (dx * dx + dy * dy).sqrt();
            let t = ((rad + edge / 2.0 - d) / edge).clamp(0.0, 1.0);
            t * t * (3.0 - 2.0 * t)
        };
        for py in 0..PHASES {
            for px in 0..PHASES {
                let (fx, fy) = (px as f64 / PHASES as f64, py as f64 / PHASES as f64);
                let base = (py * PHASES + px) * sprite_w * sprite_h;
                for sy in 0..sprite_h {
                    for sx in 0..sprite_w {
                        let dx = sx as f64 - sprite_hx as f64 - fx;
                        let dy = sy as f64 - sprite_hy as f64 - fy;
                        let a = dot(dx - half_sep, dy).max(dot(dx + half_sep, dy));
                        sprites[base + sy * sprite_w + sx] =
                            (256.0 - 256.0 * cfg.marker_darkness * a).round() as u16;
                    }
                }
            }
        }
        // Per-byte factors (g + 1) / 256 with g = factor - 1, and each row's non-blank span.
        let sprite_bytes: Vec<u8> = sprites.iter().flat_map(|&f| [(f - 1) as u8; 3]).collect();
        let mut sprite_spans = Vec::with_capacity(PHASES * PHASES * sprite_h);
        for row in sprites.chunks_exact(sprite_w) {
            let first = row.iter().position(|&f| f < 256);
            let last = row.iter().rposition(|&f| f < 256);
            sprite_spans.push(match (first, last) {
                (Some(a), Some(b)) => (a as u16, b as u16 + 1),
                _ => (0, 0),
            });
        }
        let sprite_row = (sprite_w * 3).div_ceil(32) * 32;
        let mut sprite_rows = vec![255u8; sprite_bytes.len() / (sprite_w * 3) * sprite_row];
        for (dst, src) in sprite_rows
            .chunks_exact_mut(sprite_row)
            .zip(sprite_bytes.chunks_exact(sprite_w * 3))
        {
            dst[..src.len()].copy_from_slice(src);
        }
        let models = catalogue().into_iter().map(ObjectModel::new).collect();
        let sigma = cfg.gel_blur / grid.cell;
        let blur: Vec<f32> = if sigma < 0.3 {
            // Narrower than a cell: the [1 2 1] / 4 minimum the interpolation needs.
            vec![0.25, 0.5, 0.25]
        } else {
            let kr = (2.5 * sigma).ceil() as i64;
            let w: Vec<f64> = (-kr..=kr)
                .map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp())
                .collect();
            let total: f64 = w.iter().sum();
            w.iter().map(|v| (v / total) as f32).collect()
        };
        let light_soa = [0, 1, 2].map(|l| light_cells.iter().map(|c| c[l]).collect());
        Ok(Renderer {
            cfg,
            grid,
            sgrid,
            ref_markers,
            ref_markers_px,
            background,
            light_soa,
            light_dirs,
            light_rgb,
            noise,
            noise_stride,
            sprite_bytes,
            sprite_spans,
            sprite_rows,
            sprite_row,
            sprite_w,
            sprite_h,
            sprite_hx,
            sprite_hy,
            models,
            blur,
            seed,
            id: RENDERER_IDS.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        })
    }

    /// The renderer of the same config with another seed: the same frames as
    /// `Renderer::new(cfg, seed)`, but only the noise is computed (the lit background, the
    /// sprites and the object models are the config's and are copied: about 1 ms instead of
    /// 20). An env reseeds its sensor on every seeded reset.
    pub fn reseeded(&self, seed: u64) -> Renderer {
        let (noise, noise_stride) = noise_tile(&self.cfg, seed);
        Renderer {
            noise,
            noise_stride,
            seed,
            id: RENDERER_IDS.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            ..self.clone()
        }
    }

    pub fn n_markers(&self) -> usize {
        self.ref_markers.len()
    }

    pub fn frame_len(&self) -> usize {
        self.cfg.image_width * self.cfg.image_height * 3
    }

    /// The sensor's configuration.
    pub fn config(&self) -> &SensorConfig {
        &self.cfg
    }

    /// Index of an object of the catalogue, by name.
    pub fn object_index(&self, name: &str) -> Result<usize, UnknownObject> {
        self.models
            .iter()
            .position(|m| m.spec.name == name)
            .ok_or_else(|| UnknownObject(name.to_string()))
    }

    pub fn model(&self, index: usize) -> &ObjectModel {
        &self.models[index]
    }

    /// The lit background without markers or noise.
    pub fn background(&self) -> &[u8] {
        &self.background
    }

    pub fn scratch(&self) -> Scratch {
        let n = self.grid.nx * self.grid.ny;
        Scratch {
            last: None,
            emit_simd: false,
            cached_output: false,
            pos: Vec::with_capacity(self.ref_markers.len()),
            placed: Vec::with_capacity(self.ref_markers.len()),
            band: Vec::with_capacity(BAND * self.cfg.image_width * 3),
            depth: vec![0.0; n],
            surf: vec![0.0; n],
            rdepth: vec![0.0; n],
            tex: vec![0.0; n],
            pad: Vec::with_capacity(self.grid.nx + 64),
            acc: Vec::with_capacity(self.grid.nx),
            tmp: vec![0.0; n],
            // Slack for the 8-lane loads of the SIMD expansion.
            delta: vec![0; n * 3 + 8],
            row_a: Vec::with_capacity(self.cfg.image_width * 3),
            row_b: Vec::with_capacity(self.cfg.image_width * 3),
            col_i: Vec::with_capacity(self.cfg.image_width),
            col_f: Vec::with_capacity(self.cfg.image_width),
            gx: Vec::with_capacity(self.grid.nx),
            gy: Vec::with_capacity(self.grid.nx),
            dc0: Vec::with_capacity(self.grid.nx),
            dc1: Vec::with_capacity(self.grid.nx),
            dc2: Vec::with_capacity(self.grid.nx),
            runs: Vec::with_capacity(self.grid.nx + 2),
            taps: Vec::with_capacity(self.blur.len()),
            texrow: TextureRow::default(),
            shear: ShearGrids::new(&self.sgrid, &self.cfg),
        }
    }

    /// The no-contact frame (markers at rest) with the noise of `frame_key`.
    pub fn reference_frame(&self, frame_key: u64, rgb: &mut [u8]) {
        self.copy_background(frame_key, rgb);
        let pos: Vec<[f64; 2]> = self
            .ref_markers_px
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64])
            .collect();
        self.draw_markers(&pos, rgb);
    }

    #[doc(hidden)]
    pub fn copy_background(&self, frame_key: u64, rgb: &mut [u8]) {
        let (oy, ox) = self.noise_offsets(frame_key);
        let rowlen = self.cfg.image_width * 3;
        for (y, dst) in rgb.chunks_exact_mut(rowlen).enumerate() {
            self.background_row(oy, ox, y, dst);
        }
    }

    /// Row and column offsets into the noise tile for a frame.
    fn noise_offsets(&self, frame_key: u64) -> (usize, usize) {
        let h = splitmix(self.seed ^ splitmix(frame_key));
        (
            (h % NOISE_ROWS as u64) as usize,
            ((h >> 32) % NOISE_SHIFT as u64) as usize * 3,
        )
    }

    /// Writes background row `y` plus its noise into `dst`.
    #[inline(always)]
    fn background_row(&self, oy: usize, ox: usize, y: usize, dst: &mut [u8]) {
        let rowlen = dst.len();
        let src = &self.background[y * rowlen..(y + 1) * rowlen];
        if self.cfg.noise_std == 0.0 {
            dst.copy_from_slice(src);
            return;
        }
        let nr = (y + oy) % NOISE_ROWS;
        let start = nr * self.noise_stride + ox;
        noisy_copy(dst, src, &self.noise[start..start + rowlen]);
    }

    #[doc(hidden)]
    #[inline(always)]
    pub fn draw_markers(&self, pos: &[[f64; 2]], rgb: &mut [u8]) {
        let mut placed = Vec::with_capacity(pos.len());
        self.place_markers(pos, &mut placed);
        self.draw_markers_rows(&placed, rgb, 0, self.cfg.image_height - 1);
    }

    /// Where each marker's sprite goes: its top-left pixel and sub-pixel phase, or nothing
    /// when the sprite misses the image (or the position is not finite).
    #[inline(always)]
    fn place_markers(&self, pos: &[[f64; 2]], out: &mut Vec<Placement>) {
        let (w, h) = (self.cfg.image_width as i64, self.cfg.image_height as i64);
        let (sw, sh) = (self.sprite_w as i64, self.sprite_h as i64);
        out.clear();
        for p in pos {
            if !(p[0].is_finite() && p[1].is_finite()) {
                continue;
            }
            let (mut bx, mut by) = (p[0].floor(), p[1].floor());
            let mut kx = ((p[0] - bx) * PHASES as f64).round() as usize;
            let mut ky = ((p[1] - by) * PHASES as f64).round() as usize;
            if kx == PHASES {
                kx = 0;
                bx += 1.0;
            }
            if ky == PHASES {
                ky = 0;
                by += 1.0;
            }
            let (x0, y0) = (bx as i64 - self.sprite_hx, by as i64 - self.sprite_hy);
            if x0 >= w || y0 >= h || x0 + sw <= 0 || y0 + sh <= 0 {
                continue;
            }
            out.push(Placement {
                x0: x0 as i32,
                y0: y0 as i32,
                phase: (ky * PHASES + kx) as u32,
            });
        }
    }

    /// Stamps the placed marker sprites, restricted to image rows `ya..=yb`, in order; `rgb`
    /// holds image rows `ya..` (the whole image when `ya` is 0).
    #[inline(always)]
    fn draw_markers_rows(&self, placed: &[Placement], rgb: &mut [u8], ya: usize, yb: usize) {
        let w = self.cfg.image_width as i64;
        let (sw, sh) = (self.sprite_w, self.sprite_h);
        let (ya, yb) = (ya as i64, yb as i64);
        #[cfg(target_arch = "x86_64")]
        let simd = std::arch::is_x86_feature_detected!("avx2");
        #[cfg(target_arch = "x86_64")]
        let sr = self.sprite_row;
        for m in placed {
            let (x0, y0) = (m.x0 as i64, m.y0 as i64);
            if y0 > yb || y0 + sh as i64 <= ya {
                continue;
            }
            let phase = m.phase as usize;
            let sprite = &self.sprite_bytes[phase * sw * sh * 3..(phase + 1) * sw * sh * 3];
            let spans = &self.sprite_spans[phase * sh..(phase + 1) * sh];
            let sx0 = (-x0).max(0) as usize;
            let sx1 = ((w - x0).min(sw as i64)) as usize;
            // Only the sprite rows inside the band.
            let sy0 = (ya - y0).max(0) as usize;
            let sy1 = ((yb - y0 + 1).min(sh as i64)) as usize;
            // A sprite wholly inside the image's columns: its rows stamped at a fixed width
            // (the padding multiplies by 1, so the bytes past the sprite stay as they are),
            // but for rows whose padded width would run past the buffer's end.
            #[allow(unused_mut)]
            let mut exact_from = sy0;
            #[cfg(target_arch = "x86_64")]
            if simd && sx0 == 0 && sx1 == sw {
                let rows = &self.sprite_rows[phase * sh * sr..(phase + 1) * sh * sr];
                while exact_from < sy1 {
                    let sy = exact_from;
                    let start = (((y0 + sy as i64 - ya) * w + x0) * 3) as usize;
                    let Some(dst) = rgb.get_mut(start..start + sr) else {
                        break;
                    };
                    if spans[sy].0 < spans[sy].1 {
                        // SAFETY: AVX2 was detected above; both slices are `sr` bytes long.
                        unsafe { stamp_row_avx2(dst, &rows[sy * sr..(sy + 1) * sr]) };
                    }
                    exact_from += 1;
                }
            }
            for sy in exact_from..sy1 {
                let (a, b) = spans[sy];
                let y = y0 + sy as i64;
                let (cs, ce) = ((a as usize).max(sx0), (b as usize).min(sx1));
                if cs >= ce {
                    continue;
                }
                let row = &sprite[(sy * sw + cs) * 3..(sy * sw + ce) * 3];
                let start = (((y - ya) * w + x0 + cs as i64) * 3) as usize;
                let dst = &mut rgb[start..start + row.len()];
                for (d, &g) in dst.iter_mut().zip(row) {
                    *d = ((*d as u16 * (g as u16 + 1)) >> 8) as u8;
                }
            }
        }
    }

    /// Renders one frame of object `object` (a catalogue index) at `pose` in the pad frame,
    /// with the gel stuck to it since `grasp`; `frame_key` picks the noise.
    ///
    /// On x86-64 CPUs with AVX2 the same code runs compiled for AVX2 (detected at run time;
    /// no FMA contraction, so the frames are bit-identical to the baseline build's).
    pub fn render_frame(
        &self,
        object: usize,
        pose: &Pose,
        grasp: &Pose,
        frame_key: u64,
        s: &mut Scratch,
        out: FrameOut<'_>,
    ) -> FrameStats {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { self.render_frame_avx2(object, pose, grasp, frame_key, s, out) };
        }
        self.render_frame_impl(object, pose, grasp, frame_key, s, out)
    }

    /// `render_frame_impl` compiled for AVX2. Safety: the CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn render_frame_avx2(
        &self,
        object: usize,
        pose: &Pose,
        grasp: &Pose,
        frame_key: u64,
        s: &mut Scratch,
        out: FrameOut<'_>,
    ) -> FrameStats {
        self.render_frame_impl(object, pose, grasp, frame_key, s, out)
    }

    #[inline(always)]
    fn render_frame_impl(
        &self,
        object: usize,
        pose: &Pose,
        grasp: &Pose,
        frame_key: u64,
        s: &mut Scratch,
        out: FrameOut<'_>,
    ) -> FrameStats {
        let cfg = &self.cfg;
        let model = &self.models[object];
        let sgrid = &self.sgrid;
        let mpp = cfg.metres_per_pixel();
        // The same object, pose and grasp as the scratch's last frame (of this renderer): the
        // geometry, shear, markers and shading change are reused; only the noise is new.
        let key = FrameKey {
            renderer: self.id,
            object,
            pose: *pose,
            grasp: *grasp,
        };
        let (hit, bbox, stats, motion) = match s.last {
            Some(l) if l.key == key => (true, l.bbox, l.stats, Motion::new(pose, grasp)),
            _ => {
                s.last = None;
                let (bbox, stats, motion) = self.frame_geometry(model, pose, grasp, s);
                s.last = Some(LastFrame { key, bbox, stats });
                (false, bbox, stats, motion)
            }
        };
        for (k, p) in s.pos.iter().enumerate() {
            out.markers[2 * k] = p[0] as f32;
            out.markers[2 * k + 1] = p[1] as f32;
        }
        // Image.
        // Background and noise, fused with the patch's shading on the rows it covers.
        // In bands of BAND rows: background and noise, fused with the patch's shading on the
        // rows it covers, then the markers' sprite rows in the band, while the band is still
        // in cache. Markers are stamped in index order within each band, so every pixel sees
        // the same sequence of operations as in one pass over the frame.
        let (oy, ox) = self.noise_offsets(frame_key);
        if !hit {
            let mut placed = std::mem::take(&mut s.placed);
            self.place_markers(&s.pos, &mut placed);
            s.placed = placed;
        }
        let grid = &self.grid;
        let region = bbox.map(|b| b.grow(self.blur.len() / 2 + 3, grid.nx, grid.ny));
        if let (Some(r), false) = (region, hit) {
            // (On a hit the scratch holds this frame's shading change already.)
            self.shading_change(model, pose, r, s);
        }
        let (rowlen, h) = (cfg.image_width * 3, cfg.image_height);
        let mut cur_j = None;
        // Each band is composed in the scratch (it stays in cache while the markers are
        // stamped), then streamed to the frame, which is usually far from any cache.
        let mut band = std::mem::take(&mut s.band);
        band.resize(BAND * rowlen, 0);
        for ya in (0..h).step_by(BAND) {
            let yb = (ya + BAND).min(h) - 1;
            let buf = &mut band[..(yb + 1 - ya) * rowlen];
            let done = region
                .and_then(|r| self.emit_patch(r, s, (oy, ox), buf, (ya, yb), &mut cur_j, ya == 0));
            for y in ya..=yb {
                if !done.is_some_and(|(y0, y1)| y >= y0 && y <= y1) {
                    let k = y - ya;
                    self.background_row(oy, ox, y, &mut buf[k * rowlen..(k + 1) * rowlen]);
                }
            }
            self.draw_markers_rows(&s.placed, buf, ya, yb);
            let dst = &mut out.rgb[ya * rowlen..(yb + 1) * rowlen];
            if s.cached_output {
                dst.copy_from_slice(buf);
            } else {
                stream_copy(dst, buf);
            }
        }
        s.band = band;
        // Ground truth fields.
        if let Some(d) = out.depth {
            d.copy_from_slice(&s.depth);
        }
        if let Some(m) = out.mask {
            for (m, &d) in m.iter_mut().zip(&s.depth) {
                *m = (d > 0.0) as u8;
            }
        }
        if let Some(sh) = out.shear {
            for j in 0..sgrid.ny {
                for i in 0..sgrid.nx {
                    let (x, y) = sgrid.cell_centre(i, j);
                    let u = if bbox.is_some() {
                        self.displacement_at(s, &motion, x, y)
                    } else {
                        [0.0; 2]
                    };
                    let k = (j * sgrid.nx + i) * 2;
                    sh[k] = (u[0] / mpp) as f32;
                    sh[k + 1] = (u[1] / mpp) as f32;
                }
            }
        }
        stats
    }

    /// Depth, patch statistics, stick/slip, shear grids and marker positions (`s.pos`) of a
    /// frame, into the scratch.
    #[inline(always)]
    fn frame_geometry(
        &self,
        model: &ObjectModel,
        pose: &Pose,
        grasp: &Pose,
        s: &mut Scratch,
    ) -> (Option<CellBox>, FrameStats, Motion) {
        let cfg = &self.cfg;
        let (grid, sgrid) = (&self.grid, &self.sgrid);
        let mpp = cfg.metres_per_pixel();
        s.depth.iter_mut().for_each(|v| *v = 0.0);
        let bbox = rasterize_depth(model, pose, grid, &mut s.depth, &mut s.surf);
        let ps = patch_stats(&s.depth, grid, bbox, cfg);
        let motion = Motion::new(pose, grasp);
        let limit_k = cfg.friction * cfg.stiffness_ratio;
        let mut stats = FrameStats {
            contact: ps.area > 0.0,
            area: ps.area,
            centroid: ps.centroid,
            max_depth: ps.max_depth,
            normal_force: ps.normal_force,
            ..Default::default()
        };
        // Stick/slip over the contact cells.
        if let Some(b) = bbox {
            // Branch-free counts (they vectorise); the same test per cell as a plain loop.
            let (mut n, mut slipping) = (0usize, 0usize);
            for j in b.j0..=b.j1 {
                let row = &s.depth[j * grid.nx + b.i0..j * grid.nx + b.i1 + 1];
                let y = grid.y0 + j as f64 * grid.cell;
                for (t, &d) in row.iter().enumerate() {
                    let d = d as f64;
                    // The cell centre (as `cell_centre`, through i32 so that it vectorises).
                    let x = grid.x0 + (b.i0 + t) as i32 as f64 * grid.cell;
                    let u = motion.at(x, y);
                    let lim = limit_k * d;
                    let inside = d > 0.0;
                    n += inside as usize;
                    slipping += (inside && u[0] * u[0] + u[1] * u[1] > lim * lim) as usize;
                }
            }
            if n > 0 {
                stats.slip_fraction = slipping as f64 / n as f64;
                stats.slip = stats.slip_fraction > cfg.slip_area_fraction;
            }
            s.shear.compute(&s.depth, grid, sgrid, b, &motion, cfg);
        } else {
            s.shear.clear();
        }
        // Markers.
        let mut pos = std::mem::take(&mut s.pos);
        pos.clear();
        for (k, p) in self.ref_markers.iter().enumerate() {
            let u = if bbox.is_some() {
                self.displacement_at(s, &motion, p[0], p[1])
            } else {
                [0.0; 2]
            };
            let px = [
                self.ref_markers_px[k][0] as f64 + u[0] / mpp,
                self.ref_markers_px[k][1] as f64 + u[1] / mpp,
            ];
            pos.push(px);
        }
        s.pos = pos;
        (bbox, stats, motion)
    }

    /// Gel displacement (m) at pad point (x, y) for the frame whose grids are in `s`.
    #[inline(always)]
    fn displacement_at(&self, s: &Scratch, motion: &Motion, x: f64, y: f64) -> [f64; 2] {
        let d = bilinear_f32(&s.depth, &self.grid, x, y);
        let base = if d > 0.0 {
            coulomb(
                motion.at(x, y),
                self.cfg.friction * self.cfg.stiffness_ratio * d,
            )
            .0
        } else {
            bilinear_vec(&s.shear.field, &self.sgrid, x, y)
        };
        let dil = bilinear_vec(&s.shear.dilation, &self.sgrid, x, y);
        [base[0] + dil[0], base[1] + dil[1]]
    }

    /// Fills `s.delta` over region `r`: texture, gel smoothing, normals, three lights.
    #[allow(clippy::needless_range_loop)] // index loops over the 3 lights x 3 channels
    #[inline(always)]
    fn shading_change(&self, model: &ObjectModel, pose: &Pose, r: CellBox, s: &mut Scratch) {
        let cfg = &self.cfg;
        let grid = &self.grid;
        let nx = grid.nx;
        let inv = pose.inverse();
        let tex_gain = cfg.texture_gain;
        let fade = 5e-5;
        // Geometric depth (smoothed below) and the texture relief inside the contact (added
        // after the smoothing: the membrane rounds off object edges, yet images fine texture).
        // Object-frame point of a surface point: m * (x, y, z) + t, affine along a row.
        let m = inv.rotation.to_rotation_matrix().into_inner();
        let tv = inv.translation.vector;
        let (cx, cz) = (m.column(0) * grid.cell, m.column(2));
        for j in r.j0..=r.j1 {
            let (x0, y) = grid.cell_centre(r.i0, j);
            let row0 = m * nalgebra::Vector3::new(x0, y, 0.0) + tv;
            let (a, b) = (j * nx + r.i0, j * nx + r.i1 + 1);
            s.rdepth[a..b].copy_from_slice(&s.depth[a..b]);
            s.tex[a..b].iter_mut().for_each(|t| *t = 0.0);
            // The texture is 0 outside the contact: only the row's span of contact cells.
            let row = &s.depth[a..b];
            let (Some(c0), Some(c1), true) = (
                row.iter().position(|&d| d > 0.0),
                row.iter().rposition(|&d| d > 0.0),
                tex_gain > 0.0,
            ) else {
                continue;
            };
            let (a, b) = (a + c0, a + c1 + 1);
            model.spec.texture_row(
                [row0.x, row0.y, row0.z],
                [cx.x, cx.y, cx.z],
                [cz.x, cz.y, cz.z],
                c0,
                &s.depth[a..b],
                &s.surf[a..b],
                tex_gain,
                fade,
                &mut s.texrow,
                &mut s.tex[a..b],
            );
        }
        let kr = self.blur.len() / 2;
        let w_reg = r.i1 + 1 - r.i0;
        // Rows: pad each row segment (edges replicated), then the taps' weighted sum.
        s.pad.clear();
        s.pad.resize(w_reg + 2 * kr, 0.0);
        s.acc.clear();
        s.acc.resize(w_reg, 0.0);
        s.taps.clear();
        s.taps.extend(0..self.blur.len());
        for j in r.j0..=r.j1 {
            let row = &s.rdepth[j * nx + r.i0..j * nx + r.i1 + 1];
            s.pad[kr..kr + w_reg].copy_from_slice(row);
            let (first, last) = (row[0], row[w_reg - 1]);
            s.pad[..kr].iter_mut().for_each(|v| *v = first);
            s.pad[kr + w_reg..].iter_mut().for_each(|v| *v = last);
            weighted_rows(
                &mut s.tmp[j * nx + r.i0..j * nx + r.i1 + 1],
                &self.blur,
                &s.pad,
                &s.taps,
            );
        }
        // Columns: for each output row, the weighted sum of the (clamped) source rows, then
        // the texture.
        for j in r.j0..=r.j1 {
            s.taps.clear();
            s.taps.extend((0..self.blur.len()).map(|t| {
                let jj = (j as i64 + t as i64 - kr as i64).clamp(r.j0 as i64, r.j1 as i64) as usize;
                jj * nx + r.i0
            }));
            weighted_rows(&mut s.acc, &self.blur, &s.tmp, &s.taps);
            let dst = &mut s.rdepth[j * nx + r.i0..j * nx + r.i1 + 1];
            for ((d, &a), &t) in dst
                .iter_mut()
                .zip(&s.acc)
                .zip(&s.tex[j * nx + r.i0..j * nx + r.i1 + 1])
            {
                *d = a + t;
            }
        }
        // Shading change of each cell (f32; reciprocals hoisted out of the loop). Per row:
        // the slopes first (one-sided at the region's border), then a branch-free cell loop.
        let inv2h = (1.0 / (2.0 * grid.cell)) as f32;
        let inv1h = (1.0 / grid.cell) as f32;
        let gain = cfg.shading_gain as f32;
        let inv_limit = (1.0 / cfg.shading_limit.max(1e-9)) as f32;
        let ld: [[f32; 3]; 3] = self.light_dirs.map(|d| d.map(|v| v as f32));
        let inv_lz: [f32; 3] = self.light_dirs.map(|d| (1.0 / d[2]) as f32);
        let rgb_l: [[f32; 3]; 3] = self.light_rgb.map(|d| d.map(|v| v as f32));
        s.gx.clear();
        s.gx.resize(w_reg, 0.0);
        s.gy.clear();
        s.gy.resize(w_reg, 0.0);
        for v in [&mut s.dc0, &mut s.dc1, &mut s.dc2] {
            v.clear();
            v.resize(w_reg, 0.0);
        }
        for j in r.j0..=r.j1 {
            // Rows above and below (one-sided at the region's border).
            let (jl, jr) = (j.max(r.j0 + 1) - 1, (j + 1).min(r.j1));
            let gyk = if jr - jl == 2 { inv2h } else { inv1h };
            let (row, up, down) = (j * nx + r.i0, jl * nx + r.i0, jr * nx + r.i0);
            let rd = &s.rdepth[row..row + w_reg];
            for ((g, &a), &b) in
                s.gy.iter_mut()
                    .zip(&s.rdepth[up..up + w_reg])
                    .zip(&s.rdepth[down..down + w_reg])
            {
                *g = (b - a) * gyk;
            }
            if w_reg >= 3 {
                for (g, w3) in s.gx[1..w_reg - 1].iter_mut().zip(rd.windows(3)) {
                    *g = (w3[2] - w3[0]) * inv2h;
                }
            }
            if w_reg >= 2 {
                s.gx[0] = (rd[1] - rd[0]) * inv1h;
                s.gx[w_reg - 1] = (rd[w_reg - 1] - rd[w_reg - 2]) * inv1h;
            } else {
                s.gx[0] = 0.0;
            }
            // Per light channel, structure of arrays, so that the cell loop vectorises.
            let (l0, l1, l2) = (
                &self.light_soa[0][row..row + w_reg],
                &self.light_soa[1][row..row + w_reg],
                &self.light_soa[2][row..row + w_reg],
            );
            for ((((gx, gy), (d0, d1)), d2), ((&i0, &i1), &i2)) in
                s.gx.iter()
                    .zip(&s.gy)
                    .zip(s.dc0.iter_mut().zip(s.dc1.iter_mut()))
                    .zip(s.dc2.iter_mut())
                    .zip(l0.iter().zip(l1).zip(l2))
            {
                let (gx, gy) = (*gx, *gy);
                let lc = [i0, i1, i2];
                let nn = 1.0 / (gx * gx + gy * gy + 1.0).sqrt();
                let mut dc = [0.0f32; 3];
                for l in 0..3 {
                    let d = &ld[l];
                    let shade = ((gx * d[0] + gy * d[1] + d[2]) * nn).max(0.0) * inv_lz[l];
                    // Soft-limited response: linear for gentle slopes, saturating at
                    // +-shading_limit of the light for steep ones (a diffuse membrane).
                    let lin = (shade - 1.0) * gain;
                    let e = lc[l] * lin / (1.0 + lin.abs() * inv_limit);
                    for c in 0..3 {
                        dc[c] += e * rgb_l[l][c];
                    }
                }
                // In 1/8 intensity levels, clamped to +-255 levels (i16 arithmetic below).
                *d0 = (dc[0] * 8.0).clamp(-2040.0, 2040.0);
                *d1 = (dc[1] * 8.0).clamp(-2040.0, 2040.0);
                *d2 = (dc[2] * 8.0).clamp(-2040.0, 2040.0);
            }
            let out = &mut s.delta[row * 3..(row + w_reg) * 3];
            levels(out, [&s.gx, &s.gy], [&s.dc0, &s.dc1, &s.dc2]);
        }
    }

    /// The pixel columns of region `r` (`px0..=px1`): each column's cell and horizontal weight,
    /// the runs of columns between the same two cells, and whether the SIMD path applies.
    #[inline(always)]
    fn emit_setup(&self, r: CellBox, s: &mut Scratch, px0: usize, px1: usize) {
        let step = self.cfg.grid_step as f64;
        let off = (step - 1.0) / 2.0;
        s.col_i.clear();
        s.col_f.clear();
        for x in px0..=px1 {
            let u = (x as f64 - off) / step;
            let i = (u.floor() as usize).min(r.i1.saturating_sub(1)).max(r.i0);
            s.col_i.push(i as u32);
            // Horizontal weight in eighths (exact for grid_step 4 and 8).
            s.col_f
                .push(((u - i as f64).clamp(0.0, 1.0) * 8.0).round() as i16);
        }
        // Runs of pixel columns between the same two cell centres: (cell, first column, count).
        s.runs.clear();
        for (t, &i) in s.col_i.iter().enumerate() {
            match s.runs.last_mut() {
                Some(run) if run.0 == i => run.2 += 1,
                _ => s.runs.push((i, t as u32, 1)),
            }
        }
        // grid_step 4: every run is the full one (4 columns, weights 1, 3, 5, 7 eighths) and
        // run q covers output values 12 q .. 12 q + 12 from cells i0 + q and i0 + q + 1.
        #[cfg(target_arch = "x86_64")]
        let all_full = s.runs.iter().enumerate().all(|(q, &(i, t0, n))| {
            n == 4
                && t0 as usize == 4 * q
                && i as usize == s.runs[0].0 as usize + q
                && s.col_f[t0 as usize..t0 as usize + 4] == FULL_RUN
        });
        #[cfg(target_arch = "x86_64")]
        let simd = all_full && std::arch::is_x86_feature_detected!("avx2");
        #[cfg(not(target_arch = "x86_64"))]
        let simd = false;
        s.emit_simd = simd;
    }

    /// Bilinear interpolation of `s.delta` to the pixels of region `r`, added to the noisy
    /// background, for the image rows `rows` (`rgb` holds exactly those); returns the rows of
    /// the region (those of them inside `rows` are written).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn emit_patch(
        &self,
        r: CellBox,
        s: &mut Scratch,
        noise: (usize, usize),
        rgb: &mut [u8],
        rows: (usize, usize),
        cur_j: &mut Option<usize>,
        setup: bool,
    ) -> Option<(usize, usize)> {
        let cfg = &self.cfg;
        let nx = self.grid.nx;
        let step = cfg.grid_step as f64;
        let off = (step - 1.0) / 2.0;
        let w = cfg.image_width;
        let py0 = (r.j0 as f64 * step + off).ceil() as usize;
        let py1 = (r.j1 as f64 * step + off).floor() as usize;
        let px0 = (r.i0 as f64 * step + off).ceil() as usize;
        let px1 = (r.i1 as f64 * step + off).floor() as usize;
        let npx = (px1 + 1 - px0) * 3;
        if setup {
            self.emit_setup(r, s, px0, px1);
        }
        #[cfg(target_arch = "x86_64")]
        let simd = s.emit_simd;
        // Horizontal interpolation of one cell row into a pixel row buffer (1/8 levels).
        let expand = |j: usize,
                      out: &mut Vec<i16>,
                      delta: &[i16],
                      runs: &[(u32, u32, u32)],
                      col_f: &[i16]| {
            // Slack for the 16-lane stores of the SIMD path.
            out.resize(npx + 16, 0);
            #[cfg(target_arch = "x86_64")]
            if simd {
                let k0 = (j * nx + runs[0].0 as usize) * 3;
                // SAFETY: AVX2 was detected (`emit_setup`); the kernel checks its bounds.
                unsafe { expand_full_runs_avx2(&delta[k0..], runs.len(), out) };
                return;
            }
            for &(i, t0, n) in runs {
                let k = (j * nx + i as usize) * 3;
                let ab: &[i16; 6] = delta[k..k + 6].try_into().unwrap();
                let (t0, t1) = (t0 as usize, (t0 + n) as usize);
                if n == 4 && col_f[t0..t1] == FULL_RUN {
                    // The common run (4 px columns, weights 1, 3, 5, 7 eighths), 12 lanes.
                    let o: &mut [i16; 12] = (&mut out[t0 * 3..t1 * 3]).try_into().unwrap();
                    for q in 0..12 {
                        let (wa, wb) = (FULL_WA[q], FULL_WB[q]);
                        o[q] = (ab[q % 3] * wa + ab[3 + q % 3] * wb + 4) >> 3;
                    }
                    continue;
                }
                for (o, &wb) in out[t0 * 3..t1 * 3].chunks_exact_mut(3).zip(&col_f[t0..t1]) {
                    let wa = 8 - wb;
                    o[0] = (ab[0] * wa + ab[3] * wb + 4) >> 3;
                    o[1] = (ab[1] * wa + ab[4] * wb + 4) >> 3;
                    o[2] = (ab[2] * wa + ab[5] * wb + 4) >> 3;
                }
            }
        };
        let (oy, ox) = noise;
        let rowlen = w * 3;
        let (c0, c1) = (px0 * 3, px0 * 3 + npx);
        for py in py0.max(rows.0)..=py1.min(rows.1) {
            let v = (py as f64 - off) / step;
            let j = (v.floor() as usize).min(r.j1.saturating_sub(1)).max(r.j0);
            // Vertical weight in eighths (exact for grid_step 4 and 8).
            let wb = ((v - j as f64).clamp(0.0, 1.0) * 8.0).round() as i16;
            let wa = 8 - wb;
            if *cur_j != Some(j) {
                if cur_j.map(|c| c + 1) == Some(j) {
                    std::mem::swap(&mut s.row_a, &mut s.row_b);
                } else {
                    expand(j, &mut s.row_a, &s.delta, &s.runs, &s.col_f);
                }
                expand(j + 1, &mut s.row_b, &s.delta, &s.runs, &s.col_f);
                *cur_j = Some(j);
            }
            // Background plus noise (saturating), then plus the blended shading change
            // (a, b in 1/8 levels, weights in 1/8: the blend is in 1/64 levels), in one pass.
            let band_row = py - rows.0;
            let dst = &mut rgb[band_row * rowlen..(band_row + 1) * rowlen];
            let src = &self.background[py * rowlen..(py + 1) * rowlen];
            let nstart = ((py + oy) % NOISE_ROWS) * self.noise_stride + ox;
            let nz = &self.noise[nstart..nstart + rowlen];
            noisy_copy(&mut dst[..c0], &src[..c0], &nz[..c0]);
            noisy_copy(&mut dst[c1..], &src[c1..], &nz[c1..]);
            let (dst, src, nz) = (&mut dst[c0..c1], &src[c0..c1], &nz[c0..c1]);
            let (ra, rb) = (&s.row_a[..npx], &s.row_b[..npx]);
            #[allow(unused_mut)]
            let mut done = 0;
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: AVX2 was detected above.
                done = unsafe { blend_row_avx2(dst, src, nz, ra, rb, wa, wb) };
            }
            for ((((d, &bg), &n), &a), &b) in dst[done..]
                .iter_mut()
                .zip(&src[done..])
                .zip(&nz[done..])
                .zip(&ra[done..])
                .zip(&rb[done..])
            {
                let base = noisy_add(bg, n) as i16;
                let t = (a * wa + b * wb + 32) >> 6;
                *d = (base + t).clamp(0, 255) as u8;
            }
        }
        Some((py0, py1))
    }

    /// Renders `poses.len()` frames (frame-major: index = f * n_pads + p) in parallel when
    /// `parallel`; frame k uses `grasps[k % n_pads]` and noise key `key_base + k`.
    #[allow(clippy::too_many_arguments)]
    pub fn render_batch(
        &self,
        object: usize,
        poses: &[Pose],
        grasps: &[Pose],
        key_base: u64,
        outs: Vec<FrameOut<'_>>,
        stats: &mut [FrameStats],
        parallel: bool,
    ) {
        let n_pads = grasps.len().max(1);
        assert_eq!(poses.len(), outs.len());
        assert_eq!(poses.len(), stats.len());
        // Pad-major order (each pad's frames in time order), so that consecutive frames of a
        // scratch are usually the same pad's and an unchanged pose reuses its geometry. The
        // order changes no pixel: a frame does not depend on what the scratch rendered before.
        let mut items: Vec<(usize, (FrameOut<'_>, &mut FrameStats))> =
            outs.into_iter().zip(stats.iter_mut()).enumerate().collect();
        items.sort_by_key(|(k, _)| (k % n_pads, k / n_pads));
        let job = |s: &mut Scratch, (k, (out, st)): (usize, (FrameOut<'_>, &mut FrameStats))| {
            *st = self.render_frame(
                object,
                &poses[k],
                &grasps[k % n_pads],
                key_base.wrapping_add(k as u64),
                s,
                out,
            );
        };
        if parallel {
            items.into_par_iter().for_each_init(|| self.scratch(), job);
        } else {
            let mut s = self.scratch();
            for item in items {
                job(&mut s, item);
            }
        }
    }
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

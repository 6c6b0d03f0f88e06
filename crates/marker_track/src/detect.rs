//! Full-frame marker detection: illumination normalisation, thresholding, connected components
//! with weighted centroids, double-dot merging, and spacing / size estimation.

use crate::config::TrackerConfig;
use crate::error::TrackError;
use crate::frame::Frame;
use crate::knn::{median, PointGrid};

/// A coarse estimate of the bright background (the gel without ink), bilinear between the
/// centres of square blocks. It absorbs coloured, uneven lighting and vignetting.
#[derive(Debug, Clone)]
pub struct Background {
    block: usize,
    nbx: usize,
    nby: usize,
    values: Vec<f32>,
    /// Per image column: the block centre at its left and the interpolation weight.
    xi: Vec<u32>,
    xg: Vec<f32>,
    /// Runs of columns with the same left block centre: (first column, end, block index).
    runs: Vec<(u32, u32, u32)>,
}

/// Runs of equal values of the (monotone) column table `xi`.
fn x_runs(xi: &[u32]) -> Vec<(u32, u32, u32)> {
    let mut runs = Vec::new();
    let mut x = 0;
    while x < xi.len() {
        let mut e = x + 1;
        while e < xi.len() && xi[e] == xi[x] {
            e += 1;
        }
        runs.push((x as u32, e as u32, xi[x]));
        x = e;
    }
    runs
}

/// 3x3 filter of an `nbx x nby` grid of block values (clipped at the edges), each
/// neighbourhood read row by row, left to right: the maximum (from 0), or with `MEAN` the mean
/// (the sum from -0 as `Iterator::sum` gives, the same as from +0 for these non-negative
/// values).
fn block_filter<const MEAN: bool>(src: &[f32], nbx: usize, nby: usize) -> Vec<f32> {
    let mut out = vec![0f32; nbx * nby];
    for by in 0..nby {
        let (y0, y1) = (by.saturating_sub(1), (by + 1).min(nby - 1) + 1);
        for bx in 0..nbx {
            let (x0, x1) = (bx.saturating_sub(1), (bx + 1).min(nbx - 1) + 1);
            let mut acc = if MEAN { -0.0f32 } else { 0.0f32 };
            for yy in y0..y1 {
                for &v in &src[yy * nbx + x0..yy * nbx + x1] {
                    if MEAN {
                        acc += v;
                    } else {
                        acc = acc.max(v);
                    }
                }
            }
            out[by * nbx + bx] = if MEAN {
                acc / ((y1 - y0) * (x1 - x0)) as f32
            } else {
                acc
            };
        }
    }
    out
}

/// `acc[x] += row[x]`, with AVX2 where the CPU has it.
fn add_row(acc: &mut [u32], row: &[u16]) {
    #[inline(always)]
    fn plain(acc: &mut [u32], row: &[u16]) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v as u32;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(acc: &mut [u32], row: &[u16]) {
            plain(acc, row)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { avx2(acc, row) };
        }
    }
    plain(acc, row)
}

/// Where `row[x] >= keep * bg[x]` (a background pixel, not ink): `sum[x] += row[x]` and
/// `count[x] += 1`, with AVX2 where the CPU has it.
fn add_kept(sum: &mut [u32], count: &mut [u32], row: &[u16], bg: &[f32], keep: f32) {
    #[inline(always)]
    fn plain(sum: &mut [u32], count: &mut [u32], row: &[u16], bg: &[f32], keep: f32) {
        for (((s, c), &v), &b) in sum.iter_mut().zip(count.iter_mut()).zip(row).zip(bg) {
            let k = (v as f32 >= keep * b) as u32;
            *s += k * v as u32;
            *c += k;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(sum: &mut [u32], count: &mut [u32], row: &[u16], bg: &[f32], keep: f32) {
            plain(sum, count, row, bg, keep)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { avx2(sum, count, row, bg, keep) };
        }
    }
    plain(sum, count, row, bg, keep)
}

fn x_table(w: usize, block: usize, nbx: usize) -> (Vec<u32>, Vec<f32>) {
    (0..w)
        .map(|x| {
            let g = ((x as f32 + 0.5) / block as f32 - 0.5).clamp(0.0, (nbx - 1) as f32);
            let i = (g as usize).min(nbx.saturating_sub(2));
            (i as u32, (g - i as f32).clamp(0.0, 1.0))
        })
        .unzip()
}

impl Background {
    /// Estimates the background of `frame`: per-block mean intensity, then a 3x3 block maximum
    /// (so that blocks covered by ink take their bright neighbours' value), then a 3x3 mean.
    pub fn estimate(frame: &Frame, block: usize) -> Background {
        Self::estimate_image(
            &intensity_image(frame),
            frame.width(),
            frame.height(),
            block,
        )
    }

    /// [`Background::estimate`] from an intensity image (see [`intensity_image`]).
    pub fn estimate_image(img: &[u16], w: usize, h: usize, block: usize) -> Background {
        let block = block.clamp(2, w.min(h));
        let nbx = w.div_ceil(block);
        let nby = h.div_ceil(block);
        let mut sums = vec![0u64; nbx * nby];
        let mut counts = vec![0u32; nbx * nby];
        // Column sums over each band of `block` rows, then block sums of the columns: the
        // same integer sums as row by row, in a loop that vectorises.
        let mut colsum = vec![0u32; w];
        for by in 0..nby {
            let (y0, y1) = (by * block, ((by + 1) * block).min(h));
            colsum.fill(0);
            for y in y0..y1 {
                add_row(&mut colsum, &img[y * w..(y + 1) * w]);
            }
            let srow = &mut sums[by * nbx..(by + 1) * nbx];
            let crow = &mut counts[by * nbx..(by + 1) * nbx];
            for (bx, chunk) in colsum.chunks(block).enumerate() {
                srow[bx] = chunk.iter().map(|&v| v as u64).sum::<u64>();
                crow[bx] = (chunk.len() * (y1 - y0)) as u32;
            }
        }
        let means: Vec<f32> = sums
            .iter()
            .zip(&counts)
            .map(|(&s, &c)| s as f32 / c.max(1) as f32)
            .collect();
        let maxed = block_filter::<false>(&means, nbx, nby);
        let values = block_filter::<true>(&maxed, nbx, nby);
        let (xi, xg) = x_table(w, block, nbx);
        Background {
            block,
            nbx,
            nby,
            values,
            runs: x_runs(&xi),
            xi,
            xg,
        }
    }

    /// Re-estimates every block as the mean of its non-ink pixels (intensity at least
    /// `1 - dark_threshold` times the current estimate). Unlike the envelope, this follows
    /// steep vignetting at the sensor's edge without bias; blocks mostly covered by ink take
    /// the mean of their neighbours.
    pub fn refine(&self, frame: &Frame, dark_threshold: f32) -> Background {
        let (w, h) = (frame.width(), frame.height());
        let (nbx, nby, block) = (self.nbx, self.nby, self.block);
        let mut sums = vec![0f64; nbx * nby];
        let mut counts = vec![0u32; nbx * nby];
        let mut totals = vec![0u32; nbx * nby];
        let mut row = vec![0u16; w];
        let mut bgrow = vec![0f32; w];
        let keep = 1.0 - dark_threshold;
        // Per band of `block` rows, the kept pixels' column sums and counts, then per block:
        // the same integer sums as pixel by pixel (exact in f64), in a loop that vectorises.
        let (mut colsum, mut colcnt) = (vec![0u32; w], vec![0u32; w]);
        for by in 0..nby {
            let (y0, y1) = (by * block, ((by + 1) * block).min(h));
            colsum.fill(0);
            colcnt.fill(0);
            for y in y0..y1 {
                frame.intensity_row(y, &mut row);
                self.row(y, &mut bgrow);
                add_kept(&mut colsum, &mut colcnt, &row, &bgrow, keep);
            }
            let k0 = by * nbx;
            for (bx, (cs, cc)) in colsum.chunks(block).zip(colcnt.chunks(block)).enumerate() {
                sums[k0 + bx] = cs.iter().map(|&v| v as u64).sum::<u64>() as f64;
                counts[k0 + bx] = cc.iter().sum();
                totals[k0 + bx] = (cs.len() * (y1 - y0)) as u32;
            }
        }
        let mut values: Vec<Option<f32>> = (0..nbx * nby)
            .map(|k| {
                (counts[k] * 4 >= totals[k] && counts[k] > 0)
                    .then(|| (sums[k] / counts[k] as f64) as f32)
            })
            .collect();
        // Fill blocks without enough background from their neighbours, ring by ring.
        for _ in 0..nbx.max(nby) {
            if values.iter().all(|v| v.is_some()) {
                break;
            }
            let snapshot = values.clone();
            for by in 0..nby {
                for bx in 0..nbx {
                    if snapshot[by * nbx + bx].is_some() {
                        continue;
                    }
                    let (mut s, mut n) = (0f32, 0);
                    for yy in by.saturating_sub(1)..=(by + 1).min(nby - 1) {
                        for xx in bx.saturating_sub(1)..=(bx + 1).min(nbx - 1) {
                            if let Some(v) = snapshot[yy * nbx + xx] {
                                s += v;
                                n += 1;
                            }
                        }
                    }
                    if n > 0 {
                        values[by * nbx + bx] = Some(s / n as f32);
                    }
                }
            }
        }
        let values = values
            .iter()
            .zip(&self.values)
            .map(|(v, &e)| v.unwrap_or(e))
            .collect();
        Background {
            block,
            nbx,
            nby,
            values,
            xi: self.xi.clone(),
            xg: self.xg.clone(),
            runs: self.runs.clone(),
        }
    }

    /// Gradient (d/dx, d/dy) of the background at a pixel, by central differences over `r` px.
    pub fn gradient(&self, x: f32, y: f32, r: f32) -> [f32; 2] {
        [
            (self.at(x + r, y) - self.at(x - r, y)) / (2.0 * r),
            (self.at(x, y + r) - self.at(x, y - r)) / (2.0 * r),
        ]
    }

    /// Background intensity (0..=765 scale) at a pixel position.
    #[inline]
    pub fn at(&self, x: f32, y: f32) -> f32 {
        let (gx, i0, i1) = self.axis(x, self.nbx);
        let (gy, j0, j1) = self.axis(y, self.nby);
        let v = |i: usize, j: usize| self.values[j * self.nbx + i];
        let top = v(i0, j0) * (1.0 - gx) + v(i1, j0) * gx;
        let bot = v(i0, j1) * (1.0 - gx) + v(i1, j1) * gx;
        top * (1.0 - gy) + bot * gy
    }

    #[inline]
    fn axis(&self, x: f32, n: usize) -> (f32, usize, usize) {
        let g = ((x + 0.5) / self.block as f32 - 0.5).clamp(0.0, (n - 1) as f32);
        let i0 = g.floor() as usize;
        let i1 = (i0 + 1).min(n - 1);
        (g - i0 as f32, i0, i1)
    }

    /// The block values of row `y`, interpolated between block rows, into `coarse` (one
    /// value per block column and a copy of the last).
    #[inline(always)]
    fn coarse_row(&self, y: usize, coarse: &mut Vec<f32>) {
        let (gy, j0, j1) = self.axis(y as f32, self.nby);
        let n = self.nbx;
        let r0 = &self.values[j0 * n..(j0 + 1) * n];
        let r1 = &self.values[j1 * n..(j1 + 1) * n];
        coarse.clear();
        coarse.extend(r0.iter().zip(r1).map(|(a, b)| a * (1.0 - gy) + b * gy));
        coarse.push(coarse[n - 1]);
    }

    /// Writes the background of row `y` into `out` (length = frame width).
    fn row(&self, y: usize, out: &mut [f32]) {
        let mut coarse = Vec::with_capacity(self.nbx + 1);
        self.coarse_row(y, &mut coarse);
        // Columns come in runs with the same left block centre (the table is monotone): one
        // pair of coarse values per run, then a lerp that vectorises.
        let w = out.len().min(self.xi.len());
        for &(x, e, i) in &self.runs {
            let (x, e) = (x as usize, (e as usize).min(w));
            if x >= e {
                break;
            }
            let a = coarse[i as usize];
            let b = coarse[i as usize + 1];
            for (o, &g) in out[x..e].iter_mut().zip(&self.xg[x..e]) {
                *o = a + (b - a) * g;
            }
        }
    }

    /// The ink threshold of row `y`, `(keep * background + 0.5) as u16` per column, into
    /// `thr` (length = frame width): [`Background::row`] and the scaling in one pass.
    #[inline(always)]
    fn threshold_row(&self, y: usize, keep: f32, coarse: &mut Vec<f32>, thr: &mut [u16]) {
        self.coarse_row(y, coarse);
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                unsafe { self.threshold_row_avx2(keep, coarse, thr) };
                return;
            }
        }
        self.threshold_row_plain(keep, coarse, thr)
    }

    /// [`Background::threshold_row`] after `coarse_row`, run by run.
    #[inline(always)]
    fn threshold_row_plain(&self, keep: f32, coarse: &[f32], thr: &mut [u16]) {
        let w = thr.len().min(self.xi.len());
        for &(x, e, i) in &self.runs {
            let (x, e) = (x as usize, (e as usize).min(w));
            if x >= e {
                break;
            }
            let a = coarse[i as usize];
            let b = coarse[i as usize + 1];
            for (t, &g) in thr[x..e].iter_mut().zip(&self.xg[x..e]) {
                *t = (keep * (a + (b - a) * g) + 0.5) as u16;
            }
        }
    }

    /// [`Background::threshold_row_plain`] 8 columns at a time with AVX2, bit for bit: the
    /// block values gathered per column, the same multiplies and adds (no fused ones), and
    /// the saturating conversion as a clamp to [0, 65535] (NaN to 0) before truncation.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn threshold_row_avx2(&self, keep: f32, coarse: &[f32], thr: &mut [u16]) {
        use std::arch::x86_64::*;
        let w = thr.len().min(self.xi.len()).min(self.xg.len());
        // Every gathered index is at most nbx - 1 < coarse.len().
        debug_assert!(self.xi.iter().all(|&i| (i as usize) + 1 < coarse.len()));
        let kv = _mm256_set1_ps(keep);
        let half = _mm256_set1_ps(0.5);
        let zero = _mm256_setzero_ps();
        let top = _mm256_set1_ps(65535.0);
        let one = _mm256_set1_epi32(1);
        let mut x = 0;
        while x + 8 <= w {
            // SAFETY: x + 8 <= w bounds the loads and the store; indices lie in `coarse`.
            let iv = _mm256_loadu_si256(self.xi.as_ptr().add(x) as *const __m256i);
            let a = _mm256_i32gather_ps::<4>(coarse.as_ptr(), iv);
            let b = _mm256_i32gather_ps::<4>(coarse.as_ptr(), _mm256_add_epi32(iv, one));
            let g = _mm256_loadu_ps(self.xg.as_ptr().add(x));
            let bg = _mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(b, a), g));
            let v = _mm256_add_ps(_mm256_mul_ps(kv, bg), half);
            // max(v, 0) is 0 for NaN (the second operand), as `as u16` gives.
            let v = _mm256_min_ps(_mm256_max_ps(v, zero), top);
            let i = _mm256_cvttps_epi32(v);
            let p = _mm256_permute4x64_epi64(_mm256_packus_epi32(i, i), 0b00_00_10_00);
            _mm_storeu_si128(
                thr.as_mut_ptr().add(x) as *mut __m128i,
                _mm256_castsi256_si128(p),
            );
            x += 8;
        }
        for ((t, &i), &g) in thr[x..w].iter_mut().zip(&self.xi[x..w]).zip(&self.xg[x..w]) {
            let (a, b) = (coarse[i as usize], coarse[i as usize + 1]);
            *t = (keep * (a + (b - a) * g) + 0.5) as u16;
        }
    }
}

/// One detected marker (or one dot before merging).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Dark-weighted centroid, pixels (x = column, y = row).
    pub x: f32,
    pub y: f32,
    /// Sum of darkness weights (threshold minus intensity) over its pixels.
    pub mass: f32,
    /// Pixels above the darkness threshold.
    pub area: u32,
    /// Inclusive bounding box of its pixels.
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    /// Whether it touches the image border (its centroid is then biased).
    pub border: bool,
    /// Number of dots merged into it (1 or 2).
    pub dots: u8,
}

/// The result of detecting markers in one frame.
#[derive(Debug, Clone)]
pub struct Detection {
    /// Markers, double dots merged.
    pub markers: Vec<Blob>,
    /// Lattice spacing in pixels (median nearest-neighbour distance), or the configured one.
    pub spacing: f32,
    /// Median half extent (x, y) of a marker in pixels, or the configured one.
    pub half_size: (f32, f32),
    /// Number of dot pairs merged into one marker.
    pub merged_pairs: usize,
    /// The background estimate used.
    pub background: Background,
}

#[derive(Clone, Copy)]
struct Run {
    x0: u32,
    x1: u32,
    y: u32,
    m: f64,
    sx: f64,
    sy: f64,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[parent[i as usize] as usize];
        parent[i as usize] = p;
        i = p;
    }
    i
}

/// Background block side for a frame: the configured one or `max(4, min(W, H) / 60)`.
pub fn block_size(cfg: &TrackerConfig, w: usize, h: usize) -> usize {
    if cfg.background_block > 0 {
        cfg.background_block
    } else {
        (w.min(h) / 60).max(4)
    }
}

/// Dark connected components of a frame, before double-dot merging.
pub fn components(frame: &Frame, bg: &Background, dark_threshold: f32) -> Vec<Blob> {
    let img = intensity_image(frame);
    components_image(&img, frame.width(), frame.height(), bg, dark_threshold)
}

/// Intensity (0..=765: r + g + b, or 3 x gray) of every pixel, row-major.
pub fn intensity_image(frame: &Frame) -> Vec<u16> {
    let (w, h) = (frame.width(), frame.height());
    let mut img = vec![0u16; w * h];
    for (y, row) in img.chunks_exact_mut(w).enumerate() {
        frame.intensity_row(y, row);
    }
    img
}

/// [`components`] of an intensity image.
pub fn components_image(
    img: &[u16],
    w: usize,
    h: usize,
    bg: &Background,
    dark_threshold: f32,
) -> Vec<Blob> {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(
            img: &[u16],
            w: usize,
            h: usize,
            bg: &Background,
            dark_threshold: f32,
        ) -> Vec<Blob> {
            components_generic(img, w, h, bg, dark_threshold)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { avx2(img, w, h, bg, dark_threshold) };
        }
    }
    components_generic(img, w, h, bg, dark_threshold)
}

/// [`components_image`], inlined into its AVX2 and portable callers (the same operations,
/// so the same results).
#[inline(always)]
fn components_generic(
    img: &[u16],
    w: usize,
    h: usize,
    bg: &Background,
    dark_threshold: f32,
) -> Vec<Blob> {
    let mut coarse = Vec::with_capacity(bg.nbx + 1);
    let mut thr = vec![0u16; w];
    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let mut prev = 0..0usize;
    let keep = 1.0 - dark_threshold;
    for y in 0..h {
        let inten = &img[y * w..(y + 1) * w];
        bg.threshold_row(y, keep, &mut coarse, &mut thr);
        let start = runs.len();
        let mut x = 0;
        while x < w {
            // Most pixels are background: skip 16 at a time where none is dark.
            if x + 16 <= w
                && inten[x..x + 16]
                    .iter()
                    .zip(&thr[x..x + 16])
                    .fold(true, |a, (&i, &t)| a & (i >= t))
            {
                x += 16;
                continue;
            }
            if inten[x] < thr[x] {
                let x0 = x;
                let (mut m, mut sx) = (0u64, 0u64);
                while x < w && inten[x] < thr[x] {
                    let wgt = (thr[x] - inten[x]) as u64;
                    m += wgt;
                    sx += wgt * x as u64;
                    x += 1;
                }
                runs.push(Run {
                    x0: x0 as u32,
                    x1: (x - 1) as u32,
                    y: y as u32,
                    m: m as f64,
                    sx: sx as f64,
                    sy: (m * y as u64) as f64,
                });
                parent.push((runs.len() - 1) as u32);
            } else {
                x += 1;
            }
        }
        // 8-connected union with the previous row's runs (both lists sorted by x).
        let cur = start..runs.len();
        let mut j = prev.start;
        for i in cur.clone() {
            let (a0, a1) = (runs[i].x0, runs[i].x1);
            while j < prev.end && runs[j].x1 + 1 < a0 {
                j += 1;
            }
            let mut k = j;
            while k < prev.end && runs[k].x0 <= a1 + 1 {
                let ra = find(&mut parent, i as u32);
                let rb = find(&mut parent, k as u32);
                if ra != rb {
                    let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                    parent[hi as usize] = lo;
                }
                k += 1;
            }
        }
        prev = cur;
    }
    // Accumulate runs into their roots.
    let mut index = vec![u32::MAX; runs.len()];
    let mut blobs: Vec<Blob> = Vec::new();
    let mut acc: Vec<(f64, f64, f64)> = Vec::new();
    for (i, &run) in runs.iter().enumerate() {
        let r = find(&mut parent, i as u32) as usize;
        if index[r] == u32::MAX {
            index[r] = blobs.len() as u32;
            blobs.push(Blob {
                x: 0.0,
                y: 0.0,
                mass: 0.0,
                area: 0,
                x0: u32::MAX,
                y0: u32::MAX,
                x1: 0,
                y1: 0,
                border: false,
                dots: 1,
            });
            acc.push((0.0, 0.0, 0.0));
        }
        let b = index[r] as usize;
        acc[b].0 += run.m;
        acc[b].1 += run.sx;
        acc[b].2 += run.sy;
        let blob = &mut blobs[b];
        blob.area += run.x1 - run.x0 + 1;
        blob.x0 = blob.x0.min(run.x0);
        blob.x1 = blob.x1.max(run.x1);
        blob.y0 = blob.y0.min(run.y);
        blob.y1 = blob.y1.max(run.y);
    }
    for (blob, (m, sx, sy)) in blobs.iter_mut().zip(acc) {
        let m = m.max(1e-9);
        blob.mass = m as f32;
        blob.x = (sx / m) as f32;
        blob.y = (sy / m) as f32;
        blob.border =
            blob.x0 == 0 || blob.y0 == 0 || blob.x1 as usize == w - 1 || blob.y1 as usize == h - 1;
    }
    blobs
}

/// Merges mutual-nearest pairs of dots much closer than the lattice spacing and of similar size
/// (GelSlim 3.0 prints each marker as two dots). Returns the markers and the merged pair count.
pub fn merge_double_dots(blobs: &[Blob], w: usize, h: usize) -> (Vec<Blob>, usize) {
    if blobs.len() < 3 {
        return (blobs.to_vec(), 0);
    }
    let pts: Vec<[f32; 2]> = blobs.iter().map(|b| [b.x, b.y]).collect();
    let cell = ((w * h) as f32 / pts.len() as f32).sqrt().max(1.0);
    let grid = PointGrid::new(&pts, cell);
    let nn: Vec<Vec<(usize, f32)>> = (0..pts.len())
        .map(|i| grid.k_nearest(pts[i], 2, Some(i)))
        .collect();
    // Lattice spacing seen by a dot: the distance to its nearest dot other than its partner.
    let mut second: Vec<f32> = nn.iter().filter(|v| v.len() == 2).map(|v| v[1].1).collect();
    let lattice = median(&mut second);
    let mut used = vec![false; blobs.len()];
    let mut out = Vec::with_capacity(blobs.len());
    let mut pairs = 0;
    for i in 0..blobs.len() {
        if used[i] {
            continue;
        }
        let mut merged = false;
        if let Some(&(j, d)) = nn[i].first() {
            let mutual = nn[j].first().map(|x| x.0) == Some(i);
            let (ai, aj) = (blobs[i].area as f32, blobs[j].area as f32);
            if mutual && !used[j] && d < 0.45 * lattice && ai.max(aj) <= 3.0 * ai.min(aj) {
                let (a, b) = (blobs[i], blobs[j]);
                let m = a.mass + b.mass;
                out.push(Blob {
                    x: (a.x * a.mass + b.x * b.mass) / m,
                    y: (a.y * a.mass + b.y * b.mass) / m,
                    mass: m,
                    area: a.area + b.area,
                    x0: a.x0.min(b.x0),
                    y0: a.y0.min(b.y0),
                    x1: a.x1.max(b.x1),
                    y1: a.y1.max(b.y1),
                    border: a.border || b.border,
                    dots: 2,
                });
                used[i] = true;
                used[j] = true;
                pairs += 1;
                merged = true;
            }
        }
        if !merged {
            used[i] = true;
            out.push(blobs[i]);
        }
    }
    (out, pairs)
}

/// Detects the markers of one frame.
pub fn detect(frame: &Frame, cfg: &TrackerConfig) -> Result<Detection, TrackError> {
    cfg.validate()?;
    let (w, h) = (frame.width(), frame.height());
    let img = intensity_image(frame);
    let background = Background::estimate_image(&img, w, h, block_size(cfg, w, h));
    let mut blobs = components_image(&img, w, h, &background, cfg.dark_threshold);
    blobs.retain(|b| b.area as usize >= cfg.min_area);
    // Very large dark regions (shadows, the sensor's edge) are not markers.
    let mut areas: Vec<f32> = blobs.iter().map(|b| b.area as f32).collect();
    let med_area = median(&mut areas);
    blobs.retain(|b| (b.area as f32) <= 12.0 * med_area.max(1.0));
    let (mut markers, merged_pairs) = if cfg.double_dots == Some(false) {
        (blobs, 0)
    } else {
        merge_double_dots(&blobs, w, h)
    };
    // Drop leftovers much smaller than a typical marker (noise, half a pair at the border).
    let mut areas: Vec<f32> = markers.iter().map(|b| b.area as f32).collect();
    let med_area = median(&mut areas);
    markers.retain(|b| (b.area as f32) >= 0.2 * med_area);
    let spacing = match cfg.spacing {
        Some(s) => s,
        None => estimate_spacing(&markers, w, h),
    };
    let half_size = match cfg.marker_half_size {
        Some(hs) => hs,
        None => {
            let inner: Vec<&Blob> = markers.iter().filter(|b| !b.border).collect();
            let mut hx: Vec<f32> = inner
                .iter()
                .map(|b| 0.5 * (b.x1 - b.x0 + 1) as f32)
                .collect();
            let mut hy: Vec<f32> = inner
                .iter()
                .map(|b| 0.5 * (b.y1 - b.y0 + 1) as f32)
                .collect();
            (median(&mut hx).max(0.5), median(&mut hy).max(0.5))
        }
    };
    Ok(Detection {
        markers,
        spacing,
        half_size,
        merged_pairs,
        background,
    })
}

/// Median nearest-neighbour distance of the markers; 0 when there are fewer than two.
pub fn estimate_spacing(markers: &[Blob], w: usize, h: usize) -> f32 {
    if markers.len() < 2 {
        return 0.0;
    }
    let pts: Vec<[f32; 2]> = markers.iter().map(|b| [b.x, b.y]).collect();
    let cell = ((w * h) as f32 / pts.len() as f32).sqrt().max(1.0);
    let grid = PointGrid::new(&pts, cell);
    let mut d: Vec<f32> = (0..pts.len())
        .filter_map(|i| grid.k_nearest(pts[i], 1, Some(i)).first().map(|x| x.1))
        .collect();
    median(&mut d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noise(n: usize, seed: u64) -> Vec<u8> {
        let mut rng = crate::synth::Rng::new(seed);
        (0..n).map(|_| (rng.next_u64() >> 56) as u8).collect()
    }

    /// [`Background::refine`] by the definition, pixel by pixel (the loop it replaced).
    fn refine_by_pixel(bg: &Background, frame: &Frame, dark_threshold: f32) -> Vec<f32> {
        let (w, h) = (frame.width(), frame.height());
        let (nbx, nby, block) = (bg.nbx, bg.nby, bg.block);
        let (mut sums, mut counts, mut totals) = (
            vec![0f64; nbx * nby],
            vec![0u32; nbx * nby],
            vec![0u32; nbx * nby],
        );
        let (mut row, mut bgrow) = (vec![0u16; w], vec![0f32; w]);
        let keep = 1.0 - dark_threshold;
        for y in 0..h {
            frame.intensity_row(y, &mut row);
            bg.row(y, &mut bgrow);
            for x in 0..w {
                let k = (y / block) * nbx + x / block;
                totals[k] += 1;
                if row[x] as f32 >= keep * bgrow[x] {
                    sums[k] += row[x] as f64;
                    counts[k] += 1;
                }
            }
        }
        (0..nbx * nby)
            .map(|k| {
                if counts[k] * 4 >= totals[k] && counts[k] > 0 {
                    (sums[k] / counts[k] as f64) as f32
                } else {
                    f32::NAN // filled from the neighbours: compared where defined
                }
            })
            .collect()
    }

    /// The banded, vectorised refine gives the block means of the pixel-by-pixel definition
    /// (to rounding), on noise (many ink blocks) and on a synthetic marker frame, partial blocks too.
    #[test]
    fn refine_matches_pixel_by_pixel() {
        let synth = crate::synth::SynthConfig::default();
        let marker = synth.frame(&synth.lattice());
        let mut cases: Vec<(Vec<u8>, usize, usize)> = vec![(marker, synth.width, synth.height)];
        for (w, h) in [(640usize, 480usize), (97, 61), (33, 20)] {
            cases.push((noise(w * h * 3, (w + 3 * h) as u64), w, h));
        }
        for (data, w, h) in cases {
            let f = Frame::new(&data, w, h, 3).unwrap();
            for block in [4usize, 7, 8] {
                let bg = Background::estimate(&f, block);
                for thr in [0.1f32, 0.25, 0.5] {
                    let want = refine_by_pixel(&bg, &f, thr);
                    let got = bg.refine(&f, thr);
                    let mut defined = 0;
                    for (k, &v) in want.iter().enumerate() {
                        if !v.is_nan() {
                            // Two implementations (per block vs per pixel) of a mean of at most
                            // block^2 intensities <= 255: |error| <= block^2 eps32 * 255.
                            let tol = (block * block) as f32 * f32::EPSILON * 255.0;
                            assert!(
                                (v - got.values[k]).abs() <= tol,
                                "{w}x{h} block {block} k {k}: {v} vs {}",
                                got.values[k]
                            );
                            defined += 1;
                        }
                    }
                    assert!(defined > 0);
                }
            }
        }
    }

    /// The column-sum background equals block means computed pixel by pixel, and the
    /// vectorised threshold row equals the run-by-run one, for sizes with partial blocks.
    #[test]
    fn background_fast_paths_match_plain_ones() {
        for (w, h, block) in [
            (640usize, 480usize, 8usize),
            (97, 61, 7),
            (16, 16, 4),
            (33, 20, 5),
        ] {
            let data = noise(w * h * 3, (w * h) as u64);
            let f = Frame::new(&data, w, h, 3).unwrap();
            let img = intensity_image(&f);
            let bg = Background::estimate_image(&img, w, h, block);
            // Block means by hand, then the same 3x3 max and mean filters.
            let (nbx, nby) = (w.div_ceil(block), h.div_ceil(block));
            let mut means = vec![0f32; nbx * nby];
            for by in 0..nby {
                for bx in 0..nbx {
                    let (mut s, mut c) = (0u64, 0u32);
                    for y in by * block..((by + 1) * block).min(h) {
                        for x in bx * block..((bx + 1) * block).min(w) {
                            s += img[y * w + x] as u64;
                            c += 1;
                        }
                    }
                    means[by * nbx + bx] = s as f32 / c as f32;
                }
            }
            let filt = |src: &[f32], op: fn(&[f32]) -> f32| -> Vec<f32> {
                let mut out = vec![0f32; nbx * nby];
                for by in 0..nby {
                    for bx in 0..nbx {
                        let mut nb = Vec::new();
                        for yy in by.saturating_sub(1)..=(by + 1).min(nby - 1) {
                            for xx in bx.saturating_sub(1)..=(bx + 1).min(nbx - 1) {
                                nb.push(src[yy * nbx + xx]);
                            }
                        }
                        out[by * nbx + bx] = op(&nb);
                    }
                }
                out
            };
            let maxed = filt(&means, |v| v.iter().cloned().fold(0.0, f32::max));
            let values = filt(&maxed, |v| v.iter().sum::<f32>() / v.len() as f32);
            // The fast path against the filters by hand: block means, then a mean of at most 9
            // of them (<= 255), so |error| <= (9 + 2) eps32 * 255.
            let tol = 11.0 * f32::EPSILON * 255.0;
            for (k, (a, b)) in bg.values.iter().zip(&values).enumerate() {
                assert!(
                    (a - b).abs() <= tol,
                    "{w}x{h} block {block} cell {k}: {a} vs {b}"
                );
            }
            assert_eq!(bg.values.len(), values.len());
            let mut coarse = Vec::new();
            let mut fast = vec![0u16; w];
            let mut plain = vec![0u16; w];
            let mut row = vec![0f32; w];
            for y in 0..h {
                bg.threshold_row(y, 0.82, &mut coarse, &mut fast);
                bg.threshold_row_plain(0.82, &coarse, &mut plain);
                assert_eq!(fast, plain, "{w}x{h} row {y}");
                bg.row(y, &mut row);
                let from_row: Vec<u16> = row.iter().map(|b| (0.82 * b + 0.5) as u16).collect();
                assert_eq!(fast, from_row, "{w}x{h} row {y}");
            }
        }
    }
}

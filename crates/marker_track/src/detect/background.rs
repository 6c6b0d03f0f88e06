//! The background estimate of a frame: a coarse upper envelope of the gel's brightness, then
//! refined on the non-ink pixels, and the per-row ink thresholds derived from it.

use crate::frame::Frame;

use super::blobs::intensity_image;

/// A coarse estimate of the bright background (the gel without ink), bilinear between the
/// centres of square blocks. It absorbs coloured, uneven lighting and vignetting.
#[derive(Debug, Clone)]
pub struct Background {
    block: usize,
    pub(super) nbx: usize,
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
    pub(super) fn threshold_row(
        &self,
        y: usize,
        keep: f32,
        coarse: &mut Vec<f32>,
        thr: &mut [u16],
    ) {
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

#[cfg(test)]
#[path = "background_tests.rs"]
mod tests;

//! Dark connected components of a frame (one per dot): a run-length scan against the
//! background's ink threshold, 8-connected union of the runs, intensity-weighted centroids.

use super::background::Background;
use super::Blob;
use crate::frame::Frame;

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

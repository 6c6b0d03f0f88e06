//! Tests of the background estimate: the fast (banded, vectorised) paths against the
//! definitions computed pixel by pixel.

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

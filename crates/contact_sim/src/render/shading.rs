//! The shading change of the contact patch (texture, gel smoothing, normals, three lights) on
//! the shading grid, and its bilinear interpolation to the pixels, fused with the noisy
//! background.

#[cfg(target_arch = "x86_64")]
use super::kernels::{blend_row_avx2, expand_full_runs_avx2};
use super::kernels::{levels, noisy_add, noisy_copy, FULL_RUN, FULL_WA, FULL_WB};
use super::noise::NOISE_ROWS;
use super::{Renderer, Scratch};
use crate::geometry::{CellBox, ObjectModel, Pose};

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
    /// Fills `s.delta` over region `r`: texture, gel smoothing, normals, three lights.
    #[allow(clippy::needless_range_loop)] // index loops over the 3 lights x 3 channels
    #[inline(always)]
    pub(super) fn shading_change(
        &self,
        model: &ObjectModel,
        pose: &Pose,
        r: CellBox,
        s: &mut Scratch,
    ) {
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
    pub(super) fn emit_patch(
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
}

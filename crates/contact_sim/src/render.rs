//! GelSlim 3.0-style RGB rendering with ground truth.
//!
//! Precomputed once per sensor config: the lit, vignetted background (three coloured lights
//! from different sides plus ambient), each light's intensity at the shading-grid cells, a
//! noise tile, and anti-aliased marker sprites at 16 x 16 sub-pixel phases.
//! Per frame: copy the background with noise from the tile at a seeded offset, re-shade only
//! the contact patch's bounding box (normals of the indentation plus the object's texture on
//! the coarse grid, bilinearly interpolated to pixels), then stamp each marker sprite at its
//! displaced position. Cost: one pass over the image plus work proportional to the patch.

use rayon::prelude::*;

use crate::config::{ConfigError, MarkerStyle, SensorConfig};
use crate::geometry::{patch_stats, rasterize_depth, CellBox, ObjectModel, PadGrid, Pose};
use crate::objects::{catalogue, UnknownObject};
use crate::shear::{bilinear_f32, bilinear_vec, coulomb, Motion, ShearGrids};

const PHASES: usize = 16;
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

/// Reusable per-thread buffers.
pub struct Scratch {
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
    shear: ShearGrids,
}

/// The renderer of one sensor configuration.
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
    /// Noise tile split into its positive and negative parts (saturating u8 arithmetic).
    noise_pos: Vec<u8>,
    noise_neg: Vec<u8>,
    noise_stride: usize,
    /// Marker sprites: per image byte, the factor (g + 1) / 256; per sprite row, the span of
    /// columns the marker touches.
    sprite_bytes: Vec<u8>,
    sprite_spans: Vec<(u16, u16)>,
    sprite_w: usize,
    sprite_h: usize,
    sprite_hx: i64,
    sprite_hy: i64,
    models: Vec<ObjectModel>,
    /// Normalised Gaussian taps of the gel smoothing (shading grid cells).
    blur: Vec<f32>,
    seed: u64,
}

#[inline]
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `dst = src + pos - neg`, saturating (u8): the background plus its noise.
#[inline(always)]
fn noisy_copy(dst: &mut [u8], src: &[u8], pos: &[u8], neg: &[u8]) {
    for (((d, &s), &p), &n) in dst.iter_mut().zip(src).zip(pos).zip(neg) {
        *d = s.saturating_add(p).saturating_sub(n);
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
        // Noise tile: NOISE_ROWS rows, each a full image row plus NOISE_SHIFT pixels of slack.
        let noise_stride = (w + NOISE_SHIFT) * 3;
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
            noise_pos: noise.iter().map(|&v| v.max(0) as u8).collect(),
            noise_neg: noise.iter().map(|&v| (-(v.min(0) as i16)) as u8).collect(),
            noise_stride,
            sprite_bytes,
            sprite_spans,
            sprite_w,
            sprite_h,
            sprite_hx,
            sprite_hy,
            models,
            blur,
            seed,
        })
    }

    pub fn n_markers(&self) -> usize {
        self.ref_markers.len()
    }

    pub fn frame_len(&self) -> usize {
        self.cfg.image_width * self.cfg.image_height * 3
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
            depth: vec![0.0; n],
            surf: vec![0.0; n],
            rdepth: vec![0.0; n],
            tex: vec![0.0; n],
            pad: Vec::with_capacity(self.grid.nx + 64),
            acc: Vec::with_capacity(self.grid.nx),
            tmp: vec![0.0; n],
            delta: vec![0; n * 3],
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
        let pos = &self.noise_pos[start..start + rowlen];
        let neg = &self.noise_neg[start..start + rowlen];
        noisy_copy(dst, src, pos, neg);
    }

    #[doc(hidden)]
    #[inline(always)]
    pub fn draw_markers(&self, pos: &[[f64; 2]], rgb: &mut [u8]) {
        let (w, h) = (self.cfg.image_width as i64, self.cfg.image_height as i64);
        let (sw, sh) = (self.sprite_w, self.sprite_h);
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
            if x0 >= w || y0 >= h || x0 + sw as i64 <= 0 || y0 + sh as i64 <= 0 {
                continue;
            }
            let phase = ky * PHASES + kx;
            let sprite = &self.sprite_bytes[phase * sw * sh * 3..(phase + 1) * sw * sh * 3];
            let spans = &self.sprite_spans[phase * sh..(phase + 1) * sh];
            let sx0 = (-x0).max(0) as usize;
            let sx1 = ((w - x0).min(sw as i64)) as usize;
            for (sy, &(a, b)) in spans.iter().enumerate() {
                let y = y0 + sy as i64;
                let (cs, ce) = ((a as usize).max(sx0), (b as usize).min(sx1));
                if y < 0 || y >= h || cs >= ce {
                    continue;
                }
                let row = &sprite[(sy * sw + cs) * 3..(sy * sw + ce) * 3];
                let start = ((y * w + x0 + cs as i64) * 3) as usize;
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
            let (mut n, mut slipping) = (0usize, 0usize);
            for j in b.j0..=b.j1 {
                for i in b.i0..=b.i1 {
                    let d = s.depth[j * grid.nx + i] as f64;
                    if d > 0.0 {
                        n += 1;
                        let (x, y) = grid.cell_centre(i, j);
                        let u = motion.at(x, y);
                        if u[0] * u[0] + u[1] * u[1] > (limit_k * d).powi(2) {
                            slipping += 1;
                        }
                    }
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
        let mut pos = Vec::with_capacity(self.ref_markers.len());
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
            out.markers[2 * k] = px[0] as f32;
            out.markers[2 * k + 1] = px[1] as f32;
            pos.push(px);
        }
        // Image.
        // Background and noise, fused with the patch's shading on the rows it covers.
        let (oy, ox) = self.noise_offsets(frame_key);
        let done = match bbox {
            Some(b) => self.shade_patch(model, pose, b, s, (oy, ox), out.rgb),
            None => None,
        };
        let rowlen = cfg.image_width * 3;
        for (y, dst) in out.rgb.chunks_exact_mut(rowlen).enumerate() {
            if !done.is_some_and(|(y0, y1)| y >= y0 && y <= y1) {
                self.background_row(oy, ox, y, dst);
            }
        }
        self.draw_markers(&pos, out.rgb);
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

    /// Re-shades the patch's bounding box: texture, gel smoothing, normals, three lights.
    #[allow(clippy::needless_range_loop)] // index loops over the 3 lights x 3 channels
    #[inline(always)]
    fn shade_patch(
        &self,
        model: &ObjectModel,
        pose: &Pose,
        b: CellBox,
        s: &mut Scratch,
        noise: (usize, usize),
        rgb: &mut [u8],
    ) -> Option<(usize, usize)> {
        let cfg = &self.cfg;
        let grid = &self.grid;
        let nx = grid.nx;
        let r = b.grow(self.blur.len() / 2 + 3, grid.nx, grid.ny);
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
            for i in r.i0..=r.i1 {
                let k = j * nx + i;
                let d = s.depth[k] as f64;
                s.rdepth[k] = d as f32;
                s.tex[k] = if d > 0.0 && tex_gain > 0.0 {
                    let p = row0 + cx * (i - r.i0) as f64 + cz * s.surf[k] as f64;
                    (model.spec.texture_height([p.x, p.y, p.z]) * tex_gain * (d / fade).min(1.0))
                        as f32
                } else {
                    0.0
                };
            }
        }
        let kr = self.blur.len() / 2;
        let w_reg = r.i1 + 1 - r.i0;
        // Rows: pad each row segment (edges replicated), then one contiguous axpy per tap.
        s.pad.clear();
        s.pad.resize(w_reg + 2 * kr, 0.0);
        s.acc.clear();
        s.acc.resize(w_reg, 0.0);
        for j in r.j0..=r.j1 {
            let row = &s.rdepth[j * nx + r.i0..j * nx + r.i1 + 1];
            s.pad[kr..kr + w_reg].copy_from_slice(row);
            let (first, last) = (row[0], row[w_reg - 1]);
            s.pad[..kr].iter_mut().for_each(|v| *v = first);
            s.pad[kr + w_reg..].iter_mut().for_each(|v| *v = last);
            s.acc.iter_mut().for_each(|v| *v = 0.0);
            for (t, &wgt) in self.blur.iter().enumerate() {
                for (o, &v) in s.acc.iter_mut().zip(&s.pad[t..t + w_reg]) {
                    *o += wgt * v;
                }
            }
            s.tmp[j * nx + r.i0..j * nx + r.i1 + 1].copy_from_slice(&s.acc);
        }
        // Columns: for each output row, an axpy of the (clamped) source rows, then the texture.
        for j in r.j0..=r.j1 {
            s.acc.iter_mut().for_each(|v| *v = 0.0);
            for (t, &wgt) in self.blur.iter().enumerate() {
                let jj = (j as i64 + t as i64 - kr as i64).clamp(r.j0 as i64, r.j1 as i64) as usize;
                let src = &s.tmp[jj * nx + r.i0..jj * nx + r.i1 + 1];
                for (o, &v) in s.acc.iter_mut().zip(src) {
                    *o += wgt * v;
                }
            }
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
            for (t, (((gx, gy), (d0, d1)), d2)) in
                s.gx.iter()
                    .zip(&s.gy)
                    .zip(s.dc0.iter_mut().zip(s.dc1.iter_mut()))
                    .zip(s.dc2.iter_mut())
                    .enumerate()
            {
                let (gx, gy) = (*gx, *gy);
                let lc = [l0[t], l1[t], l2[t]];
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
            for (((((o, &gx), &gy), &a), &b), &c) in out
                .chunks_exact_mut(3)
                .zip(&s.gx)
                .zip(&s.gy)
                .zip(&s.dc0)
                .zip(&s.dc1)
                .zip(&s.dc2)
            {
                // A flat cell changes nothing (exactly, whatever the rounding of the lights).
                let flat = gx == 0.0 && gy == 0.0;
                o[0] = if flat { 0 } else { a as i16 };
                o[1] = if flat { 0 } else { b as i16 };
                o[2] = if flat { 0 } else { c as i16 };
            }
        }
        // Bilinear interpolation to pixels, added to the noisy background.
        let step = cfg.grid_step as f64;
        let off = (step - 1.0) / 2.0;
        let w = cfg.image_width;
        let py0 = (r.j0 as f64 * step + off).ceil() as usize;
        let py1 = (r.j1 as f64 * step + off).floor() as usize;
        let px0 = (r.i0 as f64 * step + off).ceil() as usize;
        let px1 = (r.i1 as f64 * step + off).floor() as usize;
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
        let npx = (px1 + 1 - px0) * 3;
        // Runs of pixel columns between the same two cell centres: (cell, first column, count).
        s.runs.clear();
        for (t, &i) in s.col_i.iter().enumerate() {
            match s.runs.last_mut() {
                Some(run) if run.0 == i => run.2 += 1,
                _ => s.runs.push((i, t as u32, 1)),
            }
        }
        // Horizontal interpolation of one cell row into a pixel row buffer (1/8 levels).
        let expand = |j: usize,
                      out: &mut Vec<i16>,
                      delta: &[i16],
                      runs: &[(u32, u32, u32)],
                      col_f: &[i16]| {
            out.resize(npx, 0);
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
        let mut cur_j: Option<usize> = None;
        for py in py0..=py1 {
            let v = (py as f64 - off) / step;
            let j = (v.floor() as usize).min(r.j1.saturating_sub(1)).max(r.j0);
            // Vertical weight in eighths (exact for grid_step 4 and 8).
            let wb = ((v - j as f64).clamp(0.0, 1.0) * 8.0).round() as i16;
            let wa = 8 - wb;
            if cur_j != Some(j) {
                if cur_j.map(|c| c + 1) == Some(j) {
                    std::mem::swap(&mut s.row_a, &mut s.row_b);
                } else {
                    expand(j, &mut s.row_a, &s.delta, &s.runs, &s.col_f);
                }
                expand(j + 1, &mut s.row_b, &s.delta, &s.runs, &s.col_f);
                cur_j = Some(j);
            }
            // Background plus noise (saturating u8), then plus the blended shading change
            // (a, b in 1/8 levels, weights in 1/8: the blend is in 1/64 levels), in one pass.
            let dst = &mut rgb[py * rowlen..(py + 1) * rowlen];
            let src = &self.background[py * rowlen..(py + 1) * rowlen];
            let nstart = ((py + oy) % NOISE_ROWS) * self.noise_stride + ox;
            let pos = &self.noise_pos[nstart..nstart + rowlen];
            let neg = &self.noise_neg[nstart..nstart + rowlen];
            noisy_copy(&mut dst[..c0], &src[..c0], &pos[..c0], &neg[..c0]);
            noisy_copy(&mut dst[c1..], &src[c1..], &pos[c1..], &neg[c1..]);
            for (((((d, &bg), &p), &n), &a), &b) in dst[c0..c1]
                .iter_mut()
                .zip(&src[c0..c1])
                .zip(&pos[c0..c1])
                .zip(&neg[c0..c1])
                .zip(&s.row_a[..npx])
                .zip(&s.row_b[..npx])
            {
                let base = bg.saturating_add(p).saturating_sub(n) as i16;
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
            outs.into_par_iter()
                .zip(stats.par_iter_mut())
                .enumerate()
                .for_each_init(|| self.scratch(), job);
        } else {
            let mut s = self.scratch();
            for item in outs.into_iter().zip(stats.iter_mut()).enumerate() {
                job(&mut s, item);
            }
        }
    }
}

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
//!
//! The parts: `setup` precomputes per config, `noise` makes the noise tile and the noisy
//! background rows, `contact` the frame's geometry and ground truth, `shading` the patch's
//! shading change and its interpolation to pixels, `sprites` stamps the markers, and `kernels`
//! holds the pixel loops with their AVX2 paths.

mod contact;
mod kernels;
mod noise;
mod setup;
mod shading;
mod sprites;

use rayon::prelude::*;

use crate::config::SensorConfig;
use crate::geometry::{CellBox, ObjectModel, PadGrid, Pose};
use crate::objects::{TextureRow, UnknownObject};
use crate::shear::{Motion, ShearGrids};
use kernels::stream_copy;

/// Rows per band of the frame's final pass (a band, 61 KB at 640 px, stays in cache).
const BAND: usize = 32;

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

impl Renderer {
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

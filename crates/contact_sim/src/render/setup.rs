//! What a renderer precomputes once per sensor config: the markers' rest positions, the lights
//! and the lit background, the marker sprites at every sub-pixel phase, and the gel's blur taps.

use super::noise::noise_tile;
use super::sprites::PHASES;
use super::{Renderer, RENDERER_IDS};
use crate::config::{ConfigError, MarkerStyle, SensorConfig};
use crate::geometry::{ObjectModel, PadGrid};
use crate::objects::catalogue;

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
}

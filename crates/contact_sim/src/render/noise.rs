//! The pixel noise: a tile of Gaussian levels per seed, read at a per-frame offset and added to
//! the lit background with saturation.

use super::kernels::noisy_copy;
use super::Renderer;
use crate::config::SensorConfig;

pub(super) const NOISE_ROWS: usize = 97;
const NOISE_SHIFT: usize = 61;

#[inline]
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The noise tile of a seed (signed levels): NOISE_ROWS rows, each a full image row plus
/// NOISE_SHIFT pixels of slack, Box-Muller Gaussians of `noise_std` rounded to levels; and its
/// row stride in bytes.
pub(super) fn noise_tile(cfg: &SensorConfig, seed: u64) -> (Vec<i8>, usize) {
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

impl Renderer {
    #[doc(hidden)]
    pub fn copy_background(&self, frame_key: u64, rgb: &mut [u8]) {
        let (oy, ox) = self.noise_offsets(frame_key);
        let rowlen = self.cfg.image_width * 3;
        for (y, dst) in rgb.chunks_exact_mut(rowlen).enumerate() {
            self.background_row(oy, ox, y, dst);
        }
    }

    /// Row and column offsets into the noise tile for a frame.
    pub(super) fn noise_offsets(&self, frame_key: u64) -> (usize, usize) {
        let h = splitmix(self.seed ^ splitmix(frame_key));
        (
            (h % NOISE_ROWS as u64) as usize,
            ((h >> 32) % NOISE_SHIFT as u64) as usize * 3,
        )
    }

    /// Writes background row `y` plus its noise into `dst`.
    #[inline(always)]
    pub(super) fn background_row(&self, oy: usize, ox: usize, y: usize, dst: &mut [u8]) {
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
}

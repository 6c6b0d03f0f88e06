//! Marker sprites: where each marker's sprite goes in the image and its stamping, row by row
//! (in bands of rows or over the whole frame).

#[cfg(target_arch = "x86_64")]
use super::kernels::stamp_row_avx2;
use super::{Placement, Renderer};

/// Sub-pixel phases of the marker sprites along each axis.
pub(super) const PHASES: usize = 16;

impl Renderer {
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
    pub(super) fn place_markers(&self, pos: &[[f64; 2]], out: &mut Vec<Placement>) {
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
    pub(super) fn draw_markers_rows(
        &self,
        placed: &[Placement],
        rgb: &mut [u8],
        ya: usize,
        yb: usize,
    ) {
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
}

//! A borrowed u8 image, grayscale or RGB, row-major and tightly packed.

use crate::error::TrackError;

/// Smallest accepted frame side, in pixels.
pub const MIN_SIDE: usize = 16;
/// Largest accepted frame side, in pixels.
pub const MAX_SIDE: usize = 8192;

/// A borrowed frame: `height` rows of `width` pixels of `channels` (1 or 3) bytes each.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    channels: usize,
}

impl<'a> Frame<'a> {
    /// Wraps a buffer; fails when its length does not match or the size is out of range.
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        channels: usize,
    ) -> Result<Self, TrackError> {
        if channels != 1 && channels != 3 {
            return Err(TrackError::InvalidFrame(format!(
                "expected 1 or 3 channels, got {channels}"
            )));
        }
        if width < MIN_SIDE || height < MIN_SIDE {
            return Err(TrackError::InvalidFrame(format!(
                "frame {width}x{height} is too small: each side must be at least {MIN_SIDE} pixels"
            )));
        }
        if width > MAX_SIDE || height > MAX_SIDE {
            return Err(TrackError::InvalidFrame(format!(
                "frame {width}x{height} is too large: each side must be at most {MAX_SIDE} pixels"
            )));
        }
        if data.len() != width * height * channels {
            return Err(TrackError::InvalidFrame(format!(
                "buffer holds {} bytes, expected {width}x{height}x{channels} = {}",
                data.len(),
                width * height * channels
            )));
        }
        Ok(Frame {
            data,
            width,
            height,
            channels,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn channels(&self) -> usize {
        self.channels
    }
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// Intensity of a pixel on the 0..=765 scale: r + g + b, or 3 x gray, so that grayscale
    /// and RGB frames of the same scene compare directly.
    #[inline(always)]
    pub fn intensity(&self, x: usize, y: usize) -> u32 {
        let i = y * self.width + x;
        if self.channels == 3 {
            let p = &self.data[3 * i..3 * i + 3];
            p[0] as u32 + p[1] as u32 + p[2] as u32
        } else {
            3 * self.data[i] as u32
        }
    }

    /// [`Frame::intensity_row`] of an RGB frame with AVX2: 16 pixels at a time, their channels
    /// summed by a byte shuffle and two multiply-adds; the row's tail pixel by pixel.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn intensity_row_rgb_avx2(&self, y: usize, out: &mut [u16]) {
        use std::arch::x86_64::*;
        let w = self.width;
        let out = &mut out[..w];
        let data = self.data;
        let row0 = 3 * y * w;
        let shuf = _mm256_setr_epi8(
            0, 1, 2, -128, 3, 4, 5, -128, 6, 7, 8, -128, 9, 10, 11, -128, 0, 1, 2, -128, 3, 4, 5,
            -128, 6, 7, 8, -128, 9, 10, 11, -128,
        );
        let ones8 = _mm256_set1_epi8(1);
        let ones16 = _mm256_set1_epi16(1);
        let sum8 = |p: *const u8| {
            // SAFETY: the caller checked that bytes [p, p + 28) lie in `data`.
            unsafe {
                let raw = _mm256_loadu2_m128i(p.add(12) as *const __m128i, p as *const __m128i);
                let b = _mm256_shuffle_epi8(raw, shuf);
                _mm256_madd_epi16(_mm256_maddubs_epi16(b, ones8), ones16)
            }
        };
        let mut x = 0;
        // 16 pixels read bytes [3 x, 3 x + 52) of the row's start.
        while x + 16 <= w && row0 + 3 * x + 52 <= data.len() {
            let p = data.as_ptr().wrapping_add(row0 + 3 * x);
            let a = sum8(p);
            let b = sum8(p.wrapping_add(24));
            // Pack to u16 lane-wise, then put the 128-bit halves back in pixel order.
            let v = _mm256_permute4x64_epi64(_mm256_packus_epi32(a, b), 0b11_01_10_00);
            // SAFETY: x + 16 <= w = out.len().
            unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(x) as *mut __m256i, v) };
            x += 16;
        }
        for (o, p) in out[x..]
            .iter_mut()
            .zip(data[row0 + 3 * x..row0 + 3 * w].chunks_exact(3))
        {
            *o = p[0] as u16 + p[1] as u16 + p[2] as u16;
        }
    }

    /// Writes the intensity of row `y` into `out` (length `width`).
    #[inline]
    pub fn intensity_row(&self, y: usize, out: &mut [u16]) {
        let w = self.width;
        #[cfg(target_arch = "x86_64")]
        {
            if self.channels == 3 && std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                unsafe { self.intensity_row_rgb_avx2(y, out) };
                return;
            }
        }
        if self.channels == 3 {
            let row = &self.data[3 * y * w..3 * (y + 1) * w];
            for (o, p) in out.iter_mut().zip(row.chunks_exact(3)) {
                *o = p[0] as u16 + p[1] as u16 + p[2] as u16;
            }
        } else {
            let row = &self.data[y * w..(y + 1) * w];
            for (o, &p) in out.iter_mut().zip(row) {
                *o = 3 * p as u16;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorised row intensity equals the per-pixel one, for widths that are and are not
    /// multiples of 16, on every row (the last row's tail reads nothing past the buffer).
    #[test]
    fn intensity_row_matches_intensity() {
        for (w, h) in [(MIN_SIDE, MIN_SIDE), (37, 21), (64, 20), (641, 23)] {
            let data: Vec<u8> = (0..w * h * 3).map(|i| (i * 7919 % 251) as u8).collect();
            let f = Frame::new(&data, w, h, 3).unwrap();
            let mut row = vec![0u16; w];
            for y in 0..h {
                f.intensity_row(y, &mut row);
                for (x, &v) in row.iter().enumerate() {
                    assert_eq!(v as u32, f.intensity(x, y), "{w}x{h} at ({x}, {y})");
                }
            }
        }
    }
}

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

    /// Writes the intensity of row `y` into `out` (length `width`).
    #[inline]
    pub fn intensity_row(&self, y: usize, out: &mut [u16]) {
        let w = self.width;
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

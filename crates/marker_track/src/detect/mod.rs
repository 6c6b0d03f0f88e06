//! Full-frame marker detection: illumination normalisation ([`background`]), thresholding and
//! connected components with weighted centroids ([`blobs`]), double-dot pairing ([`pairs`]),
//! and spacing / size estimation.

mod background;
mod blobs;
pub mod edge;
mod pairs;

pub use background::Background;
pub use blobs::{components, components_image, intensity_image};
pub use edge::DotModel;
pub use pairs::merge_double_dots;

use crate::config::TrackerConfig;
use crate::error::TrackError;
use crate::frame::Frame;
use crate::knn::{median, PointGrid};

/// One detected marker (or one dot before merging).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Dark-weighted centroid, pixels (x = column, y = row).
    pub x: f32,
    pub y: f32,
    /// Sum of darkness weights (threshold minus intensity) over its pixels.
    pub mass: f32,
    /// Pixels above the darkness threshold.
    pub area: u32,
    /// Inclusive bounding box of its pixels.
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
    /// Whether it touches the image border (its centroid is then biased).
    pub border: bool,
    /// Number of dots merged into it (1 or 2).
    pub dots: u8,
}

/// The result of detecting markers in one frame.
#[derive(Debug, Clone)]
pub struct Detection {
    /// Markers, double dots merged.
    pub markers: Vec<Blob>,
    /// Lattice spacing in pixels (median nearest-neighbour distance), or the configured one.
    pub spacing: f32,
    /// Median half extent (x, y) of a marker in pixels, or the configured one.
    pub half_size: (f32, f32),
    /// Number of dot pairs merged into one marker.
    pub merged_pairs: usize,
    /// The background estimate used.
    pub background: Background,
}

/// Background block side for a frame: the configured one or `max(4, min(W, H) / 60)`.
pub fn block_size(cfg: &TrackerConfig, w: usize, h: usize) -> usize {
    if cfg.background_block > 0 {
        cfg.background_block
    } else {
        (w.min(h) / 60).max(4)
    }
}

/// Detects the markers of one frame.
pub fn detect(frame: &Frame, cfg: &TrackerConfig) -> Result<Detection, TrackError> {
    cfg.validate()?;
    let (w, h) = (frame.width(), frame.height());
    let img = intensity_image(frame);
    let background = Background::estimate_image(&img, w, h, block_size(cfg, w, h));
    let mut blobs = components_image(&img, w, h, &background, cfg.dark_threshold);
    blobs.retain(|b| b.area as usize >= cfg.min_area);
    // Very large dark regions (shadows, the sensor's edge) are not markers.
    let mut areas: Vec<f32> = blobs.iter().map(|b| b.area as f32).collect();
    let med_area = median(&mut areas);
    blobs.retain(|b| (b.area as f32) <= 12.0 * med_area.max(1.0));
    let (mut markers, merged_pairs) = if cfg.double_dots == Some(false) {
        (blobs, 0)
    } else {
        merge_double_dots(&blobs, w, h)
    };
    // Drop leftovers much smaller than a typical marker (noise, half a pair at the border).
    let mut areas: Vec<f32> = markers.iter().map(|b| b.area as f32).collect();
    let med_area = median(&mut areas);
    markers.retain(|b| (b.area as f32) >= 0.2 * med_area);
    let spacing = match cfg.spacing {
        Some(s) => s,
        None => estimate_spacing(&markers, w, h),
    };
    let half_size = match cfg.marker_half_size {
        Some(hs) => hs,
        None => {
            let inner: Vec<&Blob> = markers.iter().filter(|b| !b.border).collect();
            let mut hx: Vec<f32> = inner
                .iter()
                .map(|b| 0.5 * (b.x1 - b.x0 + 1) as f32)
                .collect();
            let mut hy: Vec<f32> = inner
                .iter()
                .map(|b| 0.5 * (b.y1 - b.y0 + 1) as f32)
                .collect();
            (median(&mut hx).max(0.5), median(&mut hy).max(0.5))
        }
    };
    Ok(Detection {
        markers,
        spacing,
        half_size,
        merged_pairs,
        background,
    })
}

/// Median nearest-neighbour distance of the markers; 0 when there are fewer than two.
pub fn estimate_spacing(markers: &[Blob], w: usize, h: usize) -> f32 {
    if markers.len() < 2 {
        return 0.0;
    }
    let pts: Vec<[f32; 2]> = markers.iter().map(|b| [b.x, b.y]).collect();
    let cell = ((w * h) as f32 / pts.len() as f32).sqrt().max(1.0);
    let grid = PointGrid::new(&pts, cell);
    let mut d: Vec<f32> = (0..pts.len())
        .filter_map(|i| grid.k_nearest(pts[i], 1, Some(i)).first().map(|x| x.1))
        .collect();
    median(&mut d)
}

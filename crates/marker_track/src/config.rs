//! Tracker settings. Thresholds are in pixels unless said otherwise; every default is documented
//! here and in `docs/benchmarks.md`.

use crate::error::TrackError;

/// Settings of detection, tracking, flow and slip detection.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// A pixel is marker ink when its intensity is below `(1 - dark_threshold)` times the local
    /// background (the coarse upper envelope of the image). Default 0.18.
    pub dark_threshold: f32,
    /// Components with fewer pixels are noise. Default 3.
    pub min_area: usize,
    /// Side of the background blocks in pixels; 0 picks `max(4, min(W, H) / 60)`. Default 0.
    pub background_block: usize,
    /// Marker spacing in pixels; `None` estimates it (median nearest-neighbour distance).
    pub spacing: Option<f32>,
    /// Marker half extent (x, y) in pixels; `None` estimates it from the reference blobs.
    pub marker_half_size: Option<(f32, f32)>,
    /// Merge pairs of dots into one marker: `None` decides from the reference (pairs much
    /// closer than the lattice spacing, of similar size), `Some(b)` forces it.
    pub double_dots: Option<bool>,
    /// Extra pixels of the search window beyond the marker's half extent; `None` picks
    /// `max(2, 0.15 * spacing)` capped so that the window never reaches a neighbour.
    pub search_margin: Option<f32>,
    /// A marker is lost when its dark mass falls below this fraction of its reference mass.
    /// Default 0.3.
    pub lost_mass_fraction: f32,
    /// A marker is lost when its displacement since the previous frame differs from the
    /// median of its tracked neighbours' by more than this fraction of the spacing (after one
    /// re-search at the neighbours' prediction). Default 0.35.
    pub max_neighbor_deviation: f32,
    /// Mean-shift iterations per marker per frame at most. Default 5.
    pub max_iterations: usize,
    /// Rows x columns of the dense flow grid over the image. Default (24, 32).
    pub flow_grid: (usize, usize),
    /// Reference markers that interpolate each flow-grid cell (inverse-distance). Default 6.
    pub flow_neighbors: usize,
    /// Contact when the mean displacement magnitude of tracked markers exceeds this. Default 0.5 px.
    pub contact_threshold_px: f32,
    /// Markers that moved more than this (px) form the region fitted with a rigid motion.
    /// Default 0.5 px.
    pub active_threshold_px: f32,
    /// A marker deviates from the rigid fit when its residual exceeds this. Default 1.0 px.
    pub slip_residual_px: f32,
    /// Slip when at least this many markers deviate (and there is contact). Default 6.
    pub slip_count: usize,
    /// Judge slip on the displacement since the first frame of the tracked sequence (the onset
    /// of contact, as Dong et al. do, so that the grasp's indentation is not slip) instead of
    /// since the reference frame. Contact is always judged against the reference. Default true.
    pub slip_since_first: bool,
    /// Recover from a jump of the whole grid between two frames (a gel springing back): where
    /// a frame's motion or losses are large (over 0.15 spacing per frame, or a quarter of the
    /// markers lost), the frame is also tracked from the grid's best translation, the lattice
    /// vectors around it and the reference grid, and of the solutions that track about as
    /// many markers the one with the least motion is kept (see `Tracker::recover_jump`).
    /// Default true.
    pub recover_jumps: bool,
    /// Track markers the frame's border cuts while at least half of one of their dots is in
    /// view, their centres fitted to the visible part with the dot shape of the reference's
    /// whole markers; false keeps only markers wholly in view. Default true.
    pub edge_markers: bool,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            dark_threshold: 0.18,
            min_area: 3,
            background_block: 0,
            spacing: None,
            marker_half_size: None,
            double_dots: None,
            search_margin: None,
            lost_mass_fraction: 0.3,
            max_neighbor_deviation: 0.35,
            max_iterations: 5,
            flow_grid: (24, 32),
            flow_neighbors: 6,
            contact_threshold_px: 0.5,
            active_threshold_px: 0.5,
            slip_residual_px: 1.0,
            slip_count: 6,
            slip_since_first: true,
            recover_jumps: true,
            edge_markers: true,
        }
    }
}

fn check(ok: bool, what: &str) -> Result<(), TrackError> {
    if ok {
        Ok(())
    } else {
        Err(TrackError::InvalidConfig(what.to_string()))
    }
}

impl TrackerConfig {
    /// Checks every value; the message names the field and its valid range.
    pub fn validate(&self) -> Result<(), TrackError> {
        check(
            self.dark_threshold.is_finite()
                && self.dark_threshold > 0.0
                && self.dark_threshold < 1.0,
            "dark_threshold must be in (0, 1)",
        )?;
        check(self.min_area >= 1, "min_area must be at least 1")?;
        check(
            self.background_block == 0 || (2..=512).contains(&self.background_block),
            "background_block must be 0 (auto) or in [2, 512]",
        )?;
        if let Some(s) = self.spacing {
            check(
                s.is_finite() && s >= 3.0,
                "spacing must be finite and at least 3 px",
            )?;
        }
        if let Some((hx, hy)) = self.marker_half_size {
            check(
                hx.is_finite() && hy.is_finite() && hx >= 0.5 && hy >= 0.5,
                "marker_half_size must be finite and at least 0.5 px",
            )?;
        }
        if let Some(m) = self.search_margin {
            check(
                m.is_finite() && m >= 0.0,
                "search_margin must be finite and >= 0",
            )?;
        }
        check(
            self.lost_mass_fraction.is_finite() && (0.0..1.0).contains(&self.lost_mass_fraction),
            "lost_mass_fraction must be in [0, 1)",
        )?;
        check(
            self.max_neighbor_deviation.is_finite() && self.max_neighbor_deviation > 0.0,
            "max_neighbor_deviation must be > 0",
        )?;
        check(
            (1..=50).contains(&self.max_iterations),
            "max_iterations must be in [1, 50]",
        )?;
        check(
            (1..=1024).contains(&self.flow_grid.0) && (1..=1024).contains(&self.flow_grid.1),
            "flow_grid rows and cols must be in [1, 1024]",
        )?;
        check(
            (1..=64).contains(&self.flow_neighbors),
            "flow_neighbors must be in [1, 64]",
        )?;
        for (v, name) in [
            (self.contact_threshold_px, "contact_threshold_px"),
            (self.active_threshold_px, "active_threshold_px"),
            (self.slip_residual_px, "slip_residual_px"),
        ] {
            check(
                v.is_finite() && v >= 0.0,
                &format!("{name} must be finite and >= 0"),
            )?;
        }
        check(self.slip_count >= 1, "slip_count must be at least 1")?;
        Ok(())
    }
}

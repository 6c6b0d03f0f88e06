//! Marker detection, tracking, flow and slip detection for GelSlim-style tactile frames.
//!
//! The pipeline, as data:
//! 1. [`detect::detect`] finds the dark printed markers of one frame (any size from 16x16 up,
//!    u8 grayscale or RGB): illumination is normalised by a coarse upper-envelope background,
//!    dark pixels are grouped into connected components with intensity-weighted centroids, and
//!    GelSlim 3.0 double dots are merged into one marker.
//! 2. [`Tracker::from_reference`] turns a no-contact frame into a [`MarkerSet`] with grid rows
//!    and columns ([`grid`]), neighbour lists, and interpolation weights for the dense flow.
//! 3. [`Tracker::track`] follows every reference marker through a sequence without scanning the
//!    whole frame: each marker is searched in a small window around its predicted position (its
//!    previous position plus the median motion of its grid neighbours, the GelSight
//!    neighbour-consistency idea), refined by a background-normalised dark-weighted centroid, and
//!    flagged lost when it leaves the view, loses its dark mass, or disagrees with its neighbours.
//!    Markers the frame's border cuts keep being tracked while half a dot is in view, their
//!    centres fitted to the visible part with the dot shape of the reference ([`detect::edge`]);
//!    [`Tracker::grid_estimate`] reports what the reference says about the grid ([`grid_estimate`]).
//! 4. [`flow`] resamples displacements on a regular grid and computes per-frame summaries
//!    (mean shift, rotation from a 2D Kabsch fit, divergence from an affine fit).
//! 5. [`slip`] decides contact and slip after Dong et al. (2019): rigid fit of the moving
//!    markers, count of markers deviating from it.
//!    The rotation of 4 and the rigid fit of 5 are one 2D Kabsch fit ([`rigid`]).
//! 6. [`batch::track_acquisition`] runs a whole acquisition (frames x sensors) in parallel.
//!
//! [`synth`] renders synthetic frames with known marker positions for tests and benches.

pub mod batch;
pub mod config;
pub mod detect;
pub mod error;
pub mod flow;
pub mod frame;
pub mod grid;
pub mod grid_estimate;
pub mod knn;
pub mod rigid;
pub mod slip;
pub mod synth;
pub mod track;

pub use batch::track_acquisition;
pub use config::TrackerConfig;
pub use detect::{detect, Blob, Detection, DotModel};
pub use error::TrackError;
pub use frame::Frame;
pub use grid_estimate::GridEstimate;
pub use track::{MarkerSet, TrackOutput, TrackState, Tracker};

/// Version of this crate.
pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

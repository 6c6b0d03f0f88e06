//! The one error type of the crate: every failure says what was wrong.

use std::fmt;

/// Why a call could not produce a result.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackError {
    /// The frame buffer does not match its declared size, or the size is unsupported.
    InvalidFrame(String),
    /// A configuration value is out of its valid range.
    InvalidConfig(String),
    /// The reference frame holds too few markers to build a tracker.
    NoMarkers(String),
    /// A sequence does not match the reference (size, channels, count of trackers).
    ShapeMismatch(String),
}

impl fmt::Display for TrackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrackError::InvalidFrame(s) => write!(f, "invalid frame: {s}"),
            TrackError::InvalidConfig(s) => write!(f, "invalid config: {s}"),
            TrackError::NoMarkers(s) => write!(f, "no markers: {s}"),
            TrackError::ShapeMismatch(s) => write!(f, "shape mismatch: {s}"),
        }
    }
}

impl std::error::Error for TrackError {}

//! `contact_sim`: a GelSlim-style tactile sensor model.
//!
//! The object catalogue ([`objects`]), the contact geometry between an object and a gel pad
//! ([`geometry`], parry3d + nalgebra), the gel's shear field with Coulomb stick/slip
//! ([`shear`]), and the renderer of 640x480 RGB frames with their ground truth ([`render`]).

pub mod config;
pub mod geometry;
pub mod objects;
pub mod render;
pub mod shear;

pub use config::{ConfigError, FieldKind, FieldValue, MarkerStyle, SensorConfig};
pub use geometry::{ObjectModel, PadGrid, Pose};
pub use objects::{catalogue, get_object, ObjectSpec, Texture, NOVEL_OBJECTS, TRAINING_OBJECTS};
pub use render::{FrameOut, FrameStats, Renderer, Scratch};

pub fn version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

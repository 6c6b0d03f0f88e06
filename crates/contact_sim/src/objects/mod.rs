//! The object catalogue: the single source of truth for every object's geometry.
//!
//! Object frame: origin at the centre of the bottom face, +z up along the object's axis, the
//! footprint in the xy plane. Every footprint is convex and is described as a convex core
//! (a point, a polygon or an ellipse) grown by a radius: a circle is a point grown by R, the
//! charger is a rectangle grown by its corner radius. Growing by `offset` adds to that radius,
//! which gives the exact outward offset curve (used for the hole's clearance).
//! The closed convex triangle mesh that MuJoCo collides with is the same mesh the gel feels.
//!
//! Modules, one job each: [`catalogue`] (the table of objects), [`outline`] (footprints and
//! meshes built from a spec), [`texture`] (the surface relief the renderer imprints) and
//! [`capture`] (which pose errors fit a fixture's opening, exactly, from the footprint).

pub mod capture;
mod catalogue;
mod outline;
mod texture;

pub use catalogue::catalogue;
pub use texture::{fast_floor, hash2, wave, HashMemo, TextureRow};

/// The surface texture the renderer imprints inside the contact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Texture {
    /// Diamond knurl (crossed helical grooves), pitch about 1.2 mm.
    Knurl,
    /// Horizontal ribs (rings around the axis), pitch about 1.5 mm.
    Ribs,
    /// Printed label: blocky raised ink glyphs, a few micrometres high in reality, exaggerated.
    Print,
    /// Corrugated cardboard: flutes along the axis plus fibre noise.
    Cardboard,
    /// Fine random grain of moulded plastic.
    Grain,
}

impl Texture {
    pub fn name(self) -> &'static str {
        match self {
            Texture::Knurl => "knurl",
            Texture::Ribs => "ribs",
            Texture::Print => "print",
            Texture::Cardboard => "cardboard",
            Texture::Grain => "grain",
        }
    }
}

/// The convex core of a footprint (before growing by the radius).
#[derive(Clone, Debug, PartialEq)]
pub enum Core {
    /// A single point (circle footprints).
    Point,
    /// A convex polygon, counter-clockwise vertices (metres).
    Polygon(Vec<[f64; 2]>),
    /// An ellipse with semi-axes a (x) and b (y).
    Ellipse { a: f64, b: f64 },
}

/// One object of the catalogue (all lengths in metres).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectSpec {
    pub name: &'static str,
    /// "cylinder", "hexagonal_prism", "elliptical_cylinder", "cuboid", "chamfered_cylinder",
    /// "rounded_box".
    pub kind: &'static str,
    pub novel: bool,
    /// Extent along x.
    pub width: f64,
    /// Extent along y.
    pub depth: f64,
    pub height: f64,
    /// Height of the grasp centre above the bottom face.
    pub grasp_height: f64,
    pub texture: Texture,
    /// 45-degree chamfer of the bottom edge (0 for none).
    pub chamfer: f64,
    /// Radius of the vertical edges (corner radius of the footprint; R for circles).
    pub corner_radius: f64,
    /// Texture relief amplitude (m).
    pub texture_amplitude: f64,
    pub core: Core,
}

pub const TRAINING_OBJECTS: [&str; 4] = ["cylinder", "hexagon", "ellipse", "cuboid"];
pub const NOVEL_OBJECTS: [&str; 4] = ["big_bottle", "small_bottle", "charger", "paper_box"];

/// Names of all objects, training first.
pub fn object_names() -> Vec<&'static str> {
    TRAINING_OBJECTS
        .iter()
        .chain(NOVEL_OBJECTS.iter())
        .copied()
        .collect()
}

/// Error for an unknown object name; its message lists the valid names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownObject(pub String);

impl std::fmt::Display for UnknownObject {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown object {:?}; valid names: {}",
            self.0,
            object_names().join(", ")
        )
    }
}

impl std::error::Error for UnknownObject {}

/// Looks an object up by name.
pub fn get_object(name: &str) -> Result<ObjectSpec, UnknownObject> {
    catalogue()
        .into_iter()
        .find(|o| o.name == name)
        .ok_or_else(|| UnknownObject(name.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_name_lists_valid_names() {
        let e = get_object("teapot").unwrap_err().to_string();
        assert!(e.contains("teapot") && e.contains("paper_box") && e.contains("cylinder"));
    }
}

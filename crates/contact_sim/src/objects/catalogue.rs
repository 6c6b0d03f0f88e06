//! The table of objects: dimensions, textures, chamfers and corner radii.

use std::f64::consts::PI;

use super::{Core, ObjectSpec, Texture};

fn rect(w: f64, d: f64) -> Core {
    let (x, y) = (w / 2.0, d / 2.0);
    Core::Polygon(vec![[-x, -y], [x, -y], [x, y], [-x, y]])
}

fn hexagon(across_flats: f64) -> Core {
    // Flats face +-x, corners at +-y: width (x) = across flats, depth (y) = across corners.
    let r = across_flats / 2.0 / (PI / 6.0).cos();
    Core::Polygon(
        (0..6)
            .map(|i| {
                let a = PI / 6.0 + i as f64 * PI / 3.0 - PI / 3.0;
                [r * a.cos(), r * a.sin()]
            })
            .collect(),
    )
}

/// The full catalogue, training objects first.
pub fn catalogue() -> Vec<ObjectSpec> {
    let mm = 1e-3;
    let hex_depth = 35.0 * mm / (PI / 6.0).cos();
    vec![
        ObjectSpec {
            name: "cylinder",
            kind: "cylinder",
            novel: false,
            width: 35.0 * mm,
            depth: 35.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Knurl,
            chamfer: 0.0,
            corner_radius: 17.5 * mm,
            texture_amplitude: 0.06 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "hexagon",
            kind: "hexagonal_prism",
            novel: false,
            width: 35.0 * mm,
            depth: hex_depth,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Ribs,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.05 * mm,
            core: hexagon(35.0 * mm),
        },
        ObjectSpec {
            name: "ellipse",
            kind: "elliptical_cylinder",
            novel: false,
            width: 40.0 * mm,
            depth: 30.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Print,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.04 * mm,
            core: Core::Ellipse {
                a: 20.0 * mm,
                b: 15.0 * mm,
            },
        },
        ObjectSpec {
            name: "cuboid",
            kind: "cuboid",
            novel: false,
            width: 40.0 * mm,
            depth: 30.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Cardboard,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.05 * mm,
            core: rect(40.0 * mm, 30.0 * mm),
        },
        ObjectSpec {
            name: "big_bottle",
            kind: "chamfered_cylinder",
            novel: true,
            width: 45.0 * mm,
            depth: 45.0 * mm,
            height: 120.0 * mm,
            grasp_height: 70.0 * mm,
            texture: Texture::Ribs,
            chamfer: 5.0 * mm,
            corner_radius: 22.5 * mm,
            texture_amplitude: 0.06 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "small_bottle",
            kind: "cylinder",
            novel: true,
            width: 30.0 * mm,
            depth: 30.0 * mm,
            height: 90.0 * mm,
            grasp_height: 55.0 * mm,
            texture: Texture::Print,
            chamfer: 0.0,
            corner_radius: 15.0 * mm,
            texture_amplitude: 0.04 * mm,
            core: Core::Point,
        },
        ObjectSpec {
            name: "charger",
            kind: "rounded_box",
            novel: true,
            width: 42.0 * mm,
            depth: 26.0 * mm,
            height: 70.0 * mm,
            grasp_height: 45.0 * mm,
            texture: Texture::Grain,
            chamfer: 0.0,
            corner_radius: 6.0 * mm,
            texture_amplitude: 0.03 * mm,
            core: rect(30.0 * mm, 14.0 * mm),
        },
        ObjectSpec {
            name: "paper_box",
            kind: "cuboid",
            novel: true,
            width: 45.0 * mm,
            depth: 32.0 * mm,
            height: 100.0 * mm,
            grasp_height: 60.0 * mm,
            texture: Texture::Cardboard,
            chamfer: 0.0,
            corner_radius: 0.0,
            texture_amplitude: 0.06 * mm,
            core: rect(45.0 * mm, 32.0 * mm),
        },
    ]
}

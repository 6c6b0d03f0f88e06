//! Shear field and rendering against truth: known rigid motions, symmetry, determinism.

use contact_sim::{FrameOut, FrameStats, Pose, Renderer, SensorConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::FRAC_PI_2;

struct Frame {
    rgb: Vec<u8>,
    markers: Vec<f32>,
    depth: Vec<f32>,
    shear: Vec<f32>,
    stats: FrameStats,
}

fn render(r: &Renderer, name: &str, pose: &Pose, grasp: &Pose, key: u64) -> Frame {
    let obj = r.object_index(name).unwrap();
    let mut f = Frame {
        rgb: vec![0; r.frame_len()],
        markers: vec![0.0; r.n_markers() * 2],
        depth: vec![0.0; r.grid.nx * r.grid.ny],
        shear: vec![0.0; r.sgrid.nx * r.sgrid.ny * 2],
        stats: FrameStats::default(),
    };
    let mut s = r.scratch();
    f.stats = r.render_frame(
        obj,
        pose,
        grasp,
        key,
        &mut s,
        FrameOut {
            rgb: &mut f.rgb,
            markers: &mut f.markers,
            depth: Some(&mut f.depth),
            mask: None,
            shear: Some(&mut f.shear),
        },
    );
    f
}

fn renderer() -> Renderer {
    Renderer::new(SensorConfig::default(), 3).unwrap()
}

/// The cuboid's bottom face (40 x 30 mm, larger than the pad) pressed flat by `d`.
fn flat_press(d: f64) -> Pose {
    Isometry3::translation(0.0, 0.0, -d)
}

/// The cylinder on its side, axis along pad y, pressed by `d` at pad x = `x`.
fn side_press(d: f64, x: f64) -> Pose {
    let q = UnitQuaternion::from_euler_angles(-FRAC_PI_2, 0.0, 0.0);
    Isometry3::from_parts(Translation3::new(x, -0.06, 0.0175 - d), q)
}

fn disp(f: &Frame, base: &Frame, k: usize) -> [f64; 2] {
    [
        (f.markers[2 * k] - base.markers[2 * k]) as f64,
        (f.markers[2 * k + 1] - base.markers[2 * k + 1]) as f64,
    ]
}

#[test]
fn stuck_translation_moves_markers_in_the_patch_by_t() {
    let r = renderer();
    let mpp = r.cfg.metres_per_pixel();
    let grasp = flat_press(0.0006);
    let t = [0.0004, -0.00025];
    let moved = Isometry3::translation(t[0], t[1], 0.0) * grasp;
    let base = render(&r, "cuboid", &grasp, &grasp, 0);
    let f = render(&r, "cuboid", &moved, &grasp, 0);
    assert!(!f.stats.slip && f.stats.slip_fraction == 0.0);
    for k in 0..r.n_markers() {
        let u = disp(&f, &base, k);
        assert!(
            (u[0] - t[0] / mpp).abs() < 2e-3 && (u[1] - t[1] / mpp).abs() < 2e-3,
            "marker {k}: {u:?}"
        );
    }
}

#[test]
fn translation_along_a_strip_moves_only_the_strip_and_decays_outside() {
    let r = renderer();
    let mpp = r.cfg.metres_per_pixel();
    let grasp = side_press(0.001, 0.0);
    let t = 0.0003;
    let moved = Isometry3::translation(0.0, t, 0.0) * grasp;
    let base = render(&r, "cylinder", &grasp, &grasp, 0);
    let f = render(&r, "cylinder", &moved, &grasp, 0);
    let half = (2.0 * 0.0175 * 0.001 - 1e-6f64).sqrt();
    let (mut inside, mut far) = (0, 0);
    for (k, p) in r.ref_markers.iter().enumerate() {
        let u = disp(&f, &base, k);
        if p[0].abs() < half - 0.0008 {
            inside += 1;
            assert!(
                u[0].abs() < 2e-3 && (u[1] - t / mpp).abs() < 2e-3,
                "inside {k}: {u:?}"
            );
        } else if p[0].abs() > half + 3.5 * r.cfg.shear_decay {
            far += 1;
            assert!(u[1].abs() < 0.05 * t / mpp, "far {k}: {u:?}");
        } else if p[0].abs() > half + 0.0005 {
            assert!(u[1] > 0.0 && u[1] < t / mpp, "decaying {k}: {u:?}");
        }
    }
    assert!(inside >= 60 && far >= 20, "{inside} {far}");
}

#[test]
fn in_plane_rotation_gives_a_rotation_field_about_the_right_centre() {
    let r = renderer();
    let mpp = r.cfg.metres_per_pixel();
    let grasp = flat_press(0.0006);
    let (cx, cy, phi) = (0.002, -0.001, 1.5f64.to_radians());
    let about = Isometry3::translation(cx, cy, 0.0)
        * Isometry3::rotation(Vector3::new(0.0, 0.0, phi))
        * Isometry3::translation(-cx, -cy, 0.0);
    let f = render(&r, "cuboid", &(about * grasp), &grasp, 0);
    let base = render(&r, "cuboid", &grasp, &grasp, 0);
    for (k, p) in r.ref_markers.iter().enumerate() {
        let (dx, dy) = (p[0] - cx, p[1] - cy);
        let ex = (phi.cos() * dx - phi.sin() * dy + cx - p[0]) / mpp;
        let ey = (phi.sin() * dx + phi.cos() * dy + cy - p[1]) / mpp;
        let u = disp(&f, &base, k);
        assert!(
            (u[0] - ex).abs() < 2e-3 && (u[1] - ey).abs() < 2e-3,
            "{k}: {u:?} vs ({ex}, {ey})"
        );
    }
}

#[test]
fn pure_pressing_gives_a_radial_field_with_no_net_shear() {
    let r = renderer();
    // A box corner pressed along its diagonal: a small triangular patch in the pad's middle.
    let corner = nalgebra::Point3::new(0.02, 0.015, 0.0);
    let rot = UnitQuaternion::rotation_between(
        &Vector3::new(1.0, 1.0, -1.0),
        &Vector3::new(0.0, 0.0, -1.0),
    )
    .unwrap();
    let target = Vector3::new(0.001, 0.0005, -0.0015);
    let pose = Isometry3::from_parts(Translation3::from(target - rot * corner.coords), rot);
    let f = render(&r, "cuboid", &pose, &pose, 0);
    assert!(
        f.stats.contact && f.stats.area > 1e-6 && f.stats.area < 2e-5,
        "{:?}",
        f.stats
    );
    let c = f.stats.centroid;
    let mpp = r.cfg.metres_per_pixel();
    let (mut sx, mut sy, mut sabs, mut umax) = (0.0, 0.0, 0.0, 0.0f64);
    let us: Vec<[f64; 2]> = (0..r.n_markers())
        .map(|k| {
            [
                f.markers[2 * k] as f64 - r.ref_markers_px[k][0] as f64,
                f.markers[2 * k + 1] as f64 - r.ref_markers_px[k][1] as f64,
            ]
        })
        .collect();
    for u in &us {
        sx += u[0];
        sy += u[1];
        let n = (u[0] * u[0] + u[1] * u[1]).sqrt();
        sabs += n;
        umax = umax.max(n);
    }
    assert!(umax > 0.5, "the dilation is visible: {umax} px");
    assert!(
        (sx * sx + sy * sy).sqrt() < 0.05 * sabs,
        "net shear {sx}, {sy} vs {sabs}"
    );
    for (k, u) in us.iter().enumerate() {
        let n = (u[0] * u[0] + u[1] * u[1]).sqrt();
        if n > 0.1 * umax {
            let p = r.ref_markers[k];
            let (rx, ry) = (p[0] - c[0], p[1] - c[1]);
            let cos = (u[0] * rx + u[1] * ry) / (n * (rx * rx + ry * ry).sqrt());
            assert!(cos > 0.7, "marker {k} not radial: cos {cos}");
        }
    }
    let _ = mpp;
}

#[test]
fn mirror_symmetric_press_gives_a_mirror_symmetric_field() {
    let r = renderer();
    let pose = side_press(0.0012, 0.0);
    let f = render(&r, "cylinder", &pose, &pose, 0);
    let m = r.n_markers();
    let cx = (r.cfg.image_width as f64 - 1.0) / 2.0;
    for k in 0..m {
        let p = r.ref_markers[k];
        let mirror = (0..m)
            .find(|&j| {
                (r.ref_markers[j][0] + p[0]).abs() < 1e-12
                    && (r.ref_markers[j][1] - p[1]).abs() < 1e-12
            })
            .unwrap();
        let (x, y) = (f.markers[2 * k] as f64, f.markers[2 * k + 1] as f64);
        let (xm, ym) = (
            f.markers[2 * mirror] as f64,
            f.markers[2 * mirror + 1] as f64,
        );
        assert!(
            ((x - cx) + (xm - cx)).abs() < 2e-3 && (y - ym).abs() < 2e-3,
            "{k}/{mirror}"
        );
    }
    // Some markers do move (outward from the strip).
    let moved = (0..m)
        .filter(|&k| (f.markers[2 * k] - r.ref_markers_px[k][0]).abs() > 0.3)
        .count();
    assert!(moved > 20, "{moved}");
}

#[test]
fn coulomb_slip_caps_the_displacement_and_flags_the_frame() {
    let r = renderer();
    let mpp = r.cfg.metres_per_pixel();
    let d = 0.0002;
    let grasp = flat_press(d);
    let limit = r.cfg.friction * r.cfg.stiffness_ratio * d;
    let small = render(
        &r,
        "cuboid",
        &(Isometry3::translation(0.5 * limit, 0.0, 0.0) * grasp),
        &grasp,
        0,
    );
    assert!(!small.stats.slip);
    let big = render(
        &r,
        "cuboid",
        &(Isometry3::translation(3.0 * limit, 0.0, 0.0) * grasp),
        &grasp,
        0,
    );
    assert!(
        big.stats.slip && big.stats.slip_fraction > 0.99,
        "{:?}",
        big.stats
    );
    let base = render(&r, "cuboid", &grasp, &grasp, 0);
    // Slipping gel holds the friction limit: the markers move by mu (E/G) d, not by t.
    let u = disp(&big, &base, r.n_markers() / 2);
    assert!(
        (u[0] - limit / mpp).abs() < 2e-3,
        "{u:?} vs {}",
        limit / mpp
    );
}

#[test]
fn rendering_is_deterministic_for_a_seed() {
    let pose = side_press(0.001, 0.001);
    let a = render(&renderer(), "hexagon", &pose, &pose, 5);
    let b = render(&renderer(), "hexagon", &pose, &pose, 5);
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.markers, b.markers);
    let c = render(
        &Renderer::new(SensorConfig::default(), 4).unwrap(),
        "hexagon",
        &pose,
        &pose,
        5,
    );
    assert_ne!(a.rgb, c.rgb, "another seed gives other noise");
    assert_eq!(a.markers, c.markers, "but the same ground truth");
    let d = render(&renderer(), "hexagon", &pose, &pose, 6);
    assert_ne!(a.rgb, d.rgb, "another frame key gives other noise");
}

#[test]
fn a_reseeded_renderer_renders_what_a_new_one_renders() {
    let pose = side_press(0.001, 0.001);
    let base = Renderer::new(SensorConfig::default(), 4).unwrap();
    let (fresh, reseeded) = (renderer(), base.reseeded(3));
    for key in [5, 6] {
        let (a, b) = (
            render(&fresh, "hexagon", &pose, &pose, key),
            render(&reseeded, "hexagon", &pose, &pose, key),
        );
        assert_eq!(a.rgb, b.rgb, "frame key {key}");
        assert_eq!(a.markers, b.markers);
        assert_eq!((a.depth, a.shear), (b.depth, b.shear));
    }
    let mut r0 = vec![0u8; fresh.frame_len()];
    let mut r1 = vec![0u8; fresh.frame_len()];
    fresh.reference_frame(9, &mut r0);
    reseeded.reference_frame(9, &mut r1);
    assert_eq!(r0, r1);
    base.reference_frame(9, &mut r1);
    assert_ne!(r0, r1, "the base keeps its own noise");
}

#[test]
fn no_contact_frame_is_the_reference_frame() {
    let r = renderer();
    let away = Isometry3::translation(0.0, 0.0, 0.01) * side_press(0.0, 0.0);
    let f = render(&r, "cylinder", &away, &away, 9);
    let mut reference = vec![0u8; r.frame_len()];
    r.reference_frame(9, &mut reference);
    assert!(!f.stats.contact);
    // Exact: without contact the render draws the background and the markers at their rest
    // positions with the code of reference_frame; depth and shear stay unwritten zeros.
    assert_eq!(f.rgb, reference);
    assert!(f.depth.iter().all(|&v| v == 0.0) && f.shear.iter().all(|&v| v == 0.0));
}

#[test]
fn drawn_markers_are_centred_on_their_ground_truth() {
    // No noise and no texture: the only change of the image is the markers.
    let cfg = SensorConfig {
        noise_std: 0.0,
        texture_gain: 0.0,
        ..SensorConfig::default()
    };
    let r = Renderer::new(cfg, 0).unwrap();
    let grasp = flat_press(0.0006);
    let pose = Isometry3::translation(0.000137, -0.000071, 0.0) * grasp;
    let f = render(&r, "cuboid", &pose, &grasp, 0);
    let bg = r.background();
    let w = r.cfg.image_width;
    // Darkness-weighted centroid of each marker relative to the background.
    let mut worst = 0.0f64;
    for k in [0, 37, 150, 151, 222] {
        let (mx, my) = (f.markers[2 * k] as f64, f.markers[2 * k + 1] as f64);
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for y in (my as i64 - 8)..=(my as i64 + 8) {
            for x in (mx as i64 - 12)..=(mx as i64 + 12) {
                let i = (y as usize * w + x as usize) * 3 + 1;
                let a = 1.0 - f.rgb[i] as f64 / bg[i].max(1) as f64;
                if a > 0.05 {
                    sw += a;
                    sx += a * x as f64;
                    sy += a * y as f64;
                }
            }
        }
        let e = ((sx / sw - mx).powi(2) + (sy / sw - my).powi(2)).sqrt();
        worst = worst.max(e);
    }
    assert!(worst < 0.1, "marker centroid error {worst} px");
}

#[test]
fn texture_shows_in_the_image_but_not_in_the_markers() {
    let plain = Renderer::new(
        SensorConfig {
            texture_gain: 0.0,
            ..SensorConfig::default()
        },
        1,
    )
    .unwrap();
    let textured = Renderer::new(SensorConfig::default(), 1).unwrap();
    let pose = side_press(0.001, 0.0);
    let a = render(&plain, "cylinder", &pose, &pose, 0);
    let b = render(&textured, "cylinder", &pose, &pose, 0);
    assert_eq!(a.markers, b.markers);
    let diff: u64 = a
        .rgb
        .iter()
        .zip(&b.rgb)
        .map(|(x, y)| (*x as i64 - *y as i64).unsigned_abs())
        .sum();
    let changed = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
    assert!(changed > 10_000 && diff > 20_000, "{changed} {diff}");
}

#[test]
fn batch_matches_single_frames_and_is_thread_independent() {
    let r = renderer();
    let obj = r.object_index("ellipse").unwrap();
    let grasps = [side_press(0.001, 0.0), side_press(0.0008, 0.001)];
    let poses: Vec<Pose> = (0..6)
        .map(|k| Isometry3::translation(0.0001 * k as f64, 0.0, 0.0) * grasps[k % 2])
        .collect();
    let out = |parallel: bool| {
        let mut rgb = vec![0u8; 6 * r.frame_len()];
        let mut mk = vec![0f32; 6 * r.n_markers() * 2];
        let mut st = vec![FrameStats::default(); 6];
        let outs: Vec<FrameOut<'_>> = rgb
            .chunks_mut(r.frame_len())
            .zip(mk.chunks_mut(r.n_markers() * 2))
            .map(|(rgb, markers)| FrameOut {
                rgb,
                markers,
                depth: None,
                mask: None,
                shear: None,
            })
            .collect();
        r.render_batch(obj, &poses, &grasps, 100, outs, &mut st, parallel);
        (rgb, mk, st)
    };
    let (a, am, ast) = out(true);
    let (b, bm, bst) = out(false);
    assert_eq!(a, b);
    assert_eq!(am, bm);
    assert_eq!(ast, bst);
    let single = render(&r, "ellipse", &poses[3], &grasps[1], 103);
    assert_eq!(&a[3 * r.frame_len()..4 * r.frame_len()], &single.rgb[..]);
}

#[test]
fn a_frame_does_not_depend_on_what_the_scratch_rendered_before() {
    let r = renderer();
    let obj = r.object_index("cylinder").unwrap();
    let a = side_press(0.0012, 0.002);
    let b = Isometry3::translation(0.0003, 0.0, 0.0) * side_press(0.0008, -0.003);
    let frame = |s: &mut contact_sim::Scratch, pose: &Pose| {
        let mut rgb = vec![0u8; r.frame_len()];
        let mut mk = vec![0f32; r.n_markers() * 2];
        r.render_frame(
            obj,
            pose,
            pose,
            1,
            s,
            FrameOut {
                rgb: &mut rgb,
                markers: &mut mk,
                depth: None,
                mask: None,
                shear: None,
            },
        );
        (rgb, mk)
    };
    let fresh = frame(&mut r.scratch(), &b);
    let mut used = r.scratch();
    frame(&mut used, &a);
    assert!(frame(&mut used, &b) == fresh);
}

#[test]
fn a_curved_pad_feels_a_flat_face_as_d_minus_r2_over_2r() {
    let cfg = SensorConfig {
        pad_curvature_radius: 0.05,
        ..SensorConfig::default()
    };
    let r = Renderer::new(cfg, 0).unwrap();
    let f = render(&r, "cuboid", &flat_press(0.0005), &flat_press(0.0005), 0);
    let mut checked = 0;
    for j in 0..r.grid.ny {
        for i in 0..r.grid.nx {
            let (x, y) = r.grid.cell_centre(i, j);
            let expect = (0.0005 - (x * x + y * y) / (2.0 * 0.05)).max(0.0);
            let got = f.depth[j * r.grid.nx + i] as f64;
            assert!(
                (got - expect).abs() < 1e-7 || (expect < 1e-6 && got < 1e-6),
                "({x}, {y}): {got} vs {expect}"
            );
            checked += (expect > 0.0) as usize;
        }
    }
    // The contact is the disc r < sqrt(2 R d) = 7.07 mm.
    let disc = std::f64::consts::PI * 2.0 * 0.05 * 0.0005;
    assert!(
        (f.stats.area - disc).abs() / disc < 0.02 && checked > 1000,
        "{} vs {disc}",
        f.stats.area
    );
}

#[test]
fn single_dot_markers_are_one_blob() {
    let cfg = SensorConfig {
        marker_style: contact_sim::MarkerStyle::Single,
        noise_std: 0.0,
        ..SensorConfig::default()
    };
    let r = Renderer::new(cfg, 0).unwrap();
    let mut rgb = vec![0u8; r.frame_len()];
    r.reference_frame(0, &mut rgb);
    let bg = r.background();
    let w = r.cfg.image_width;
    let p = r.ref_markers_px[150];
    let at = |dx: f64| {
        let i = ((p[1].round() as usize) * w + (p[0] as f64 + dx).round() as usize) * 3 + 1;
        rgb[i] as f64 / bg[i] as f64
    };
    // Darkest at the centre (a double dot is lighter between its dots), light 8 px away.
    assert!(at(0.0) < 0.35 && at(8.0) > 0.95, "{} {}", at(0.0), at(8.0));
    let d = Renderer::new(
        SensorConfig {
            noise_std: 0.0,
            ..SensorConfig::default()
        },
        0,
    )
    .unwrap();
    let mut rgb2 = vec![0u8; d.frame_len()];
    d.reference_frame(0, &mut rgb2);
    let i = ((p[1].round() as usize) * w + p[0].round() as usize) * 3 + 1;
    let j = ((p[1].round() as usize) * w + (p[0] + 4.25).round() as usize) * 3 + 1;
    assert!(
        rgb2[i] > rgb2[j],
        "double dot: the midpoint is lighter than a dot centre"
    );
}

#[test]
fn a_repeated_pose_reuses_the_geometry_and_gives_the_fresh_frame() {
    // The scratch remembers its last frame: the same pose again (new noise) must give exactly
    // what a fresh scratch renders, fields and statistics included; so must a pose that
    // differs by one ulp, or the same pose with another grasp or renderer.
    let r = renderer();
    let r2 = Renderer::new(SensorConfig::default(), 4).unwrap();
    let obj = r.object_index("cuboid").unwrap();
    let pose = Isometry3::translation(0.0003, -0.0002, 0.0) * flat_press(0.0008);
    let grasp = flat_press(0.0008);
    let mut nudged = pose;
    nudged.translation.vector.x = f64::from_bits(pose.translation.vector.x.to_bits() + 1);
    let frame = |r: &Renderer, s: &mut contact_sim::Scratch, pose: &Pose, grasp: &Pose, key| {
        let mut f = Frame {
            rgb: vec![0; r.frame_len()],
            markers: vec![0.0; r.n_markers() * 2],
            depth: vec![0.0; r.grid.nx * r.grid.ny],
            shear: vec![0.0; r.sgrid.nx * r.sgrid.ny * 2],
            stats: FrameStats::default(),
        };
        f.stats = r.render_frame(
            obj,
            pose,
            grasp,
            key,
            s,
            FrameOut {
                rgb: &mut f.rgb,
                markers: &mut f.markers,
                depth: Some(&mut f.depth),
                mask: None,
                shear: Some(&mut f.shear),
            },
        );
        f
    };
    let same = |a: &Frame, b: &Frame| {
        a.rgb == b.rgb
            && a.markers == b.markers
            && a.depth == b.depth
            && a.shear == b.shear
            && a.stats == b.stats
    };
    let mut used = r.scratch();
    let first = frame(&r, &mut used, &pose, &grasp, 1);
    assert!(first.stats.contact);
    for (rr, p, g, key) in [
        (&r, &pose, &grasp, 2),
        (&r, &pose, &grasp, 2),
        (&r, &nudged, &grasp, 3),
        (&r, &nudged, &pose, 3),
        (&r2, &nudged, &pose, 3),
        (&r, &pose, &grasp, 5),
    ] {
        let again = frame(rr, &mut used, p, g, key);
        let fresh = frame(rr, &mut rr.scratch(), p, g, key);
        assert!(same(&again, &fresh), "key {key}");
    }
    // New noise, same picture: the frames differ, the markers and fields do not.
    let again = frame(&r, &mut used, &pose, &grasp, 9);
    assert!(again.rgb != first.rgb);
    assert!(again.markers == first.markers && again.depth == first.depth);
}

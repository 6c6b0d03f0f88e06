"""The simulated GelSlim through the Python API: geometry, shear and rendering against truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tactinsert import _native
from tactinsert.sim.transforms import pose_from_euler, quat_from_euler, quat_mul
from tactinsert.tactile.sensor_model import GelSlimSim, SensorConfig, side_contact_pose

MPP = 0.025 / 640  # metres per pixel of the default config


@pytest.fixture(scope="module")
def sim() -> GelSlimSim:
    return GelSlimSim(seed=1)


def cell_centres(sim: GelSlimSim) -> tuple[np.ndarray, np.ndarray]:
    """Pad coordinates (m) of the depth-grid cell centres."""
    gh, gw = sim.grid_shape
    step = sim.config.grid_step
    h, w = sim.image_size
    x = (np.arange(gw) * step + (step - 1) / 2 - (w - 1) / 2) * MPP
    y = (np.arange(gh) * step + (step - 1) / 2 - (h - 1) / 2) * MPP
    return np.meshgrid(x, y)


def flat(d: float) -> np.ndarray:
    """The cuboid's bottom face (40 x 30 mm, larger than the pad) pressed flat by d."""
    return np.array([0.0, 0.0, -d, 1.0, 0.0, 0.0, 0.0])


def moved(
    pose: np.ndarray, dx: float = 0.0, dy: float = 0.0, phi: float = 0.0, c=(0.0, 0.0)
) -> np.ndarray:
    """``pose`` rotated by phi about the pad normal through pad point c, then shifted."""
    rz = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    p = pose.copy()
    p[:2] = rz @ (pose[:2] - np.asarray(c)) + np.asarray(c) + [dx, dy]
    p[3:] = quat_mul(quat_from_euler(0, 0, phi), pose[3:])
    return p


def test_python_defaults_are_the_rust_defaults() -> None:
    assert SensorConfig().to_native() == _native.default_sensor_config()
    assert SensorConfig().pad_size == (0.025, 0.01875)


def test_flat_face_pressed_d_gives_depth_d_over_its_footprint(sim: GelSlimSim) -> None:
    d = 0.0007
    a = sim.render_one("cylinder", np.array([0.012, 0.0, -d, 1, 0, 0, 0.0]))
    x, y = cell_centres(sim)
    rho = np.hypot(x - 0.012, y)
    depth, mask = a.depth[0, 0], a.contact_mask[0, 0]
    inside, outside = rho < 0.0175 - 2e-4, rho > 0.0175 + 2e-4
    np.testing.assert_allclose(depth[inside], d, atol=1e-7)
    assert mask[inside].all() and not mask[outside].any() and (depth[outside] == 0).all()
    assert a.max_depth[0, 0] == pytest.approx(d, abs=1e-7)
    assert a.normal_force[0, 0] == pytest.approx(2e5 / 0.002 * d * a.contact_area[0, 0], rel=1e-3)


@pytest.mark.parametrize("d", [0.0004, 0.001, 0.0016])
def test_cylinder_side_gives_a_strip_of_width_2_sqrt_2rd(sim: GelSlimSim, d: float) -> None:
    a = sim.render_one("cylinder", side_contact_pose("cylinder", d))
    width = a.contact_mask[0, 0].sum(axis=1) * 4 * MPP
    expect = 2 * np.sqrt(2 * 0.0175 * d - d * d)
    assert np.abs(width - expect).max() <= 4 * MPP * 1.01
    assert a.contact_area[0, 0] == pytest.approx(expect * 0.01875, rel=0.05)


def test_a_rotation_moves_the_patch_where_geometry_says(sim: GelSlimSim) -> None:
    theta = np.radians(25)
    a = sim.render_one("cylinder", side_contact_pose("cylinder", 0.001, x=0.002, theta=theta))
    x, y = cell_centres(sim)
    # The strip's axis passes through (2 mm, 0) with direction (-sin, cos) after rotating by theta.
    dist = (x - 0.002) * np.cos(theta) + y * np.sin(theta)
    half = np.sqrt(2 * 0.0175 * 0.001 - 1e-6)
    mask = a.contact_mask[0, 0]
    assert (np.abs(dist[mask]) <= half + 4 * MPP).all()
    assert mask[np.abs(dist) < half - 4 * MPP].all()


def test_stuck_translation_moves_the_markers_by_t(sim: GelSlimSim) -> None:
    grasp = flat(0.0006)
    t = (0.00035, -0.0002)
    base = sim.render_one("cuboid", grasp)
    a = sim.render_one("cuboid", moved(grasp, *t), grasp)
    u = a.markers[0, 0] - base.markers[0, 0]
    np.testing.assert_allclose(u, np.broadcast_to(np.array(t) / MPP, u.shape), atol=2e-3)
    assert not a.slip[0, 0]


def test_in_plane_rotation_is_a_rotation_field_about_the_right_centre(sim: GelSlimSim) -> None:
    grasp = flat(0.0006)
    c, phi = (-0.003, 0.002), np.radians(1.2)
    base = sim.render_one("cuboid", grasp)
    a = sim.render_one("cuboid", moved(grasp, phi=phi, c=c), grasp)
    u = (a.markers[0, 0] - base.markers[0, 0]).astype(np.float64) * MPP
    p = (sim.reference_markers.astype(np.float64) - [319.5, 239.5]) * MPP
    r = p - c
    expect = (
        np.stack(
            [
                np.cos(phi) * r[:, 0] - np.sin(phi) * r[:, 1],
                np.sin(phi) * r[:, 0] + np.cos(phi) * r[:, 1],
            ],
            1,
        )
        - r
    )
    np.testing.assert_allclose(u, expect, atol=2e-3 * MPP)
    # The fixed point of the field is the rotation centre (least squares on u = A p + b).
    design = np.column_stack([p, np.ones(len(p))])
    coef, *_ = np.linalg.lstsq(design, u, rcond=None)
    centre = np.linalg.solve(coef[:2].T, -coef[2])
    np.testing.assert_allclose(centre, c, atol=1e-5)


def test_pure_pressing_is_radial_with_no_net_shear(sim: GelSlimSim) -> None:
    # The charger's rounded vertical edge pressed flat-on gives a compact patch; press and
    # release without any in-plane motion.
    pose = side_contact_pose("small_bottle", 0.0015, x=0.001, theta=np.radians(90))
    a = sim.render_one("small_bottle", pose)
    u = (a.markers[0, 0] - a.reference_markers).astype(np.float64)
    n = np.linalg.norm(u, axis=1)
    assert n.max() > 0.5
    assert np.linalg.norm(u.sum(0)) < 0.05 * n.sum()
    # Markers move away from the strip's axis (the line y = 0 after the 90 deg rotation).
    p = (a.reference_markers - [319.5, 239.5]).astype(np.float64)
    big = n > 0.2 * n.max()
    assert (np.sign(u[big, 1]) == np.sign(p[big, 1])).all()


def test_mirror_symmetry(sim: GelSlimSim) -> None:
    a = sim.render_one("hexagon", side_contact_pose("hexagon", 0.001, spin=np.pi / 2))
    m = a.markers[0, 0].astype(np.float64) - [319.5, 239.5]
    ref = a.reference_markers.astype(np.float64) - [319.5, 239.5]
    for k in range(len(ref)):
        j = np.flatnonzero(
            (np.abs(ref[:, 0] + ref[k, 0]) < 1e-3) & (np.abs(ref[:, 1] - ref[k, 1]) < 1e-3)
        )[0]
        assert m[k, 0] == pytest.approx(-m[j, 0], abs=2e-3) and m[k, 1] == pytest.approx(
            m[j, 1], abs=2e-3
        )
    assert np.abs(m - ref).max() > 0.3


def test_coulomb_slip_flag(sim: GelSlimSim) -> None:
    grasp = flat(0.0002)
    limit = 1.0 * 3.0 * 0.0002
    ok = sim.render_one("cuboid", moved(grasp, 0.5 * limit), grasp)
    slipped = sim.render_one("cuboid", moved(grasp, 2.0 * limit), grasp)
    assert not ok.slip[0, 0] and ok.slip_fraction[0, 0] == 0
    assert slipped.slip[0, 0] and slipped.slip_fraction[0, 0] > 0.99


def test_batch_acquisition_into_a_preallocated_array(sim: GelSlimSim) -> None:
    f, p = 5, 2
    g = np.stack(
        [side_contact_pose("ellipse", 0.001), side_contact_pose("ellipse", 0.0008, x=0.001)]
    )
    poses = np.stack([np.stack([moved(g[k], 0.0, 5e-5 * i) for k in range(p)]) for i in range(f)])
    out = np.zeros((f, p, 480, 640, 3), np.uint8)
    acq = sim.render("ellipse", poses, g, out=out)
    assert acq.rgb is out and out.any()
    assert acq.markers.shape == (f, p, sim.n_markers, 2) and acq.markers.dtype == np.float32
    assert acq.contact.all() and acq.slip.shape == (f, p) and acq.depth is None
    one = sim.render("ellipse", poses[3:4, 1:2], g[1:2], fields=True)
    # One frame against the same frame of a batch: marker pixels <= 640 in float32 from float64
    # geometry, atol = 4 ulps at 640 px = 4 * 640 * eps32.
    np.testing.assert_allclose(
        one.markers[0, 0], acq.markers[3, 1], rtol=0, atol=4 * 640 * np.finfo(np.float32).eps
    )
    np.testing.assert_array_equal(one.depth[0, 0] > 0, one.contact_mask[0, 0])
    serial = sim.render("ellipse", poses, g, parallel=False, noise_key=acq.meta["noise_key"])
    # The same per-frame kernel, on one thread or several: exact.
    np.testing.assert_array_equal(serial.rgb, acq.rgb)


def test_determinism_for_a_seed() -> None:
    pose = side_contact_pose("charger", 0.001, theta=0.2)
    a = GelSlimSim(seed=7).render_one("charger", pose).rgb
    b = GelSlimSim(seed=7).render_one("charger", pose).rgb
    c = GelSlimSim(seed=8).render_one("charger", pose).rgb
    np.testing.assert_array_equal(a, b)
    assert (a != c).any()
    s = GelSlimSim(seed=7)
    first, second = s.render_one("charger", pose).rgb, s.render_one("charger", pose).rgb
    assert (first != second).any(), "each call draws new noise"
    np.testing.assert_array_equal(first, a)


def test_a_reseeded_sim_renders_what_a_new_one_renders() -> None:
    pose = side_contact_pose("charger", 0.001, theta=0.2)
    fresh, reseeded = GelSlimSim(seed=7), GelSlimSim(seed=8).reseeded(7)
    assert reseeded.seed == 7 and reseeded.config == fresh.config
    a, b = fresh.render_one("charger", pose), reseeded.render_one("charger", pose)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.markers, b.markers)
    np.testing.assert_array_equal(a.shear, b.shear)
    np.testing.assert_array_equal(fresh.reference_frame(3), reseeded.reference_frame(3))
    np.testing.assert_array_equal(fresh.reference_markers, reseeded.reference_markers)


def test_texture_is_in_the_rgb_not_in_the_markers() -> None:
    pose = side_contact_pose("cylinder", 0.001)
    plain = GelSlimSim(dataclasses.replace(SensorConfig(), texture_gain=0.0)).render_one(
        "cylinder", pose
    )
    tex = GelSlimSim(SensorConfig()).render_one("cylinder", pose)
    np.testing.assert_array_equal(plain.markers, tex.markers)
    diff = np.abs(plain.rgb.astype(int) - tex.rgb.astype(int))
    mask = np.kron(tex.contact_mask[0, 0], np.ones((4, 4), bool))
    assert diff[0, 0][mask].mean() > 3 * diff[0, 0][~mask].mean() + 0.5


def test_randomized_configs_are_reproducible_and_render() -> None:
    a = SensorConfig.randomized(np.random.default_rng(3))
    b = SensorConfig.randomized(np.random.default_rng(3))
    assert a == b and a != SensorConfig()
    assert 1.0 <= a.noise_std <= 4.0 and 0.7 <= a.friction <= 1.3
    frame = GelSlimSim(a).reference_frame()
    assert frame.shape == (480, 640, 3) and frame.std() > 10


def test_reference_frame_looks_like_a_gelslim() -> None:
    sim = GelSlimSim()
    f = sim.reference_frame().astype(np.float64)
    h, w = 480, 640
    # Vignetting: the corners are darker than the centre; three lights from different sides.
    centre = f[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].mean()
    assert f[:40, :40].mean() < 0.7 * centre and f[-40:, -40:].mean() < centre
    red_side = f[-120:, -200:, 0].mean() - f[-120:, -200:, 2].mean()
    blue_side = f[:120, -200:, 2].mean() - f[:120, -200:, 0].mean()
    green_side = f[h // 3 : 2 * h // 3, :150, 1].mean() - f[h // 3 : 2 * h // 3, :150, 0].mean()
    assert red_side > 10 and blue_side > 30 and green_side > 30
    # Double-dot markers: each reference marker sits between two dark dots.
    g = f[..., 1]
    for x, y in sim.reference_markers[::37]:
        xi, yi = int(round(x)), int(round(y))
        assert g[yi, xi - 4] < g[yi, xi] - 5 and g[yi, xi + 4] < g[yi, xi] - 5


# --- bindings: validation errors name the argument ----------------------------------------------


def _args(sim: GelSlimSim, f: int = 1, p: int = 1) -> dict:
    return dict(
        object="cuboid",
        poses=np.tile(flat(0.0005), (f, p, 1)),
        grasp_poses=np.tile(flat(0.0005), (p, 1)),
        key_base=0,
        rgb_out=np.zeros((f, p, 480, 640, 3), np.uint8),
        markers_out=np.zeros((f, p, sim.n_markers, 2), np.float32),
        stats_out=np.zeros((f, p, 8)),
    )


@pytest.mark.parametrize(
    ("key", "value", "exc", "match"),
    [
        (
            "poses",
            np.zeros((1, 1, 7), np.float32),
            TypeError,
            "poses: expected a numpy array of float64",
        ),
        ("poses", [[0.0] * 7], TypeError, "poses"),
        ("poses", np.zeros((1, 1, 6)), ValueError, r"poses: expected shape"),
        ("poses", np.full((1, 1, 7), np.nan), ValueError, "poses: expected finite"),
        ("poses", np.zeros((1, 1, 7)), ValueError, r"poses\[0\]: .*quaternion"),
        (
            "poses",
            np.tile(flat(0.0005), (1, 1, 2))[..., ::2],
            ValueError,
            "poses: expected a C-contiguous",
        ),
        ("grasp_poses", np.zeros((2, 7)), ValueError, "grasp_poses: expected shape"),
        (
            "rgb_out",
            np.zeros((1, 1, 480, 640, 3), np.float32),
            TypeError,
            "rgb_out: expected a numpy array of uint8",
        ),
        ("rgb_out", np.zeros((1, 1, 480, 640, 4), np.uint8), ValueError, "rgb_out: expected shape"),
        ("markers_out", np.zeros((1, 1, 3, 2), np.float32), ValueError, "markers_out"),
        ("stats_out", np.zeros((1, 1, 8), np.float32), TypeError, "stats_out"),
        ("object", "teapot", ValueError, "object: unknown object"),
    ],
)
def test_native_render_validates_its_arguments(sim: GelSlimSim, key, value, exc, match) -> None:
    kw = _args(sim)
    kw[key] = value
    with pytest.raises(exc, match=match):
        sim._r.render(**kw)


def test_native_render_rejects_read_only_and_aliased_outputs(sim: GelSlimSim) -> None:
    kw = _args(sim)
    kw["rgb_out"].setflags(write=False)
    with pytest.raises(ValueError, match="rgb_out"):
        sim._r.render(**kw)
    kw = _args(sim)
    kw["depth_out"] = np.zeros((1, 1, 120, 160), np.float32)
    kw["shear_out"] = np.zeros((1, 1, 30, 40, 2), np.float32)
    kw["mask_out"] = np.zeros((1, 1, 119, 160), np.uint8)
    with pytest.raises(ValueError, match="mask_out"):
        sim._r.render(**kw)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="unknown key"):
        _native.GelSlimRenderer({"not_a_key": 1.0})
    with pytest.raises(ValueError, match="grid_step"):
        GelSlimSim(dataclasses.replace(SensorConfig(), grid_step=7))
    with pytest.raises(ValueError, match="square"):
        GelSlimSim(dataclasses.replace(SensorConfig(), pad_size=(0.025, 0.02)))
    with pytest.raises(TypeError, match="marker_style"):
        _native.GelSlimRenderer({"marker_style": 3})
    with pytest.raises(ValueError, match="friction"):
        GelSlimSim(dataclasses.replace(SensorConfig(), friction=float("nan")))


def test_python_layer_checks(sim: GelSlimSim) -> None:
    with pytest.raises(ValueError, match="poses"):
        sim.render("cuboid", np.zeros((2, 7)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match="grasp_poses"):
        sim.render("cuboid", np.tile(flat(0.001), (1, 2, 1)), np.tile(flat(0.001), (1, 1)))
    with pytest.raises(ValueError, match="valid names"):
        sim.render("teapot", np.tile(flat(0.001), (1, 1, 1)), np.tile(flat(0.001), (1, 1)))
    with pytest.raises(ValueError, match="out"):
        sim.render(
            "cuboid",
            np.tile(flat(0.001), (1, 1, 1)),
            np.tile(flat(0.001), (1, 1)),
            out=np.zeros((1, 1, 48, 64, 3), np.uint8),
        )


def test_out_must_be_contiguous_and_writeable(sim: GelSlimSim) -> None:
    poses, grasp = np.tile(flat(0.001), (1, 1, 1)), np.tile(flat(0.001), (1, 1))
    strided = np.zeros((1, 1, 480, 640, 6), np.uint8)[..., ::2]
    with pytest.raises(ValueError, match="out: expected a writeable C-contiguous"):
        sim.render("cuboid", poses, grasp, out=strided)
    with pytest.raises(TypeError, match="out"):
        sim.render("cuboid", poses, grasp, out=np.zeros((1, 1, 480, 640, 3), np.float32))


def test_pose_helpers() -> None:
    p = pose_from_euler(0.01, 0.02, 0.03, 0.1, -0.2, 0.3)
    assert p.shape == (7,) and np.linalg.norm(p[3:]) == pytest.approx(1.0)
    q = side_contact_pose("cuboid", 0.001)
    # Pressed 1 mm: the lowest vertex is 1 mm below the gel.
    from tactinsert.sim.objects import mesh
    from tactinsert.sim.transforms import quat_to_matrix

    v, _ = mesh("cuboid")
    z = (v @ quat_to_matrix(q[3:]).T)[:, 2] + q[2]
    assert z.min() == pytest.approx(-0.001)

"""Benchmark of the GelSlim renderer: ours (Rust, contact_sim) beside a plain numpy
implementation of the same model, the way the Python renderers of Taxim and FOTS work
(full-resolution height map, np.gradient normals, per-pixel shading, a Python loop over markers).

Run: ``.venv/bin/python benches/bench_contact_sim.py [--frames N] [--env-attempts N] [--hash]``.
The last printed line is one JSON object. ``--hash`` only prints the SHA-256 of a fixed set of
frames and their ground truth, to check that a speed-up changed no output.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from tactinsert.sim.objects import get_object, mesh
from tactinsert.sim.transforms import quat_to_matrix
from tactinsert.tactile.sensor_model import GelSlimSim, SensorConfig, side_contact_pose

OBJECT = "cylinder"


def scenario(f: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """An acquisition: the cylinder pressed 1 mm by its side, shifting 0.3 mm and turning 2 deg."""
    grasp = np.stack([side_contact_pose(OBJECT, 0.001, x=0.001 * k) for k in range(p)])
    poses = np.stack(
        [
            np.stack(
                [
                    side_contact_pose(
                        OBJECT,
                        0.001 + 1e-4 * i / f,
                        0.001 * k + 3e-4 * i / f,
                        0.0,
                        np.radians(2) * i / f,
                    )
                    for k in range(p)
                ]
            )
            for i in range(f)
        ]
    )
    return poses, grasp


class NumpyRenderer:
    """The same sensor model in plain numpy at full resolution (the baseline)."""

    def __init__(self, cfg: SensorConfig, sim: GelSlimSim, seed: int = 0) -> None:
        self.cfg = cfg
        self.h, self.w = cfg.image_size
        self.mpp = cfg.pad_size[0] / self.w
        xs = (np.arange(self.w) - (self.w - 1) / 2) * self.mpp
        ys = (np.arange(self.h) - (self.h - 1) / 2) * self.mpp
        self.x, self.y = np.meshgrid(xs, ys)
        self.background = sim.background().astype(np.float64)
        self.ref_markers = sim.reference_markers.astype(np.float64)
        rng = np.random.default_rng(seed)
        self.noise = rng.normal(0, cfg.noise_std, (97, self.w + 61, 3))
        hd = np.hypot(self.w, self.h) / 2
        xn = (np.arange(self.w)[None] - (self.w - 1) / 2) / hd
        yn = (np.arange(self.h)[:, None] - (self.h - 1) / 2) / hd
        vig = np.clip(1 - cfg.vignette * (xn**2 + yn**2), 0, None) ** 2
        el = np.radians(cfg.light_elevation_deg)
        self.lights = []
        for c, g, az in zip(cfg.light_colors, cfg.light_gains, cfg.light_azimuth_deg, strict=True):
            a = np.radians(az)
            s = (
                vig
                * g
                * np.exp(
                    -(
                        (xn - cfg.light_distance * np.cos(a)) ** 2
                        + (yn - cfg.light_distance * np.sin(a)) ** 2
                    )
                    / (2 * cfg.light_spread**2)
                )
            )
            self.lights.append(
                (
                    np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)]),
                    np.array(c),
                    s,
                )
            )
        sigma = cfg.gel_blur / self.mpp
        k = np.arange(-int(2.5 * sigma) - 1, int(2.5 * sigma) + 2)
        self.blur = np.exp(-(k**2) / (2 * sigma**2))
        self.blur /= self.blur.sum()
        self.spec = get_object(OBJECT)

    def _conv(self, a: np.ndarray, axis: int) -> np.ndarray:
        out = np.zeros_like(a)
        r = len(self.blur) // 2
        pad = np.pad(a, [(r, r) if ax == axis else (0, 0) for ax in range(2)], mode="edge")
        for i, wgt in enumerate(self.blur):
            out += wgt * (pad[i : i + a.shape[0]] if axis == 0 else pad[:, i : i + a.shape[1]])
        return out

    def render(
        self, pose: np.ndarray, grasp: np.ndarray, key: int
    ) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.cfg
        v, f = mesh(OBJECT)
        rot = quat_to_matrix(pose[3:])
        pv = v @ rot.T + pose[:3]
        a, b, c = pv[f[:, 0]], pv[f[:, 1]], pv[f[:, 2]]
        n = np.cross(b - a, c - a)
        lower = (n[:, 2] < -1e-12) & (np.minimum(np.minimum(a[:, 2], b[:, 2]), c[:, 2]) < 0)
        # Lower surface of a convex body: the max over its downward faces' planes.
        na, pa = n[lower], a[lower]
        z = np.full((self.h, self.w), -np.inf)
        for nk, pk in zip(na, pa, strict=True):
            z = np.maximum(z, pk[2] - (nk[0] * (self.x - pk[0]) + nk[1] * (self.y - pk[1])) / nk[2])
        depth = np.clip(-z, 0, None)
        contact = depth > 0
        # Texture inside the contact (object frame), knurl as in contact_sim.
        pts = np.stack([self.x[contact], self.y[contact], z[contact]], 1) - pose[:3]
        po = pts @ rot * 1e3
        s = po[:, 0] + po[:, 1]

        def wave(t: np.ndarray) -> np.ndarray:
            tri = 4 * np.abs(t - np.floor(t) - 0.5) - 1
            return tri * (1.5 - 0.5 * tri * tri)

        tex = self.spec.texture_amplitude * np.clip(
            0.5 + 0.25 * (wave((s + po[:, 2]) / 1.2) + wave((s - po[:, 2]) / 1.2)), 0, 1
        )
        height = self._conv(self._conv(depth, 0), 1)
        height[contact] += tex * cfg.texture_gain * np.minimum(depth[contact] / 5e-5, 1)
        gy, gx = np.gradient(height, self.mpp)
        nn = 1 / np.sqrt(gx * gx + gy * gy + 1)
        img = self.background.copy()
        for ld, col, spot in self.lights:
            shade = np.clip((gx * ld[0] + gy * ld[1] + ld[2]) * nn, 0, None) / ld[2]
            lin = (shade - 1) * cfg.shading_gain
            e = spot * lin / (1 + np.abs(lin) / cfg.shading_limit)
            img += e[..., None] * col
        oy, ox = key % 97, (key * 7) % 61
        img += np.take(self.noise, np.arange(oy, oy + self.h) % 97, axis=0)[:, ox : ox + self.w]
        # Shear (stick, Coulomb cap, exponential decay outside, dilation), at the markers.
        rg = quat_to_matrix(grasp[3:])
        rt = rot @ rg.T
        tt = pose[:3] - rt @ grasp[:3]
        p = (self.ref_markers - [(self.w - 1) / 2, (self.h - 1) / 2]) * self.mpp
        u_stick = p @ (rt[:2, :2] - np.eye(2)).T + tt[:2]
        limit = cfg.friction * cfg.stiffness_ratio
        ci = np.clip(np.round(self.ref_markers).astype(int), 0, [self.w - 1, self.h - 1])
        d_m = depth[ci[:, 1], ci[:, 0]]
        norm = np.linalg.norm(u_stick, axis=1)
        cap = np.where(norm > limit * d_m, limit * d_m / np.maximum(norm, 1e-12), 1.0)
        cpts = np.stack([self.x[contact], self.y[contact]], 1)[::97]
        dist = (
            np.sqrt(((p[:, None] - cpts[None]) ** 2).sum(-1)).min(1)
            if len(cpts)
            else np.full(len(p), np.inf)
        )
        u = np.where(
            (d_m > 0)[:, None],
            u_stick * cap[:, None],
            u_stick * np.exp(-dist / cfg.shear_decay)[:, None],
        )
        sig = cfg.dilation_sigma / self.mpp
        kk = np.arange(-int(3 * sig), int(3 * sig) + 1)
        save = self.blur
        self.blur = np.exp(-(kk**2) / (2 * sig**2))
        self.blur /= self.blur.sum()
        bd = self._conv(self._conv(depth, 0), 1)
        self.blur = save
        dgy, dgx = np.gradient(bd, self.mpp)
        u += (
            -cfg.dilation_gain
            * cfg.dilation_sigma
            * np.stack([dgx[ci[:, 1], ci[:, 0]], dgy[ci[:, 1], ci[:, 0]]], 1)
        )
        pos = self.ref_markers + u / self.mpp
        # Markers: one anti-aliased double dot per marker, a Python loop (as FOTS/Taxim do).
        r0, edge, half = cfg.marker_dot_radius, cfg.marker_edge, cfg.marker_dot_spacing / 2
        for mx, my in pos:
            x0, x1 = int(mx) - 14, int(mx) + 15
            y0, y1 = int(my) - 8, int(my) + 9
            yy, xx = np.mgrid[max(y0, 0) : min(y1, self.h), max(x0, 0) : min(x1, self.w)]
            alpha = np.zeros(xx.shape)
            for sx in (-half, half):
                t = np.clip((r0 + edge / 2 - np.hypot(xx - mx - sx, yy - my)) / edge, 0, 1)
                alpha = np.maximum(alpha, t * t * (3 - 2 * t))
            img[yy, xx] *= (1 - cfg.marker_darkness * alpha)[..., None]
        return np.clip(img + 0.5, 0, 255).astype(np.uint8), pos.astype(np.float32)


def frames_hash() -> str:
    """SHA-256 of rendered frames and their ground truth over 8 objects x 6 poses x 4 configs,
    serial and parallel: a speed-up that keeps it changed no output."""
    import hashlib

    from tactinsert.sim.objects import all_objects
    from tactinsert.sim.transforms import pose_from_euler

    cfgs = [
        SensorConfig(),
        SensorConfig(pad_curvature_radius=0.05, noise_std=0.0),
        SensorConfig.randomized(np.random.default_rng(3)),
        SensorConfig(marker_style="single", grid_step=8, shear_step=16),
    ]
    h = hashlib.sha256()
    for cfg in cfgs:
        sim = GelSlimSim(cfg, seed=5)
        for o in all_objects():
            name = o.name
            ps = np.stack(
                [
                    side_contact_pose(name, 0.001),
                    side_contact_pose(name, 0.0007, x=0.002, theta=np.radians(20)),
                    side_contact_pose(
                        name, 0.0012, x=-0.001, y=0.001, theta=np.radians(-5), spin=0.4
                    ),
                    pose_from_euler(0.002, -0.001, -0.0008, 0.0, 0.0, 0.3),
                    pose_from_euler(0.004, 0.001, -0.0005, 0.15, -0.1, 0.2),
                    side_contact_pose(name, -0.001),
                ]
            )
            g = ps.copy()
            g[:, 0] -= 3e-4
            g[:, 1] += 2e-4
            for par in (False, True):
                a = sim.render(name, ps[:, None], g[:1], fields=True, noise_key=11, parallel=par)
                hh = hashlib.sha256()
                for arr in (
                    a.rgb,
                    a.markers,
                    a.contact_area,
                    a.contact_centroid,
                    a.normal_force,
                    a.slip_fraction,
                    a.depth,
                    a.contact_mask,
                    a.shear,
                ):
                    hh.update(np.ascontiguousarray(arr).tobytes())
                h.update(hh.digest())
    return h.hexdigest()


def env_render_cpu(attempts: int) -> dict[str, float]:
    """Time of the renders inside ``InsertionEnv.step`` (hole env, flow, random actions): the
    env's own poses (mostly the grasped face over the whole pad), configs and call pattern. The
    env renders and tracks each frame in one pass (``GelSlimSim.render_and_track``, one thread);
    the renderer's share is what that call reports as ``render_s`` (timed around each frame)."""
    from tactinsert.envs.insertion import InsertionEnv

    calls: list[tuple[int, float]] = []
    orig = GelSlimSim.render_and_track

    def timed(self, object_name, poses, *args, **kw):  # type: ignore[no-untyped-def]
        acq, tracks = orig(self, object_name, poses, *args, **kw)
        n = int(np.asarray(poses).shape[0] * np.asarray(poses).shape[1])
        calls.append((n, float(acq.meta["render_s"])))
        return acq, tracks

    GelSlimSim.render_and_track = timed  # type: ignore[method-assign]
    try:
        env = InsertionEnv(env="hole", obs_mode="flow", inserted_start="report")
        rng = np.random.default_rng(0)
        done = env.reset(seed=0)[1]["done_at_reset"]
        calls.clear()
        for _ in range(attempts):
            if done:
                done = env.reset()[1]["done_at_reset"]
            else:
                _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
                done = term or trunc
    finally:
        GelSlimSim.render_and_track = orig  # type: ignore[method-assign]
    if not calls:
        raise RuntimeError("the env made no acquisition (every step out of bounds?)")
    ms = 1e3 * float(np.mean([c for _, c in calls]))
    frames = calls[0][0]
    print(
        f"env (hole, flow, {attempts} attempts): render {ms:.1f} ms per attempt "
        f"({frames} frames), {ms / frames:.3f} ms/frame"
    )
    return {
        "env_render_cpu_ms_per_attempt": round(ms, 2),
        "env_render_cpu_ms_per_frame": round(ms / frames, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=30, help="frames per sensor of the acquisition")
    ap.add_argument("--repeats", type=int, default=10, help="timed repeats of our renderer")
    ap.add_argument(
        "--baseline-frames", type=int, default=6, help="frames rendered by the baseline"
    )
    ap.add_argument(
        "--env-attempts",
        type=int,
        default=0,
        help="also time the renders of N attempts of the insertion env (hole, flow, one thread)",
    )
    ap.add_argument(
        "--hash", action="store_true", help="print the SHA-256 of a set of frames and stop"
    )
    args = ap.parse_args()
    if args.hash:
        print(json.dumps({"frames_sha256": frames_hash()}))
        return
    env_fig = env_render_cpu(args.env_attempts) if args.env_attempts > 0 else {}
    cfg = SensorConfig()
    sim = GelSlimSim(cfg, seed=0)
    poses, grasp = scenario(args.frames, 2)
    n = poses.shape[0] * poses.shape[1]
    out = np.empty((args.frames, 2, 480, 640, 3), np.uint8)
    sim.render(OBJECT, poses, grasp, out=out)  # warm-up
    # One core: the serial path. Wall time and this process's CPU time are both measured; on a
    # shared machine the CPU time (frames per CPU-second) is the per-core figure.
    t, c = time.perf_counter(), time.process_time()
    for _ in range(args.repeats):
        sim.render(OBJECT, poses, grasp, out=out, parallel=False)
    serial_s = (time.perf_counter() - t) / args.repeats
    serial_cpu = (time.process_time() - c) / args.repeats
    t = time.perf_counter()
    for _ in range(args.repeats):
        acq = sim.render(OBJECT, poses, grasp, out=out, parallel=True)
    parallel_s = (time.perf_counter() - t) / args.repeats
    fps_core = n / serial_cpu
    print(
        f"ours, one core: {1e3 * serial_cpu / n:.3f} CPU-ms/frame = {fps_core:.0f} frames per CPU-second "
        f"(wall {1e3 * serial_s / n:.3f} ms/frame = {n / serial_s:.0f} frames/s)"
    )
    print(
        f"ours, acquisition {args.frames} frames x 2 sensors: {1e3 * serial_s:.1f} ms on one core, "
        f"{1e3 * parallel_s:.1f} ms on {os.cpu_count()} cores (rayon)"
    )
    print(
        f"contact area {1e6 * acq.contact_area.mean():.1f} mm^2 (pad 469 mm^2), markers {sim.n_markers}"
    )
    # More contact sizes: the cuboid's face over the whole pad (the insertion env's usual frame:
    # the grasped face covers the gel), a small patch (the hexagon's edge pressed 0.3 mm) and no
    # contact. Every frame's pose differs (by 0.1 um steps at least): a repeated pose reuses the
    # renderer's geometry, which the last figure ("repeated_pose": the strip's first frame 60
    # times) measures on its own.
    extra = {}
    out2 = np.empty_like(out)
    f = args.frames
    moving = {
        "full_pad": (
            "cuboid",
            np.stack(
                [
                    np.stack(
                        [
                            side_contact_pose(
                                "cuboid",
                                0.0004 + 2e-5 * i / f,
                                3e-4 * i / f,
                                0.0,
                                np.radians(1 + k + i / f),
                            )
                            for k in range(2)
                        ]
                    )
                    for i in range(f)
                ]
            ),
        ),
        "small_patch": (
            "hexagon",
            np.stack(
                [
                    np.tile(
                        side_contact_pose("hexagon", 0.0003, x=1e-7 * i, theta=np.radians(20)),
                        (2, 1),
                    )
                    for i in range(f)
                ]
            ),
        ),
        "no_contact": (
            "hexagon",
            np.stack(
                [
                    np.tile(side_contact_pose("hexagon", -0.001, x=1e-7 * i), (2, 1))
                    for i in range(f)
                ]
            ),
        ),
        "repeated_pose": (OBJECT, np.tile(poses[0], (f, 1, 1))),
    }
    for label, (obj, ps) in moving.items():
        c = time.process_time()
        for _ in range(args.repeats):
            a2 = sim.render(obj, ps, ps[0], out=out2, parallel=False)
        cpu = (time.process_time() - c) / args.repeats / n
        extra[label] = (round(1 / cpu, 1), round(1e6 * float(a2.contact_area.mean()), 2))
        print(
            f"ours, one core, {label} ({obj}, {extra[label][1]} mm^2): {1e3 * cpu:.3f} CPU-ms/frame "
            f"= {1 / cpu:.0f} frames per CPU-second, acquisition {1e3 * cpu * n:.1f} CPU-ms"
        )
    base = NumpyRenderer(cfg, sim)
    k = min(args.baseline_frames, args.frames)
    t, c = time.perf_counter(), time.process_time()
    imgs, mks = [], []
    for i in range(k):
        img, mk = base.render(poses[i, 0], grasp[0], i)
        imgs.append(img)
        mks.append(mk)
    base_s = (time.perf_counter() - t) / k
    base_cpu = (time.process_time() - c) / k
    base_fps = 1 / base_cpu
    diff = np.abs(np.stack(imgs).astype(int) - acq.rgb[:k, 0].astype(int)).mean()
    mdiff = np.abs(np.stack(mks) - acq.markers[:k, 0]).mean()
    print(
        f"numpy baseline: {1e3 * base_cpu:.1f} CPU-ms/frame = {base_fps:.2f} frames per CPU-second "
        f"(wall {1e3 * base_s:.1f} ms/frame) "
        f"(same model: mean |RGB diff| {diff:.2f} levels, mean marker diff {mdiff:.3f} px)"
    )
    print(f"speedup (one core vs numpy, CPU time): {fps_core / base_fps:.0f}x")
    print(
        json.dumps(
            {
                "render_fps_per_core": round(fps_core, 1),
                "render_cpu_ms_per_frame": round(1e3 * serial_cpu / n, 4),
                "render_wall_fps_one_core": round(n / serial_s, 1),
                "acquisition_ms": round(1e3 * parallel_s, 2),
                "acquisition_ms_one_core": round(1e3 * serial_s, 2),
                "acquisition_cpu_ms_one_core": round(1e3 * serial_cpu, 2),
                "acquisition_frames": n,
                "baseline_render_fps": round(base_fps, 2),
                "speedup_vs_baseline": round(fps_core / base_fps, 1),
                "baseline_mean_abs_rgb_diff": round(float(diff), 3),
                "baseline_mean_marker_diff_px": round(float(mdiff), 4),
                "render_fps_per_core_full_pad": extra["full_pad"][0],
                "acquisition_cpu_ms_one_core_full_pad": round(1e3 * n / extra["full_pad"][0], 2),
                "render_fps_per_core_small_patch": extra["small_patch"][0],
                "render_fps_per_core_no_contact": extra["no_contact"][0],
                "render_fps_per_core_repeated_pose": extra["repeated_pose"][0],
                **env_fig,
                "cores": os.cpu_count(),
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()

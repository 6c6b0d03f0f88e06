"""The robot behind a small interface, and its MuJoCo implementation.

A ``Robot`` grasps an object (with the grasp variations of the paper: height, force, in-grasp
pose noise), moves it above the target at a planar pose, and descends for one insertion attempt,
returning what happened during the contact window: the object's pose in each finger pad's frame
at the tactile frame times, the wrist force/torque stream, and (for a simulator) the truth.
Real hardware implements the same methods; the truth fields are then ``None``.

``MujocoRobot`` simulates only the descent (the free lift and move are teleports): the hand is a
mocap body driven down at ``DescentConfig.speed``; the object follows through the compliant
grasp of ``tactinsert.sim.scenes``. Its truth: the attempt inserted when, at the end of the descent,
the object's bottom outline (the catalogue footprint at its final 3-D pose, projected on the
table) lies within the fixture's free region (``scenes.free_region``, up to
``DescentConfig.entry_tolerance``) and its bottom reached ``DescentConfig.insert_depth`` below
the fixture top: an object that misses the fixture and drops beside it is not inserted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tactinsert.sim import objects, scenes
from tactinsert.sim.transforms import mat_to_quat, pose7, quat_to_matrix, rot_y, rot_z, transform

# Pad frames in the hand frame (rotation part): +z is the gel's outward normal toward the
# object, +x along image columns, +y along image rows (pointing down, world -z, in both).
PAD_ROTATIONS = (
    np.array(
        [[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]]
    ).T,  # pad 0 at +y: x=-X, y=-Z, z=-Y
    np.array(
        [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    ).T,  # pad 1 at -y: x=+X, y=-Z, z=+Y
)


# ---------------------------------------------------------------- data of the interface


@dataclass(frozen=True)
class Grasp:
    """One grasp: where the pads hold the object and how hard (the paper's grasp variations)."""

    force: float = 10.0  # N, squeezing force of the jaw
    height_offset: float = 0.0  # m, pads above the object's nominal grasp height
    x_offset: float = 0.0  # m, pads' centre along the hand x axis, in the object frame
    tilt: float = 0.0  # rad, object rotation about the pads' normal (in-plane grasp noise)


@dataclass(frozen=True)
class GraspVariation:
    """Ranges of the per-episode grasp variations (uniform)."""

    force: tuple[float, float] = (6.0, 14.0)  # N
    height_offset: float = 0.004  # m, +-
    x_offset: float = 0.001  # m, +-
    tilt: float = math.radians(2.0)  # rad, +-

    def sample(self, rng: np.random.Generator) -> Grasp:
        """One grasp drawn uniformly within the ranges with ``rng``."""
        return Grasp(
            force=float(rng.uniform(*self.force)),
            height_offset=float(rng.uniform(-self.height_offset, self.height_offset)),
            x_offset=float(rng.uniform(-self.x_offset, self.x_offset)),
            tilt=float(rng.uniform(-self.tilt, self.tilt)),
        )


@dataclass(frozen=True)
class DescentConfig:
    """The descent of one attempt and what is recorded during it."""

    start_gap: float = 0.0005  # m, object bottom above the fixture top when the descent starts
    speed: float = 0.012  # m/s, the hand's downward speed (an industrial arm's insertion speed)
    duration: float = 0.5  # s, the recorded contact window
    n_frames: int = 30  # tactile frames per sensor (60 fps over 0.5 s)
    n_ft: int = 120  # force/torque samples over the window
    insert_depth: float = 0.004  # m below the fixture top that counts as inserted
    # m: how far the final bottom outline may reach beyond the fixture's faces and still count
    # as inside the opening. MuJoCo's contacts are soft: an object that the grasp's spring
    # presses against a face sinks into it a fraction of a millimetre before the contact force
    # balances the push; an object that missed the fixture lies beyond its faces by at least
    # the wall's thickness (scenes.WALL_THICKNESS, 30 mm).
    entry_tolerance: float = 0.001
    slip_threshold: float = 0.0003  # m of slip in the grasp that the truth calls a slip
    gel_normal_stiffness: float = 12500.0  # N/m: grasp force -> initial gel indentation
    max_deflection: float = 0.02  # m; larger in-grasp motion flags the simulation unstable
    max_rotation: float = math.radians(30.0)


@dataclass
class DescentRecord:
    """What one descent produced (robot side; the tactile images come from a TactileSensor)."""

    frame_times: np.ndarray  # (F,) s
    pad_poses: np.ndarray  # (F, P, 7) object pose in each pad frame at the frame times
    grasp_pad_poses: np.ndarray  # (P, 7) object pose in each pad frame when the grasp formed
    # (N, 6) wrist Fx, Fy, Fz, Tx, Ty, Tz in the hand frame (N, N m), tared on the first sample:
    # the force the arm exerts on the hand, so a blocked descent reads Fz < 0
    ft: np.ndarray
    deflection: np.ndarray | None = (
        None  # (F, 7) slip z, obj x, y, z, rx, ry, rz in the hand frame (sim)
    )
    # truth: the object entered the opening (its final bottom outline inside the fixture's free
    # region, within DescentConfig.entry_tolerance) and reached the insertion depth
    inserted: bool | None = None
    slip_truth: bool | None = None  # truth: the object slipped in the grasp
    depth: float | None = None  # m, how far the object bottom went below the fixture top
    # m, how far the final bottom outline reaches beyond the fixture's free region (<= 0 inside)
    outside: float | None = None
    unstable: bool = False  # the simulation blew up (NaN, bad accelerations, wild deflection)
    physics_s: float = 0.0  # wall time of the physics


class Robot(Protocol):
    """What the attempt loop needs from a robot (simulated or real)."""

    n_pads: int

    def grasp(self, object_name: str, grasp: Grasp) -> None:
        """Pick ``object_name`` with this grasp (resets any in-grasp motion)."""

    def hand_from_object_planar(self) -> tuple[float, float]:
        """(x, y) of the object's frame origin in the hand frame (the grasp's planar offset)."""

    def rest_pad_poses(self) -> np.ndarray:
        """(P, 7) object pose in each pad frame with the grasp at rest (no external contact)."""

    def attempt(self, hand_pose: np.ndarray) -> DescentRecord:
        """Move above the target at hand pose ``(x, y, yaw)`` (target frame) and descend once."""


# ---------------------------------------------------------------- MuJoCo implementation


@dataclass
class _Compiled:
    model: object  # mujoco.MjModel
    data: object  # mujoco.MjData
    mesh_offset: np.ndarray  # 4x4: the compiled geom frame in the object frame
    geom_id: int
    body_id: int
    hand_mocap: int
    obj_qpos: np.ndarray  # (6,) qpos addresses of obj_x..obj_rz
    ft_force: int
    ft_torque: int
    y_extent: tuple[float, float]  # object footprint's (min y, max y)
    vertices: np.ndarray  # (N, 3) the collision mesh's vertices in the object frame
    outline: np.ndarray  # (K, 2) the object's bottom face outline, object frame
    free_normals: np.ndarray  # (M, 2) the fixture's free region: free_normals @ p <= free_offsets
    free_offsets: np.ndarray  # (M,) m
    grasp_height: float


@dataclass
class MujocoRobot:
    """The simulated cell: one compiled model per (env, object), built on first use and kept."""

    env: str = "hole"
    physics: scenes.GraspPhysics = field(default_factory=scenes.GraspPhysics)
    descent: DescentConfig = field(default_factory=DescentConfig)
    n_pads: int = 2

    def __post_init__(self) -> None:
        self._cache: dict[tuple[str, str], _Compiled] = {}
        self._obj: str | None = None
        self._grasp = Grasp()
        self._g_obj = np.eye(4)  # object frame in the hand frame at rest
        self._pads = [np.eye(4), np.eye(4)]  # pad frames in the hand frame
        self._slip_force = 0.0  # N, friction limit of the grasp along the hand z axis
        self._bottom = 0.0  # m, lowest point of the held object in the hand frame

    # -- models
    def set_env(self, env: str) -> None:
        """Switch to the fixture of ``env`` (its models are compiled on first use); ValueError
        for an unknown environment."""
        scenes._check_env(env)
        self.env = env

    def _compiled(self, object_name: str) -> _Compiled:
        key = (self.env, object_name)
        if key not in self._cache:
            import mujoco  # lazily: start-up time of the callers that never simulate

            model = scenes.build_model(self.env, object_name, self.physics)
            data = mujoco.MjData(model)
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object")
            # the grasp rewrites this geom's pose at run time: no same-frame shortcut for it
            model.geom_sameframe[gid] = 0
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
            hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
            spec = objects.get_object(object_name)
            gh = float(spec.grasp_height)
            t_geom = transform(quat_to_matrix(model.geom_quat[gid]), model.geom_pos[gid].copy())
            nominal = transform(np.eye(3), np.array([0.0, 0.0, -gh]))
            mesh_offset = np.linalg.inv(nominal) @ t_geom

            def jq(name: str) -> int:
                return int(
                    model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]
                )

            fp = objects.footprint(object_name)
            # the bottom face: the footprint less the chamfer of the bottom edge
            bottom = objects.footprint(object_name, offset=-float(spec.chamfer))
            normals, offsets = scenes.free_region(
                self.env, scenes.fixture_footprint(self.env, object_name)
            )
            self._cache[key] = _Compiled(
                model=model,
                data=data,
                mesh_offset=mesh_offset,
                geom_id=gid,
                body_id=bid,
                hand_mocap=int(model.body_mocapid[hand]),
                obj_qpos=np.array(
                    [jq(n) for n in ("obj_x", "obj_y", "obj_z", "obj_rx", "obj_ry", "obj_rz")]
                ),
                ft_force=int(
                    model.sensor_adr[
                        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")
                    ]
                ),
                ft_torque=int(
                    model.sensor_adr[
                        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")
                    ]
                ),
                y_extent=(float(fp[:, 1].min()), float(fp[:, 1].max())),
                vertices=np.asarray(
                    objects.mesh(object_name, scenes.MESH_SEGMENTS)[0], dtype=np.float64
                ),
                grasp_height=gh,
                outline=bottom,
                free_normals=normals,
                free_offsets=offsets,
            )
        return self._cache[key]

    @property
    def compiled_models(self) -> int:
        """How many (env, object) models have been compiled and kept so far."""
        return len(self._cache)

    # -- grasp
    def grasp(self, object_name: str, grasp: Grasp) -> None:
        """Pick ``object_name`` with this grasp: place the object in the hand and the pads on
        it, and set the grasp's friction limit (resets any in-grasp motion)."""
        c = self._compiled(object_name)
        self._obj = object_name
        self._grasp = grasp
        q = np.array([grasp.x_offset, 0.0, c.grasp_height + grasp.height_offset])
        r = rot_y(grasp.tilt)
        self._g_obj = transform(r, -r @ q)
        # lowest point of the object below the hand origin at rest (the descent starts above it)
        self._bottom = float((c.vertices @ self._g_obj[:3, :3].T + self._g_obj[:3, 3])[:, 2].min())
        t_geom = self._g_obj @ c.mesh_offset
        c.model.geom_pos[c.geom_id] = t_geom[:3, 3]
        c.model.geom_quat[c.geom_id] = mat_to_quat(t_geom[:3, :3])
        # MuJoCo's broadphase bounds the body by a box compiled for the geom's nominal pose (in
        # the body's inertial frame): moved by the grasp's height offset, the object's bottom
        # would stick out of it, and its contacts with the rim would never be looked for (it
        # passed through the rim). The box is recomputed for the moved mesh.
        m = c.model
        r_i = quat_to_matrix(m.body_iquat[c.body_id])
        pts = (
            c.vertices @ self._g_obj[:3, :3].T + self._g_obj[:3, 3] - m.body_ipos[c.body_id]
        ) @ r_i
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        adr, num = int(m.body_bvhadr[c.body_id]), int(m.body_bvhnum[c.body_id])
        m.bvh_aabb[adr : adr + num] = np.concatenate([(lo + hi) / 2, (hi - lo) / 2 + 1e-6])
        self._slip_force = self.physics.grip_friction * 2.0 * grasp.force
        delta = float(np.clip(grasp.force / self.descent.gel_normal_stiffness, 0.0002, 0.0015))
        ymin, ymax = c.y_extent
        self._pads = [
            transform(PAD_ROTATIONS[0], np.array([0.0, ymax - delta, 0.0])),
            transform(PAD_ROTATIONS[1], np.array([0.0, ymin + delta, 0.0])),
        ]

    def hand_from_object_planar(self) -> tuple[float, float]:
        """(x, y) of the object's frame origin in the hand frame (m), after ``grasp``."""
        return float(self._g_obj[0, 3]), float(self._g_obj[1, 3])

    def object_in_hand(self) -> np.ndarray:
        """4x4 pose of the object frame in the hand frame at rest (after ``grasp``)."""
        return self._g_obj.copy()

    def rest_pad_poses(self) -> np.ndarray:
        """(P, 7) object pose in each pad frame with the grasp at rest, after ``grasp``."""
        return np.stack([pose7(np.linalg.inv(p) @ self._g_obj) for p in self._pads])

    def pad_frames(self) -> list[np.ndarray]:
        """4x4 pad frames in the hand frame (after ``grasp``)."""
        return [p.copy() for p in self._pads]

    # -- attempt
    def attempt(self, hand_pose: np.ndarray) -> DescentRecord:
        """Simulate one descent with the hand above the target at ``(x m, y m, yaw rad)``
        (target frame) and return what it recorded; RuntimeError before ``grasp``."""
        import mujoco  # lazily (as above)

        if self._obj is None:
            raise RuntimeError("grasp() must be called before attempt()")
        c = self._compiled(self._obj)
        m, d, cfg = c.model, c.data, self.descent
        x, y, yaw = (float(v) for v in hand_pose)
        t0 = time.perf_counter()
        mujoco.mj_resetData(m, d)
        r_hand = rot_z(yaw)
        z0 = scenes.FIXTURE_HEIGHT + cfg.start_gap - self._bottom
        d.mocap_pos[c.hand_mocap] = (x, y, z0)
        d.mocap_quat[c.hand_mocap] = mat_to_quat(r_hand)
        mujoco.mj_forward(m, d)
        dt = float(m.opt.timestep)
        n_steps = int(round(cfg.duration / dt))
        frame_steps = np.clip(
            np.round(np.arange(1, cfg.n_frames + 1) * cfg.duration / cfg.n_frames / dt).astype(int)
            - 1,
            0,
            n_steps - 1,
        )
        ft_steps = np.clip(
            np.round(np.arange(1, cfg.n_ft + 1) * cfg.duration / cfg.n_ft / dt).astype(int) - 1,
            0,
            n_steps - 1,
        )
        qadr = c.obj_qpos
        zq = int(c.obj_qpos[2])
        k_z = float(self.physics.k_shear)
        f_max = self._slip_force
        anchor = 0.0
        m.qpos_spring[zq] = 0.0
        # Rows are written only at the steps that are read: the frames, the F/T samples, the
        # first (the F/T tare) and the last (the final depth); the other rows stay zero.
        recorded = np.zeros(n_steps, dtype=bool)
        recorded[frame_steps] = True
        recorded[ft_steps] = True
        recorded[[0, n_steps - 1]] = True
        record = recorded.tolist()
        # The wrist sensor is read only at its samples and the tare: MuJoCo evaluates sensors
        # only on those steps (the dynamics do not depend on them; the same readings).
        opt = m.opt
        no_sensors = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        flags_on = int(opt.disableflags) & ~no_sensors
        sensed = np.zeros(n_steps, dtype=bool)
        sensed[ft_steps] = True
        sensed[0] = True
        sensor_flags = np.where(sensed, flags_on, flags_on | no_sensors).tolist()
        sensed_l = sensed.tolist()
        current_flags = int(opt.disableflags)
        defl = np.zeros((n_steps, 7))
        body_pos = np.zeros((n_steps, 3))
        body_mat = np.zeros((n_steps, 9))
        ft = np.zeros((n_steps, 6))
        unstable = False
        bad0 = int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)
        fa, ta = c.ft_force, c.ft_torque
        # MjData's arrays bound once (each attribute access builds a new numpy view) and
        # contiguous slices for fancy indices
        hand_z = np.array([z0 - cfg.speed * (k + 1) * dt for k in range(n_steps)])
        q0 = int(qadr[0])
        q_slice = (
            slice(q0, q0 + len(qadr))
            if np.array_equal(qadr, np.arange(q0, q0 + len(qadr)))
            else qadr
        )
        ft_joint = ta == fa + 3
        qpos, sensordata = d.qpos, d.sensordata
        mocap_z = d.mocap_pos[c.hand_mocap]
        xpos_b, xmat_b = d.xpos[c.body_id], d.xmat[c.body_id]
        spring = m.qpos_spring
        step = mujoco.mj_step
        isfinite = math.isfinite
        slip = 0.0  # the largest |anchor|: how far the object slipped in the grasp
        k = 0
        try:
            for k in range(n_steps):
                mocap_z[2] = hand_z[k]
                if sensor_flags[k] != current_flags:
                    current_flags = sensor_flags[k]
                    opt.disableflags = current_flags
                step(m, d)
                # elasto-plastic grip: past the friction limit the anchor follows (the object slips)
                qz = float(qpos[zq])
                f = k_z * (qz - anchor)
                if abs(f) > f_max:
                    anchor = qz - math.copysign(f_max / k_z, f)
                    spring[zq] = anchor
                    slip = max(slip, abs(anchor))
                if not (isfinite(qz) and abs(qz) < 1.0):
                    unstable = True
                    break
                if record[k]:
                    row = defl[k]
                    row[0] = anchor
                    row[1:] = qpos[q_slice]
                    body_pos[k] = xpos_b
                    body_mat[k] = xmat_b
                    if sensed_l[k] and ft_joint:  # (the F/T is read at the sensed steps only)
                        ft[k] = sensordata[fa : fa + 6]
                    elif sensed_l[k]:
                        ft[k, :3] = sensordata[fa : fa + 3]
                        ft[k, 3:] = sensordata[ta : ta + 3]
        finally:
            m.qpos_spring[zq] = 0.0
            opt.disableflags = flags_on
        if unstable or not np.isfinite(d.qpos).all():
            unstable = True
            defl[k + 1 :] = np.nan
            body_pos[k + 1 :] = np.nan
        if int(d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number) > bad0:
            unstable = True
        if (
            not unstable
            and (  # at the recorded steps (an F/T sample every 4 steps)
                np.abs(defl[recorded, 1:4]).max() > cfg.max_deflection
                or np.abs(defl[recorded, 4:]).max() > cfg.max_rotation
            )
        ):
            unstable = True
        physics_s = time.perf_counter() - t0
        if unstable:
            defl = np.nan_to_num(defl, nan=0.0, posinf=0.0, neginf=0.0)
            body_pos = np.nan_to_num(body_pos)
            body_mat = np.nan_to_num(body_mat)
            ft = np.nan_to_num(ft)

        # object frame in the hand frame at each recorded frame: inv(T_w_hand) T_w_body G_body_obj
        # the object body is the grasp frame; the object frame sits at self._g_obj in it
        t_w_hand_r = r_hand
        pads_inv = [np.linalg.inv(p) for p in self._pads]
        pad_poses = np.empty((cfg.n_frames, self.n_pads, 7))
        for i, k in enumerate(frame_steps):
            hand_p = np.array([x, y, hand_z[k]])
            t_hand_body = transform(
                t_w_hand_r.T @ body_mat[k].reshape(3, 3), t_w_hand_r.T @ (body_pos[k] - hand_p)
            )
            t_hand_obj = t_hand_body @ self._g_obj
            for p in range(self.n_pads):
                pad_poses[i, p] = pose7(pads_inv[p] @ t_hand_obj)
        grasp_pad = self.rest_pad_poses()
        # the object's final pose: its bottom (frame origin) height, and its bottom outline in
        # the xy plane against the fixture's free region (the world frame is the target frame)
        t_w_obj = transform(body_mat[-1].reshape(3, 3), body_pos[-1]) @ self._g_obj
        depth = scenes.FIXTURE_HEIGHT - float(t_w_obj[2, 3])
        outline_xy = c.outline @ t_w_obj[:2, :2].T + t_w_obj[:2, 3]
        outside = float((outline_xy @ c.free_normals.T - c.free_offsets).max())
        entered = outside <= cfg.entry_tolerance
        ft_s = ft[ft_steps] - ft[0]  # tared on the first sample (free hanging, before contact)
        return DescentRecord(
            frame_times=(frame_steps + 1) * dt,
            pad_poses=pad_poses,
            grasp_pad_poses=grasp_pad,
            ft=ft_s,
            deflection=defl[frame_steps],
            inserted=bool(depth >= cfg.insert_depth and entered) and not unstable,
            slip_truth=bool(slip > cfg.slip_threshold),
            depth=depth,
            outside=outside,
            unstable=unstable,
            physics_s=physics_s,
        )

"""MuJoCo scenes of the insertion cell, generated from the object catalogue.

One scene per (environment, object): a table, a fixture (walls or a hole) whose opening is
placed at the world origin, and a parallel-jaw gripper holding the object in a compliant grasp.

Frames and layout (SI units):

- World: z up, table top at z = 0, the fixture's top face at ``z = FIXTURE_HEIGHT``. The target
  pose of the object (zero error) is its frame (bottom-face centre) at (0, 0) with yaw 0.
- Hand (a MuJoCo mocap body, driven in Cartesian position): origin at the grasp centre between
  the two pads, axes aligned with the object frame of a perfect grasp. The fingers close along
  the hand's y axis, so the object's ``depth`` (y extent) is squeezed between the pads.
- The object is a child body of the hand joined by 3 slide + 3 hinge joints with stiffness and
  damping at the grasp centre: the 6-DoF compliance of the gels. The vertical slide is
  elasto-plastic: ``tactinsert.sim.robot`` moves its spring anchor whenever the spring force exceeds
  the grip's friction limit ``mu * 2 * grasp force``, which is the object slipping up in the
  grasp when the insertion is blocked. Only the object collides, and only with the fixture and
  the table; fingers and pads are visual.
- Wrist force/torque: MuJoCo ``force``/``torque`` sensors at the ``ft`` site of the hand (the
  force the hand exerts on what it holds), read in the hand frame.

Environments (in curriculum order), each adding one constraint. ``CLEARANCE`` holds each
fixture's clearance in the sense of fits: the opening's width minus the object's (the paper's
"3 mm clearance" of the U wall and the hole, beside "the average width of the objects is 35 mm").
``side_gap(env)`` is the gap on each constrained side at zero error: half the clearance where the
fixture closes both sides of an axis, the whole clearance for a one-sided wall.

- ``line_wall``: one wall on the +x side, its face at ``x = x_max + 1 mm``; an error toward +x
  beyond 1 mm lands the object on the wall: blocked. Any -x error is free.
- ``corner_wall``: walls on +x and +y, 1 mm away; +x or +y errors beyond 1 mm block.
- ``u_wall``: walls on +x, +y and -y, 3 mm clearance: 1.5 mm on each side of the object between
  the +y and -y walls; -x is open.
- ``hole``: the object's footprint grown by 1.5 mm (3 mm clearance across), cut through a plate
  built of one box per edge of the grown outline.

Why half: the paper's "3 mm clearance" is read across the opening, as fits are; read per side it
would let most of the evaluation's starts insert before any action (docs/results.md,
"Environment and probe", has the measurements).

An attempt counts as inserted when the object entered the fixture's free region
(``free_region``: its final bottom outline inside the hole's opening, or on the free side of
the walls) and its bottom went ``DescentConfig.insert_depth`` below the fixture top (see
``tactinsert.sim.robot``). Which errors must insert, which must be blocked and which are the
physics' to decide is geometry (``tactinsert.sim.capture``); the contacts are rigid
(``GraspPhysics.contacts``) so that an object overlapping the rim by more than an edge's
rounding does not sink into it and slide in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tactinsert.sim import objects
from tactinsert.tactile.sensor_model import SensorConfig

ENVIRONMENTS: tuple[str, ...] = ("line_wall", "corner_wall", "u_wall", "hole")

FIXTURE_HEIGHT = 0.020  # m, height of walls and hole plate above the table
WALL_THICKNESS = 0.030  # m
WALL_LENGTH = 0.160  # m
CLEARANCE: dict[str, float] = {
    "line_wall": 0.001,  # one-sided: the gap to the wall
    "corner_wall": 0.001,  # one-sided in x and in y
    "u_wall": 0.003,  # the paper's: across the two y walls
    "hole": 0.003,  # the paper's: across the hole, in every direction
}
TWO_SIDED: frozenset[str] = frozenset({"u_wall", "hole"})
HOLE_SEGMENTS = 24  # edges of the grown outline of a round footprint
MESH_SEGMENTS = (
    48  # segments of round outlines in the collision mesh (speed; 0.1 mm sag at r=20 mm)
)


# The text-valued fields of GraspPhysics and the values each takes.
PHYSICS_CHOICES: dict[str, tuple[str, ...]] = {
    "cone": ("elliptic", "pyramidal"),
    "contacts": ("rigid", "default"),
}


@dataclass(frozen=True)
class GraspPhysics:
    """Compliance of the grasp (the two gels in parallel) and the simulation settings.

    Defaults give, under 5 N at the object's bottom about 40 mm below the pads, about 2.5 mm of
    shear and 4-6 degrees of in-plane rotation: "a few mm and a few degrees".
    """

    # s: an F/T sample every 4 steps (240 Hz), a frame every 16 (60 fps). A blocked cuboid on
    # the hole's corner does not bounce at 1/960 s; at 1/240 s one attempt of 20 does
    # (docs/results.md, "Environment and probe")
    timestep: float = 1.0 / 960.0
    k_shear: float = 3000.0  # N/m, in-plane (hand x and z) translation of the object
    k_normal: float = 8000.0  # N/m, along the fingers' closing axis (hand y)
    k_rot_inplane: float = 2.0  # N m/rad, rotation about hand y (in the pads' plane)
    k_rot_tilt: float = 4.0  # N m/rad, rotation about hand x (tilting between the pads)
    k_rot_twist: float = 3.0  # N m/rad, rotation about hand z
    damping_ratio: float = 0.7
    object_mass: float = 0.1  # kg
    grip_friction: float = 0.35  # pad/object friction coefficient (slip threshold)
    env_friction: float = 0.3  # object/fixture friction coefficient
    # MuJoCo's friction cone. "elliptic" is Coulomb's; "pyramidal" approximates it by four edges
    # along each contact's tangent frame: friction up to sqrt(2) stronger in some directions
    # than in others, and, on the round objects' rim contacts, a simulator that a mirror image
    # of the error does not mirror (docs/results.md, "Environment and probe").
    cone: str = "elliptic"
    # The object and the fixture are rigid (machined, moulded): the cell's only compliance is
    # the gel, in the grasp's joints above. MuJoCo's contacts are soft, though: a contact
    # pushed with an unconstrained acceleration a sinks until d k r = (1 - d) a, with
    # k = 1 / timeconst^2 (critical damping) and d the impedance (0.9-0.95), and the push of a
    # blocked grasp (its slip limit, about 7 N on the 0.1 kg object) is large. With MuJoCo's
    # default timeconst of 0.02 s a blocked object sinks 0.6-0.8 mm into the rim: more than
    # the 0.5 mm rounding of a real edge, so an object that overlaps the rim by that much
    # finds a contact normal turned sideways and slides in. "rigid" sets the contact's time
    # constant to four timesteps, the stiffest contact this step integrates without chatter:
    # at two (MuJoCo's documented lower bound for solref) a blocked cuboid on the hole's
    # corner loses and regains contact between steps and its gel shear bounces by up to
    # 2.9 mm; at four by at most 0.3 mm, and the same push sinks it 0.10-0.14 mm
    # (docs/results.md has the measurements).
    # "default" is MuJoCo's 0.02 s.
    contacts: str = "rigid"

    def __post_init__(self) -> None:
        for name, allowed in PHYSICS_CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"expected {' or '.join(allowed)}, got {getattr(self, name)!r} for "
                    f"GraspPhysics.{name}"
                )

    def contact_timeconst(self) -> float:
        """The contact constraints' time constant (s): see ``contacts``."""
        return 4.0 * self.timestep if self.contacts == "rigid" else 0.02


@dataclass(frozen=True)
class SceneSpec:
    """What a scene is made of; ``mjcf()`` turns it into MJCF text."""

    env: str
    object: str
    physics: GraspPhysics = field(default_factory=GraspPhysics)


def _check_env(env: str) -> None:
    if env not in ENVIRONMENTS:
        raise ValueError(f"env: expected one of {ENVIRONMENTS}, got {env!r}")


def side_gap(env: str) -> float:
    """Gap (m) between the object and each constraining face of the fixture at zero error."""
    _check_env(env)
    c = CLEARANCE[env]
    return c / 2 if env in TWO_SIDED else c


def _merge_collinear(poly: np.ndarray, tol_rad: float = math.radians(0.5)) -> np.ndarray:
    """Drop vertices where the outline goes straight on (so a square gives four edges)."""
    keep = []
    n = len(poly)
    for i in range(n):
        a, b, c = poly[i - 1], poly[i], poly[(i + 1) % n]
        d1, d2 = b - a, c - b
        if np.linalg.norm(d1) < 1e-9 or np.linalg.norm(d2) < 1e-9:
            continue
        ang = abs(math.atan2(d1[0] * d2[1] - d1[1] * d2[0], float(d1 @ d2)))
        if ang > tol_rad:
            keep.append(b)
    return np.asarray(keep, dtype=np.float64)


def _box(
    name: str,
    center: tuple[float, float, float],
    half: tuple[float, float, float],
    yaw: float = 0.0,
) -> str:
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    return (
        f'<geom name="{name}" type="box" class="fixture" pos="{center[0]:.6f} {center[1]:.6f} {center[2]:.6f}" '
        f'size="{half[0]:.6f} {half[1]:.6f} {half[2]:.6f}" quat="{q[0]:.8f} {q[1]:.8f} {q[2]:.8f} {q[3]:.8f}"/>'
    )


def fixture_boxes(
    env: str, footprint: np.ndarray
) -> list[tuple[tuple[float, float, float], tuple[float, float, float], float]]:
    """Boxes ``(centre, half extents, yaw)`` of the fixture for an object with this footprint.

    ``footprint`` is the object's outline (K, 2) in its frame, counter-clockwise, already grown
    by ``side_gap("hole")`` for the hole (walls sit ``side_gap(env)`` beyond the bounding box).
    """
    _check_env(env)
    h = FIXTURE_HEIGHT / 2
    T, L = WALL_THICKNESS, WALL_LENGTH
    boxes: list[tuple[tuple[float, float, float], tuple[float, float, float], float]] = []
    if env == "hole":
        poly = _merge_collinear(footprint)
        n = len(poly)
        for i in range(n):
            a, b = poly[i], poly[(i + 1) % n]
            d = b - a
            length = float(np.linalg.norm(d))
            t = d / length
            normal = np.array([t[1], -t[0]])  # outward for a counter-clockwise outline

            # extend past each vertex far enough to close the wedge to the next edge's box
            def ext(j: int) -> float:
                p, q, r = poly[j - 1], poly[j], poly[(j + 1) % n]
                u, v = q - p, r - q
                phi = abs(math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v)))
                return T * math.tan(min(phi, math.radians(89.0)) / 2) + 1e-4

            e0, e1 = ext(i), ext((i + 1) % n)
            mid = (a + b) / 2 + t * (e1 - e0) / 2 + normal * T / 2
            yaw = math.atan2(t[1], t[0])
            boxes.append(
                ((float(mid[0]), float(mid[1]), h), ((length + e0 + e1) / 2, T / 2, h), yaw)
            )
        return boxes
    c = side_gap(env)
    xmin, ymin = footprint.min(axis=0)
    xmax, ymax = footprint.max(axis=0)
    xw = xmax + c + T / 2
    boxes.append(((float(xw), 0.0, h), (T / 2, L / 2, h), 0.0))
    x0, x1 = -L / 2, xmax + c + T  # the side walls run from far -x to the +x wall's back
    side_c, side_h = (x0 + x1) / 2, (x1 - x0) / 2
    if env in ("corner_wall", "u_wall"):
        boxes.append(((float(side_c), float(ymax + c + T / 2), h), (float(side_h), T / 2, h), 0.0))
    if env == "u_wall":
        boxes.append(((float(side_c), float(ymin - c - T / 2), h), (float(side_h), T / 2, h), 0.0))
    return boxes


def fixture_footprint(env: str, object_name: str) -> np.ndarray:
    """The outline ``(K, 2)`` (m, counter-clockwise, object frame at zero error = world) that the
    fixture of ``env`` is built from for ``object_name``: for the hole, the footprint grown by
    ``side_gap("hole")`` as a polygon of about ``HOLE_SEGMENTS`` edges that circumscribes it
    (``circumscribed``: the plate never covers a point of the exact opening, and it leaves at
    most a chord's sag more, 0.16 mm on the cylinder's 19 mm radius); the plain footprint for
    the walls (they sit ``side_gap(env)`` beyond its bounding box)."""
    _check_env(env)
    if env != "hole":
        return objects.footprint(object_name, offset=0.0, n=HOLE_SEGMENTS)
    gap = side_gap(env)
    inscribed = objects.footprint(object_name, offset=gap, n=HOLE_SEGMENTS)
    return circumscribed(inscribed, objects.footprint(object_name, offset=gap, n=4096))


def circumscribed(poly: np.ndarray, dense: np.ndarray) -> np.ndarray:
    """The polygon of ``poly``'s edge directions moved out to touch the convex outline sampled
    by ``dense`` (both counter-clockwise): each edge on its support line, the vertices where
    consecutive support lines meet. It contains the outline (up to the dense sampling's sag)."""
    poly = _merge_collinear(poly)
    d = np.roll(poly, -1, axis=0) - poly
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    h = (dense @ n.T).max(axis=0)  # the outline's support in each edge's normal direction
    # vertex i: lines i-1 and i meet
    n0, h0 = np.roll(n, 1, axis=0), np.roll(h, 1)
    det = n0[:, 0] * n[:, 1] - n0[:, 1] * n[:, 0]
    x = (h0 * n[:, 1] - h * n0[:, 1]) / det
    y = (n0[:, 0] * h - n[:, 0] * h0) / det
    return np.stack([x, y], axis=1)


def free_region(env: str, footprint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The region of the xy plane that the fixture leaves open below its top, as half-planes
    ``normals @ p <= offsets`` (``normals`` (M, 2) unit, ``offsets`` (M,), m).

    ``footprint`` is what ``fixture_boxes`` takes (``fixture_footprint``): for the hole the
    half-planes are the inner faces of the plate's boxes, one per edge of the outline (their
    intersection is the opening, which needs a convex outline: every catalogue footprint is,
    and a concave one is refused); for the walls, the wall faces."""
    _check_env(env)
    if env == "hole":
        poly = _merge_collinear(footprint)
        edges = np.roll(poly, -1, axis=0) - poly
        turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1]
        turns -= edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        if (turns < 0.0).any():
            raise ValueError("footprint: the hole's free region needs a convex outline")
        t = edges / np.linalg.norm(edges, axis=1, keepdims=True)
        normals = np.stack([t[:, 1], -t[:, 0]], axis=1)  # outward for a counter-clockwise outline
        return normals, np.einsum("ij,ij->i", normals, poly)
    c = side_gap(env)
    xmin, ymin = footprint.min(axis=0)
    xmax, ymax = footprint.max(axis=0)
    normals, offsets = [(1.0, 0.0)], [xmax + c]
    if env in ("corner_wall", "u_wall"):
        normals.append((0.0, 1.0))
        offsets.append(ymax + c)
    if env == "u_wall":
        normals.append((0.0, -1.0))
        offsets.append(-(ymin - c))
    return np.asarray(normals, dtype=np.float64), np.asarray(offsets, dtype=np.float64)


def _joint(name: str, kind: str, axis: str, k: float, d: float, armature: float) -> str:
    return (
        f'<joint name="{name}" type="{kind}" axis="{axis}" stiffness="{k:.6g}" damping="{d:.6g}" '
        f'armature="{armature:.3g}" limited="false"/>'
    )


def mjcf(spec: SceneSpec) -> str:
    """MJCF text of a scene (opens in MuJoCo's own viewer: ``python -m mujoco.viewer``)."""
    _check_env(spec.env)
    ph = spec.physics
    if ph.cone not in ("elliptic", "pyramidal"):
        raise ValueError(f"physics.cone: expected 'elliptic' or 'pyramidal', got {ph.cone!r}")
    obj = objects.get_object(spec.object)
    verts, faces = objects.mesh(spec.object, segments=MESH_SEGMENTS)
    fp = fixture_footprint(spec.env, spec.object)
    gh = float(obj.grasp_height)
    m = ph.object_mass
    w, dpt, hgt = float(obj.width), float(obj.depth), float(obj.height)
    # inertia of a solid box about its centroid; centroid at (0, 0, h/2 - gh) in the grasp frame
    ixx = m * (dpt**2 + hgt**2) / 12
    iyy = m * (w**2 + hgt**2) / 12
    izz = m * (w**2 + dpt**2) / 12
    com_z = hgt / 2 - gh
    # rotational inertia about the grasp centre (for the damping of the hinges)
    i_rot_x, i_rot_y, i_rot_z = ixx + m * com_z**2, iyy + m * com_z**2, izz

    def dmp(k: float, inertia: float) -> float:
        return 2 * ph.damping_ratio * math.sqrt(k * inertia)

    solref = f'solref="{ph.contact_timeconst():.6g} 1"'
    vtxt = " ".join(f"{v:.6f}" for v in np.asarray(verts, dtype=np.float64).reshape(-1))
    ftxt = " ".join(str(int(i)) for i in np.asarray(faces).reshape(-1))
    fixture = "\n      ".join(
        _box(f"fixture{i}", cen, half, yaw)
        for i, (cen, half, yaw) in enumerate(fixture_boxes(spec.env, fp))
    )
    pad_w, pad_h = SensorConfig().pad_size  # gel width along the hand x, height along z
    half_gap = dpt / 2
    fw, fh = pad_w + 0.004, pad_h + 0.008  # finger (pad holder), visual only
    start_z = FIXTURE_HEIGHT + gh + 0.01
    joints = "\n        ".join(
        [
            _joint("obj_x", "slide", "1 0 0", ph.k_shear, dmp(ph.k_shear, m), 0.0),
            _joint("obj_y", "slide", "0 1 0", ph.k_normal, dmp(ph.k_normal, m), 0.0),
            _joint("obj_z", "slide", "0 0 1", ph.k_shear, dmp(ph.k_shear, m), 0.0),
            _joint("obj_rx", "hinge", "1 0 0", ph.k_rot_tilt, dmp(ph.k_rot_tilt, i_rot_x), 0.0),
            _joint(
                "obj_ry", "hinge", "0 1 0", ph.k_rot_inplane, dmp(ph.k_rot_inplane, i_rot_y), 0.0
            ),
            _joint("obj_rz", "hinge", "0 0 1", ph.k_rot_twist, dmp(ph.k_rot_twist, i_rot_z), 0.0),
        ]
    )
    return f"""<mujoco model="tactinsert_{spec.env}_{spec.object}">
  <compiler angle="radian"/>
  <option timestep="{ph.timestep:.10g}" integrator="implicitfast" cone="{ph.cone}">
    <flag multiccd="enable"/>
  </option>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <default>
    <default class="fixture">
      <geom rgba="0.55 0.45 0.35 1" friction="{ph.env_friction} 0.005 0.0001" contype="1" conaffinity="1" {solref}/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>
  <asset>
    <mesh name="object_mesh" vertex="{vtxt}" face="{ftxt}"/>
  </asset>
  <worldbody>
    <light pos="0.2 -0.2 0.6" dir="-0.3 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="table" type="plane" size="0.3 0.3 0.01" rgba="0.8 0.8 0.8 1" friction="{ph.env_friction} 0.005 0.0001" {solref}/>
    <body name="fixture" pos="0 0 0">
      {fixture}
    </body>
    <body name="hand" mocap="true" pos="0 0 {start_z:.6f}">
      <site name="ft" pos="0 0 0" size="0.003"/>
      <geom name="palm" class="visual" type="box" pos="0 0 {fh + 0.01:.6f}" size="0.03 {half_gap + 0.02:.6f} 0.01" rgba="0.3 0.3 0.3 1"/>
      <geom name="finger0" class="visual" type="box" pos="0 {half_gap + 0.008:.6f} {fh / 2:.6f}" size="{fw / 2} 0.006 {fh / 2 + 0.01:.6f}" rgba="0.2 0.2 0.2 1"/>
      <geom name="finger1" class="visual" type="box" pos="0 {-half_gap - 0.008:.6f} {fh / 2:.6f}" size="{fw / 2} 0.006 {fh / 2 + 0.01:.6f}" rgba="0.7 0.7 0.7 1"/>
      <geom name="pad0" class="visual" type="box" pos="0 {half_gap + 0.001:.6f} 0" size="{pad_w / 2:.6f} 0.001 {pad_h / 2:.6f}" rgba="0.9 0.9 0.2 0.8"/>
      <geom name="pad1" class="visual" type="box" pos="0 {-half_gap - 0.001:.6f} 0" size="{pad_w / 2:.6f} 0.001 {pad_h / 2:.6f}" rgba="0.9 0.9 0.2 0.8"/>
      <body name="object" pos="0 0 0" gravcomp="1">
        {joints}
        <inertial pos="0 0 {com_z:.6f}" mass="{m}" diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>
        <geom name="object" type="mesh" mesh="object_mesh" pos="0 0 {-gh:.6f}" rgba="0.2 0.5 0.8 1"
              friction="{ph.env_friction} 0.005 0.0001" contype="2" conaffinity="1" density="0" {solref}/>
      </body>
    </body>
  </worldbody>
  <sensor>
    <force name="ft_force" site="ft"/>
    <torque name="ft_torque" site="ft"/>
  </sensor>
</mujoco>
"""


_XML_CACHE: dict[SceneSpec, str] = {}


def scene_xml(env: str, object_name: str, physics: GraspPhysics | None = None) -> str:
    """MJCF of the scene (cached per spec)."""
    spec = SceneSpec(env, object_name, physics or GraspPhysics())
    if spec not in _XML_CACHE:
        _XML_CACHE[spec] = mjcf(spec)
    return _XML_CACHE[spec]


def build_model(
    env: str, object_name: str, physics: GraspPhysics | None = None
):  # -> mujoco.MjModel
    """A fresh compiled MjModel of the scene (callers cache it per (env, object))."""
    import mujoco  # lazily: start-up time; writing a scene's XML does not need it

    return mujoco.MjModel.from_xml_string(scene_xml(env, object_name, physics))

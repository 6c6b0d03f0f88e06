"""The object catalogue: the four training objects and the four novel ones.

The geometry lives in Rust (``contact_sim::objects``), the single source of truth: MuJoCo
collides with exactly the mesh that the simulated gel feels. This module gives it Python names.

Object frame: origin at the centre of the bottom face, +z up along the object's axis, footprint
in the xy plane. All lengths in metres.

| name | shape | footprint (mm) | height | grasp height | texture |
|---|---|---|---|---|---|
| cylinder | cylinder | 35 diameter | 100 | 60 | knurl |
| hexagon | hexagonal prism | 35 across flats (x), 40.4 across corners (y) | 100 | 60 | ribs |
| ellipse | elliptical cylinder | 40 x 30 | 100 | 60 | print |
| cuboid | box | 40 x 30 | 100 | 60 | cardboard |
| big_bottle | cylinder, 5 mm 45-degree chamfer on the bottom edge | 45 diameter | 120 | 70 | ribs |
| small_bottle | cylinder | 30 diameter | 90 | 55 | print |
| charger | rounded box, 6 mm corner radius | 42 x 26 | 70 | 45 | grain |
| paper_box | box | 45 x 32 | 100 | 60 | cardboard |
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from tactinsert import _native

# The catalogue's names in its order: training objects first, then the novel ones.
TRAINING_OBJECTS: tuple[str, ...] = tuple(
    d["name"] for d in _native.object_catalogue() if not d["novel"]
)
NOVEL_OBJECTS: tuple[str, ...] = tuple(d["name"] for d in _native.object_catalogue() if d["novel"])
ALL_OBJECTS: tuple[str, ...] = TRAINING_OBJECTS + NOVEL_OBJECTS


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue object (metres). ``width`` is the extent along x, ``depth`` along y."""

    name: str
    kind: str
    novel: bool
    width: float
    depth: float
    height: float
    grasp_height: float
    texture: str
    texture_amplitude: float
    chamfer: float
    corner_radius: float


@cache
def _catalogue() -> dict[str, ObjectSpec]:
    return {d["name"]: ObjectSpec(**d) for d in _native.object_catalogue()}


def all_objects() -> tuple[ObjectSpec, ...]:
    """Every object, training objects first."""
    return tuple(_catalogue().values())


def get_object(name: str) -> ObjectSpec:
    """The spec of ``name``; ValueError listing the valid names otherwise."""
    cat = _catalogue()
    if name not in cat:
        raise ValueError(f"unknown object {name!r}; valid names: {', '.join(cat)}")
    return cat[name]


def footprint(name: str, offset: float = 0.0, n: int = 64) -> np.ndarray:
    """Convex bottom outline ``(K, 2)`` float64 (m, counter-clockwise), grown by ``offset``.

    Curved outlines get about ``n`` points; the offset curve is exact (rounded corners for
    polygons), so ``footprint(name, 0.0015)`` is the outline of the hole (3 mm clearance across).
    """
    get_object(name)
    return _native.object_footprint(name, float(offset), int(n))


@cache
def _mesh(name: str, segments: int) -> tuple[np.ndarray, np.ndarray]:
    v, f = _native.object_mesh(name, segments)
    v.setflags(write=False)
    f.setflags(write=False)
    return v, f


def mesh(name: str, segments: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Closed convex triangle mesh: vertices ``(N, 3)`` float64 m, faces ``(M, 3)`` int32.

    Faces are counter-clockwise seen from outside. The chamfer and rounded corners are in it.
    The arrays are cached and read-only; copy them to modify.
    """
    get_object(name)
    return _mesh(name, int(segments))

"""Geometric capture: which pose errors must insert, which must be blocked, and the band between.

For the hole and the U wall's slot (``tactinsert.sim.scenes``), an error ``(x m, y m, theta rad)``
of the object's frame in the target frame is

- ``FITS``: the whole footprint, moved by the error, lies inside the opening (it touches no rim):
  the attempt must insert;
- ``RIM``: even the footprint shrunk by its chamfer and by the rounding of its bottom edge
  (``OBJECT_EDGE_ROUNDING``) does not fit in the opening widened by the rounding of the rim
  (``RIM_EDGE_ROUNDING``: at the top of a rounded rim the opening is wider by its radius): the
  object's flat bottom lands on the rim's flat top, and the attempt must be blocked;
- ``BAND``: between the two, a chamfer or a rounded edge meets the rim, and the physics decides
  (how far the chamfer guides the object against the grasp's lateral compliance).

The containment is exact, computed in Rust (``contact_sim::objects::capture``) from the
catalogue's footprint description (a convex core grown by a radius), not from sampled outlines.
Only the two constrained environments have an opening that closes on both sides of an axis:
``CAPTURE_ENVIRONMENTS``.
"""

from __future__ import annotations

import numpy as np

from tactinsert import _native
from tactinsert.sim import objects, scenes

# m: the largest rounding of the object's bottom edge and of the rim's edge that a
# machined or moulded part has without being chamfered on purpose ("at most 0.5 mm" each).
OBJECT_EDGE_ROUNDING = 0.0005
RIM_EDGE_ROUNDING = 0.0005

FITS, BAND, RIM = 0, 1, 2
CLASS_NAMES: tuple[str, ...] = ("fits", "band", "rim")
CAPTURE_ENVIRONMENTS: tuple[str, ...] = ("u_wall", "hole")


def _opening(env: str, object_name: str) -> dict[str, object]:
    """The opening of ``env`` for ``object_name`` as ``capture_fits`` takes it."""
    if env not in CAPTURE_ENVIRONMENTS:
        raise ValueError(f"env: expected one of {CAPTURE_ENVIRONMENTS}, got {env!r}")
    if env == "hole":
        return {"gap": scenes.side_gap("hole")}
    normals, offsets = scenes.free_region(env, scenes.fixture_footprint(env, object_name))
    return {
        "normals": np.ascontiguousarray(normals, dtype=np.float64),
        "offsets": np.ascontiguousarray(offsets, dtype=np.float64),
    }


def _errors(errors: np.ndarray) -> np.ndarray:
    e = np.ascontiguousarray(np.asarray(errors, dtype=np.float64))
    if e.ndim == 1:
        e = e.reshape(1, -1)
    if e.ndim != 2 or e.shape[1] != 3:
        raise ValueError(f"errors: expected shape (N, 3) or (3,), got {np.shape(errors)}")
    return e


def fits(
    env: str,
    object_name: str,
    errors: np.ndarray,
    erode: float = 0.0,
    grow: float = 0.0,
) -> np.ndarray:
    """(N,) bool: the footprint shrunk by ``erode`` (m), moved by each error, lies inside the
    opening of ``env`` widened by ``grow`` (m)."""
    objects.get_object(object_name)
    return _native.capture_fits(
        object_name, _errors(errors), float(erode), float(grow), **_opening(env, object_name)
    )


def rim_erosion(object_name: str) -> float:
    """How far (m) the footprint shrinks before its bottom is flat: chamfer plus edge rounding."""
    return float(objects.get_object(object_name).chamfer) + OBJECT_EDGE_ROUNDING


def classify(env: str, object_name: str, errors: np.ndarray) -> np.ndarray:
    """(N,) int8: ``FITS``, ``BAND`` or ``RIM`` for each error (see the module docstring)."""
    e = _errors(errors)
    whole = fits(env, object_name, e)
    flat = fits(env, object_name, e, erode=rim_erosion(object_name), grow=RIM_EDGE_ROUNDING)
    out = np.full(len(e), BAND, dtype=np.int8)
    out[whole] = FITS
    out[~flat] = RIM
    return out

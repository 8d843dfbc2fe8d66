"""Where a held object sits in the palm frame, and its coal shape.

The grasp frame has its origin midway between the thumb tip and the opposing fingertip(s) and
its x axis from the thumb towards them: the opposition axis of the data set's configurations.
This is a kinematic estimate for distances (optimiser, pre-check) and the simulator's starting
pose; the simulator then lets the object settle where the fingers actually hold it.
"""

from __future__ import annotations

from collections.abc import Sequence

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from planner.types import ObjectConfig


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u x v of two 3-vectors by np.cross's own arithmetic (the same values), in a tenth of its
    time: each placement makes two frames (2 us against 29 us a product)."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def _perpendicular(u: np.ndarray) -> np.ndarray:
    helper = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    v = _cross(u, helper)
    return v / np.linalg.norm(v)


def frame_along(x: np.ndarray) -> np.ndarray:
    """A rotation whose first column is the unit vector x and whose second is perpendicular to x
    and the palm normal (z) where it can be."""
    y = _perpendicular(x)
    return np.column_stack([x, y, _cross(x, y)])


def grasp_frame(
    tips_m: npt.ArrayLike, fingertip_names: Sequence[str], opposing: Sequence[str], thumb: str
) -> pin.SE3:
    """From fingertip positions (n_tips, 3) in the palm frame: midway between ``thumb`` and the
    mean of ``opposing``, x from the thumb towards them (the hand's roles, Hand.fingers)."""
    tips = np.asarray(tips_m, dtype=np.float64)
    names = list(fingertip_names)
    thumb_m = tips[names.index(thumb)]
    other_m = tips[[names.index(n) for n in opposing]].mean(axis=0)
    gap = other_m - thumb_m
    length = float(np.linalg.norm(gap))
    x = gap / length if length > 1e-9 else np.array([1.0, 0.0, 0.0])
    return pin.SE3(frame_along(x), 0.5 * (thumb_m + other_m))


def shape_key(obj: ObjectConfig) -> tuple:
    """What object_shape depends on: a cache key for queries built on the object's shape."""
    return (obj.shape, tuple(obj.geometry_mm), obj.opposition_along_axis)


def object_shape(obj: ObjectConfig) -> tuple[coal.CollisionGeometry, pin.SE3]:
    """The coal shape of ``obj`` and its pose in the grasp frame (coal cylinders run along z)."""
    g = np.asarray(obj.geometry_mm, dtype=np.float64) * 1e-3
    if obj.shape == "ball":
        return coal.Sphere(g[0] / 2), pin.SE3.Identity()
    if obj.shape == "cylinder":
        shape = coal.Cylinder(g[0] / 2, g[1])
        if obj.opposition_along_axis:
            # axis (z of the cylinder) along the opposition axis x of the grasp frame
            return shape, pin.SE3(pin.utils.rotate("y", np.pi / 2), np.zeros(3))
        return shape, pin.SE3.Identity()
    if obj.shape == "box":
        return coal.Box(g[0], g[1], g[2]), pin.SE3.Identity()
    raise ValueError(f"unknown shape {obj.shape!r}")


def object_placements_blended(start: pin.SE3, end: pin.SE3, times: npt.ArrayLike) -> list[pin.SE3]:
    """The object's pose at each time t in [0, 1], moving on the SE(3) geodesic from start to end."""
    return [pin.SE3.Interpolate(start, end, float(t)) for t in np.asarray(times)]

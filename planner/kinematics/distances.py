"""Signed distances as CasADi expressions (SX or MX): capsules against capsules, balls and boxes, and the
object's kind, dimensions and pose as the symbolic functions take them."""

from __future__ import annotations

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.kinematics import DistanceQuery

SHAPE_NONE, SHAPE_BALL, SHAPE_BOX, SHAPE_CYLINDER = "none", "ball", "box", "cylinder"
ANALYTIC_SHAPES = (SHAPE_NONE, SHAPE_BALL, SHAPE_BOX)
NUMERICAL_SHAPES = (SHAPE_CYLINDER,)
DISTANCE_EPS_M2 = 1e-20  # added under sqrt: at most 1e-10 m of bias, finite curvature at 0
_NO_AXIS = -1.0  # a separating-axis gap (m) that never wins the max: far below any depth
N_DIMENSIONS = 3  # object dimensions carried in p: ball (radius), cylinder (radius, half length), box (half sides)


def _norm(v) -> casadi.SX:
    return casadi.sqrt(casadi.sumsqr(v) + DISTANCE_EPS_M2)


def _clamp(x, lo, hi):
    return casadi.fmin(casadi.fmax(x, lo), hi)


def _safe(denominator, tiny: float = 1e-30):
    # if_else evaluates both branches: a zero denominator in the branch not taken would still
    # put NaN into the derivatives
    return casadi.if_else(casadi.fabs(denominator) > tiny, denominator, 1.0)


def point_segment_distance_m(c, p0, p1):
    """|c - closest point of segment p0-p1| (all 3-vectors)."""
    d = p1 - p0
    t = _clamp(casadi.dot(c - p0, d) / _safe(casadi.dot(d, d)), 0.0, 1.0)
    return _norm(p0 + t * d - c)


def segment_segment_distance_m(p0, p1, q0, q1):
    """The distance between segments p0-p1 and q0-q1 (Ericson, Real-Time Collision Detection 5.1.9)."""
    s, t = segment_segment_closest(p0, p1, q0, q1)
    return _norm(p0 + s * (p1 - p0) - q0 - t * (q1 - q0))


def segment_segment_closest(p0, p1, q0, q1):
    """(s, t) in [0, 1]: the points p0 + s (p1 - p0) and q0 + t (q1 - q0) where the segments come
    nearest (Ericson 5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = casadi.dot(d1, d1), casadi.dot(d2, d2), casadi.dot(d2, r)
    c, b = casadi.dot(d1, r), casadi.dot(d1, d2)
    denominator = a * e - b * b
    # parallel segments: every s is as close as any other; Ericson takes 0
    s = casadi.if_else(denominator > 1e-12 * a * e, _clamp((b * f - c * e) / _safe(denominator), 0.0, 1.0), 0.0)
    t = (b * s + f) / _safe(e)
    s = casadi.if_else(t < 0, _clamp(-c / _safe(a), 0.0, 1.0), casadi.if_else(t > 1, _clamp((b - c) / _safe(a), 0.0, 1.0), s))
    return s, _clamp(t, 0.0, 1.0)


def _sorted(values: list) -> list:
    """Odd-even transposition sort of a short list of expressions (fmin/fmax exchanges)."""
    values = list(values)
    n = len(values)
    for round_ in range(n):
        for i in range(round_ % 2, n - 1, 2):
            values[i], values[i + 1] = casadi.fmin(values[i], values[i + 1]), casadi.fmax(values[i], values[i + 1])
    return values


def _box_excess_squared(x, half):
    """Squared distance of a point x (box coordinates) from the box |x_i| <= half_i."""
    return casadi.sumsqr(casadi.fmax(casadi.fabs(x) - half, 0.0))


def segment_box_signed_distance_m(p0, p1, rotation, translation, half):
    """Signed distance from segment p0-p1 (palm frame) to the box at (rotation, translation) with half sides ``half``.

    Outside: the squared point-box distance along the segment is convex and piecewise
    quadratic in t with breakpoints where a coordinate crosses a face plane; on each of the 7
    pieces between the sorted breakpoints it is one quadratic, whose minimiser clamped to the
    piece is a candidate, and the least candidate is the exact minimum. Overlapping: minus the
    penetration depth, the least overlap over the facet normals of the Minkowski difference
    (box faces and each box edge crossed with the segment), which is exactly the separating-axis
    maximum; that maximum is also > 0 exactly when the two are apart, so it picks the branch.
    """
    x0 = casadi.mtimes(rotation.T, p0 - translation)
    x1 = casadi.mtimes(rotation.T, p1 - translation)
    b = x1 - x0
    breaks = []
    for i in range(3):
        for sign in (-1.0, 1.0):
            breaks.append(_clamp((sign * half[i] - x0[i]) / _safe(b[i]), 0.0, 1.0))
    knots = [0.0, *_sorted(breaks), 1.0]
    candidates = []
    for lo, hi in zip(knots[:-1], knots[1:]):
        middle = x0 + 0.5 * (lo + hi) * b
        numerator, denominator = 0.0, 0.0
        for i in range(3):
            target = casadi.if_else(middle[i] > half[i], half[i], casadi.if_else(middle[i] < -half[i], -half[i], 0.0))
            active = casadi.fabs(middle[i]) > half[i]
            numerator = numerator + casadi.if_else(active, (x0[i] - target) * b[i], 0.0)
            denominator = denominator + casadi.if_else(active, b[i] * b[i], 0.0)
        t = casadi.if_else(denominator > 1e-30, -numerator / _safe(denominator), 0.5 * (lo + hi))
        t = _clamp(t, lo, hi)
        candidates.append(_box_excess_squared(x0 + t * b, half))
    outside = casadi.sqrt(casadi.mmin(casadi.vertcat(*candidates)) + DISTANCE_EPS_M2)

    gaps = []
    axes = [casadi.DM(np.eye(3)[:, i]) for i in range(3)]
    for i in range(3):
        cross = casadi.cross(axes[i], b)
        length = casadi.norm_2(cross)
        gaps.append((axes[i], None))
        gaps.append((cross / _safe(length, 1e-12), length))
    separations = []
    for n, length in gaps:
        a, c = casadi.dot(n, x0), casadi.dot(n, x1)
        reach = casadi.dot(half, casadi.fabs(n))
        gap = casadi.fmax(casadi.fmin(a, c), -casadi.fmax(a, c)) - reach
        if length is not None:  # an edge parallel to the segment gives no axis
            gap = casadi.if_else(length > 1e-9 * casadi.norm_2(b) + 1e-15, gap, _NO_AXIS)
        separations.append(gap)
    separation = casadi.mmax(casadi.vertcat(*separations))
    return casadi.if_else(separation > 0, outside, separation)


def box_box_separation_m(rotation_a, translation_a, half_a, rotation_b, translation_b, half_b):
    """The largest gap between two boxes over the separating axes (the 3 face normals of each and
    the 9 edge x edge axes: every facet normal of their Minkowski difference). Overlapping, it
    is minus the penetration depth, exactly (what EPA converges to); apart, a lower bound of the
    distance, positive exactly when they are apart."""
    axes_a = [rotation_a[:, i] for i in range(3)]
    axes_b = [rotation_b[:, i] for i in range(3)]
    between = translation_b - translation_a
    candidates = [(n, None) for n in axes_a + axes_b]
    for u in axes_a:
        for v in axes_b:
            cross = casadi.cross(u, v)
            length = casadi.norm_2(cross)
            candidates.append((cross / _safe(length, 1e-12), length))
    gaps = []
    for n, length in candidates:
        reach = sum(half_a[i] * casadi.fabs(casadi.dot(n, axes_a[i])) for i in range(3))
        reach = reach + sum(half_b[i] * casadi.fabs(casadi.dot(n, axes_b[i])) for i in range(3))
        gap = casadi.fabs(casadi.dot(n, between)) - reach
        if length is not None:  # parallel edges give no axis
            gap = casadi.if_else(length > 1e-9, gap, _NO_AXIS)
        gaps.append(gap)
    return casadi.mmax(casadi.vertcat(*gaps))


# --- the object -------------------------------------------------------------------------------------


def object_kind(terms: DistanceQuery) -> str:
    """none | ball | cylinder | box: the shape of the query's object geometry."""
    if terms.object_index < 0:
        return SHAPE_NONE
    shape = terms.geometry.geometryObjects[terms.object_index].geometry
    if isinstance(shape, coal.Sphere):
        return SHAPE_BALL
    if isinstance(shape, coal.Cylinder):
        return SHAPE_CYLINDER
    if isinstance(shape, coal.Box):
        return SHAPE_BOX
    raise NotImplementedError(f"object shape {type(shape).__name__}")


def object_dimensions_m(terms: DistanceQuery) -> np.ndarray:
    """(3,): the query's object as shape_dimensions_m gives it; zeros without an object."""
    if object_kind(terms) == SHAPE_NONE:
        return np.zeros(N_DIMENSIONS)
    return shape_dimensions_m(terms.geometry.geometryObjects[terms.object_index].geometry)


def shape_dimensions_m(shape: coal.CollisionGeometry) -> np.ndarray:
    """(3,): ball (radius, 0, 0), cylinder (radius, half length, 0), box (half sides)."""
    if isinstance(shape, coal.Sphere):
        return np.array([shape.radius, 0.0, 0.0])
    if isinstance(shape, coal.Cylinder):
        return np.array([shape.radius, shape.halfLength, 0.0])
    if isinstance(shape, coal.Box):
        return np.asarray(shape.halfSide, dtype=np.float64).copy()
    raise NotImplementedError(f"object shape {type(shape).__name__}")


def capsule_object_distance_m(kind: str, start, end, radius: float, rotation, translation, dimensions):
    """Signed distance of a capsule (segment start-end, radius) to the analytic object ``kind``."""
    if kind == SHAPE_BALL:
        return point_segment_distance_m(translation, start, end) - radius - dimensions[0]
    if kind == SHAPE_BOX:
        return segment_box_signed_distance_m(start, end, rotation, translation, dimensions) - radius
    raise NotImplementedError(f"no analytic distance to a {kind}: it is evaluated by coal (_CoalDistances)")


def pose_vector(placement: pin.SE3 | None) -> np.ndarray:
    """An object pose as the symbolic functions take it (12,): the rotation column-major (as
    casadi.reshape reads it), then the translation; None (no object) gives the identity."""
    if placement is None:
        return np.concatenate([np.eye(3).ravel(order="F"), np.zeros(3)])
    return np.concatenate([placement.rotation.ravel(order="F"), placement.translation])


def _pose_from_vector(pose):
    return casadi.reshape(pose[:9], 3, 3), pose[9:12]

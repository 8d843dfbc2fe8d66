"""Signed distances as CasADi expressions (SX or MX): capsules against capsules, balls, boxes and
cylinders, and the object's kind, dimensions and pose as the symbolic functions take them."""

from __future__ import annotations

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.kinematics import DistanceQuery

SHAPE_NONE, SHAPE_BALL, SHAPE_BOX, SHAPE_CYLINDER = "none", "ball", "box", "cylinder"
ANALYTIC_SHAPES = (SHAPE_NONE, SHAPE_BALL, SHAPE_BOX, SHAPE_CYLINDER)
DISTANCE_EPS_M2 = 1e-20  # added under sqrt: at most 1e-10 m of bias, finite curvature at 0
_NO_AXIS = -1.0  # a separating-axis gap (m) that never wins the max: far below any depth
N_DIMENSIONS = 3  # object dimensions carried in p: ball (radius), cylinder (radius, half length), box (half sides)
# A cylinder's rim against the inside of a segment (segment_cylinder_signed_distance_m): the best
# of RIM_GRID + 1 directions on each half circle, then RIM_NEWTON safeguarded Newton steps. Against
# a brute-force maximisation over the sphere (400 random segments, a quarter aimed at the rim):
# 6e-14 mm; 8 and 4 steps without the half step left one case 0.09 mm short.
RIM_GRID, RIM_NEWTON = 8, 5
RIM_DIRECTIONS = 4  # (cos, sin) on each of the two half circles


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


# --- capsule against cylinder -------------------------------------------------------------------
#
# The signed distance of two convex sets is the largest gap along any unit direction n,
# max_n [min_{x in S} n.x - h_C(n)] (h_C the support function; positive apart, minus the
# penetration depth overlapping), so any direction's gap is a lower bound and the best of a set of
# candidates is exact when the maximiser is among them. For a segment S against the cylinder C
# (axis z, radius R, half length H, in its own frame: h_C(n) = H |n_z| + R |n_xy|) it is always
# one of: the cap normals +-z; the best direction normal to the axis (the projected segment's
# distance from the axis); the outward normal at an end of S that lies beyond the rim (where the
# support of S is that end); or a direction normal to S (where its support is the whole segment)
# whose support on C is the rim, the one case with no closed form (the line-circle quartic): a
# search on the half circle of directions normal to S on each side of the axis plane.


def _cylinder_support(n, radius, half):
    return half * casadi.fabs(n[2]) + radius * casadi.sqrt(n[0] ** 2 + n[1] ** 2 + DISTANCE_EPS_M2)


def _rim_gap(c, s, k, w, a, radius):
    """The gap along n = c e1 + s e2 (the half circle c >= 0 normal to the segment): k c + w s - R |n_xy|."""
    return k * c + w * s - radius * casadi.sqrt(casadi.fmax(1.0 - a * a * c * c, 0.0) + DISTANCE_EPS_M2)


def _turned(c, s, step):
    """(c, s) turned by atan(step), kept on the half circle c >= 0 (no trigonometry in the loop)."""
    scale = 1.0 / casadi.sqrt(1.0 + step * step)
    turned_c, turned_s = (c - step * s) * scale, (s + step * c) * scale
    inside = turned_c >= 0
    return casadi.if_else(inside, turned_c, 0.0), casadi.if_else(inside, turned_s, casadi.sign(turned_s))


def _rim_direction(k, w, a, radius):
    """The best (c, s) of _rim_gap: a grid, then Newton steps in the angle, each taken (or its half)
    only where it gains."""
    best = None
    for i in range(RIM_GRID + 1):
        angle = -np.pi / 2 + np.pi * i / RIM_GRID
        c, s = (0.0 if i in (0, RIM_GRID) else float(np.cos(angle))), float(np.sin(angle))
        value = _rim_gap(c, s, k, w, a, radius)
        if best is None:
            best = (c, s, value)
        else:
            better = value > best[2]
            best = tuple(casadi.if_else(better, new, old) for new, old in zip((c, s, value), best))
    c, s, value = best
    limit = 0.5 * np.tan(np.pi / RIM_GRID)  # half the grid's spacing
    for _ in range(RIM_NEWTON):
        q = casadi.fmax(1.0 - a * a * c * c, 0.0) + DISTANCE_EPS_M2
        root = casadi.sqrt(q)
        slope = -k * s + w * c - radius * a * a * c * s / root
        curvature = -k * c - w * s - radius * (a * a * (c * c - s * s) / root - (a * a * c * s) ** 2 / (q * root))
        step = casadi.if_else(curvature < 0, -slope / _safe(curvature), 0.25 * limit * casadi.sign(slope))
        step = _clamp(step, -limit, limit)
        for tried in (step, 0.5 * step):
            tried_c, tried_s = _turned(c, s, tried)
            tried_value = _rim_gap(tried_c, tried_s, k, w, a, radius)
            better = tried_value > value
            c, s, value = (casadi.if_else(better, new, old) for new, old in ((tried_c, c), (tried_s, s), (tried_value, value)))
    return c, s


def _in_cylinder_frame(p0, p1, rotation, translation):
    return casadi.mtimes(rotation.T, p0 - translation), casadi.mtimes(rotation.T, p1 - translation)


def _normal_plane(x0, x1):
    """The segment, its length, and the plane normal to it: e1 along the axis' part in it (of
    length a), e2 = segment x e1."""
    segment = x1 - x0
    length = _norm(segment)
    along = segment / length
    axis_part = casadi.vertcat(0.0, 0.0, 1.0) - along[2] * along
    a = _norm(axis_part)
    e1 = axis_part / a
    return segment, length, a, e1, casadi.cross(along, e1)


def _rim_search(x0, a, e1, e2, radius, half):
    """cylinder_rim_directions from the segment's start and normal plane (cylinder frame)."""
    found = []
    for side in (1.0, -1.0):
        found += _rim_direction(side * casadi.dot(x0, e1) - half * a, side * casadi.dot(x0, e2), a, radius)
    return casadi.vertcat(*found)


def cylinder_rim_directions(p0, p1, rotation, translation, radius, half):
    """(RIM_DIRECTIONS,): the rim search's best directions normal to segment p0-p1, (c, s) on each side."""
    x0, x1 = _in_cylinder_frame(p0, p1, rotation, translation)
    _, _, a, e1, e2 = _normal_plane(x0, x1)
    return _rim_search(x0, a, e1, e2, radius, half)


def segment_cylinder_signed_distance_m(p0, p1, rotation, translation, radius, half, rim=None):
    """Signed distance from segment p0-p1 (palm frame) to the solid cylinder at (rotation,
    translation) along its z, of ``radius`` and half length ``half``: the best gap of the candidate
    directions above (exact to 6e-14 mm against a brute-force maximisation; coal's GJK and EPA
    are within 1e-3 mm of it). rim: the rim directions to take (cylinder_rim_directions; None:
    searched here). The distance is stationary in them, so its gradient with them held fixed is
    its gradient (the envelope theorem): callers differentiate that, not through the search."""
    x0, x1 = _in_cylinder_frame(p0, p1, rotation, translation)
    segment, length, a, e1, e2 = _normal_plane(x0, x1)
    if rim is None:
        rim = _rim_search(x0, a, e1, e2, radius, half)
    gaps = [casadi.fmin(x0[2], x1[2]) - half, -casadi.fmax(x0[2], x1[2]) - half]  # the caps
    across = segment[:2]
    t = _clamp(-casadi.dot(x0[:2], across) / _safe(casadi.dot(across, across)), 0.0, 1.0)
    gaps.append(_norm(x0[:2] + t * across) - radius)  # the side
    for end in (x0, x1):  # the rim, supported at an end beyond it
        rho = casadi.sqrt(end[0] ** 2 + end[1] ** 2 + DISTANCE_EPS_M2)
        radial, axial = rho - radius, casadi.fabs(end[2]) - half
        n = casadi.vertcat(end[0] / rho * radial, end[1] / rho * radial, casadi.sign(end[2]) * axial)
        n = n / _norm(n)
        gap = casadi.fmin(casadi.dot(n, x0), casadi.dot(n, x1)) - _cylinder_support(n, radius, half)
        gaps.append(casadi.if_else(casadi.logic_and(radial > 0, axial > 0), gap, _NO_AXIS))
    has_plane = casadi.logic_and(length > 1e-12, a > 1e-9)  # a segment along the axis: only the side and caps
    for k, side in enumerate((1.0, -1.0)):  # the rim, supported along the segment
        n = side * (rim[2 * k] * e1 + rim[2 * k + 1] * e2)
        n_xy = casadi.sqrt(n[0] ** 2 + n[1] ** 2 + DISTANCE_EPS_M2)
        touch = casadi.vertcat(radius * n[0] / n_xy, radius * n[1] / n_xy, half * casadi.sign(n[2]))
        # n is normal to the segment, so any of its points gives the gap; the one facing the rim
        # point gives the gradient its split between the two ends
        t = _clamp(casadi.dot(touch - x0, segment) / _safe(casadi.dot(segment, segment)), 0.0, 1.0)
        gap = casadi.dot(n, x0 + t * segment) - _cylinder_support(n, radius, half)
        gaps.append(casadi.if_else(has_plane, gap, _NO_AXIS))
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


def capsule_object_distance_m(kind: str, start, end, radius: float, rotation, translation, dimensions, rim=None):
    """Signed distance of a capsule (segment start-end, radius) to the object ``kind``; rim: a
    cylinder's rim directions (segment_cylinder_signed_distance_m)."""
    if kind == SHAPE_BALL:
        return point_segment_distance_m(translation, start, end) - radius - dimensions[0]
    if kind == SHAPE_BOX:
        return segment_box_signed_distance_m(start, end, rotation, translation, dimensions) - radius
    if kind == SHAPE_CYLINDER:
        return segment_cylinder_signed_distance_m(start, end, rotation, translation, dimensions[0], dimensions[1], rim) - radius
    raise NotImplementedError(f"no distance to a {kind}")


def pose_vector(placement: pin.SE3 | None) -> np.ndarray:
    """An object pose as the symbolic functions take it (12,): the rotation column-major (as
    casadi.reshape reads it), then the translation; None (no object) gives the identity."""
    if placement is None:
        return np.concatenate([np.eye(3).ravel(order="F"), np.zeros(3)])
    return np.concatenate([placement.rotation.ravel(order="F"), placement.translation])


def _pose_from_vector(pose):
    return casadi.reshape(pose[:9], 3, 3), pose[9:12]

"""One waypoint's kinematic residual rows: the one definition of the aperture, collision and grip
terms. IPOPT's NLP squares them into its costs (nlp.py); the SQP evaluates them with their
Jacobian through ``stage_evaluation`` (compiled C, or CasADi's virtual machine), along the
directions it is given in the motors: the decoder's dq/dz, so the SQP gets d rows / dz at once.

Rows, for a hand with T fingertips and P distance pairs (finger-finger first, then finger-object):

    aperture   (T)  sqrt(w_ap) mask_f (1000 |tip_f - thumb| - target_f)      mm, 0 for the thumb
    collision  (P)  sqrt(w_coll) max(0, d*_p - d_p)                          mm
    grip       (T)  sqrt(w_grip) mask_f max(0, min_{p of f} d_p - limit_f)   mm, a finger's nearest capsule

``stage_evaluation`` is an MX graph of small SX functions: the forward kinematics with its
Jacobian, one pair distance of each kind with its gradient, mapped over the pairs, and the rows
chained through them. CasADi switches leave out what no row needs: the gradient of a
finger-finger pair clear of its threshold, and the exact distance of a box's or cylinder's pair
that no row reads (_bounded_object_pairs); the rows and their Jacobian are the same. The
generated C then holds each formula once (inlined into one SX expression, the iCub's 79 pairs
and their Jacobian are 0.9 MB of C that gcc needs 20-40 s for).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi
import numpy as np

from planner.cache import LruCache
from planner.compiled import sx_function
from planner.kinematics import FINGER_FINGER, DistanceQuery
from planner.optimise.config import TERMS
from planner.kinematics.distances import (
    N_DIMENSIONS,
    RIM_DIRECTIONS,
    SHAPE_BOX,
    SHAPE_CYLINDER,
    SHAPE_NONE,
    _norm,
    _pose_from_vector,
    capsule_object_distance_m,
    cylinder_rim_directions,
    segment_segment_distance_m,
)
from planner.kinematics.symbolic import SymbolicKinematics, symbolic_kinematics


@dataclass(frozen=True)
class StageLayout:
    """What the rows are built for: the hand's tips and pairs, and the object's kind."""

    kind: str  # SHAPE_*
    thumb_tip: int
    n_tips: int
    finger_pairs: tuple[tuple[int, int], ...]  # capsule columns (SymbolicKinematics) per finger-finger pair
    object_capsules: tuple[int, ...]  # capsule column per finger-object pair
    object_fingers: tuple[int, ...]  # the fingertip owning each finger-object pair (-1: none)

    @property
    def n_pairs(self) -> int:
        return len(self.finger_pairs) + len(self.object_capsules)

    @property
    def n_rows(self) -> int:
        return 2 * self.n_tips + self.n_pairs

    def blocks(self) -> dict[str, np.ndarray]:
        """The row indices of each term."""
        t, p = self.n_tips, self.n_pairs
        return {"aperture": np.arange(t), "collision": t + np.arange(p), "grip": t + p + np.arange(t)}


_layouts: LruCache[StageLayout] = LruCache(64)  # queries (hands x object shapes x pair sets) x kinds


def stage_layout(terms: DistanceQuery, kind: str, thumb_tip: int) -> StageLayout:
    """The query's pairs as capsule columns of the symbolic kinematics; ``kind``: the object's
    shape at the waypoints (SHAPE_NONE: no object, its pairs left out). Made once per query
    (shared, cached) and arguments: 40 us, twice a request otherwise."""
    return _layouts.get_or_build((terms, kind, thumb_tip), lambda: _stage_layout(terms, kind, thumb_tip))


def _stage_layout(terms: DistanceQuery, kind: str, thumb_tip: int) -> StageLayout:
    kin = symbolic_kinematics(terms.kinematics)
    column = {g: k for k, g in enumerate(kin.capsule_geometries)}
    kinds = terms.pair_kinds
    if np.any(np.diff(kinds) < 0):
        raise ValueError("the query's finger-finger pairs must come before its finger-object pairs")
    finger_pairs, object_capsules, object_fingers = [], [], []
    for (i, j), pair_kind, label in zip(terms.pairs, kinds, terms.pair_labels):
        if i not in column or (pair_kind == FINGER_FINGER and j not in column):
            raise NotImplementedError(f"pair {label}: only capsules of the hand have symbolic distances")
        if pair_kind == FINGER_FINGER:
            finger_pairs.append((column[i], column[j]))
        elif kind != SHAPE_NONE:
            object_capsules.append(column[i])
            object_fingers.append(terms.tip_names.index(label[0]) if label[0] in terms.tip_names else -1)
    return StageLayout(kind, thumb_tip, len(terms.tip_names), tuple(finger_pairs), tuple(object_capsules), tuple(object_fingers))


# The stage's request-specific inputs after q, in order; the NLP and the SQP pass them alike.
# root_weights: the square roots of the weights (TERMS order), taken outside the graph: the
# derivative of sqrt at a weight of 0 is infinite, and IPOPT's multipliers differentiate in p.
PARAMETERS = ("targets_mm", "mask", "thresholds_mm", "pose", "dimensions_m", "grip_mm", "grip_mask", "root_weights")


def parameter_symbols(layout: StageLayout, symbol) -> list:
    t = layout.n_tips
    sizes = (t, t, layout.n_pairs, 12, N_DIMENSIONS, t, t, len(TERMS))
    return [symbol(name, size) for name, size in zip(PARAMETERS, sizes)]


def residual_rows(layout: StageLayout, tips, distances, targets, mask, thresholds, pose, dimensions, grip_limits, grip_mask, root_weights):
    """The rows (n_rows,) from the fingertips (3, T, metres) and the pair distances (P, mm)."""
    del pose, dimensions  # the distances already carry the object
    root = dict(zip(TERMS, casadi.vertsplit(root_weights)))
    thumb = tips[:, layout.thumb_tip]
    aperture = []
    for f in range(layout.n_tips):
        gap_mm = 1000.0 * _norm(tips[:, f] - thumb) if f != layout.thumb_tip else 0.0
        aperture.append(root["aperture"] * mask[f] * (gap_mm - targets[f]))
    collision = root["collision"] * casadi.fmax(thresholds - distances, 0.0)
    n_ff = len(layout.finger_pairs)
    grip = []
    for f in range(layout.n_tips):
        own = [n_ff + k for k, owner in enumerate(layout.object_fingers) if owner == f]
        if own:
            grip.append(root["grip"] * grip_mask[f] * casadi.fmax(casadi.mmin(distances[own]) - grip_limits[f], 0.0))
        else:
            grip.append(0.0 * grip_mask[f])
    return casadi.vertcat(*aperture, collision, *grip)


def finger_distances_mm(layout: StageLayout, kin: SymbolicKinematics, starts, ends) -> list:
    """The finger-finger signed distances (mm), one expression each (the NLP's inlined graph)."""
    radii = kin.capsule_radii_m
    return [1000.0 * (segment_segment_distance_m(starts[:, i], ends[:, i], starts[:, j], ends[:, j]) - radii[i] - radii[j])
            for i, j in layout.finger_pairs]


def object_distances_mm(layout: StageLayout, kin: SymbolicKinematics, starts, ends, pose, dimensions) -> list:
    """The finger-object signed distances (mm) of an analytic shape, one expression each."""
    rotation, translation = _pose_from_vector(pose)
    radii = kin.capsule_radii_m
    return [1000.0 * capsule_object_distance_m(layout.kind, starts[:, i], ends[:, i], radii[i], rotation, translation, dimensions)
            for i in layout.object_capsules]


def _kinematics_with_jacobian(kin: SymbolicKinematics, n_seeds: int) -> casadi.Function:
    """(q, seeds (n_seeds, n): directions in the motors, a row each) -> tips (3, T), their
    derivatives along the seeds (3 n_seeds, T: column f is d tip_f / dq seeds', column-major), and
    the same for the capsules' start and end points. Along the decoder's two latent directions,
    not the nine motors: every gradient downstream is then two columns wide (a third less C time
    for the iCub's stage, and the SQP's chain through dq/dz done here)."""
    q = casadi.SX.sym("q_deg", kin.function.size1_in(0))
    seeds = casadi.SX.sym("seeds", n_seeds, q.shape[0])
    outputs = []
    for points in kin.function(q):
        columns = points.shape[1]
        jacobians = [casadi.reshape(casadi.mtimes(casadi.jacobian(points[:, k], q), seeds.T), 3 * n_seeds, 1) for k in range(columns)]
        outputs += [points, casadi.horzcat(*jacobians) if jacobians else casadi.SX(3 * n_seeds, 0)]
    return sx_function("kinematics_jacobian", [q, seeds], outputs)


def _chained(distance, points: list, jacobians: list, n: int):
    """d distance along the n seeds (1, n) through the points (3-vectors) and their derivatives (3 n, column-major)."""
    gradient = 0
    for point, jacobian in zip(points, jacobians):
        gradient = gradient + casadi.mtimes(casadi.gradient(distance, point).T, casadi.reshape(jacobian, 3, n))
    return gradient


def _finger_pair_function(n: int) -> casadi.Function:
    points = [casadi.SX.sym(name, 3) for name in ("p0", "p1", "q0", "q1")]
    jacobians = [casadi.SX.sym(f"J{name}", 3 * n) for name in ("p0", "p1", "q0", "q1")]
    radii = casadi.SX.sym("radii", 2)
    distance = 1000.0 * (segment_segment_distance_m(*points) - radii[0] - radii[1])
    return sx_function("finger_pair", [*points, *jacobians, radii], [distance, _chained(distance, points, jacobians, n)])


# A pair whose distance (a finger-finger pair) or bound (a finger-object pair) clears its
# threshold by this much has no row to differentiate: covers the bound's own rounding and the
# 1e-10 m under every square root.
BOUND_MARGIN_MM = 1e-3
BOUNDED_KINDS = (SHAPE_BOX, SHAPE_CYLINDER)  # a ball's exact distance costs less than any test


def _finger_pair_distance_function() -> casadi.Function:
    """_finger_pair_function's distance alone (the same expression, so the same value)."""
    points = [casadi.SX.sym(name, 3) for name in ("p0", "p1", "q0", "q1")]
    radii = casadi.SX.sym("radii", 2)
    return sx_function("finger_pair_distance", [*points, radii], [1000.0 * (segment_segment_distance_m(*points) - radii[0] - radii[1])])


def _finger_pairs(n: int, inputs: list, thresholds):
    """The finger-finger distances (1, P_f) and their gradients (n, P_f): every distance, but a
    gradient only where the pair's collision row can have one (its distance not clear of its
    threshold; elsewhere the row and its derivative are 0, so the gradient's zero changes
    nothing). Nearly every pair is clear (98% of them on fresh requests), and the gradient, the
    chain through the four points' derivatives, is most of a pair's cost."""
    n_ff = int(inputs[0].shape[1])
    points, jacobians, radii = inputs[:4], inputs[4:8], inputs[8]
    distances = _finger_pair_distance_function().map(n_ff)(*points, radii)
    exact = _finger_pair_function(n)
    symbols = exact.mx_in()
    gradient = casadi.Function("finger_pair_gradient", symbols, [exact.call(symbols)[1]])
    none = casadi.Function("clear_pair", symbols, [casadi.MX.zeros(1, n)])
    near = distances - BOUND_MARGIN_MM <= thresholds
    return distances, casadi.Function.if_else("near_pair", gradient, none).map(n_ff)(near, *points, *jacobians, radii)


def _object_pair_function(kind: str, n: int) -> casadi.Function:
    points = [casadi.SX.sym("p0", 3), casadi.SX.sym("p1", 3)]
    jacobians = [casadi.SX.sym("Jp0", 3 * n), casadi.SX.sym("Jp1", 3 * n)]
    radius, pose, dimensions = casadi.SX.sym("radius"), casadi.SX.sym("pose", 12), casadi.SX.sym("dimensions_m", N_DIMENSIONS)
    rotation, translation = _pose_from_vector(pose)
    # A cylinder's distance is the best gap over directions, some searched (its rim): the gradient
    # at the found directions held fixed is the distance's gradient (distances.py), and costs a
    # third of the derivative through the search
    rim = casadi.SX.sym("rim", RIM_DIRECTIONS) if kind == SHAPE_CYLINDER else None
    distance = 1000.0 * capsule_object_distance_m(kind, *points, radius, rotation, translation, dimensions, rim)
    gradient = _chained(distance, points, jacobians, n)
    if rim is not None:
        found = cylinder_rim_directions(*points, rotation, translation, dimensions[0], dimensions[1])
        distance, gradient = casadi.substitute([distance, gradient], [rim], [found])
    return sx_function("object_pair", [*points, *jacobians, radius, pose, dimensions], [distance, gradient])


def _object_bound_function(kind: str) -> casadi.Function:
    """(p0, p1, radius, pose, dimensions) -> a lower bound (mm) of the capsule's signed distance
    to the object where it is positive: the distance to a capsule that holds the object (a
    cylinder's: its axis, its radius; a box's, the best of three: each axis with the radius of
    its cross-section's half diagonal). A tenth of the exact distance's cost (a cylinder's rim
    search, a box's pieces and axes)."""
    p0, p1, radius = casadi.SX.sym("p0", 3), casadi.SX.sym("p1", 3), casadi.SX.sym("radius")
    pose, dimensions = casadi.SX.sym("pose", 12), casadi.SX.sym("dimensions_m", N_DIMENSIONS)
    rotation, translation = _pose_from_vector(pose)
    if kind == SHAPE_CYLINDER:
        axes = [(rotation[:, 2] * dimensions[1], dimensions[0])]
    elif kind == SHAPE_BOX:
        axes = [
            (rotation[:, k] * dimensions[k], casadi.sqrt(sum(dimensions[j] ** 2 for j in range(3) if j != k)))
            for k in range(3)
        ]
    else:
        raise NotImplementedError(f"no bound for a {kind}")
    bounds = [segment_segment_distance_m(p0, p1, translation - half, translation + half) - holder - radius for half, holder in axes]
    return sx_function("object_bound", [p0, p1, radius, pose, dimensions], [1000.0 * casadi.mmax(casadi.vertcat(*bounds))])


def _bounded_object_pairs(layout: StageLayout, n: int, inputs: list, bound_inputs: list, thresholds, grip_mask):
    """The finger-object distances (1, P_o) and their gradients (n, P_o) as _object_pair_function
    gives them, except where a pair cannot change the rows: a pair of a finger without a grip
    row (grip_mask 0) whose lower bound (_object_bound_function) clears 0 and its collision
    threshold. Its collision row is 0 there and so is its derivative (its distance is past the
    threshold), and no grip row reads it: its exact distance (a cylinder's rim search, a box's
    pieces and axes) is not computed, the bound stands in for it with a zero gradient. The rows
    and their Jacobian are those of every pair computed (to the sign of a zero); the distances of
    such pairs are their bounds, above 0, so every distance at or below 0 is exact (the plan's
    least finger-object distance where the hand touches the object: problem.min_distances_mm)."""
    n_fo = len(layout.object_capsules)
    exact = _object_pair_function(layout.kind, n)
    symbols = exact.mx_in()
    bound = casadi.MX.sym("bound")
    exact_given_bound = casadi.Function("exact_pair", [bound, *symbols], exact.call(symbols))
    bounded = casadi.Function("bounded_pair", [bound, *symbols], [bound, casadi.MX.zeros(1, n)])
    gripping = casadi.horzcat(*[grip_mask[f] > 0 if f >= 0 else casadi.MX(0.0) for f in layout.object_fingers])
    bounds = _object_bound_function(layout.kind).map(n_fo)(*bound_inputs)
    clear = bounds - BOUND_MARGIN_MM > casadi.fmax(thresholds, 0.0)
    needed = casadi.logic_or(gripping, casadi.logic_not(clear))
    return casadi.Function.if_else("needed_pair", exact_given_bound, bounded).map(n_fo)(needed, bounds, *inputs)


def _rows_with_jacobian(layout: StageLayout, n: int) -> casadi.Function:
    """(tips, their derivatives, distances, their gradients (P, n), parameters) -> (rows, d rows along the n seeds)."""
    t, p = layout.n_tips, layout.n_pairs
    tips, tip_jacobians = casadi.SX.sym("tips_m", 3, t), casadi.SX.sym("tip_jacobians", 3 * n, t)
    distances, gradients = casadi.SX.sym("distances_mm", p), casadi.SX.sym("gradients", p, n)
    parameters = parameter_symbols(layout, casadi.SX.sym)
    rows = residual_rows(layout, tips, distances, *parameters)
    by_tips = casadi.jacobian(rows, casadi.vec(tips))  # (rows, 3 t), tip-major
    by_motors = casadi.mtimes(by_tips, casadi.vertcat(*[casadi.reshape(tip_jacobians[:, f], 3, n) for f in range(t)]))
    jacobian = by_motors + casadi.mtimes(casadi.jacobian(rows, distances), gradients)
    return sx_function("rows_jacobian", [tips, tip_jacobians, distances, gradients, *parameters], [rows, casadi.densify(jacobian)])


def stage_evaluation(layout: StageLayout, kin: SymbolicKinematics, n_seeds: int) -> casadi.Function:
    """(q, seeds (n_seeds, n), PARAMETERS...) -> (rows (n_rows,), d rows / dq seeds' transposed
    (n_seeds, n_rows), distances_mm (P,)) at one waypoint, an MX Function of the SX pieces above.
    Seeds and derivatives transposed: mapped over the waypoints, a (m, n, n_seeds) array of
    dq/dz goes in and a (m, n_rows, n_seeds) one comes out as they lie in memory."""
    n = int(kin.function.size1_in(0))
    n_ff, n_fo = len(layout.finger_pairs), len(layout.object_capsules)
    q = casadi.MX.sym("q_deg", n)
    seeds = casadi.MX.sym("seeds", n_seeds, n)
    parameters = parameter_symbols(layout, casadi.MX.sym)
    named = dict(zip(PARAMETERS, parameters))
    pose, dimensions, thresholds = named["pose"], named["dimensions_m"], named["thresholds_mm"]
    tips, tip_j, starts, start_j, ends, end_j = _kinematics_with_jacobian(kin, n_seeds)(q, seeds)
    radii = casadi.DM(kin.capsule_radii_m).T
    distances, gradients = [], []
    if n_ff:
        i, j = [a for a, _ in layout.finger_pairs], [b for _, b in layout.finger_pairs]
        d, g = _finger_pairs(n_seeds, [
            starts[:, i], ends[:, i], starts[:, j], ends[:, j], start_j[:, i], end_j[:, i], start_j[:, j], end_j[:, j],
            casadi.vertcat(radii[:, i], radii[:, j]),
        ], thresholds[:n_ff].T)
        distances.append(d.T)
        gradients.append(casadi.reshape(g, n_seeds, n_ff).T)
    if n_fo and layout.kind != SHAPE_NONE:
        c = list(layout.object_capsules)
        poses, sizes = casadi.repmat(pose, 1, n_fo), casadi.repmat(dimensions, 1, n_fo)
        inputs = [starts[:, c], ends[:, c], start_j[:, c], end_j[:, c], radii[:, c], poses, sizes]
        if layout.kind in BOUNDED_KINDS:
            d, g = _bounded_object_pairs(
                layout, n_seeds, inputs, [starts[:, c], ends[:, c], radii[:, c], poses, sizes], thresholds[n_ff:].T, named["grip_mask"]
            )
        else:
            d, g = _object_pair_function(layout.kind, n_seeds).map(n_fo)(*inputs)
        distances.append(d.T)
        gradients.append(casadi.reshape(g, n_seeds, n_fo).T)
    distances = casadi.vertcat(*distances) if distances else casadi.MX(0, 1)
    gradients = casadi.vertcat(*gradients) if gradients else casadi.MX(0, n_seeds)
    rows, jacobian = _rows_with_jacobian(layout, n_seeds)(tips, tip_j, distances, gradients, *parameters)
    return casadi.Function(
        "stage_evaluation", [q, seeds, *parameters], [rows, jacobian.T, distances],
        ["q_deg", "seeds", *PARAMETERS], ["rows", "rows_jacobian", "distances_mm"],
    )

"""A symbolic reference: the latent-waypoint NLP of problem.py written entirely in CasADi.

The previous reference handed IPOPT the Pinocchio/coal terms through a casadi.Callback with dense
Jacobians (1.5 GB at 10 steps, 13 GB at 20). Here the same objective is a CasADi graph end to end, so IPOPT
(or CasADi's sqpmethod) gets exact, sparse first and second derivatives and the solver can be
built once and reused across requests:

* Forward kinematics (``symbolic_kinematics``): generated from the hand's Pinocchio model tree,
  joint by joint (jointPlacements, parents, the revolute axis of JointModelRX/RY/RZ/
  RevoluteUnaligned; the iCub MJCF gives JointModelRZ only), through the affine coupling
  q = q_offset_rad + q_per_motor_rad_per_deg @ motors_deg, to the fingertip frames and the two
  end centres of every collision capsule (axis = the geometry's local z).
* Distances, each the signed distance coal computes (negative on overlap):

  ======================  ===========  ===================================================
  pair                    how          formula
  ======================  ===========  ===================================================
  capsule - capsule       analytic     segment-segment distance minus both radii (exact,
                                       also on overlap: coal uses the same formula)
  capsule - ball          analytic     point-segment distance minus both radii (exact)
  capsule - box           analytic     segment-box signed distance minus the radius: outside,
                                       the exact minimum over the segment of the (convex,
                                       piecewise quadratic) squared point-box distance;
                                       overlapping, the depth by separating axes (the 3 face
                                       normals and the 3 edge x segment axes: every facet of
                                       the Minkowski difference), which is what EPA converges to
  capsule - cylinder      NUMERICAL    coal through a casadi.Callback (DistanceQuery), with
                                       coal's gradient as the Jacobian and a zero second
                                       derivative (Gauss-Newton in that term only): the
                                       segment-to-disc-rim distance is a quartic's root, with
                                       no closed form worth differentiating twice
  ======================  ===========  ===================================================

  sqrt is regularised by DISTANCE_EPS_M2 (a change below 1e-10 m) so that touching or crossing
  segments keep finite derivatives. Measured (tests/test_symbolic.py, recorded grasps and random
  postures, objects jittered about the grasp frame; 2% of the finger pairs and 20-55% of the
  finger-object pairs overlapping): FK 4e-17 m
  from Pinocchio; capsule-capsule and capsule-ball 1e-11 mm from coal; capsule-box 1e-11 mm from
  coal run to convergence (gjk/epa_tolerance 1e-12), up to 7e-4 mm from coal at its default 1e-6.
  The cylinder callback resets coal's cached GJK guesses before each posture (_forget_gjk_guesses):
  without that coal's result depends on the postures queried before, by up to 0.018 mm.
* The NLP (``symbolic_nlp``): x = (Z, sigma), Z the interior latents waypoint-major as the SQP
  flattens them, sigma = s / slack_scale_deg2 the max-jump slack; f = problem.py's total cost
  divided by cost_scale; g = the interior postures (bounded by lower/upper_deg) and
  ||jump_i||^2 / slack_scale - sigma <= 0. Everything request-specific is the parameter vector
  (``nlp_parameters``): ends, conditions, fade and offsets, aperture targets (per fingertip, with
  a mask, so the opposing fingers may change between requests), thresholds, object poses and
  dimensions, grip limits and masks, weights, prior centre and scale, the two scales. One
  nlpsol per (hand, decoder, steps, pair set, object kind, fade or not, solver), cached. At the
  straight line the symbolic total equals problem.line.costs["total"] to 1e-15 (balls, no
  object), 3e-11 (boxes: coal's tolerance) and 1e-5 (cylinders: coal's history, above).
* Derivatives: the decoder is the SQP's own batched MX graph (DecoderFunctions.decode_graph), the per-waypoint
  kinematics and distances an SX function mapped over the waypoints, so memory grows with the
  steps only through the map (about 30-60 MB above the loaded process at 10 to 50 steps, 95 MB
  at 1000, against the callback reference's 1.5 GB at 10). IPOPT gets the exact Hessian assembled from the problem's
  block-tridiagonal structure (_hessian_function, equal to CasADi's own to 1e-12 and about half
  the time per iteration). sqpmethod: see SolverChoice.

Not here: an analytic capsule-cylinder distance (above); sqpmethod with the structured Hessian
(it takes CasADi's).
"""

from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.cache import LruCache
from planner.kinematics import FINGER_FINGER, FINGER_OBJECT, DistanceQuery, HandKinematics
from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import TERMS, Iterate, PathProblem, evaluate, limit_excess_deg

SHAPE_NONE, SHAPE_BALL, SHAPE_BOX, SHAPE_CYLINDER = "none", "ball", "box", "cylinder"
ANALYTIC_SHAPES = (SHAPE_NONE, SHAPE_BALL, SHAPE_BOX)
NUMERICAL_SHAPES = (SHAPE_CYLINDER,)
METHODS = ("ipopt", "sqpmethod")
DISTANCE_EPS_M2 = 1e-20  # added under sqrt: at most 1e-10 m of bias, finite curvature at 0
_NO_AXIS = -1.0  # a separating-axis gap (m) that never wins the max: far below any depth
MAX_CACHED_POSTURES = 256  # coal results kept by the fallback callback (a few iterates' waypoints)
N_DIMENSIONS = 3  # object dimensions carried in p: ball (radius), cylinder (radius, half length), box (half sides)


# --- forward kinematics ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SymbolicKinematics:
    """motors_deg (n_motors,) -> tips_m (3, n_tips), capsule_start_m, capsule_end_m (3, n_capsules)."""

    function: casadi.Function
    tip_names: tuple[str, ...]
    capsule_geometries: tuple[int, ...]  # collision-model index of each capsule column
    capsule_radii_m: np.ndarray  # (n_capsules,)


def _rotation_about(axis: np.ndarray, angle: casadi.SX) -> casadi.SX:
    """Rodrigues: exp([axis]x angle) for a unit axis."""
    k = casadi.DM(pin.skew(axis))
    return casadi.DM.eye(3) + casadi.sin(angle) * k + (1 - casadi.cos(angle)) * casadi.mtimes(k, k)


def _joint_rotation(joint: pin.JointModel, angle: casadi.SX) -> casadi.SX:
    c, s = casadi.cos(angle), casadi.sin(angle)
    kind = joint.shortname()
    # Written out for the aligned axes: the same products Pinocchio forms, so the two agree to rounding.
    if kind == "JointModelRZ":
        return casadi.vertcat(casadi.horzcat(c, -s, 0), casadi.horzcat(s, c, 0), casadi.horzcat(0, 0, 1))
    if kind == "JointModelRY":
        return casadi.vertcat(casadi.horzcat(c, 0, s), casadi.horzcat(0, 1, 0), casadi.horzcat(-s, 0, c))
    if kind == "JointModelRX":
        return casadi.vertcat(casadi.horzcat(1, 0, 0), casadi.horzcat(0, c, -s), casadi.horzcat(0, s, c))
    if kind == "JointModelRevoluteUnaligned":
        return _rotation_about(np.asarray(joint.extract().axis, dtype=np.float64), angle)
    raise NotImplementedError(f"symbolic kinematics: joint type {kind} (hinges only)")


def _build_kinematics(kinematics: HandKinematics) -> SymbolicKinematics:
    model = kinematics.model
    if model.nq != model.nv:
        raise NotImplementedError("symbolic kinematics: hinge joints only (nq == nv)")
    motors = casadi.SX.sym("motors_deg", kinematics.n_motors)
    q = casadi.DM(kinematics.q_offset_rad) + casadi.mtimes(casadi.DM(kinematics.q_per_motor_rad_per_deg), motors)
    rotations: list[casadi.SX] = [casadi.SX.eye(3)]
    origins: list[casadi.SX] = [casadi.SX.zeros(3)]
    for j in range(1, model.njoints):  # parents precede children in Pinocchio's joint order
        joint, parent, placement = model.joints[j], model.parents[j], model.jointPlacements[j]
        r_parent = rotations[parent]
        rotations.append(casadi.mtimes(casadi.mtimes(r_parent, casadi.DM(placement.rotation)), _joint_rotation(joint, q[joint.idx_q])))
        origins.append(origins[parent] + casadi.mtimes(r_parent, casadi.DM(placement.translation)))

    def point(joint_id: int, local: np.ndarray) -> casadi.SX:
        return origins[joint_id] + casadi.mtimes(rotations[joint_id], casadi.DM(local))

    tips = []
    for name in kinematics.fingertip_frames:
        frame = model.frames[model.getFrameId(name)]
        tips.append(point(frame.parentJoint, frame.placement.translation))
    columns, radii, starts, ends = [], [], [], []
    for g, geom in enumerate(kinematics.collision_model.geometryObjects):
        if not isinstance(geom.geometry, coal.Capsule):
            continue  # the palm box: fixed, and in no pair the optimiser uses
        half = geom.geometry.halfLength * geom.placement.rotation[:, 2]
        starts.append(point(geom.parentJoint, geom.placement.translation - half))
        ends.append(point(geom.parentJoint, geom.placement.translation + half))
        columns.append(g)
        radii.append(float(geom.geometry.radius))
    function = casadi.Function(
        "hand_kinematics", [motors], [casadi.horzcat(*tips), casadi.horzcat(*starts), casadi.horzcat(*ends)],
        ["motors_deg"], ["tips_m", "capsule_start_m", "capsule_end_m"],
    )
    return SymbolicKinematics(function, kinematics.fingertip_names, tuple(columns), np.array(radii))


_KINEMATICS: dict[int, SymbolicKinematics] = {}
_KINEMATICS_LOCK = threading.Lock()


def symbolic_kinematics(kinematics: HandKinematics) -> SymbolicKinematics:
    """The hand's symbolic forward kinematics, built once per HandKinematics."""
    key = id(kinematics)
    with _KINEMATICS_LOCK:
        built = _KINEMATICS.get(key)
        if built is None:
            built = _build_kinematics(kinematics)
            _KINEMATICS[key] = built
            weakref.finalize(kinematics, _KINEMATICS.pop, key, None)
        return built


# --- distances (CasADi expressions; SX or MX) ----------------------------------------------------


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
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = casadi.dot(d1, d1), casadi.dot(d2, d2), casadi.dot(d2, r)
    c, b = casadi.dot(d1, r), casadi.dot(d1, d2)
    denominator = a * e - b * b
    # parallel segments: every s is as close as any other; Ericson takes 0
    s = casadi.if_else(denominator > 1e-12 * a * e, _clamp((b * f - c * e) / _safe(denominator), 0.0, 1.0), 0.0)
    t = (b * s + f) / _safe(e)
    s = casadi.if_else(t < 0, _clamp(-c / _safe(a), 0.0, 1.0), casadi.if_else(t > 1, _clamp((b - c) / _safe(a), 0.0, 1.0), s))
    t = _clamp(t, 0.0, 1.0)
    return _norm(p0 + s * d1 - q0 - t * d2)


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
    """(3,): ball (radius, 0, 0), cylinder (radius, half length, 0), box (half sides); zeros without an object."""
    kind = object_kind(terms)
    if kind == SHAPE_NONE:
        return np.zeros(N_DIMENSIONS)
    shape = terms.geometry.geometryObjects[terms.object_index].geometry
    if kind == SHAPE_BALL:
        return np.array([shape.radius, 0.0, 0.0])
    if kind == SHAPE_CYLINDER:
        return np.array([shape.radius, shape.halfLength, 0.0])
    return np.asarray(shape.halfSide, dtype=np.float64).copy()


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


def _forget_gjk_guesses(scratch: tuple[pin.Data, pin.GeometryData]) -> None:
    """Start every GJK from coal's default guess.

    coal seeds each GJK with the previous call's result (the requests' cached guesses, used
    although gjk_initial_guess reads DefaultGuess): on cylinders the same posture then gave
    distances differing by up to 0.018 mm depending on the postures queried before, noise that
    made IPOPT's line search fail. Reset, a posture's distances are a function of the posture.
    """
    for request in scratch[1].distanceRequests:
        request.cached_gjk_guess = _DEFAULT_GJK_GUESS
        request.cached_support_func_guess = _DEFAULT_SUPPORT_GUESS


_DEFAULT_GJK_GUESS = np.array([1.0, 0.0, 0.0])
_DEFAULT_SUPPORT_GUESS = np.zeros(2, dtype=np.int32)


class _CoalJacobian(casadi.Callback):
    """d distances / d (motors, pose, dimensions) of _CoalDistances: coal's gradients, zero for the pose."""

    def __init__(self, name: str, owner: "_CoalDistances", opts: dict) -> None:
        casadi.Callback.__init__(self)
        self._owner = owner
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 4

    def get_n_out(self) -> int:
        return 3

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return self._owner.get_sparsity_in(i) if i < 3 else casadi.Sparsity.dense(self._owner.n_pairs, 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        n = self._owner.n_pairs
        if i == 0:
            return casadi.Sparsity.dense(n, self._owner.n_motors)
        return casadi.Sparsity(n, 12 if i == 1 else N_DIMENSIONS)  # the pose and the shape are parameters

    def eval(self, arg):
        _, gradient = self._owner.compute(arg[0], arg[1], arg[2])
        n = self._owner.n_pairs
        return [casadi.DM(gradient), casadi.DM(casadi.Sparsity(n, 12)), casadi.DM(casadi.Sparsity(n, N_DIMENSIONS))]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        # The distances' second derivatives are taken as zero: Gauss-Newton in this term only.
        inputs = [casadi.MX.sym(n, self.sparsity_in(i)) for i, n in enumerate(inames[:4])]
        inputs += [casadi.MX.sym(n, self.sparsity_out(k)) for k, n in enumerate(inames[4:])]
        outputs = [casadi.MX(casadi.Sparsity(self.sparsity_out(k).numel(), self.sparsity_in(i).numel()))
                   for k in range(3) for i in range(4)]
        return casadi.Function(name, inputs, outputs, inames, onames)


class _CoalDistances(casadi.Callback):
    """(motors_deg, object pose (12), dimensions (3)) -> the finger-object signed distances (mm) by coal.

    The fallback for shapes without an analytic distance. One DistanceQuery per object
    dimensions (QUERIES caches them); one pin.Data, so a solver using it runs in one thread.
    """

    def __init__(self, name: str, kinematics: HandKinematics, kind: str, object_parts: tuple[str, ...], n_pairs: int) -> None:
        casadi.Callback.__init__(self)
        self._kinematics, self._kind, self._parts = kinematics, kind, object_parts
        self.n_motors, self.n_pairs = kinematics.n_motors, n_pairs
        self._queries: dict[tuple, tuple[DistanceQuery, tuple]] = {}
        # Per waypoint: the NLP calls this once per waypoint for f, again for its gradient and
        # Hessian at the same x, so one entry per waypoint saves all but the first coal pass.
        self._values: LruCache[tuple[np.ndarray, np.ndarray]] = LruCache(MAX_CACHED_POSTURES)
        self._jacobian: _CoalJacobian | None = None
        self.evaluations = 0
        self.construct(name, {})

    def _query(self, dimensions: np.ndarray) -> tuple[DistanceQuery, tuple]:
        key = tuple(np.round(dimensions, 12))
        found = self._queries.get(key)
        if found is None:
            if self._kind != SHAPE_CYLINDER:
                raise NotImplementedError(self._kind)
            radius, half_length = float(dimensions[0]), float(dimensions[1])
            query = self._kinematics.distance_query(
                (), ("symbolic", self._kind, key), lambda: coal.Cylinder(radius, 2.0 * half_length), self._parts
            )
            found = (query, query.scratch())
            self._queries[key] = found
        return found

    def compute(self, motors, pose, dimensions) -> tuple[np.ndarray, np.ndarray]:
        motors = np.asarray(motors, dtype=np.float64).ravel()
        pose = np.asarray(pose, dtype=np.float64).ravel()
        dimensions = np.asarray(dimensions, dtype=np.float64).ravel()
        key = motors.tobytes() + pose.tobytes() + dimensions.tobytes()

        def evaluate() -> tuple[np.ndarray, np.ndarray]:
            query, scratch = self._query(dimensions)
            _forget_gjk_guesses(scratch)
            placement = pin.SE3(pose[:9].reshape(3, 3, order="F"), pose[9:12])
            values = query.evaluate(
                motors[None], [placement], gradient_below_mm=np.full((1, query.n_pairs), np.inf), scratch=scratch, tips=()
            )
            self.evaluations += 1
            return values.distances_mm[0], values.distance_gradients_mm_per_deg[0]

        return self._values.get_or_build(key, evaluate)

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense((self.n_motors, 12, N_DIMENSIONS)[i], 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self.n_pairs, 1)

    def eval(self, arg):
        distances, _ = self.compute(arg[0], arg[1], arg[2])
        return [casadi.DM(distances)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _CoalJacobian(name, self, opts)  # kept alive: CasADi holds a raw reference
        return self._jacobian


# --- the NLP ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NlpStructure:
    """What an nlpsol is built for: everything about a request that is not a number in p."""

    steps: int
    latent_dim: int
    condition_dim: int
    n_motors: int
    thumb_tip: int
    n_tips: int
    finger_pairs: tuple[tuple[int, int], ...]  # capsule columns (SymbolicKinematics) per finger-finger pair
    object_capsules: tuple[int, ...]  # capsule column per finger-object pair
    object_fingers: tuple[int, ...]  # the fingertip (finger) index owning each finger-object pair
    kind: str  # SHAPE_*
    fade: bool  # anchored with a plain condition: q = plain + fade (firm - plain) + offsets

    @property
    def n_interior(self) -> int:
        return self.steps - 1


def _pair_structure(terms: DistanceQuery) -> tuple[tuple[tuple[int, int], ...], tuple[int, ...], tuple[int, ...]]:
    """(finger-finger capsule column pairs, finger-object capsule columns, their fingertip indices)."""
    kin = symbolic_kinematics(terms.kinematics)
    column = {g: k for k, g in enumerate(kin.capsule_geometries)}
    kinds = terms.pair_kinds
    if np.any(np.diff(kinds) < 0):
        raise ValueError("the query's finger-finger pairs must come before its finger-object pairs")
    finger_pairs, object_capsules, object_fingers = [], [], []
    for (i, j), kind, label in zip(terms.pairs, kinds, terms.pair_labels):
        if i not in column or (kind == FINGER_FINGER and j not in column):
            raise NotImplementedError(f"pair {label}: only capsules of the hand have symbolic distances")
        if kind == FINGER_FINGER:
            finger_pairs.append((column[i], column[j]))
        else:
            object_capsules.append(column[i])
            object_fingers.append(terms.tip_names.index(label[0]) if label[0] in terms.tip_names else -1)
    return tuple(finger_pairs), tuple(object_capsules), tuple(object_fingers)


def nlp_structure(problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery) -> NlpStructure:
    finger_pairs, object_capsules, object_fingers = _pair_structure(terms)
    placed = [p is not None for p in problem.object_placements]
    if any(placed) and not all(placed):
        raise NotImplementedError("an object at some interior waypoints only")
    has_object = bool(placed) and all(placed)
    kind = object_kind(terms) if has_object else SHAPE_NONE
    if kind == SHAPE_NONE:
        object_capsules, object_fingers = (), ()
    return NlpStructure(
        steps=problem.steps,
        latent_dim=problem.latent_dim,
        condition_dim=functions.condition_dim,
        n_motors=problem.n_motors,
        thumb_tip=problem.thumb_tip,
        n_tips=len(terms.tip_names),
        finger_pairs=finger_pairs,
        object_capsules=object_capsules,
        object_fingers=object_fingers,
        kind=kind,
        fade=problem.plain_condition is not None,
    )


class _Layout:
    """Named blocks of one flat parameter vector."""

    def __init__(self) -> None:
        self.blocks: dict[str, tuple[int, tuple[int, int]]] = {}
        self.size = 0

    def add(self, name: str, rows: int, columns: int = 1) -> None:
        self.blocks[name] = (self.size, (rows, columns))
        self.size += rows * columns

    def symbols(self, p: casadi.MX) -> dict[str, casadi.MX]:
        return {name: casadi.reshape(p[o : o + r * c], r, c) for name, (o, (r, c)) in self.blocks.items()}

    def pack(self, values: dict[str, np.ndarray]) -> np.ndarray:
        p = np.zeros(self.size)
        for name, (o, (r, c)) in self.blocks.items():
            value = np.asarray(values[name], dtype=np.float64)
            p[o : o + r * c] = np.reshape(value, (r, c)).ravel(order="F")  # column-major, as casadi.reshape
        return p


def _layout(s: NlpStructure) -> _Layout:
    m, n_ff, n_fo = s.n_interior, len(s.finger_pairs), len(s.object_capsules)
    layout = _Layout()
    layout.add("q_first_deg", s.n_motors)
    layout.add("q_last_deg", s.n_motors)
    layout.add("firm_condition", s.condition_dim)
    layout.add("plain_condition", s.condition_dim)
    layout.add("fade", 1, m)
    layout.add("offsets_deg", s.n_motors, m)
    layout.add("aperture_targets_mm", s.n_tips, m)  # one row per fingertip (the thumb's unused)
    layout.add("aperture_mask", s.n_tips)
    layout.add("finger_thresholds_mm", n_ff, m)
    layout.add("object_thresholds_mm", n_fo, m)
    layout.add("object_poses", 12, m)
    layout.add("object_dimensions_m", N_DIMENSIONS)
    layout.add("grip_limits_mm", s.n_tips, m)
    layout.add("grip_mask", s.n_tips)
    layout.add("weights", len(TERMS))  # TERMS order: joint_jump, max_jump, aperture, prior, collision, grip
    layout.add("prior_centre", s.latent_dim)
    layout.add("prior_scale", s.latent_dim)
    layout.add("cost_scale", 1)
    layout.add("slack_scale_deg2", 1)
    return layout


def _postures(s: NlpStructure, functions: DecoderFunctions, latents: casadi.MX, v: dict[str, casadi.MX]) -> casadi.MX:
    """The interior postures (n_motors, m): problem.interior_postures on the symbols."""
    q = functions.decode_graph(latents, v["firm_condition"])
    if s.fade:
        plain = functions.decode_graph(latents, v["plain_condition"])
        q = plain + casadi.repmat(v["fade"], s.n_motors, 1) * (q - plain)
    return q + v["offsets_deg"]


def _finger_distances_mm(pairs: tuple[tuple[int, int], ...], kin: SymbolicKinematics, starts, ends) -> list:
    radii = kin.capsule_radii_m
    return [1000.0 * (segment_segment_distance_m(starts[:, i], ends[:, i], starts[:, j], ends[:, j]) - radii[i] - radii[j])
            for i, j in pairs]


def _object_distances_mm(kind: str, capsules: tuple[int, ...], kin: SymbolicKinematics, starts, ends, pose, dimensions) -> list:
    rotation, translation = _pose_from_vector(pose)
    radii = kin.capsule_radii_m
    return [1000.0 * capsule_object_distance_m(kind, starts[:, i], ends[:, i], radii[i], rotation, translation, dimensions)
            for i in capsules]


def distance_function(terms: DistanceQuery) -> casadi.Function:
    """(motors_deg, object pose (12: rotation column-major, translation), dimensions (3)) -> distances_mm
    (n_pairs,) in the query's pair order: terms.evaluate's distances, for analytic object kinds."""
    kin = symbolic_kinematics(terms.kinematics)
    finger_pairs, capsules, _ = _pair_structure(terms)
    kind = object_kind(terms)
    motors = casadi.SX.sym("motors_deg", terms.n_motors)
    pose, dimensions = casadi.SX.sym("pose", 12), casadi.SX.sym("dimensions_m", N_DIMENSIONS)
    _, starts, ends = kin.function(motors)
    distances = _finger_distances_mm(finger_pairs, kin, starts, ends)
    if kind != SHAPE_NONE:
        distances += _object_distances_mm(kind, capsules, kin, starts, ends, pose, dimensions)
    return casadi.Function("pair_distances", [motors, pose, dimensions], [casadi.vertcat(*distances)],
                           ["motors_deg", "pose", "dimensions_m"], ["distances_mm"])


def _stage_function(s: NlpStructure, kin: SymbolicKinematics) -> casadi.Function:
    """One interior waypoint's weighted kinematic costs (aperture, collision, grip) from its posture.

    Inputs: q, aperture targets and mask, finger and object thresholds, object pose and
    dimensions, grip limits and mask, weights, and (numerical shapes only) the object distances.
    """
    q = casadi.SX.sym("q_deg", s.n_motors)
    targets, mask = casadi.SX.sym("targets_mm", s.n_tips), casadi.SX.sym("mask", s.n_tips)
    n_ff, n_fo = len(s.finger_pairs), len(s.object_capsules)
    ff_threshold, fo_threshold = casadi.SX.sym("ff_mm", n_ff), casadi.SX.sym("fo_mm", n_fo)
    pose, dimensions = casadi.SX.sym("pose", 12), casadi.SX.sym("dimensions_m", N_DIMENSIONS)
    grip_limits, grip_mask = casadi.SX.sym("grip_mm", s.n_tips), casadi.SX.sym("grip_mask", s.n_tips)
    weights = casadi.SX.sym("weights", len(TERMS))
    numeric = casadi.SX.sym("object_mm", n_fo if s.kind in NUMERICAL_SHAPES else 0)
    w = dict(zip(TERMS, casadi.vertsplit(weights)))
    tips, starts, ends = kin.function(q)

    thumb = tips[:, s.thumb_tip]
    aperture = 0
    for f in range(s.n_tips):
        if f != s.thumb_tip:
            aperture += mask[f] * (1000.0 * _norm(tips[:, f] - thumb) - targets[f]) ** 2

    ff = _finger_distances_mm(s.finger_pairs, kin, starts, ends)
    if s.kind in NUMERICAL_SHAPES:
        fo = casadi.vertsplit(numeric) if n_fo else []
    else:
        fo = _object_distances_mm(s.kind, s.object_capsules, kin, starts, ends, pose, dimensions)
    collision = 0
    for distance, threshold in zip(ff + fo, casadi.vertsplit(ff_threshold) + casadi.vertsplit(fo_threshold)):
        collision += casadi.fmax(threshold - distance, 0.0) ** 2
    grip = 0
    for f in range(s.n_tips):
        own = [d for d, owner in zip(fo, s.object_fingers) if owner == f]
        if own:  # a holding finger's distance is its nearest capsule's (problem.py's grip term)
            grip += grip_mask[f] * casadi.fmax(casadi.mmin(casadi.vertcat(*own)) - grip_limits[f], 0.0) ** 2
    costs = casadi.vertcat(w["aperture"] * aperture, w["collision"] * collision, w["grip"] * grip)
    distances = casadi.vertcat(*ff, *fo)
    return casadi.Function(
        "stage", [q, targets, mask, ff_threshold, fo_threshold, pose, dimensions, grip_limits, grip_mask, weights, numeric],
        [costs, distances],
    )


def _stage_curvature_function(s: NlpStructure, stage: casadi.Function) -> casadi.Function:
    """(q, q_ref, stage parameters, D, dD, V) -> (grad_q c, (hess_q c) V), c the stage's summed costs.

    V (n_motors, latent_dim) is the waypoint's dq/dz: IPOPT's Hessian needs the stage's
    curvature only along the latent directions, latent_dim forward sweeps instead of the
    n_motors a 9 x 9 Hessian would take. Numerical shapes: the object distances enter as their
    linearisation D + dD (q - q_ref) at q_ref = q (coal's value and gradient, zero curvature,
    as CasADi differentiates the callback).
    """
    q, q_ref = casadi.SX.sym("q_deg", s.n_motors), casadi.SX.sym("q_ref_deg", s.n_motors)
    parameters = [casadi.SX.sym(stage.name_in(i), stage.sparsity_in(i)) for i in range(1, stage.n_in() - 1)]
    n_numeric = stage.sparsity_in(stage.n_in() - 1).nnz()
    distances, slopes = casadi.SX.sym("D_mm", n_numeric), casadi.SX.sym("dD", n_numeric, s.n_motors)
    directions = casadi.SX.sym("V", s.n_motors, s.latent_dim)
    numeric = distances + casadi.mtimes(slopes, q - q_ref) if n_numeric else casadi.SX(0, 1)
    cost = casadi.sum1(stage(q, *parameters, numeric)[0])
    gradient = casadi.gradient(cost, q)
    return casadi.Function(
        "stage_curvature", [q, q_ref, *parameters, distances, slopes, directions],
        [gradient, casadi.jtimes(gradient, q, directions)],
    )


def _upper_triangle(n: int, entries: list[tuple[int, int, casadi.MX]]) -> casadi.MX:
    """The upper triangle of an n x n matrix from (row, column, value) entries, no duplicates."""
    rows = np.array([r for r, _, _ in entries], dtype=np.int64)
    columns = np.array([c for _, c, _ in entries], dtype=np.int64)
    order = np.lexsort((rows, columns))  # column-major, as CasADi stores nonzeros
    sparsity = casadi.Sparsity.triplet(n, n, rows[order].tolist(), columns[order].tolist())
    values = casadi.vertcat(*[entries[k][2] for k in order])
    return casadi.MX(sparsity, values)


@dataclass(frozen=True, eq=False)
class SymbolicNlp:
    """The CasADi NLP of one NlpStructure; solvers are built from it on demand and cached."""

    structure: NlpStructure
    layout: _Layout
    nlp: dict  # {"x", "p", "f", "g"} (MX)
    costs: casadi.Function  # (x, p) -> (TERMS costs (6,), distances_mm (n_pairs, m))
    hessian: casadi.Function  # (x, p, lam_f, lam_g) -> the Lagrangian's Hessian, upper triangle (IPOPT's hess_lag)
    build_ms: float  # building the graph (not the solvers)
    callback: _CoalDistances | None  # numerical shapes only; kept alive for CasADi
    solvers: dict  # SolverChoice -> (nlpsol, build ms)
    lock: threading.Lock

    @property
    def n_x(self) -> int:
        return int(self.nlp["x"].shape[0])

    @property
    def n_g(self) -> int:
        return int(self.nlp["g"].shape[0])


def _hessian_function(
    s: NlpStructure, functions: DecoderFunctions, layout: _Layout, x: casadi.MX, p: casadi.MX, v: dict,
    postures: casadi.MX, jumps: casadi.MX, stage: casadi.Function, stage_inputs: list,
    numeric: casadi.MX, slopes: casadi.MX,
) -> casadi.Function:
    """The exact Hessian of L = lam_f f + lam_g' g in x, assembled from its structure.

    CasADi's own Hessian of the whole graph colours the block-tridiagonal pattern with ~3
    latent blocks per colour and pushes every colour through every waypoint's stage (6 forward
    sweeps of each for a 2-d latent); this one needs latent_dim per waypoint. With q_i = q(z_i),
    c_i the stage costs, B = sum_k mu_k ||jump_k||^2 (mu_k = lam_f w_jump / cost_scale +
    lam_jump_k / slack_scale) and W_i = dL/dq_i (held fixed):

        H_ii     = J_i' (lam_f / cost_scale) hess(c_i) J_i + sum_k W_ik hess(q_ik)
                   + 2 (mu_i + mu_{i+1}) J_i' J_i + 2 lam_f w_prior / cost_scale diag(1 / scale^2)
        H_i,i+1  = -2 mu_{i+1} J_i' J_{i+1}

    J_i = dq_i / dz_i; the slack enters linearly and has no row. Checked against CasADi's in
    tests/test_symbolic.py.
    """
    m, d, n_motors = s.n_interior, s.latent_dim, s.n_motors
    Z = x[: m * d]
    lam_f, lam_g = casadi.MX.sym("lam_f"), casadi.MX.sym("lam_g", m * n_motors + s.steps)
    w = dict(zip(TERMS, casadi.vertsplit(v["weights"])))
    scale_f = lam_f / v["cost_scale"]
    seeds = []
    for a in range(d):
        seed = np.zeros((d, m))
        seed[a] = 1.0
        seeds.append(casadi.DM(seed.ravel(order="F")))
    J = [casadi.jtimes(postures, Z, seed) for seed in seeds]  # J[a][:, i] = dq_i / dz_i[a]
    directions = casadi.horzcat(*J)[:, [a * m + i for i in range(m) for a in range(d)]]  # per waypoint (n_motors, d)
    curvature = _stage_curvature_function(s, stage).map(m)
    stage_gradient, stage_hv = curvature(postures, postures, *stage_inputs, numeric, slopes, directions)
    mu = scale_f * w["joint_jump"] + lam_g[m * n_motors :].T / v["slack_scale_deg2"]  # (1, steps)
    jump_gradient = 2 * (casadi.repmat(mu[:, :m], n_motors, 1) * jumps[:, :m] - casadi.repmat(mu[:, 1:], n_motors, 1) * jumps[:, 1:])
    W = scale_f * stage_gradient + casadi.reshape(lam_g[: m * n_motors], n_motors, m) + jump_gradient

    # sum_k W_ik hess(q_ik): forward over reverse through the decoder, W an input so that it is not differentiated
    Z_s, W_s, p_s = casadi.MX.sym("Z", m * d), casadi.MX.sym("W", n_motors, m), casadi.MX.sym("p", layout.size)
    q_s = _postures(s, functions, casadi.reshape(Z_s, d, m), layout.symbols(p_s))
    contracted = casadi.gradient(casadi.sum1(casadi.sum2(W_s * q_s)), Z_s)
    curvatures = [casadi.reshape(casadi.jtimes(contracted, Z_s, seed), d, m) for seed in seeds]
    decoder = casadi.Function("decoder_curvature", [Z_s, W_s, p_s], curvatures)
    K = decoder(Z, W, p)  # K[b][a, i] = d^2 (W_i' q_i) / dz_i[a] dz_i[b]

    prior_curvature = 2 * scale_f * w["prior"] / v["prior_scale"] ** 2  # (d,)
    entries = []
    for a in range(d):
        for b in range(a, d):
            block = (scale_f * casadi.sum1(J[a] * stage_hv[:, b::d]) + K[b][a, :]
                     + 2 * (mu[:, :m] + mu[:, 1:]) * casadi.sum1(J[a] * J[b]))
            if a == b:
                block = block + prior_curvature[a]
            entries += [(i * d + a, i * d + b, block[i]) for i in range(m)]
    for a in range(d):
        for b in range(d):
            coupling = -2 * mu[:, 1:m] * casadi.sum1(J[a][:, :-1] * J[b][:, 1:])
            entries += [(i * d + a, (i + 1) * d + b, coupling[i]) for i in range(m - 1)]
    hessian = _upper_triangle(m * d + 1, entries)
    return casadi.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hessian], ["x", "p", "lam_f", "lam_g"], ["hess"])


def _build_nlp(s: NlpStructure, functions: DecoderFunctions, kinematics: HandKinematics, object_parts: tuple[str, ...]) -> SymbolicNlp:
    started = time.perf_counter()
    kin = symbolic_kinematics(kinematics)
    layout = _layout(s)
    m, d, n_motors = s.n_interior, s.latent_dim, s.n_motors
    Z = casadi.MX.sym("Z", m * d)
    sigma = casadi.MX.sym("sigma")
    p = casadi.MX.sym("p", layout.size)
    v = layout.symbols(p)
    w = dict(zip(TERMS, casadi.vertsplit(v["weights"])))
    latents = casadi.reshape(Z, d, m)  # column i = z_{i+1}: Z is waypoint-major

    def each(x):
        return casadi.repmat(x, 1, m)

    postures = _postures(s, functions, latents, v)  # (n_motors, m)
    callback = None
    n_fo = len(s.object_capsules)
    numeric = casadi.MX(0, m)
    if s.kind in NUMERICAL_SHAPES and n_fo:
        callback = _CoalDistances("coal_distances", kinematics, s.kind, object_parts, n_fo)
        numeric = casadi.horzcat(*[
            callback(postures[:, k], v["object_poses"][:, k], v["object_dimensions_m"]) for k in range(m)
        ])
    stage = _stage_function(s, kin)
    stage_costs, distances = stage.map(m)(
        postures, v["aperture_targets_mm"], each(v["aperture_mask"]), v["finger_thresholds_mm"],
        v["object_thresholds_mm"], v["object_poses"], each(v["object_dimensions_m"]), v["grip_limits_mm"],
        each(v["grip_mask"]), each(v["weights"]), numeric,
    )
    path = casadi.horzcat(v["q_first_deg"], postures, v["q_last_deg"])
    jumps = path[:, 1:] - path[:, :-1]  # (n_motors, steps)
    squared_jumps = casadi.sum1(jumps**2).T  # (steps,)
    prior = (latents - each(v["prior_centre"])) / each(v["prior_scale"])
    per_term = casadi.sum2(stage_costs)  # aperture, collision, grip
    term_costs = {
        "joint_jump": w["joint_jump"] * casadi.sum1(squared_jumps),
        "max_jump": w["max_jump"] * casadi.mmax(squared_jumps),
        "aperture": per_term[0],
        "prior": w["prior"] * casadi.sumsqr(prior),
        "collision": per_term[1],
        "grip": per_term[2],
    }
    smooth = sum(term_costs[t] for t in TERMS if t != "max_jump")
    slack_scale = v["slack_scale_deg2"]
    f = (smooth + w["max_jump"] * slack_scale * sigma) / v["cost_scale"]
    g = casadi.vertcat(casadi.vec(postures), squared_jumps / slack_scale - sigma)
    x = casadi.vertcat(Z, sigma)
    costs = casadi.Function(
        "symbolic_costs", [x, p], [casadi.vertcat(*[term_costs[t] for t in TERMS]), distances], ["x", "p"], ["costs", "distances_mm"]
    )
    stage_inputs = [
        v["aperture_targets_mm"], each(v["aperture_mask"]), v["finger_thresholds_mm"], v["object_thresholds_mm"],
        v["object_poses"], each(v["object_dimensions_m"]), v["grip_limits_mm"], each(v["grip_mask"]), each(v["weights"]),
    ]
    slopes = casadi.MX(0, s.n_motors * m)
    if callback is not None:
        q_s, pose_s, dims_s = casadi.MX.sym("q", n_motors), casadi.MX.sym("pose", 12), casadi.MX.sym("dims", N_DIMENSIONS)
        value = callback(q_s, pose_s, dims_s)
        with_slope = casadi.Function("coal_slopes", [q_s, pose_s, dims_s], [casadi.jacobian(value, q_s)])
        slopes = casadi.horzcat(*[with_slope(postures[:, k], v["object_poses"][:, k], v["object_dimensions_m"]) for k in range(m)])
    hessian = _hessian_function(s, functions, layout, x, p, v, postures, jumps, stage, stage_inputs, numeric, slopes)
    return SymbolicNlp(
        structure=s, layout=layout, nlp={"x": x, "p": p, "f": f, "g": g}, costs=costs, hessian=hessian,
        build_ms=(time.perf_counter() - started) * 1e3, callback=callback, solvers={}, lock=threading.Lock(),
    )


MAX_NLPS = 32  # object kinds x fade x a few step counts per hand and decoder
_NLPS: LruCache[SymbolicNlp] = LruCache(MAX_NLPS)


def symbolic_nlp(problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery) -> SymbolicNlp:
    """The cached NLP for the request's structure (built on first use)."""
    if problem.n_interior == 0:
        raise ValueError("one step: no interior waypoint to optimise")
    s = nlp_structure(problem, functions, terms)
    parts = tuple(dict.fromkeys(label[0] for label, kind in zip(terms.pair_labels, terms.pair_kinds) if kind == FINGER_OBJECT))
    key = (id(terms.kinematics), id(functions), s, parts)
    return _NLPS.get_or_build(key, lambda: _build_nlp(s, functions, terms.kinematics, parts))


def clear_cache() -> None:
    """Forget every built NLP and solver (the benchmark measures build times and memory)."""
    _NLPS.clear()


def nlp_parameters(nlp: SymbolicNlp, problem: PathProblem, terms: DistanceQuery) -> np.ndarray:
    """p for this request: every number of the PathProblem the objective reads."""
    s, m = nlp.structure, problem.n_interior
    kinds = terms.pair_kinds
    n_ff = int(np.sum(kinds == FINGER_FINGER))
    targets = np.zeros((m, s.n_tips))
    mask = np.zeros(s.n_tips)
    for k, tip in enumerate(problem.aperture_tips):
        targets[:, tip] = problem.aperture_targets_mm[:, k]
        mask[tip] = 1.0
    grip_limits, grip_mask = np.zeros((m, s.n_tips)), np.zeros(s.n_tips)
    if s.kind != SHAPE_NONE and problem.grip_masks is not None and problem.uses_grip:
        for row, limits in zip(problem.grip_masks, problem.grip_limits_mm.T):
            owners = {s.object_fingers[p - n_ff] for p in np.flatnonzero(row)}
            if len(owners) != 1:
                raise ValueError("a grip row must name the finger-object pairs of one finger")
            owner = owners.pop()
            grip_limits[:, owner], grip_mask[owner] = limits, 1.0
    w = problem.weights
    weights = np.array([getattr(w, t) for t in TERMS])
    if not problem.uses_grip:
        weights[TERMS.index("grip")] = 0.0
    poses = np.stack([pose_vector(pl) for pl in problem.object_placements], axis=1) if m else np.zeros((12, 0))
    centre = np.zeros(s.latent_dim) if problem.prior_centre is None else problem.prior_centre
    scale = np.ones(s.latent_dim) if problem.prior_scale is None else problem.prior_scale
    plain = problem.plain_condition if problem.plain_condition is not None else problem.decode_condition
    values = {
        "q_first_deg": problem.q_first_deg,
        "q_last_deg": problem.q_last_deg,
        "firm_condition": problem.decode_condition,
        "plain_condition": plain,
        "fade": (problem.fade if problem.fade is not None else np.ones(m))[None, :],
        "offsets_deg": (problem.offsets_deg if problem.offsets_deg is not None else np.zeros((m, s.n_motors))).T,
        "aperture_targets_mm": targets.T,
        "aperture_mask": mask,
        "finger_thresholds_mm": problem.thresholds_mm[:, :n_ff].T,
        "object_thresholds_mm": problem.thresholds_mm[:, n_ff:].T if s.kind != SHAPE_NONE else np.zeros((0, m)),
        "object_poses": poses,
        "object_dimensions_m": object_dimensions_m(terms) if s.kind != SHAPE_NONE else np.zeros(N_DIMENSIONS),
        "grip_limits_mm": grip_limits.T,
        "grip_mask": grip_mask,
        "weights": weights,
        "prior_centre": centre,
        "prior_scale": scale,
        "cost_scale": [problem.cost_scale],
        "slack_scale_deg2": [problem.slack_scale_deg2],
    }
    return nlp.layout.pack(values)


def _x(problem: PathProblem, latent: np.ndarray) -> np.ndarray:
    """x = (Z, sigma) with sigma = 0 (symbolic_costs prices the max jump itself; the solvers set it)."""
    latent = np.reshape(np.asarray(latent, dtype=np.float64), (problem.n_interior, problem.latent_dim))
    return np.concatenate([latent.ravel(), [0.0]])


def symbolic_costs(
    problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery, latent: np.ndarray
) -> tuple[dict[str, float], np.ndarray]:
    """The symbolic objective's terms (TERMS and "total") and distances (m, n_pairs) at interior latents (m, latent_dim)."""
    nlp = symbolic_nlp(problem, functions, terms)
    costs, distances = nlp.costs(_x(problem, latent), nlp_parameters(nlp, problem, terms))
    out = {t: float(c) for t, c in zip(TERMS, np.asarray(costs).ravel())}
    out["total"] = float(sum(out.values()))
    return out, np.asarray(distances).T


class _StopCallback(casadi.Callback):
    """IPOPT's iteration callback, built once with its cached solver: returning 1 asks IPOPT to
    stop. ``should_stop`` is the current request's (set under the NLP's lock for each solve)."""

    def __init__(self, name: str, nx: int, ng: int) -> None:
        casadi.Callback.__init__(self)
        self._nx, self._ng = nx, ng
        self.should_stop = None
        self.stopped = False
        self.construct(name, {})

    def get_n_in(self) -> int:
        return casadi.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return casadi.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        name = casadi.nlpsol_out(i)
        if name == "f":
            return casadi.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return casadi.Sparsity.dense(self._nx, 1)
        if name in ("g", "lam_g"):
            return casadi.Sparsity.dense(self._ng, 1)
        return casadi.Sparsity(0, 0)

    def eval(self, arg):
        if self.should_stop is not None and self.should_stop():
            self.stopped = True
            return [1]
        return [0]


@dataclass(frozen=True)
class SolverChoice:
    """Which nlpsol: IPOPT (exact Hessian), or sqpmethod with a QP plugin and a Hessian.

    sqpmethod has no trust region: with the exact Hessian (indefinite away from a minimum: the
    decoder's curvature, the hinges) its QPs must be convexified, and "regularize" (a diagonal
    shift) is the only strategy that did not diverge on the benchmark pairs ("eigen-clip" and
    "eigen-reflect" stop or run away in the flat slack direction); the shift makes its steps
    short, hence the iteration cap. "limited-memory" (BFGS) needs no convexification.
    """

    method: str = "ipopt"  # METHODS
    qpsol: str = "qpoases"  # sqpmethod only: "qpoases" or "osqp" (casadi.has_conic)
    hessian: str = "exact"  # sqpmethod only: "exact" or "limited-memory"
    max_iterations: int = 300
    tolerance: float = 1e-6
    structured_hessian: bool = True  # IPOPT only: _hessian_function instead of CasADi's (the same matrix, fewer sweeps)

    @property
    def name(self) -> str:
        if self.method == "ipopt":
            return "ipopt"
        return f"sqpmethod/{self.qpsol}/{'bfgs' if self.hessian == 'limited-memory' else 'exact'}"

    def options(self) -> dict:
        if self.method == "ipopt":
            return {
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "print_time": False,
                "ipopt.hessian_approximation": "exact",
                "ipopt.tol": self.tolerance,
                "ipopt.max_iter": self.max_iterations,
            }
        if self.method != "sqpmethod":
            raise ValueError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if not casadi.has_conic(self.qpsol):
            raise ValueError(f"this casadi has no QP plugin {self.qpsol!r}")
        qp_options: dict = {"error_on_fail": False}
        if self.qpsol == "osqp":
            qp_options["osqp"] = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000}
        elif self.qpsol == "qpoases":
            qp_options.update(printLevel="none", sparse=False)
        options = {
            "qpsol": self.qpsol,
            "qpsol_options": qp_options,
            "hessian_approximation": self.hessian,
            "max_iter": self.max_iterations,
            "tol_pr": self.tolerance,
            "tol_du": self.tolerance,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "print_time": False,
            "error_on_fail": False,
        }
        if self.hessian == "exact":
            options["convexify_strategy"] = "regularize"
        return options


def solver(nlp: SymbolicNlp, choice: SolverChoice = SolverChoice()) -> tuple[casadi.Function, float, "_StopCallback | None"]:
    """The cached nlpsol of ``nlp`` for ``choice``, the milliseconds its build took, and (IPOPT)
    its iteration callback."""
    with nlp.lock:
        found = nlp.solvers.get(choice)
        if found is None:
            started = time.perf_counter()
            options = choice.options()
            stop = None
            if choice.method == "ipopt":
                if choice.structured_hessian:
                    options["hess_lag"] = nlp.hessian
                stop = _StopCallback(f"stop_{id(nlp)}", nlp.n_x, int(nlp.nlp["g"].shape[0]))
                options["iteration_callback"] = stop
            built = casadi.nlpsol(f"symbolic_{choice.method}", choice.method, nlp.nlp, options)
            found = (built, (time.perf_counter() - started) * 1e3, stop)
            nlp.solvers[choice] = found
        return found


@dataclass(frozen=True)
class SymbolicResult:
    latent: np.ndarray  # (m, latent_dim) the solver's interior latents
    best: Iterate  # those latents evaluated by problem.evaluate (Pinocchio/coal), as the SQP's
    start: Iterate
    method: str  # SolverChoice.name
    status: str  # the solver's return status
    success: bool  # the solver succeeded and the result is within the limits
    iterations: int
    solve_ms: float  # the nlpsol call alone
    build_ms: float  # this structure's graph + nlpsol build: paid by the first request only (cached after)
    symbolic_total: float  # the symbolic objective's total at the result (problem.py's units)
    cancelled: bool = False  # should_stop stopped IPOPT


def _stats(nlpsol: casadi.Function) -> dict:
    try:
        return dict(nlpsol.stats())
    except RuntimeError as error:  # sqpmethod leaves its status unset when a convexification fails
        return {"return_status": f"no stats ({error.args[0].splitlines()[-1]})", "success": False}


def solve_symbolic(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    choice: SolverChoice = SolverChoice(),
    scratch=None,
    settings: OptimiserSettings = OptimiserSettings(),
    should_stop=None,
) -> SymbolicResult:
    """Optimise the interior latents from the straight line with the cached symbolic NLP.

    settings: only limit_tolerance_deg (success needs the result within the limits).
    should_stop: polled by IPOPT once per iteration (sqpmethod: not polled); True stops it.
    """
    scratch = terms.scratch() if scratch is None else scratch
    start = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line, scratch)
    if problem.n_interior == 0:
        return SymbolicResult(problem.z_line, start, start, choice.name, "Solve_Succeeded", True, 0, 0.0, 0.0, start.costs["total"])
    nlp = symbolic_nlp(problem, functions, terms)
    nlpsol, solver_ms, stop = solver(nlp, choice)
    p = nlp_parameters(nlp, problem, terms)
    m = problem.n_interior
    x0 = _x(problem, problem.z_line)
    x0[-1] = float(np.max(np.sum(start.jumps_deg**2, axis=1))) / problem.slack_scale_deg2
    lbx = np.full(nlp.n_x, -np.inf)
    lbx[-1] = 0.0
    lbg = np.concatenate([np.tile(problem.lower_deg, m), np.full(problem.steps, -np.inf)])
    ubg = np.concatenate([np.tile(problem.upper_deg, m), np.zeros(problem.steps)])
    with nlp.lock:  # one solver memory, one callback scratch and one stop callback per NLP
        if stop is not None:
            stop.should_stop, stop.stopped = should_stop, False
        started = time.perf_counter()
        try:
            solution = nlpsol(x0=x0, p=p, lbx=lbx, lbg=lbg, ubg=ubg)
        finally:
            cancelled = stop is not None and stop.stopped
            if stop is not None:
                stop.should_stop = None
        solve_ms = (time.perf_counter() - started) * 1e3
        stats = _stats(nlpsol)
    x = np.asarray(solution["x"]).ravel()
    latent = x[:-1].reshape(m, problem.latent_dim)
    best = evaluate(problem, functions, terms, latent, scratch)
    feasible = limit_excess_deg(problem, best.positions_deg) <= settings.limit_tolerance_deg
    return SymbolicResult(
        latent=latent,
        best=best,
        start=start,
        method=choice.name,
        status=str(stats.get("return_status", "")),
        success=bool(stats.get("success", False)) and feasible,
        iterations=int(stats.get("iter_count", 0)),
        solve_ms=solve_ms,
        build_ms=nlp.build_ms + solver_ms,
        symbolic_total=float(problem.cost_scale * float(solution["f"])),
        cancelled=cancelled,
    )

"""Where a held object sits in the hand, found from the grasp's own finger geometry (Pinocchio + coal).

The one placement the validator (the object's starting pose), the optimiser (the object at the
plan's ends) and the pre-check use. The recorded postures close 10-56 mm tighter than their
objects (the position servos squeeze; at the held posture the thumb-opposer pad gap is a median
25 mm narrower than the object), so the object cannot sit where the held fingertips meet. Instead:

1. At the held posture, the fingers whose last two capsules come within OPPOSING_TOLERANCE_MM of
   the thumb's last capsule as near as the nearest one does oppose it (one for pinches, two for
   tripods). Distances between the thumb's last capsule and the finger's, not from the thumb's
   tip: in a lateral grasp the thumb's pad closes onto the side of the index.
2. Along the closing path (motors from the pre-shape to the held posture, as the validator
   closes), the posture where the gap between the thumb's pad and the opposing capsule(s) (the
   distance between the points where their axes come nearest, minus two capsule radii) equals
   the object's width along the opposition axis (a coarse scan, then bisection).
3. The object's centre starts midway between those points there, its x axis along the
   opposition axis.
4. Its turn about that axis (for shapes not round about it: boxes, cylinders held across) and its
   offset from the axis are searched: the candidate that least overlaps the palm and the fingers
   that do not oppose while the thumb and an opposing finger still reach it at the held posture.
   Which way a box's other sides lie is the grasp's choice, not a convention of objects.toml.
5. Where that leaves the thumb or every opposing finger more than CONTACT_TOLERANCE_MM off the
   surface, or any part of the hand deeper than that inside it (the opposition axis through two
   points is only a first guess: other capsules of the thumb may reach the object first), the
   pose and the place on the closing path are refined together by least squares on coal's
   signed distances (scipy.optimize.least_squares, the pose's derivatives from coal's normals
   and nearest points): the thumb's and the nearest opposing finger's distances to zero, every
   part's penetration to nothing.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import least_squares

from planner.cache import LruCache
from planner.kinematics.model import HandKinematics
from planner.kinematics.placement import frame_along, object_shape, shape_key
from planner.kinematics.query import PALM_PART
from planner.types import ObjectConfig

OPPOSING_TOLERANCE_MM = 10.0
CLOSING_SAMPLES = 41  # coarse scan along the closing path, 2.5 % of the travel apart
SPAN_TOLERANCE = 1e-3  # bisection stops at this fraction of the closing travel (well under 0.1 mm)
SHIFTS_MM = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
N_SHIFT_DIRECTIONS = 8
SHIFT_PENALTY_PER_MM = 0.05  # prefers the smaller shift when two candidates overlap alike
N_TURNS = 12  # turns about the opposition axis tried, 15 degrees apart over a half turn
REACH_PENALTY = 10.0  # per mm the thumb or the nearest opposing finger falls short of the object, held
# A placement is accepted as found when the thumb and an opposing finger are this close to the
# surface and nothing is deeper inside it, mm (the contact test of the validation issue).
CONTACT_TOLERANCE_MM = 2.0
# The refinement (step 5): overlap allowed before a part is penalised (mm; below the tolerance, so
# the solution lands inside it), the penalty's weight against the contact residuals, how far the
# object may move (mm) and turn (rad) from the first guess, the weights that keep it near, the
# finite-difference step along the closing path (the pose's derivatives are analytic) and the
# evaluations allowed (~0.35 ms each; 40: 324 of the 330 iCub training grasps within the
# tolerance, 318 with 20; a refined placement p50 23 ms, p95 59 ms on this machine).
REFINE_OVERLAP_MM = 0.5
REFINE_PENETRATION_WEIGHT = 3.0
REFINE_MAX_SHIFT_MM = 50.0
REFINE_MAX_TURN_RAD = 1.0
REFINE_SHIFT_WEIGHT_PER_MM = 0.02
REFINE_TURN_WEIGHT_PER_RAD = 2.0
REFINE_FRACTION_STEP = 1e-2  # finite-difference step along the closing path (1% of the travel)
REFINE_MAX_EVALUATIONS = 40


@dataclass(frozen=True, eq=False)
class GraspPlacement:
    """The object's body frame in the palm frame (x = the opposition axis), metres."""

    pose: pin.SE3
    opposing: tuple[str, ...]  # the fingers found opposing the thumb
    span_fraction: float  # where on the closing path the fingers span the object (0 open, 1 held)

    def shape_pose(self, obj: ObjectConfig) -> pin.SE3:
        """The coal shape's pose (object_shape's frame inside the body frame)."""
        return self.pose * object_shape(obj)[1]

    @property
    def position_quat_wxyz(self) -> np.ndarray:
        """(7,): position, then the unit quaternion w x y z (MuJoCo's free-joint layout)."""
        q = pin.Quaternion(self.pose.rotation)
        return np.concatenate([self.pose.translation, [q.w, q.x, q.y, q.z]])


def opposition_width_mm(obj: ObjectConfig) -> float:
    """The object's extent along the opposition axis (the body frame's x), mm."""
    g = obj.geometry_mm
    return float(g[1] if obj.shape == "cylinder" and obj.opposition_along_axis else g[0])


def symmetric_about_opposition(obj: ObjectConfig) -> bool:
    """True when a turn about the opposition axis leaves the shape the same (its turn is not searched)."""
    return obj.shape == "ball" or (obj.shape == "cylinder" and obj.opposition_along_axis)


class _Capsules:
    """The hand's capsules posed at a posture; one pin.Data / GeometryData reused over the many
    postures of a placement."""

    def __init__(self, kinematics: HandKinematics) -> None:
        self._kinematics = kinematics
        self._data = kinematics.model.createData()
        self._geometry_data = pin.GeometryData(kinematics.collision_model)
        self._by_part: dict[str, list[tuple[int, coal.Capsule]]] = {}  # base to tip
        for g, (part, geom) in enumerate(zip(kinematics.geometry_parts, kinematics.collision_model.geometryObjects)):
            if isinstance(geom.geometry, coal.Capsule):  # not the palm box
                self._by_part.setdefault(part, []).append((g, geom.geometry))

    def at(self, motors_deg: np.ndarray) -> None:
        """Pose every capsule at the posture (motors, deg)."""
        k = self._kinematics
        pin.forwardKinematics(k.model, self._data, k.configuration(motors_deg))
        pin.updateGeometryPlacements(k.model, self._data, k.collision_model, self._geometry_data)

    def last_capsules(self, part: str, count: int) -> list[tuple[coal.Capsule, coal.Transform3s]]:
        """The part's last ``count`` capsules (towards its tip) with their poses at the last ``at``."""
        posed = []
        for g, shape in self._by_part[part][-count:]:
            pose = self._geometry_data.oMg[g]
            posed.append((shape, coal.Transform3s(pose.rotation, pose.translation)))
        return posed

    @staticmethod
    def nearest(a: tuple[coal.Capsule, coal.Transform3s], b: tuple[coal.Capsule, coal.Transform3s]) -> tuple[float, np.ndarray, np.ndarray]:
        """(signed distance m, the point on a's axis, the point on b's axis) where they come nearest:
        coal's nearest surface points, p_b - p_a = distance * normal (overlaps included), moved in by
        the radii along the normal."""
        result = coal.DistanceResult()
        distance = coal.distance(a[0], a[1], b[0], b[1], coal.DistanceRequest(), result)
        normal = np.asarray(result.normal)
        on_a = np.asarray(result.getNearestPoint1()) - a[0].radius * normal
        on_b = np.asarray(result.getNearestPoint2()) + b[0].radius * normal
        return float(distance), on_a, on_b


def _thumb_and_facing(capsules: _Capsules, thumb: str, others: tuple[str, ...], motors_deg: np.ndarray):
    """Per other finger, where the thumb's last capsule and the finger's last two come nearest (the
    two points on their axes, metres: coal's nearest surface points moved in by the radii), and the
    thumb's pad radius. The thumb's pad, not its tip: in a lateral grasp the thumb presses the
    object against the side of the index along its last phalanx, and from its tip the index's
    nearest point lies past the object (the object was placed where the thumb closes onto the
    index itself: static hold of lateral grasps 55% by the tip, 65% by the pad, report/measurements.md)."""
    capsules.at(motors_deg)
    pad = capsules.last_capsules(thumb, 1)[0]
    facing = {}
    for finger in others:
        nearest = min((capsules.nearest(pad, c) for c in capsules.last_capsules(finger, 2)), key=lambda r: r[0])
        facing[finger] = nearest[1:]
    return facing, float(pad[0].radius)


# Placements kept, least recently used dropped first. A placement costs 3-7 ms (a bisection along
# the closing path and a search of turns and shifts, Pinocchio and coal at each candidate), and
# the same grasp is placed again and again: library grasps recur across requests, and a
# validated OPTIMISED plan places its initial grasp in the optimiser and again in the validator.
MAX_PLACEMENTS = 256
_placements: LruCache[GraspPlacement] = LruCache(MAX_PLACEMENTS)


def place_object(
    kinematics: HandKinematics,
    thumb: str,
    obj: ObjectConfig,
    held_deg: npt.ArrayLike,
    open_deg: npt.ArrayLike,
) -> GraspPlacement:
    """The object's pose for the held posture (motors, deg), closing from ``open_deg`` (the
    pre-shape). ``thumb``: the hand's thumb (Hand.fingers.thumb). Deterministic, so cached on
    its exact inputs (MAX_PLACEMENTS)."""
    held = np.asarray(held_deg, dtype=np.float64)
    opened = np.asarray(open_deg, dtype=np.float64)
    # HandKinematics hashes by identity: an entry is of that very hand
    key = (kinematics, thumb, shape_key(obj), held.tobytes(), opened.tobytes())
    return _placements.get_or_build(key, lambda: _place_object(kinematics, thumb, obj, held, opened))


def _opposing_of(facing: dict[str, tuple[np.ndarray, np.ndarray]]) -> tuple[str, ...]:
    """Step 1: the fingers whose last two capsules come nearest the thumb's last at the held posture."""
    distance_mm = {f: float(np.linalg.norm(on_finger - on_thumb)) * 1e3 for f, (on_thumb, on_finger) in facing.items()}
    nearest = min(distance_mm.values())
    return tuple(f for f in facing if distance_mm[f] <= nearest + OPPOSING_TOLERANCE_MM)


def _between(facing: dict[str, tuple[np.ndarray, np.ndarray]], opposing: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The thumb's point and the opposing fingers' point (the means over the opposing fingers)."""
    return np.mean([facing[f][0] for f in opposing], axis=0), np.mean([facing[f][1] for f in opposing], axis=0)


def _pad_gap_m(facing: dict[str, tuple[np.ndarray, np.ndarray]], pad_m: float, opposing: tuple[str, ...]) -> tuple[float, np.ndarray, np.ndarray]:
    """The gap between the thumb's pad and the opposing fingers (m: their axis points' distance
    minus two capsule radii; negative where they overlap), and those two points."""
    on_thumb, other = _between(facing, opposing)
    return float(np.linalg.norm(other - on_thumb)) - 2.0 * pad_m, on_thumb, other


def held_gap_mm(kinematics: HandKinematics, thumb: str, held_deg: npt.ArrayLike) -> float:
    """The gap between the thumb's pad and its opposing fingers at the held posture (mm; the
    span search's gap at the end of the closing path, plus the object's width): what the held
    fingers enclose. Negative where the capsules overlap. Cached on its exact inputs: a
    validated OPTIMISED plan asks for its two ends in the optimiser and again in the validator,
    and a repair's candidates for the same two."""
    return _held_gap_mm(kinematics, thumb, np.asarray(held_deg, dtype=np.float64).tobytes())


@functools.lru_cache(maxsize=MAX_PLACEMENTS)
def _held_gap_mm(kinematics: HandKinematics, thumb: str, held_bytes: bytes) -> float:
    held = np.frombuffer(held_bytes, dtype=np.float64)
    others = tuple(f for f in kinematics.fingertip_names if f != thumb)
    facing, pad_m = _thumb_and_facing(_Capsules(kinematics), thumb, others, held)
    return _pad_gap_m(facing, pad_m, _opposing_of(facing))[0] * 1e3


def _place_object(kinematics: HandKinematics, thumb: str, obj: ObjectConfig, held: np.ndarray, opened: np.ndarray) -> GraspPlacement:
    others = tuple(f for f in kinematics.fingertip_names if f != thumb)
    capsules = _Capsules(kinematics)
    opposing = _opposing_of(_thumb_and_facing(capsules, thumb, others, held)[0])
    width_m = opposition_width_mm(obj) * 1e-3

    def gap(fraction: float):
        posture = opened + fraction * (held - opened)
        pad_gap_m, on_thumb, other = _pad_gap_m(*_thumb_and_facing(capsules, thumb, opposing, posture), opposing)
        return pad_gap_m - width_m, on_thumb, other

    spanning = 0.0
    if gap(0.0)[0] >= 0.0:
        for fraction in np.linspace(0.0, 1.0, CLOSING_SAMPLES)[1:]:
            if gap(float(fraction))[0] < 0.0:
                low, high = spanning, float(fraction)
                while high - low > SPAN_TOLERANCE:
                    middle = 0.5 * (low + high)
                    low, high = (middle, high) if gap(middle)[0] >= 0.0 else (low, middle)
                spanning = low
                break
            spanning = float(fraction)
    _, on_thumb, other = gap(spanning)
    span_posture = opened + spanning * (held - opened)
    x = (other - on_thumb) / max(float(np.linalg.norm(other - on_thumb)), 1e-9)
    frame = frame_along(x)
    centre = 0.5 * (on_thumb + other)

    shape, in_body = object_shape(obj)
    # cached per shape: building a query copies the collision model (about a millisecond)
    query = kinematics.distance_query((), shape_key(obj), lambda: shape, object_parts=(PALM_PART, *kinematics.fingertip_names))
    labels = [label[0] for label in query.pair_labels]
    bystander = np.array([part == PALM_PART or (part != thumb and part not in opposing) for part in labels])
    thumb_pairs = np.array([part == thumb for part in labels])
    opposer_pairs = [np.array([part == f for part in labels]) for f in opposing]
    postures = np.vstack([span_posture, held])
    scratch = query.scratch()

    def cost(rotation: np.ndarray, position: np.ndarray) -> float:
        pose = pin.SE3(rotation, position) * in_body
        d = query.evaluate(postures, [pose, pose], scratch=scratch, tips=(), tip_jacobians=False).distances_mm
        # At the span posture the thumb and the opposers are meant to squeeze the object (the
        # held posture closes tighter than it), so only the bystanders' overlap counts there.
        overlap = float(np.sum(np.maximum(0.0, -d[0, bystander])))
        reach = max(0.0, float(d[1, thumb_pairs].min())) + max(0.0, min(float(d[1, m].min()) for m in opposer_pairs))
        return overlap + REACH_PENALTY * reach

    turns = (0.0,) if symmetric_about_opposition(obj) else tuple(np.arange(N_TURNS) * np.pi / N_TURNS)
    rotations = [frame @ pin.utils.rotate("x", a) for a in turns]
    scored = [(cost(r, centre), k) for k, r in enumerate(rotations)]
    centre_cost, k = min(scored)
    rotation = rotations[k]
    best = centre
    if centre_cost > 0.0:  # something in the way or out of reach: try shifts off the axis
        best_cost = np.inf
        angles = np.arange(N_SHIFT_DIRECTIONS) * 2 * np.pi / N_SHIFT_DIRECTIONS
        for shift_mm in SHIFTS_MM:
            for angle in angles if shift_mm else angles[:1]:
                direction = rotation[:, 1] * np.cos(angle) + rotation[:, 2] * np.sin(angle)
                candidate = centre + direction * shift_mm * 1e-3
                candidate_cost = cost(rotation, candidate) + SHIFT_PENALTY_PER_MM * shift_mm
                if candidate_cost < best_cost - 1e-9:
                    best, best_cost = candidate, candidate_cost
    guess = GraspPlacement(pin.SE3(rotation, best), opposing, spanning)
    contact = _ContactResiduals(query, scratch, labels, thumb, opposing, in_body, held, opened)
    if contact.found(guess):
        return guess
    return contact.refine(guess)


class _ContactResiduals:
    """Signed distances (coal, mm) of the thumb, the nearest opposing finger and every part to
    the object, for a placement and a place on the closing path."""

    def __init__(self, query, scratch, labels, thumb: str, opposing: tuple[str, ...], in_body, held, opened) -> None:
        self._query, self._scratch, self._in_body = query, scratch, in_body
        self._held, self._opened = held, opened
        labels = np.asarray(labels)
        self._thumb = labels == thumb
        self._opposing = [labels == f for f in opposing]
        self._thumb_pairs = np.flatnonzero(self._thumb)
        self._opposer_pairs = np.flatnonzero(np.any(self._opposing, axis=0))

    def distances_mm(self, pose: pin.SE3, fraction: float) -> np.ndarray:
        posture = self._opened + fraction * (self._held - self._opened)
        shape_pose = pose * self._in_body
        return self._query.evaluate(
            posture[None], [shape_pose], scratch=self._scratch, tips=(), tip_jacobians=False
        ).distances_mm[0]

    def _contact_mm(self, d: np.ndarray) -> tuple[float, float]:
        return float(d[self._thumb].min()), min(float(d[m].min()) for m in self._opposing)

    def found(self, placement: GraspPlacement) -> bool:
        d = self.distances_mm(placement.pose, placement.span_fraction)
        thumb_mm, opposer_mm = self._contact_mm(d)
        return max(abs(thumb_mm), abs(opposer_mm)) <= CONTACT_TOLERANCE_MM and float(d.min()) >= -CONTACT_TOLERANCE_MM

    def _pose_gradients(self, pose: pin.SE3) -> np.ndarray:
        """(n_pairs, 6): d(distance mm)/d(body twist of the object's pose: shift m, turn rad),
        from the last evaluation's coal results (normal from the hand's geometry to the object,
        the object's nearest point): moving the object along the normal separates the pair."""
        results = itertools.islice(self._scratch[1].distanceResults, self._query.n_pairs)
        # read first, then one batched product: numpy per pair (np.cross above all) was most of a
        # refinement's time
        read = np.array([(r.normal, r.getNearestPoint2()) for r in results])  # (n_pairs, 2, 3)
        rotation, translation = pose.rotation, pose.translation
        normal_body = read[:, 0] @ rotation  # R^T n, row by row
        point_body = (read[:, 1] - translation) @ rotation  # pose.actInv(p)
        return 1000.0 * np.hstack([normal_body, np.cross(point_body, normal_body)])

    def refine(self, guess: GraspPlacement) -> GraspPlacement:
        """Least squares over (place on the closing path, shift mm, turn rad) from ``guess``; the
        better of the two by the same residuals (the refinement may find nothing better)."""

        def pose_of(x: np.ndarray) -> pin.SE3:
            return guess.pose * pin.exp6(pin.Motion(x[1:4] * 1e-3, x[4:7]))

        last = {}  # the latest evaluation: x's bytes and its distances

        def evaluated(x: np.ndarray) -> np.ndarray:
            d = self.distances_mm(pose_of(x), float(x[0]))
            last["x"], last["d"] = x.tobytes(), d
            return d

        def residuals(x: np.ndarray) -> np.ndarray:
            d = evaluated(x)
            thumb_mm, opposer_mm = self._contact_mm(d)
            penetration = REFINE_PENETRATION_WEIGHT * np.maximum(0.0, -(d + REFINE_OVERLAP_MM))
            return np.concatenate(
                [[thumb_mm, opposer_mm], penetration, REFINE_SHIFT_WEIGHT_PER_MM * x[1:4], REFINE_TURN_WEIGHT_PER_RAD * x[4:7]]
            )

        regularisation = np.zeros((6, 7))
        regularisation[:3, 1:4] = REFINE_SHIFT_WEIGHT_PER_MM * np.eye(3)
        regularisation[3:, 4:7] = REFINE_TURN_WEIGHT_PER_RAD * np.eye(3)

        def jacobian(x: np.ndarray) -> np.ndarray:
            """Analytic in the pose (coal's normals and nearest points through Pinocchio's Jexp6),
            a finite difference along the closing path (one more evaluation)."""
            fraction = float(x[0])
            twist = pin.Motion(x[1:4] * 1e-3, x[4:7])
            pose = pose_of(x)
            # least_squares asks for the Jacobian where it has just evaluated the residuals, whose
            # coal results the scratch still holds: a third of the evaluations were that repeat
            d = last["d"] if last.get("x") == x.tobytes() else evaluated(x)
            # Jexp6 maps the twist coordinates (m, rad) to the body twist of the pose; x shifts in mm
            by_pose = self._pose_gradients(pose) @ pin.Jexp6(twist) @ np.diag([1e-3, 1e-3, 1e-3, 1.0, 1.0, 1.0])
            step = REFINE_FRACTION_STEP if fraction + REFINE_FRACTION_STEP <= 1.0 else -REFINE_FRACTION_STEP
            by_fraction = (self.distances_mm(pose, fraction + step) - d) / step
            grads = np.column_stack([by_fraction, by_pose])  # (n_pairs, 7)
            thumb = self._thumb_pairs[np.argmin(d[self._thumb_pairs])]
            opposer = self._opposer_pairs[np.argmin(d[self._opposer_pairs])]
            active = (-(d + REFINE_OVERLAP_MM) > 0.0)[:, None]
            penetration = np.where(active, -REFINE_PENETRATION_WEIGHT * grads, 0.0)
            return np.vstack([grads[thumb], grads[opposer], penetration, regularisation])

        x0 = np.array([guess.span_fraction, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        shift, turn = REFINE_MAX_SHIFT_MM, REFINE_MAX_TURN_RAD
        solution = least_squares(
            residuals, x0, jac=jacobian,
            bounds=([0.0, -shift, -shift, -shift, -turn, -turn, -turn], [1.0, shift, shift, shift, turn, turn, turn]),
            max_nfev=REFINE_MAX_EVALUATIONS,
        )
        if 2.0 * solution.cost >= float(residuals(x0) @ residuals(x0)):
            return guess
        return GraspPlacement(pose_of(solution.x), guess.opposing, float(solution.x[0]))

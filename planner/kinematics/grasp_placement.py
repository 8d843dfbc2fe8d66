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
   pose and the place on the closing path are refined together by least squares on the signed
   distances (scipy.optimize.least_squares: MINPACK's Levenberg-Marquardt, or its bounded trust
   region where that leaves the bounds; the pose's derivatives analytic): the thumb's and the
   nearest opposing finger's distances to zero, every part's penetration to nothing. A place at
   the open end of the closing path (the open hand's pads already nearer than the object is
   wide) stays there, and the pose alone is refined by the bounded trust region.

Before step 4, a posture within recorded_placements.NEAR_DEG of a recorded training grasp of the
same object (a robot holds the grasp it was commanded, give or take its servos) tries that grasp's
placement, from the table the training command writes, at the posture's own place on the
closing path (step 2), then at the recorded grasp's, and keeps it where it passes step 5's test
(a recorded grasp itself gets its own entry): the scan and one or two evaluations instead of the
search, and no jump where the search's choice of turn or shift flips between neighbouring
postures (recorded_placements.py).

The geometry is compiled (compiled_placement.py: the thumb's pad against the fingers for steps
1-2, and for balls and boxes every contact with its pose gradient, in batches of candidates);
a cylinder's contacts are coal's (its normals and nearest points give the pose gradient): the
fingers' have a formula (distances.py), the palm's box against a cylinder not yet.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.optimize import OptimizeResult, least_squares

from planner.cache import LruCache
from planner.kinematics.model import HandKinematics
from planner.kinematics.placement import frame_along, object_shape, shape_key
from planner.kinematics.query import PALM_PART
from planner.kinematics import compiled_placement
from planner.kinematics.compiled_placement import PLACED_SHAPES, facing, pad_radius_m, placement_contacts
from planner.kinematics.distances import pose_vector
from planner.kinematics.recorded_placements import RecordedPlacement, RecordedPlacements
from planner.types import ObjectConfig

OPPOSING_TOLERANCE_MM = 10.0
CLOSING_SAMPLES = 41  # coarse scan along the closing path, 2.5 % of the travel apart
SPAN_TOLERANCE = 1e-3  # bisection stops at this fraction of the closing travel (well under 0.1 mm)
_CLOSING_FRACTIONS = np.linspace(0.0, 1.0, CLOSING_SAMPLES)  # the scan's places, made once
_CLOSING_FRACTIONS.setflags(write=False)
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
# evaluations allowed (40: 326 of the 330 iCub training grasps within the tolerance for the named
# objects; on fresh postures Levenberg-Marquardt takes 12-14 on average, the bounded trust region
# 23-25, and 7 of 33 cylinders' trust-region refinements stop at 40).
REFINE_OVERLAP_MM = 0.5
REFINE_PENETRATION_WEIGHT = 3.0
REFINE_MAX_SHIFT_MM = 50.0
REFINE_MAX_TURN_RAD = 1.0
REFINE_SHIFT_WEIGHT_PER_MM = 0.02
REFINE_TURN_WEIGHT_PER_RAD = 2.0
REFINE_FRACTION_STEP = 1e-2  # finite-difference step along the closing path (1% of the travel)
REFINE_MAX_EVALUATIONS = 40
# SciPy's relative tolerances on the cost's decrease and on the step (ftol, xtol; the trust
# region's figures, Levenberg-Marquardt takes the same). Its default
# 1e-8 took 13% more evaluations for the last 0.03 mm (120 fresh iCub postures, 329 of the 330
# training grasps; one moved 20 mm); 1e-5 stopped short where the guess lay on the closing path's
# bound, whose first steps were tiny, before such a guess kept its place (report/measurements.md).
REFINE_RELATIVE_TOLERANCE = 1e-6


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


def _thumb_and_facing(kinematics: HandKinematics, thumb: str, motors_deg: np.ndarray) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Per posture (N, n_motors) and per other finger (the names first): where the thumb's last
    capsule and the finger's nearer last two come nearest, the points on their axes, the thumb's
    and the finger's (N, F, 3) metres. The thumb's pad, not its tip: in a lateral grasp the thumb
    presses the object against the side of the index along its last phalanx, and from its tip the
    index's nearest point lies past the object (the object was placed where the thumb closes onto
    the index itself: static hold of lateral grasps 55% by the tip, 65% by the pad,
    report/measurements.md). Compiled (planner/kinematics/compiled_placement.py): the capsules'
    formula, coal's to 1e-15 m, all postures in one call."""
    names, _, on_thumb, on_finger = facing(kinematics, thumb, motors_deg)
    return names, on_thumb, on_finger


# Placements kept, least recently used dropped first. A placement of a posture never seen costs
# 1-40 ms (p50 3-18 ms by shape: the scan and bisection along the closing path, a search of turns
# and shifts, and in half of them the refinement; 0.3-1 ms where a recorded grasp's is kept), and
# the same grasp is placed again and again: library grasps recur across requests, and a
# validated OPTIMISED plan places its initial grasp in the optimiser and again in the validator.
MAX_PLACEMENTS = 256
_placements: LruCache[GraspPlacement] = LruCache(MAX_PLACEMENTS)
_recorded: dict[HandKinematics, RecordedPlacements] = {}  # use_recorded_placements


def place_object(
    kinematics: HandKinematics,
    thumb: str,
    obj: ObjectConfig,
    held_deg: npt.ArrayLike,
    open_deg: npt.ArrayLike,
) -> GraspPlacement:
    """The object's pose for the held posture (motors, deg), closing from ``open_deg`` (the
    pre-shape). ``thumb``: the hand's thumb (Hand.fingers.thumb). Warm-started from the hand's
    recorded placements where use_recorded_placements gave them. Deterministic, so cached on its
    exact inputs (MAX_PLACEMENTS)."""
    held = np.asarray(held_deg, dtype=np.float64)
    opened = np.asarray(open_deg, dtype=np.float64)
    recorded = _recorded.get(kinematics)
    # HandKinematics hashes by identity: an entry is of that very hand (and of that very table)
    key = (kinematics, thumb, shape_key(obj), held.tobytes(), opened.tobytes(), recorded)
    return _placements.get_or_build(key, lambda: search_placement(kinematics, thumb, obj, held, opened, recorded=recorded))


def use_recorded_placements(kinematics: HandKinematics, recorded: RecordedPlacements | None) -> None:
    """place_object's warm start for this hand from now on (None: none): load_context gives
    the shipped models' table."""
    if recorded is None:
        _recorded.pop(kinematics, None)
    else:
        _recorded[kinematics] = recorded


def start_overlap_mm(
    kinematics: HandKinematics, thumb: str, obj: ObjectConfig, held_deg: npt.ArrayLike, open_deg: npt.ArrayLike
) -> float:
    """How deep (mm, 0 when clear) the hand at ``open_deg`` overlaps the object placed for
    ``held_deg``: where the validator's simulation begins (the pre-shape, the object at its
    placement), so an object that starts inside the fingers can be told from one that is
    gripped (opened hands that still hold gather there: report/measurements.md). Coal's signed
    distances on a scratch of its own."""
    held = np.asarray(held_deg, dtype=np.float64)
    opened = np.asarray(open_deg, dtype=np.float64)
    placement = place_object(kinematics, thumb, obj, held, opened)
    query = _placement_query(kinematics, obj)
    d = query.object_distances_mm(opened[None], [placement.shape_pose(obj)], query.scratch())[0]
    return max(0.0, -float(d.min()))


def _opposing_of(names: tuple[str, ...], on_thumb: np.ndarray, on_finger: np.ndarray) -> tuple[str, ...]:
    """Step 1: the fingers whose last two capsules come nearest the thumb's last at the held
    posture (the points of one posture, (F, 3))."""
    distance_mm = np.linalg.norm(on_finger - on_thumb, axis=1) * 1e3
    return tuple(f for f, d in zip(names, distance_mm) if d <= distance_mm.min() + OPPOSING_TOLERANCE_MM)


def _pad_gaps_m(on_thumb: np.ndarray, on_finger: np.ndarray, columns: list[int], pad_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per posture: the gap between the thumb's pad and the opposing fingers (the fingers'
    ``columns``; m: the distance between the thumb's point and the mean of the fingers' points,
    minus two capsule radii; negative where they overlap), and those two points (N, 3)."""
    thumb_point, other = on_thumb[:, columns].mean(axis=1), on_finger[:, columns].mean(axis=1)
    return np.linalg.norm(other - thumb_point, axis=1) - 2.0 * pad_m, thumb_point, other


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
    names, on_thumb, on_finger = _thumb_and_facing(kinematics, thumb, held)
    columns = [names.index(f) for f in _opposing_of(names, on_thumb[0], on_finger[0])]
    return float(_pad_gaps_m(on_thumb, on_finger, columns, pad_radius_m(kinematics, thumb))[0][0]) * 1e3


def search_placement(
    kinematics: HandKinematics,
    thumb: str,
    obj: ObjectConfig,
    held: np.ndarray,
    opened: np.ndarray,
    contacts: "_CoalContacts | _CompiledContacts | None" = None,
    recorded: RecordedPlacements | None = None,
) -> GraspPlacement:
    """The search of the module's docstring, uncached. ``contacts``: the object's distances
    (default: compiled for a ball or a box, coal's for a cylinder; tests compare the two).
    ``recorded``: the recorded grasps' placements, whose nearest is tried first (none: the search
    alone, as the training command records them)."""
    near = recorded.near(shape_key(obj), held) if recorded is not None else None
    if near is not None and _same_closing(near, held, opened):
        # the recorded grasp itself (or library.json's copy of it, rounded to 1e-6 deg)
        return GraspPlacement(near.pose, near.opposing, near.span_fraction)
    names, on_thumb, on_finger = _thumb_and_facing(kinematics, thumb, held)
    opposing = _opposing_of(names, on_thumb[0], on_finger[0])
    columns = [names.index(f) for f in opposing]
    pad_m = pad_radius_m(kinematics, thumb)
    width_m = opposition_width_mm(obj) * 1e-3

    def gaps(fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step 2: the pad gap less the object's width at these places on the closing path."""
        _, on_thumb, on_finger = _thumb_and_facing(kinematics, thumb, opened + fractions[:, None] * (held - opened))
        pad_gaps_m, thumb_points, others = _pad_gaps_m(on_thumb, on_finger, columns, pad_m)
        return pad_gaps_m - width_m, thumb_points, others

    # the coarse scan in one call, then the bisection
    fractions = _CLOSING_FRACTIONS
    scanned = gaps(fractions)[0]
    spanning = 0.0
    if scanned[0] >= 0.0:
        closed = np.flatnonzero(scanned[1:] < 0.0)
        if closed.size:
            low, high = float(fractions[closed[0]]), float(fractions[closed[0] + 1])
            while high - low > SPAN_TOLERANCE:
                middle = 0.5 * (low + high)
                low, high = (middle, high) if gaps(np.array([middle]))[0][0] >= 0.0 else (low, middle)
            spanning = low
        else:
            spanning = 1.0
    _, thumb_points, others = gaps(np.array([spanning]))
    on_thumb, other = thumb_points[0], others[0]
    span_posture = opened + spanning * (held - opened)
    x = (other - on_thumb) / max(float(np.linalg.norm(other - on_thumb)), 1e-9)
    frame = frame_along(x)
    centre = 0.5 * (on_thumb + other)

    contacts = _contacts(kinematics, obj) if contacts is None else contacts
    labels = [label[0] for label in contacts.pair_labels]
    contact = _ContactResiduals(contacts, labels, thumb, opposing, held, opened)
    if near is not None and near.opposing == opposing:
        # A posture near a recorded grasp keeps that grasp's placement where it is in contact: one
        # or two evaluations instead of the turns, shifts and refinement, and the object does not
        # jump where the search's choice of turn or shift would (recorded_placements.py). Tried at
        # the span found above, then at the recorded grasp's own place on the path, where its
        # refinement moved it (most Shadow grasps): at the first alone 58 of 120 fresh Shadow
        # postures kept it, 88 iCub ones; at either 116 and 116.
        for span in dict.fromkeys((spanning, near.span_fraction)):
            kept = GraspPlacement(near.pose, opposing, span)
            if contact.found(kept):
                return kept
        if contacts.carries_state:  # coal's GJK would start from the test's results: the search on its own
            contacts = type(contacts)(kinematics, obj)
            contact = _ContactResiduals(contacts, labels, thumb, opposing, held, opened)
    bystander = np.array([part == PALM_PART or (part != thumb and part not in opposing) for part in labels])
    thumb_pairs = np.array([part == thumb for part in labels])
    opposer_pairs = [np.array([part == f for part in labels]) for f in opposing]
    postures = np.vstack([span_posture, held])

    def costs(poses: list[pin.SE3]) -> np.ndarray:
        d = contacts.candidates_mm(postures, poses)  # (K, 2, P)
        # At the span posture the thumb and the opposers are meant to squeeze the object (the
        # held posture closes tighter than it), so only the bystanders' overlap counts there.
        overlap = np.sum(np.maximum(0.0, -d[:, 0, bystander]), axis=1)
        reach = np.maximum(0.0, d[:, 1, thumb_pairs].min(axis=1))
        reach = reach + np.maximum(0.0, np.min([d[:, 1, m].min(axis=1) for m in opposer_pairs], axis=0))
        return overlap + REACH_PENALTY * reach

    turns = (0.0,) if symmetric_about_opposition(obj) else tuple(np.arange(N_TURNS) * np.pi / N_TURNS)
    rotations = [frame @ pin.utils.rotate("x", a) for a in turns]
    scored = costs([pin.SE3(r, centre) for r in rotations])
    k = int(np.argmin(scored))  # the first of the least
    centre_cost, rotation = float(scored[k]), rotations[k]
    best = centre
    if centre_cost > 0.0:  # something in the way or out of reach: try shifts off the axis
        shifts = _shifts()
        candidates = [centre + (rotation[:, 1] * np.cos(a) + rotation[:, 2] * np.sin(a)) * s * 1e-3 for s, a in shifts]
        shifted = costs([pin.SE3(rotation, c) for c in candidates]) + SHIFT_PENALTY_PER_MM * np.array([s for s, _ in shifts])
        best_cost = np.inf
        for candidate, candidate_cost in zip(candidates, shifted):
            if candidate_cost < best_cost - 1e-9:
                best, best_cost = candidate, float(candidate_cost)
    guess = GraspPlacement(pin.SE3(rotation, best), opposing, spanning)
    if contact.found(guess):
        return guess
    return contact.refine(guess)


# within this (deg, every motor) a posture is the recorded grasp: library.json keeps its postures
# to 1e-6 deg
SAME_DEG = 1e-5


def _same_closing(near: RecordedPlacement, held: np.ndarray, opened: np.ndarray) -> bool:
    return bool(np.max(np.abs(near.positions_deg - held)) <= SAME_DEG and np.max(np.abs(near.open_deg - opened)) <= SAME_DEG)


def _refinement_solution(
    residuals: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    levenberg_marquardt: bool,
) -> OptimizeResult:
    """The refinement's least squares from ``x0`` within [lower, upper].

    levenberg_marquardt: MINPACK's Levenberg-Marquardt first, whose loop is compiled, where SciPy's
    bounded trust region spends most of a refinement in its own Python (0.3-0.4 ms an iteration;
    12-15 evaluations against 23-28); its solution stands where it keeps to the bounds, else
    (an eighth to a quarter of the refinements) the bounded trust region runs from ``x0``. Both put
    as many placements in contact, as few inside the open hand, and hold as many static runs
    (report/measurements.md). Clipping its steps to the bounds instead stalled on them and moved
    objects up to 64 mm. False: the bounded trust region alone."""
    options = dict(jac=jacobian, max_nfev=REFINE_MAX_EVALUATIONS, ftol=REFINE_RELATIVE_TOLERANCE, xtol=REFINE_RELATIVE_TOLERANCE)
    if levenberg_marquardt:
        solution = least_squares(residuals, x0, method="lm", **options)
        if np.all(solution.x >= lower) and np.all(solution.x <= upper):
            return solution
    return least_squares(residuals, x0, bounds=(lower, upper), **options)


@functools.cache
def _shifts() -> tuple[tuple[float, float], ...]:
    """Step 4's shifts off the axis tried: (mm, direction angle rad), no shift first."""
    angles = np.arange(N_SHIFT_DIRECTIONS) * 2 * np.pi / N_SHIFT_DIRECTIONS
    return tuple((shift_mm, float(angle)) for shift_mm in SHIFTS_MM for angle in (angles if shift_mm else angles[:1]))


def _placement_query(kinematics: HandKinematics, obj: ObjectConfig):
    """The hand's parts (palm and fingers) against the object's shape; cached per shape (building
    a query copies the collision model, about a millisecond)."""
    shape = object_shape(obj)[0]
    return kinematics.distance_query((), shape_key(obj), lambda: shape, object_parts=(PALM_PART, *kinematics.fingertip_names))


def start_compiling(kinematics: HandKinematics, thumb: str, objects) -> None:
    """Start building the placement's compiled functions for the hand and these objects' shapes
    in the background (a server's workers at start-up; CasADi's virtual machine meanwhile)."""
    compiled_placement.start_compiling(kinematics, thumb, CLOSING_SAMPLES)
    for obj in objects:
        if obj.shape in PLACED_SHAPES and obj.geometry_mm:
            turns = () if symmetric_about_opposition(obj) else (N_TURNS,)  # a ball's one turn: the gradient's function
            _CompiledContacts(kinematics, obj).start_compiling((*turns, len(_shifts())))


class _CoalContacts:
    """The placement query's signed distances by coal (through Pinocchio): cylinders, whose palm
    contact (a box against a cylinder) has no formula here. Evaluated in the order the search asks, one candidate at a time: coal's
    GJK starts from each pair's previous result, so the order is part of the result."""

    reads_rows = True  # pose_gradients reads coal's results of the rows asked for only
    carries_state = True  # each evaluation starts from the previous one's (see above)

    def __init__(self, kinematics: HandKinematics, obj: ObjectConfig) -> None:
        self._in_body = object_shape(obj)[1]
        self._query = _placement_query(kinematics, obj)
        self._lease = self._query.leased_scratch()  # given back with these contacts (a search's)
        self.pair_labels = self._query.pair_labels
        self._last: tuple[bytes, bytes] | None = None

    @property
    def _scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        return self._lease.scratch

    def candidates_mm(self, postures: np.ndarray, poses: list[pin.SE3]) -> np.ndarray:
        """(K, n_postures, P): each pose at every posture."""
        query, scratch = self._query, self._scratch
        out = [query.object_distances_mm(postures, [pose * self._in_body] * len(postures), scratch) for pose in poses]
        self._last = None
        return np.array(out)

    def distances_mm(self, motors_deg: np.ndarray, pose: pin.SE3) -> np.ndarray:
        d = self._query.object_distances_mm(motors_deg[None], [pose * self._in_body], self._scratch)[0]
        self._last = (motors_deg.tobytes(), pose.homogeneous.tobytes())
        return d

    def pose_gradients(self, motors_deg: np.ndarray, pose: pin.SE3, rows: Sequence[int] | None = None) -> np.ndarray:
        """(n_pairs, 6): d(distance mm)/d(body twist of the object's pose: shift m, turn rad),
        from coal's results (normal from the hand's geometry to the object, the object's nearest
        point): moving the object along the normal separates the pair. rows: the pairs wanted
        (None: all); the others' rows are left zero."""
        if self._last != (motors_deg.tobytes(), pose.homogeneous.tobytes()):
            self.distances_mm(motors_deg, pose)
        # read first, then one batched product: numpy per pair (np.cross above all) was most of a
        # refinement's time
        read = self._query.pair_normals_and_points(self._scratch, rows)  # (n_pairs, 2, 3)
        rotation, translation = pose.rotation, pose.translation
        normal_body = read[:, 0] @ rotation  # R^T n, row by row
        point_body = (read[:, 1] - translation) @ rotation  # pose.actInv(p)
        # p x n by its components (np.cross's own arithmetic, a quarter of its time at this size)
        moment = point_body[:, [1, 2, 0]] * normal_body[:, [2, 0, 1]] - point_body[:, [2, 0, 1]] * normal_body[:, [1, 2, 0]]
        return 1000.0 * np.hstack([normal_body, moment])


class _CompiledContacts:
    """The same distances from their formulas (balls and boxes), compiled: a batch of candidate
    poses in one call per posture, a pose's gradient with its distances."""

    reads_rows = False  # every pair's gradient comes with the distances
    carries_state = False

    def __init__(self, kinematics: HandKinematics, obj: ObjectConfig) -> None:
        shape, in_body = object_shape(obj)
        query = _placement_query(kinematics, obj)
        self.pair_labels = query.pair_labels
        self._contacts = placement_contacts(kinematics, obj.shape, query.pairs, in_body, shape)
        self._last: tuple[bytes, bytes, np.ndarray] | None = None

    def start_compiling(self, batch_sizes: tuple[int, ...]) -> None:
        self._contacts.start_compiling(batch_sizes)

    def candidates_mm(self, postures: np.ndarray, poses: list[pin.SE3]) -> np.ndarray:
        vectors = np.array([pose_vector(p) for p in poses])
        if len(poses) == 1:
            return np.stack([[self._contacts.with_gradient(m, vectors[0])[0] for m in postures]])
        return np.stack([self._contacts.at(m, vectors) for m in postures], axis=1)

    def distances_mm(self, motors_deg: np.ndarray, pose: pin.SE3) -> np.ndarray:
        d, gradient = self._contacts.with_gradient(motors_deg, pose_vector(pose))
        self._last = (motors_deg.tobytes(), pose.homogeneous.tobytes(), gradient)
        return d

    def pose_gradients(self, motors_deg: np.ndarray, pose: pin.SE3, rows: Sequence[int] | None = None) -> np.ndarray:
        """Every pair's (its formulas give them all at once; ``rows`` is the coal path's)."""
        last = self._last
        if last is not None and last[:2] == (motors_deg.tobytes(), pose.homogeneous.tobytes()):
            return last[2]
        return self._contacts.with_gradient(motors_deg, pose_vector(pose))[1]


def _contacts(kinematics: HandKinematics, obj: ObjectConfig) -> _CoalContacts | _CompiledContacts:
    return _CompiledContacts(kinematics, obj) if obj.shape in PLACED_SHAPES else _CoalContacts(kinematics, obj)


class _ContactResiduals:
    """Signed distances (mm) of the thumb, the nearest opposing finger and every part to the
    object, for a placement and a place on the closing path."""

    def __init__(self, contacts, labels, thumb: str, opposing: tuple[str, ...], held, opened) -> None:
        self._contacts = contacts
        self._held, self._opened = held, opened
        labels = np.asarray(labels)
        self._thumb = labels == thumb
        self._opposing = [labels == f for f in opposing]
        self._thumb_pairs = np.flatnonzero(self._thumb)
        self._opposer_pairs = np.flatnonzero(np.any(self._opposing, axis=0))

    def _posture(self, fraction: float) -> np.ndarray:
        return self._opened + fraction * (self._held - self._opened)

    def distances_mm(self, pose: pin.SE3, fraction: float) -> np.ndarray:
        return self._contacts.distances_mm(self._posture(fraction), pose)

    def _contact_mm(self, d: np.ndarray) -> tuple[float, float]:
        return float(d[self._thumb].min()), min(float(d[m].min()) for m in self._opposing)

    def found(self, placement: GraspPlacement) -> bool:
        d = self.distances_mm(placement.pose, placement.span_fraction)
        thumb_mm, opposer_mm = self._contact_mm(d)
        return max(abs(thumb_mm), abs(opposer_mm)) <= CONTACT_TOLERANCE_MM and float(d.min()) >= -CONTACT_TOLERANCE_MM

    def _pose_gradients(self, pose: pin.SE3, fraction: float, rows: Sequence[int] | None = None) -> np.ndarray:
        return self._contacts.pose_gradients(self._posture(fraction), pose, rows)

    def refine(self, guess: GraspPlacement) -> GraspPlacement:
        """Least squares over (place on the closing path, shift mm, turn rad) from ``guess``; the
        better of the two by the same residuals (the refinement may find nothing better)."""
        base = guess.pose
        thumb_pairs, opposer_pairs = self._thumb_pairs, self._opposer_pairs
        n_pairs = self._thumb.size
        mm_then_rad = np.diag([1e-3, 1e-3, 1e-3, 1.0, 1.0, 1.0])

        def pose_of(x: np.ndarray) -> pin.SE3:
            return base * pin.exp6(pin.Motion(x[1:4] * 1e-3, x[4:7]))

        last = {}  # the latest evaluation: x's bytes, its pose and its distances

        def evaluated(x: np.ndarray) -> np.ndarray:
            pose = pose_of(x)
            d = self.distances_mm(pose, float(x[0]))
            last["x"], last["pose"], last["d"] = x.tobytes(), pose, d
            return d

        def residuals(x: np.ndarray) -> np.ndarray:
            d = evaluated(x)
            out = np.empty(n_pairs + 8)
            out[0], out[1] = self._contact_mm(d)
            out[2 : 2 + n_pairs] = REFINE_PENETRATION_WEIGHT * np.maximum(0.0, -(d + REFINE_OVERLAP_MM))
            out[2 + n_pairs : 5 + n_pairs] = REFINE_SHIFT_WEIGHT_PER_MM * x[1:4]
            out[5 + n_pairs :] = REFINE_TURN_WEIGHT_PER_RAD * x[4:7]
            return out

        regularisation = np.zeros((6, 7))
        regularisation[:3, 1:4] = REFINE_SHIFT_WEIGHT_PER_MM * np.eye(3)
        regularisation[3:, 4:7] = REFINE_TURN_WEIGHT_PER_RAD * np.eye(3)

        x0 = np.array([guess.span_fraction, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        # A guess at the open end of the closing path keeps its place there and the pose alone
        # is refined: there the open hand's pads are already nearer than the object is wide, and
        # SciPy's trust region started on that bound creeps along it (its scaling shrinks the
        # steps of a variable at its bound): on 120 fresh iCub placements it stopped 9 times with
        # the object 8-22 mm inside the open hand, where the validator's simulation begins, and
        # its refinements were the slowest (report/measurements.md). Pinning the held end too
        # (the fingers never as near as the object is wide) moved 24 Shadow and 12 iCub training
        # placements, one more in contact and none fewer inside the open hand: not done.
        pinned = guess.span_fraction == 0.0
        free = slice(1, 7) if pinned else slice(0, 7)

        def full(y: np.ndarray) -> np.ndarray:
            x = x0.copy()
            x[free] = y
            return x

        def jacobian(x: np.ndarray) -> np.ndarray:
            """Analytic in the pose (the contacts' pose gradients through Pinocchio's Jexp6), a
            finite difference along the closing path (one more evaluation; none when pinned)."""
            fraction = float(x[0])
            # least_squares asks for the Jacobian where it has just evaluated the residuals, whose
            # contacts are still at hand: a third of the evaluations were that repeat
            d = last["d"] if last.get("x") == x.tobytes() else evaluated(x)
            pose = last["pose"]
            thumb_row, opposer_row = thumb_pairs[np.argmin(d[thumb_pairs])], opposer_pairs[np.argmin(d[opposer_pairs])]
            active = -(d + REFINE_OVERLAP_MM) > 0.0
            # only these rows of the pose gradient are read below: coal's contacts read no others
            # (a row twice is read twice, cheaper than np.union1d's sort); compiled ones have all
            rows = [thumb_row, opposer_row, *np.flatnonzero(active).tolist()] if self._contacts.reads_rows else None
            # Jexp6 maps the twist coordinates (m, rad) to the body twist of the pose; x shifts in mm
            by_pose = self._pose_gradients(pose, fraction, rows) @ pin.Jexp6(pin.Motion(x[1:4] * 1e-3, x[4:7])) @ mm_then_rad
            grads = np.zeros((n_pairs, 7))  # (n_pairs, 7): the place on the path, then the pose
            if not pinned:
                step = REFINE_FRACTION_STEP if fraction + REFINE_FRACTION_STEP <= 1.0 else -REFINE_FRACTION_STEP
                grads[:, 0] = (self.distances_mm(pose, fraction + step) - d) / step
            grads[:, 1:] = by_pose
            out = np.empty((n_pairs + 8, 7))
            out[0] = grads[thumb_row]
            out[1] = grads[opposer_row]
            out[2 : 2 + n_pairs] = np.where(active[:, None], -REFINE_PENETRATION_WEIGHT * grads, 0.0)
            out[2 + n_pairs :] = regularisation
            return out[:, free]

        shift, turn = REFINE_MAX_SHIFT_MM, REFINE_MAX_TURN_RAD
        lower = np.array([0.0, -shift, -shift, -shift, -turn, -turn, -turn])[free]
        upper = np.array([1.0, shift, shift, shift, turn, turn, turn])[free]

        # A place free on the closing path: MINPACK's Levenberg-Marquardt first (see
        # _refinement_solution). A pinned place keeps the bounded trust region: Levenberg-Marquardt
        # there moved 19 of the 330 iCub training placements by over 1 mm and the static hold fell
        # by 22 runs of 990 (report/measurements.md).
        solution = _refinement_solution(
            lambda y: residuals(full(y)), lambda y: jacobian(full(y)), x0[free], lower, upper, levenberg_marquardt=not pinned
        )
        at_guess = residuals(x0)
        if 2.0 * solution.cost >= float(at_guess @ at_guess):
            return guess
        x = full(solution.x)
        return GraspPlacement(pose_of(x), guess.opposing, float(x[0]))

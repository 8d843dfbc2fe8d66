"""The object placement's geometry (planner/kinematics/grasp_placement.py) as compiled CasADi
functions: the thumb's pad against the other fingers along the closing path, and, for shapes with
a formula (balls, boxes), every part of the hand against the object with the gradient in the
object's pose. Cylinders stay coal's: the palm's box against a cylinder has no formula yet.

The same numbers as coal's, from the formulas of distances.py (tests/test_placement.py: the
capsules' to 1e-14 mm, a box's to coal's tolerance): a placement evaluates these 60-150 times,
each coal evaluation through Pinocchio 0.1-0.2 ms of Python and C++ calls, one compiled call a
few microseconds plus its Python.

    facing(kinematics, thumb, motors)      the thumb's last capsule against each other finger's
                                           last two, at N postures in one call
    PlacementContacts.at(motors, poses)    signed distances (K, P) of the placement query's pairs
                                           at K object poses, the kinematics once
    PlacementContacts.with_gradient(...)   one pose's distances (P,) and d/d(body twist) (P, 6)
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.compiled import ThreadCalls, compiled_later, sx_function
from planner.kinematics import HandKinematics
from planner.kinematics.distances import (
    SHAPE_BALL,
    SHAPE_BOX,
    _pose_from_vector,
    box_box_separation_m,
    capsule_object_distance_m,
    pose_vector,
    segment_box_signed_distance_m,
    segment_segment_closest,
    shape_dimensions_m,
)
from planner.kinematics.symbolic import symbolic_kinematics

PLACED_SHAPES = (SHAPE_BALL, SHAPE_BOX)  # the shapes whose contacts are compiled here


@dataclass(frozen=True)
class ContactLayout:
    """The placement query's pairs (hand geometry against the object), in its order."""

    kind: str  # SHAPE_BALL or SHAPE_BOX
    capsules: tuple[int, ...]  # per pair, the capsule column of the symbolic kinematics, or -1
    boxes: tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, ...]  # per pair, a fixed palm box (rotation, translation, half sides)


def contact_layout(kinematics: HandKinematics, kind: str, pairs) -> ContactLayout:
    """From the query's (hand geometry, object) pairs: capsules by column, palm boxes by their
    fixed pose (on the universe joint)."""
    column = {g: k for k, g in enumerate(symbolic_kinematics(kinematics).capsule_geometries)}
    capsules, boxes = [], []
    for g, _ in pairs:
        geom = kinematics.collision_model.geometryObjects[g]
        if g in column:
            capsules.append(column[g])
            boxes.append(None)
        elif isinstance(geom.geometry, coal.Box) and geom.parentJoint == 0:
            capsules.append(-1)
            placement = geom.placement
            boxes.append((placement.rotation.copy(), placement.translation.copy(), np.asarray(geom.geometry.halfSide, dtype=np.float64).copy()))
        else:
            raise NotImplementedError(f"geometry {geom.name}: only capsules and fixed boxes have compiled contacts")
    return ContactLayout(kind, tuple(capsules), tuple(boxes))


def _shape_pose(pose, in_body, twist):
    """The object shape's rotation and translation: the body frame ``pose`` (12: rotation
    column-major, translation) moved by the body twist (v, w) to first order (the functions
    differentiate at a twist of 0 only), then the shape's pose in the body ``in_body``."""
    rotation, translation = _pose_from_vector(pose)
    moved_rotation = casadi.mtimes(rotation, casadi.SX.eye(3) + casadi.skew(twist[3:6]))
    moved_translation = translation + casadi.mtimes(rotation, twist[:3])
    r_in, t_in = _pose_from_vector(in_body)
    return casadi.mtimes(moved_rotation, r_in), casadi.mtimes(moved_rotation, t_in) + moved_translation


def _pair_function(kind: str, gradient: bool, box=None) -> casadi.Function:
    """One pair's signed distance (mm) at a pose, with its gradient in the pose's body twist:
    a capsule's (start, end, radius, pose, in_body, dimensions), or a fixed palm box's (pose,
    in_body, dimensions). Small SX functions, mapped: inlined over the pairs, a box's formula
    and its derivatives are megabytes of C that a compiler needs minutes for."""
    pose, in_body, dimensions = casadi.SX.sym("pose", 12), casadi.SX.sym("in_body", 12), casadi.SX.sym("dimensions_m", 3)
    twist = casadi.SX.sym("twist", 6)
    rotation, translation = _shape_pose(pose, in_body, twist)
    if box is None:
        start, end, radius = casadi.SX.sym("start", 3), casadi.SX.sym("end", 3), casadi.SX.sym("radius")
        inputs = [start, end, radius]
        metres = capsule_object_distance_m(kind, start, end, radius, rotation, translation, dimensions)
    else:
        inputs = []
        r_box, t_box, half = (casadi.DM(a) for a in box)
        if kind == SHAPE_BALL:  # a point against the box: the segment's formula at one point
            metres = segment_box_signed_distance_m(translation, translation, r_box, t_box, half) - dimensions[0]
        else:  # exact where they overlap, a lower bound apart: the placement reads only the palm's overlaps
            metres = box_box_separation_m(r_box, t_box, half, rotation, translation, dimensions)
    distance = 1000.0 * metres
    outputs = [distance, casadi.jacobian(distance, twist)] if gradient else [distance]
    outputs = [casadi.substitute(o, twist, casadi.SX.zeros(6)) for o in outputs]
    return sx_function("pair_contact", [*inputs, pose, in_body, dimensions], outputs)


def _contact_function(layout: ContactLayout, kinematics: HandKinematics, gradient: bool) -> casadi.Function:
    """(starts, ends (3, n_capsules), pose, in_body, dimensions) -> distances (P,)[, gradients (P, 6)] at one pose."""
    kin = symbolic_kinematics(kinematics)
    n_capsules = len(kin.capsule_geometries)
    starts, ends = casadi.MX.sym("starts", 3, n_capsules), casadi.MX.sym("ends", 3, n_capsules)
    pose, in_body, dimensions = casadi.MX.sym("pose", 12), casadi.MX.sym("in_body", 12), casadi.MX.sym("dimensions_m", 3)
    columns = [c for c in layout.capsules if c >= 0]
    radii = casadi.DM(kin.capsule_radii_m[columns]).T
    per_pair: list[list] = [[None] * len(layout.capsules) for _ in range(2 if gradient else 1)]
    if columns:
        mapped = _pair_function(layout.kind, gradient).map(len(columns))(
            starts[:, columns], ends[:, columns], radii, pose, in_body, dimensions
        )
        mapped = mapped if isinstance(mapped, (list, tuple)) else [mapped]
        k = 0
        for i, column in enumerate(layout.capsules):
            if column >= 0:
                per_pair[0][i] = mapped[0][k]
                if gradient:
                    per_pair[1][i] = mapped[1][6 * k: 6 * k + 6]
                k += 1
    for i, box in enumerate(layout.boxes):
        if box is not None:
            values = _pair_function(layout.kind, gradient, box)(pose, in_body, dimensions)
            values = values if isinstance(values, (list, tuple)) else [values]
            for out, value in zip(per_pair, values):
                out[i] = value
    outputs = [casadi.vertcat(*per_pair[0])]
    if gradient:
        outputs.append(casadi.vertcat(*per_pair[1]))
    return casadi.Function("pose_contacts", [starts, ends, pose, in_body, dimensions], outputs)


def _contacts_graph(layout: ContactLayout, kinematics: HandKinematics, n_poses: int, gradient: bool, name: str) -> casadi.Function:
    """motors (n,), poses (12, K), in_body (12,), dimensions (3,) -> distances (P, K)[, gradients (P, 6 K)]:
    the forward kinematics once, the pairs at each pose."""
    kin = symbolic_kinematics(kinematics)
    motors = casadi.MX.sym("motors_deg", kinematics.n_motors)
    poses, in_body, dimensions = casadi.MX.sym("poses", 12, n_poses), casadi.MX.sym("in_body", 12), casadi.MX.sym("dimensions_m", 3)
    _, starts, ends = kin.function(motors)
    per_pose = _contact_function(layout, kinematics, gradient)
    outputs = per_pose.map(n_poses)(starts, ends, poses, in_body, dimensions)
    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
    return casadi.Function(name, [motors, poses, in_body, dimensions], [casadi.densify(o) for o in outputs])


@dataclass(frozen=True)
class FacingLayout:
    """The thumb's last capsule and, per other finger, its last two (capsule columns)."""

    thumb: int
    fingers: tuple[str, ...]
    finger_capsules: tuple[tuple[int, int], ...]


def facing_layout(kinematics: HandKinematics, thumb: str) -> FacingLayout:
    kin = symbolic_kinematics(kinematics)
    by_part: dict[str, list[int]] = {}
    for column, g in enumerate(kin.capsule_geometries):  # base to tip, as the collision model lists them
        by_part.setdefault(kinematics.geometry_parts[g], []).append(column)
    others = tuple(f for f in kinematics.fingertip_names if f != thumb)
    return FacingLayout(by_part[thumb][-1], others, tuple((by_part[f][-2], by_part[f][-1]) for f in others))


def _facing_graph(layout: FacingLayout, kinematics: HandKinematics, n_postures: int) -> casadi.Function:
    """motors (n, N) -> signed distances (F, N) m, and the points on the two axes where they come
    nearest, thumb (3 F, N) and finger (3 F, N): per other finger, the nearer of its last two
    capsules (the first where they tie)."""
    kin = symbolic_kinematics(kinematics)
    radii = kin.capsule_radii_m
    motors = casadi.SX.sym("motors_deg", kinematics.n_motors)
    _, starts, ends = kin.function(motors)
    t0, t1 = starts[:, layout.thumb], ends[:, layout.thumb]
    distances, on_thumb, on_finger = [], [], []
    for pair in layout.finger_capsules:
        best = None
        for column in pair:
            f0, f1 = starts[:, column], ends[:, column]
            s, t = segment_segment_closest(t0, t1, f0, f1)
            a, b = t0 + s * (t1 - t0), f0 + t * (f1 - f0)
            d = casadi.norm_2(b - a) - radii[layout.thumb] - radii[column]
            if best is None:
                best = (d, a, b)
            else:
                nearer = d < best[0]
                best = (casadi.if_else(nearer, d, best[0]), casadi.if_else(nearer, a, best[1]), casadi.if_else(nearer, b, best[2]))
        distances.append(best[0])
        on_thumb.append(best[1])
        on_finger.append(best[2])
    single = sx_function("facing_one", [motors], [casadi.vertcat(*distances), casadi.vertcat(*on_thumb), casadi.vertcat(*on_finger)])
    batch = casadi.MX.sym("motors_deg", kinematics.n_motors, n_postures)
    return casadi.Function(f"facing_{n_postures}", [batch], single.map(n_postures)(batch))


_HANDLES: dict[tuple, object] = {}
_LOCK = threading.Lock()
_CALLS = ThreadCalls()


def _cached(kinematics: HandKinematics, key: tuple, build):
    """One value per (hand, key), dropped with the hand."""
    full = (id(kinematics), *key)
    with _LOCK:
        found = _HANDLES.get(full)
    if found is None:
        made = build()
        with _LOCK:
            found = _HANDLES.setdefault(full, made)
            weakref.finalize(kinematics, _HANDLES.pop, full, None)
    return found


def clear_cache() -> None:
    """Forget the functions made so far (tests change the compiler or the library folder)."""
    with _LOCK:
        _HANDLES.clear()


def _facing_handle(kinematics: HandKinematics, thumb: str, n_postures: int):
    layout = _cached(kinematics, ("facing layout", thumb), lambda: facing_layout(kinematics, thumb))
    handle = _cached(kinematics, ("facing", thumb, n_postures), lambda: compiled_later(_facing_graph(layout, kinematics, n_postures)))
    return layout, handle


def facing(kinematics: HandKinematics, thumb: str, motors_deg: np.ndarray) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    """Per other finger (the names first) at postures (N, n_motors): the signed distance of its
    nearer last capsule to the thumb's last (N, F) m, and where their axes come nearest, on the
    thumb's and on the finger's (N, F, 3) m."""
    motors = np.atleast_2d(np.asarray(motors_deg, dtype=np.float64))
    n = motors.shape[0]
    layout, handle = _facing_handle(kinematics, thumb, n)
    function = handle.current
    distances, on_thumb, on_finger = _CALLS.get((id(kinematics), "facing", thumb, n), function)(motors.T)
    f = len(layout.fingers)
    return layout.fingers, distances.T, on_thumb.T.reshape(n, f, 3), on_finger.T.reshape(n, f, 3)


def pad_radius_m(kinematics: HandKinematics, thumb: str) -> float:
    """The radius of the thumb's last capsule (its pad)."""
    layout = _cached(kinematics, ("facing layout", thumb), lambda: facing_layout(kinematics, thumb))
    return float(symbolic_kinematics(kinematics).capsule_radii_m[layout.thumb])


class PlacementContacts:
    """The placement query's distances for one hand, pair set and analytic shape, compiled (or in
    CasADi's virtual machine until the library is built: the same values): ``at`` many poses at
    one posture, ``with_gradient`` one pose and its pose gradient. Thread-safe (a call buffer per
    thread)."""

    def __init__(self, kinematics: HandKinematics, kind: str, pairs, in_body: pin.SE3, shape: coal.CollisionGeometry) -> None:
        self._kinematics = kinematics
        self._layout = contact_layout(kinematics, kind, pairs)
        self._key = (kind, tuple(map(tuple, pairs)))
        self._in_body = pose_vector(in_body)
        self._dimensions = shape_dimensions_m(shape)
        self._handles: dict[tuple[int, bool], object] = {}

    def _handle(self, n_poses: int, gradient: bool):
        found = self._handles.get((n_poses, gradient))
        if found is None:
            layout, kinematics = self._layout, self._kinematics
            name = f"placement_{layout.kind}_{n_poses}{'g' if gradient else ''}"
            found = self._handles[n_poses, gradient] = _cached(
                kinematics, ("contacts", *self._key, n_poses, gradient),
                lambda: compiled_later(_contacts_graph(layout, kinematics, n_poses, gradient, name)),
            )
        return found

    def _call(self, n_poses: int, gradient: bool):
        function = self._handle(n_poses, gradient).current
        call = _CALLS.get((id(self._kinematics), "contacts", *self._key, n_poses, gradient), function)
        # the buffer is the thread's, shared by the shapes of this kind: their sizes set once a turn
        call.bind(self, {2: self._in_body, 3: self._dimensions})
        return call

    def start_compiling(self, sizes: tuple[int, ...]) -> None:
        """Start building the functions for these batch sizes (and one pose's gradient)."""
        self._handle(1, True)
        for n in sizes:
            self._handle(n, False)

    def at(self, motors_deg: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """(K, P) mm: the distances at the posture for each pose (K, 12)."""
        poses = np.atleast_2d(poses)
        (distances,) = self._call(poses.shape[0], False)(motors_deg, poses.T)
        return distances.T

    def with_gradient(self, motors_deg: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(P,) mm and (P, 6) mm per (m, rad) of the body twist (v, w) of the pose (12,)."""
        distances, gradient = self._call(1, True)(motors_deg, pose[:, None])
        return distances[:, 0], gradient


def placement_contacts(kinematics: HandKinematics, kind: str, pairs, in_body: pin.SE3, shape: coal.CollisionGeometry) -> PlacementContacts:
    """The hand's PlacementContacts for these pairs and this shape, made once."""
    key = ("placement contacts", kind, tuple(map(tuple, pairs)), in_body.homogeneous.tobytes(), shape_dimensions_m(shape).tobytes())
    return _cached(kinematics, key, lambda: PlacementContacts(kinematics, kind, pairs, in_body, shape))


def start_compiling(kinematics: HandKinematics, thumb: str, postures_per_scan: int) -> None:
    """Start building the facing functions (one posture, a scan) in the background."""
    for n in (1, postures_per_scan):
        _facing_handle(kinematics, thumb, n)

"""Batched kinematic queries: fingertips, their Jacobians and signed distances at many postures.

The one implementation of the hand's numerical kinematics beyond forward kinematics of a single
posture: the optimiser's terms, the plan metrics (through HandKinematics) and the validator's
pre-check all evaluate through ``DistanceQuery.evaluate``, one Pinocchio pass per posture.

Why numerically: the PyPI ``pin`` wheel is built without ``pinocchio.casadi``, so the hand's
kinematics cannot be part of a CasADi graph. The optimiser evaluates Pinocchio (and coal through
Pinocchio's GeometryModel) at the decoded postures and composes the derivatives d(term)/d(motor)
given here with CasADi's exact decoder Jacobians d(motor)/d(z).

Collision geometry: a private copy of the hand's capsules plus, optionally, the object as one
more geometry on the palm (universe) whose pose is written into GeometryData per posture. The
pairs are the requested finger-finger pairs and every finger capsule against the object, so one
C++ ``computeDistances`` call per posture gives them all.
"""

from __future__ import annotations

import itertools
import threading
import weakref
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

if TYPE_CHECKING:
    from planner.kinematics.model import HandKinematics

PALM_PART = "palm"  # owner of geometry fixed to the palm (the universe joint)
FINGER_FINGER = 0
FINGER_OBJECT = 1


class KinematicValues(NamedTuple):
    """At m postures: tips in metres, distances in mm, derivatives per motor degree."""

    tips_m: np.ndarray  # (m, n_tips, 3); NaN for tips not asked for
    tip_jacobians_m_per_deg: np.ndarray  # (m, n_tips, 3, n_motors); NaN for tips not asked for
    distances_mm: np.ndarray  # (m, n_pairs); +inf where not computed (no object at that posture)
    distance_gradients_mm_per_deg: np.ndarray  # (m, n_pairs, n_motors); zero where not asked for


class DistanceQuery:
    """Fingertips and the signed distances of a fixed set of geometry pairs, with motor gradients.

    One instance per (hand, finger pairs, object shape); it holds only read-only models, and
    ``scratch()`` gives the per-caller pin.Data / GeometryData, so callers may run in threads.
    Pairs: every geometry of finger a against every geometry of finger b for each (a, b) in
    ``finger_pairs`` (FINGER_FINGER, first), then every finger geometry against the object
    (FINGER_OBJECT; ``object_parts`` widens that to the palm), so "no object at this posture"
    is a prefix of the pairs.
    """

    def __init__(
        self,
        kinematics: "HandKinematics",
        finger_pairs: Sequence[tuple[str, str]] = (),
        object_geometry: coal.CollisionGeometry | None = None,
        object_parts: Sequence[str] | None = None,
    ) -> None:
        self.kinematics = kinematics
        model = kinematics.model
        self.model = model
        if model.nq != model.nv:
            raise ValueError("kinematic queries expect hinge joints only (nq == nv)")
        self.n_motors = kinematics.n_motors
        self.tip_names = kinematics.fingertip_names
        self._tip_ids = tuple(model.getFrameId(f) for f in kinematics.fingertip_frames)
        self._q_per_motor = kinematics.q_per_motor_rad_per_deg  # also dv/dmotor for hinges

        parts = kinematics.geometry_parts
        geometry = pin.GeometryModel()
        for geom in kinematics.collision_model.geometryObjects:
            geometry.addGeometryObject(pin.GeometryObject(geom))
        self.object_index = -1
        if object_geometry is not None:
            self.object_index = geometry.addGeometryObject(
                pin.GeometryObject("object", 0, 0, pin.SE3.Identity(), object_geometry)
            )
        pairs: list[tuple[int, int]] = []
        kinds: list[int] = []
        labels: list[tuple[str, str]] = []
        valid = (PALM_PART, *self.tip_names)
        for a, b in finger_pairs:
            for name in (a, b):
                if name not in valid:
                    raise ValueError(f"finger_pairs: unknown part {name!r}; valid: {', '.join(valid)}")
            if a == b:
                # Links of one finger share joints and overlap by construction.
                raise ValueError(f"finger_pairs: {(a, b)} names one finger twice; distances are between fingers")
            for i, j in itertools.product(range(len(parts)), repeat=2):
                if parts[i] == a and parts[j] == b:
                    pairs.append((i, j))
                    kinds.append(FINGER_FINGER)
                    labels.append((a, b))
        against_object = set(self.tip_names if object_parts is None else object_parts)
        if object_geometry is not None:
            for i, part in enumerate(parts):
                if part in against_object:
                    pairs.append((i, self.object_index))
                    kinds.append(FINGER_OBJECT)
                    labels.append((part, "object"))
        for i, j in pairs:
            geometry.addCollisionPair(pin.CollisionPair(i, j))
        self.geometry = geometry
        self.finger_pairs = tuple((a, b) for a, b in finger_pairs)
        self.pairs = tuple(pairs)
        self.pair_kinds = np.array(kinds, dtype=np.int64)
        self.pair_labels = tuple(labels)
        self.n_pairs = len(pairs)
        self._parent_joint = tuple(int(g.parentJoint) for g in geometry.geometryObjects)

    def scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        data = self.model.createData()
        geometry_data = pin.GeometryData(self.geometry)
        for request in geometry_data.distanceRequests:
            request.enable_signed_distance = True  # penetration depth instead of 0 on overlap
        return data, geometry_data

    def _point_jacobian_mm_per_deg(
        self, data: pin.Data, geometry_index: int, point_m: np.ndarray, joint_jacobians: dict[int, np.ndarray]
    ) -> np.ndarray:
        """d(point fixed to the geometry's link)/d motor in the palm frame, mm per degree, (3, n_motors).

        joint_jacobians caches, per joint, [J_v; J_w] per motor degree at the current posture.
        """
        joint = self._parent_joint[geometry_index]
        if joint == 0:
            return np.zeros((3, self.n_motors))
        jacobian = joint_jacobians.get(joint)
        if jacobian is None:
            jacobian = pin.getJointJacobian(self.model, data, joint, pin.LOCAL_WORLD_ALIGNED) @ self._q_per_motor
            joint_jacobians[joint] = jacobian
        # The joint Jacobian gives the velocity of the joint origin; a point r away moves by
        # v + w x r, i.e. J_v - [r]x J_w.
        r = point_m - data.oMi[joint].translation
        return 1000.0 * (jacobian[:3] - pin.skew(r) @ jacobian[3:])

    def evaluate(
        self,
        motors_deg: npt.ArrayLike,
        object_placements: Sequence[pin.SE3 | None] | None = None,
        gradient_below_mm: np.ndarray | None = None,
        scratch: tuple[pin.Data, pin.GeometryData] | None = None,
        distances: bool = True,
        tips: Sequence[int] | None = None,
        tip_jacobians: bool = True,
    ) -> KinematicValues:
        """At postures (m, n_motors): tips, tip Jacobians, pair distances (and gradients).

        object_placements: the object's pose in the palm frame per posture (None: no object there).
        gradient_below_mm: (m, n_pairs); a pair's gradient is computed only where its distance is
        below this (the active penetrations); None computes none.
        tips: indices of the fingertips wanted (the others are left NaN); None: all.
        tip_jacobians: False skips the Jacobians (positions by forward kinematics alone).
        """
        motors = np.atleast_2d(np.asarray(motors_deg, dtype=np.float64))
        m = motors.shape[0]
        data, geometry_data = scratch if scratch is not None else self.scratch()
        q = self.kinematics.configuration(motors)
        n_tips = len(self._tip_ids)
        wanted = range(n_tips) if tips is None else tips
        tip_frames = [(t, self._tip_ids[t]) for t in wanted]
        tips_m = np.full((m, n_tips, 3), np.nan)
        jacobians = np.full((m, n_tips, 3, self.n_motors), np.nan)
        dist = np.full((m, self.n_pairs), np.inf)
        grads = np.zeros((m, self.n_pairs, self.n_motors))
        model = self.model
        n_finger_pairs = int(np.sum(self.pair_kinds == FINGER_FINGER))
        for k in range(m):
            if tip_jacobians or gradient_below_mm is not None:
                pin.computeJointJacobians(model, data, q[k])  # runs forward kinematics too
            else:
                pin.forwardKinematics(model, data, q[k])
            pin.updateFramePlacements(model, data)
            for t, fid in tip_frames:
                tips_m[k, t] = data.oMf[fid].translation
                if tip_jacobians:
                    frame_jacobian = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
                    jacobians[k, t] = frame_jacobian[:3] @ self._q_per_motor
            if not distances or self.n_pairs == 0:
                continue
            pin.updateGeometryPlacements(model, data, self.geometry, geometry_data)
            placement = None if object_placements is None else object_placements[k]
            active_pairs = self.n_pairs
            if self.object_index >= 0:
                if placement is not None:
                    geometry_data.oMg[self.object_index] = placement
                else:
                    active_pairs = n_finger_pairs
            pin.computeDistances(self.geometry, geometry_data)
            results = geometry_data.distanceResults
            # iterating the result vector is a quarter cheaper than indexing it (Python proxies
            # per element dominate: ~30 us for 79 pairs against 3 us for coal's distances)
            dist[k, :active_pairs] = [r.min_distance for r in itertools.islice(results, active_pairs)]
            if gradient_below_mm is None:
                continue
            joint_jacobians: dict[int, np.ndarray] = {}
            for p in np.flatnonzero(dist[k, :active_pairs] * 1000.0 < gradient_below_mm[k, :active_pairs]).tolist():
                result = results[p]
                i, j = self.pairs[p]
                normal = np.asarray(result.normal)  # from geometry i towards geometry j
                jac_i = self._point_jacobian_mm_per_deg(data, i, np.asarray(result.getNearestPoint1()), joint_jacobians)
                jac_j = self._point_jacobian_mm_per_deg(data, j, np.asarray(result.getNearestPoint2()), joint_jacobians)
                grads[k, p] = normal @ (jac_j - jac_i)
        return KinematicValues(tips_m, jacobians, dist * 1000.0, grads)

    def min_by_label_mm(self, distances_mm: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
        """Per pair label ((finger, finger) or (finger, "object")), the least distance per posture, mm."""
        distances = np.atleast_2d(distances_mm)
        out: dict[tuple[str, str], np.ndarray] = {}
        for label in dict.fromkeys(self.pair_labels):
            columns = [p for p, pair_label in enumerate(self.pair_labels) if pair_label == label]
            out[label] = distances[:, columns].min(axis=1)
        return out

    def min_by_kind_mm(self, distances_mm: np.ndarray, kind: int) -> np.ndarray:
        """The least distance of the pairs of one kind (FINGER_FINGER or FINGER_OBJECT) per posture, mm; +inf if none."""
        distances = np.atleast_2d(distances_mm)
        columns = self.pair_kinds == kind
        if not np.any(columns):
            return np.full(distances.shape[0], np.inf)
        return distances[:, columns].min(axis=1)


# Queries kept, least recently used dropped first: the data set's 20 objects and the optimiser's
# and pre-check's pair sets take about 45; clients' custom objects (any dimensions) must not grow
# the cache without bound.
MAX_QUERIES = 64


class QueryCache:
    """DistanceQuery per (hand kinematics, finger pairs, object shape key), at most MAX_QUERIES.

    Copying the collision model and registering ~80 pairs costs about a millisecond, so it is
    done once per object shape, not per request. Entries go with their HandKinematics.
    """

    def __init__(self, max_entries: int = MAX_QUERIES) -> None:
        self._entries: OrderedDict[tuple, DistanceQuery] = OrderedDict()
        self._max_entries = max_entries
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(
        self,
        kinematics: "HandKinematics",
        finger_pairs: Sequence[tuple[str, str]],
        shape_key: tuple | None,
        make_shape,
        object_parts: Sequence[str] | None = None,
    ) -> DistanceQuery:
        """shape_key: hashable description of the object shape (None: no object); make_shape() builds it.
        object_parts: the parts measured against the object (None: the fingers)."""
        parts = None if object_parts is None else tuple(object_parts)
        key = (id(kinematics), tuple(tuple(p) for p in finger_pairs), shape_key, parts)
        with self._lock:
            query = self._entries.get(key)
            if query is not None:
                self._entries.move_to_end(key)
                return query
            geometry = make_shape() if shape_key is not None else None
            query = DistanceQuery(kinematics, key[1], geometry, object_parts=parts)
            if not any(k[0] == key[0] for k in self._entries):
                weakref.finalize(kinematics, self._drop, key[0])
            self._entries[key] = query
            while len(self._entries) > self._max_entries:
                self._entries.popitem(last=False)
            return query

    def _drop(self, kinematics_id: int) -> None:
        with self._lock:
            for key in [k for k in self._entries if k[0] == kinematics_id]:
                del self._entries[key]


QUERIES = QueryCache()

"""Batched kinematic queries: fingertips, their Jacobians and signed distances at many postures.

Pinocchio and coal, posture by posture: the hand's fingertips for the metrics and its contacts
(through HandKinematics), the validator's pre-check, the distances at a plan's two ends, and a
cylinder's contacts in the object placement. The optimiser's rows at its waypoints are the same
distances as formulas in one compiled CasADi graph (planner/kinematics/distances.py), which the
tests hold to these.

Collision geometry: a private copy of the hand's capsules plus, optionally, the object as one
more geometry on the palm (universe) whose pose is written into GeometryData per posture. The
pairs are the requested finger-finger pairs and every finger capsule against the object, so one
C++ ``computeDistances`` call per posture gives them all.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import weakref
from collections.abc import Iterator, Sequence
from typing import NamedTuple, Protocol

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from planner.cache import LruCache



class KinematicTree(Protocol):
    """What a query reads of a hand's kinematics (planner.kinematics.model.HandKinematics): named
    here, not imported, so the model (which builds its queries) and the queries do not import
    each other."""

    model: pin.Model
    collision_model: pin.GeometryModel
    fingertip_frames: tuple[str, ...]

    @property
    def n_motors(self) -> int: ...

    @property
    def fingertip_names(self) -> tuple[str, ...]: ...

    @property
    def geometry_parts(self) -> tuple[str, ...]: ...

    @property
    def q_per_motor_rad_per_deg(self) -> np.ndarray: ...

    def configuration(self, motors_deg: npt.ArrayLike) -> np.ndarray: ...

LEVI_CIVITA = np.zeros((3, 3, 3))
LEVI_CIVITA[0, 1, 2] = LEVI_CIVITA[1, 2, 0] = LEVI_CIVITA[2, 0, 1] = 1.0
LEVI_CIVITA[0, 2, 1] = LEVI_CIVITA[2, 1, 0] = LEVI_CIVITA[1, 0, 2] = -1.0
PALM_PART = "palm"  # owner of geometry fixed to the palm (the universe joint)
FINGER_FINGER = 0
FINGER_OBJECT = 1


class KinematicValues(NamedTuple):
    """At m postures: tips in metres, distances in mm, derivatives per motor degree."""

    tips_m: np.ndarray  # (m, n_tips, 3); NaN for tips not asked for
    tip_jacobians_m_per_deg: np.ndarray  # (m, n_tips, 3, n_motors); NaN for tips not asked for
    distances_mm: np.ndarray  # (m, n_pairs); +inf where not computed (no object at that posture)
    distance_gradients_mm_per_deg: np.ndarray  # (m, n_pairs, n_motors); zero where not asked for


class ScratchLease:
    """A scratch lent by DistanceQuery.leased_scratch, given back by give_back() or else when the
    lease is collected."""

    __slots__ = ("scratch", "_spares")

    def __init__(self, scratch: tuple[pin.Data, pin.GeometryData], spares: list) -> None:
        self.scratch: tuple[pin.Data, pin.GeometryData] | None = scratch
        self._spares = spares

    def give_back(self) -> None:
        if self.scratch is not None:
            self._spares.append(self.scratch)
            self.scratch = None

    def __del__(self) -> None:
        self.give_back()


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
        kinematics: KinematicTree,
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
        self._pair_array = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        # per geometry and fingertip, the velocity columns (data.J) of the joints that move it; per
        # pair (i, j) those of j and minus those of i, stacked as _pair_gradients_mm_per_deg's rows
        supports = _supports(model, [int(g.parentJoint) for g in geometry.geometryObjects])
        self._tip_supports = _supports(model, [int(model.frames[f].parentJoint) for f in self._tip_ids])
        self._signed_supports = np.stack([supports[self._pair_array[:, 1]], -supports[self._pair_array[:, 0]]], axis=0)
        self._n_finger_pairs = int(np.sum(self.pair_kinds == FINGER_FINGER))
        # scratches given back (leased_scratch), shared by threads: list.pop and append are atomic
        self._spares: list[tuple[pin.Data, pin.GeometryData]] = []
        self._starting: tuple[pin.Data, pin.GeometryData] | None = None
        self._object_pair_masks: dict[tuple[str, ...], np.ndarray] = {}

    def object_pair_masks(self, fingers: tuple[str, ...]) -> np.ndarray:
        """(len(fingers), n_pairs) bool: per finger, its pairs against the object. Made once per
        fingers (a Python loop over every pair), read only."""
        masks = self._object_pair_masks.get(fingers)
        if masks is None:
            masks = np.array([
                [kind == FINGER_OBJECT and label[0] == finger for label, kind in zip(self.pair_labels, self.pair_kinds)]
                for finger in fingers
            ])
            masks.setflags(write=False)
            self._object_pair_masks[fingers] = masks
        return masks

    def scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        """A new pin.Data and GeometryData, for one caller at a time."""
        data = self.model.createData()
        geometry_data = pin.GeometryData(self.geometry)
        for request in geometry_data.distanceRequests:
            request.enable_signed_distance = True  # penetration depth instead of 0 on overlap
        return data, geometry_data

    @contextlib.contextmanager
    def borrowed_scratch(self) -> Iterator[tuple[pin.Data, pin.GeometryData]]:
        """A scratch that is as new (the same distances to the bit), for the ``with`` block: one
        given back earlier, set back to a new one's state, else a new one (0.01 against 0.11 ms)."""
        lease = self.leased_scratch()
        try:
            yield lease.scratch
        finally:
            lease.give_back()

    def leased_scratch(self) -> "ScratchLease":
        """A scratch as borrowed_scratch gives it, given back when the lease is (its holder's
        lifetime: the lease must be the scratch's only way in)."""
        try:
            scratch = self._spares.pop()
        except IndexError:  # none given back (or all in use)
            return ScratchLease(self.scratch(), self._spares)
        # Pinocchio turns coal's cached GJK guesses on: each pair's search starts where its
        # last one ended, so a used scratch's distances differ from a new one's (by 1e-3 mm on
        # a cylinder). Its requests are set back to a new scratch's, whole (the guesses, and
        # any tolerance a caller changed); nothing else carries over: the results are cleared
        # and the placements written at every call.
        if self._starting is None:
            self._starting = self.scratch()  # never evaluated: its requests as they start
        requests = scratch[1].distanceRequests
        for i, request in enumerate(self._starting[1].distanceRequests):
            requests[i] = request
        return ScratchLease(scratch, self._spares)

    def _pair_gradients_mm_per_deg(
        self, world_jacobians: np.ndarray, postures: np.ndarray, pairs: np.ndarray, geometry: np.ndarray
    ) -> np.ndarray:
        """d(signed distance)/d motor of pairs[r] at postures[r], mm per degree, (r, n_motors).

        geometry (r, 3, 3): coal's normal n (from geometry i towards geometry j) and nearest points
        p_i, p_j of each; the distance changes as n . (v_j(p_j) - v_i(p_i)). world_jacobians
        (m, 6, nv): data.J after computeJointJacobians, every joint's motion subspace in the palm
        frame, so a point p on a link moves by v + w x p over the columns that support the link,
        and n . v(p) = n . J_v + (p x n) . J_w.
        """
        r = len(pairs)
        normals = np.concatenate([geometry[:, 0], geometry[:, 0]])  # the j sides, then the i sides
        points = np.concatenate([geometry[:, 2], geometry[:, 1]])
        moments = points[:, [1, 2, 0]] * normals[:, [2, 0, 1]] - points[:, [2, 0, 1]] * normals[:, [1, 2, 0]]  # p x n (np.cross: 4x slower here)
        jacobians = world_jacobians[np.concatenate([postures, postures])]  # (2r, 6, nv)
        rows = (np.concatenate([normals, moments], axis=1)[:, None, :] @ jacobians)[:, 0]
        rows *= self._signed_supports[:, pairs].reshape(2 * r, -1)
        return 1000.0 * (rows[:r] + rows[r:]) @ self._q_per_motor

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

        Per posture only the C++ passes run and their results are read; the derivatives are
        formed afterwards for all postures at once from the world Jacobians (data.J), since at
        these sizes each numpy call costs more than its arithmetic.
        """
        motors = np.atleast_2d(np.asarray(motors_deg, dtype=np.float64))
        m = motors.shape[0]
        data, geometry_data = scratch if scratch is not None else self.scratch()
        q = self.kinematics.configuration(motors)
        n_tips = len(self._tip_ids)
        wanted = list(range(n_tips) if tips is None else tips)
        tip_frames = [self._tip_ids[t] for t in wanted]
        tips_m = np.full((m, n_tips, 3), np.nan)
        jacobians = np.full((m, n_tips, 3, self.n_motors), np.nan)
        dist = np.full((m, self.n_pairs), np.inf)
        grads = np.zeros((m, self.n_pairs, self.n_motors))
        model = self.model
        n_finger_pairs = self._n_finger_pairs
        derivatives = tip_jacobians or gradient_below_mm is not None
        world_jacobians = np.zeros((m, 6, model.nv)) if derivatives else None
        gradient_postures: list[int] = []
        gradient_pairs: list[int] = []
        gradient_geometry: list[np.ndarray] = []
        for k in range(m):
            if derivatives:
                pin.computeJointJacobians(model, data, q[k])  # runs forward kinematics too
                world_jacobians[k] = data.J
            else:
                pin.forwardKinematics(model, data, q[k])
            pin.updateFramePlacements(model, data)
            if tip_frames:
                tips_m[k, wanted] = [data.oMf[fid].translation for fid in tip_frames]
            if not distances or self.n_pairs == 0:
                continue
            placement = None if object_placements is None else object_placements[k]
            active_pairs = n_finger_pairs if self.object_index >= 0 and placement is None else self.n_pairs
            dist[k, :active_pairs] = self._distances_m(data, geometry_data, placement, active_pairs)
            results = geometry_data.distanceResults
            if gradient_below_mm is None:
                continue
            below = np.flatnonzero(dist[k, :active_pairs] * 1000.0 < gradient_below_mm[k, :active_pairs]).tolist()
            for p in below:
                result = results[p]
                # copied now: coal's result arrays are views that the next posture overwrites
                gradient_geometry.append(np.array((result.normal, result.getNearestPoint1(), result.getNearestPoint2())))
            gradient_postures += [k] * len(below)
            gradient_pairs += below
        if tip_jacobians and tip_frames:
            jacobians[:, wanted] = self._tip_jacobians_m_per_deg(tips_m[:, wanted], world_jacobians, wanted)
        if gradient_pairs:
            grads[gradient_postures, gradient_pairs] = self._pair_gradients_mm_per_deg(
                world_jacobians, np.array(gradient_postures), np.array(gradient_pairs), np.array(gradient_geometry)
            )
        return KinematicValues(tips_m, jacobians, dist * 1000.0, grads)

    def object_distances_mm(
        self, motors_deg: np.ndarray, object_placements: Sequence[pin.SE3], scratch: tuple[pin.Data, pin.GeometryData]
    ) -> np.ndarray:
        """The pair distances (m, n_pairs) mm at postures (m, n_motors), the object at its
        placement at each: ``evaluate``'s distances alone, by the same C++ calls in the same
        order on ``scratch`` (so the same values to the bit, coal's warm starts included),
        without its tips, derivatives and result arrays, which were half of its time for the
        placement's 20 pairs (73 us a posture). Needs an object in the query."""
        data, geometry_data = scratch
        q = self.kinematics.configuration(np.atleast_2d(motors_deg))
        out = np.empty((q.shape[0], self.n_pairs))
        for k, placement in enumerate(object_placements):
            pin.forwardKinematics(self.model, data, q[k])
            out[k] = self._distances_m(data, geometry_data, placement, self.n_pairs)
        return out * 1000.0

    def _distances_m(self, data: pin.Data, geometry_data: pin.GeometryData, placement: pin.SE3 | None, n: int) -> list[float]:
        """After the forward kinematics in ``data``: every pair's signed distance computed with the
        object at ``placement`` (None: left where it was), the first ``n`` read, metres."""
        pin.updateGeometryPlacements(self.model, data, self.geometry, geometry_data)
        if self.object_index >= 0 and placement is not None:
            geometry_data.oMg[self.object_index] = placement
        pin.computeDistances(self.geometry, geometry_data)
        # iterating the result vector is a quarter cheaper than indexing it (Python proxies
        # per element dominate: ~30 us for 79 pairs against 3 us for coal's distances)
        return [r.min_distance for r in itertools.islice(geometry_data.distanceResults, n)]

    def pair_normals_and_points(
        self, scratch: tuple[pin.Data, pin.GeometryData], rows: Sequence[int] | None = None
    ) -> np.ndarray:
        """(n_pairs, 2, 3): coal's normal and the nearest point on the second geometry of each
        pair in ``rows`` (None: all) from the last distances on ``scratch``, zeros elsewhere:
        each pair read is a few Python proxies, most of a cylinder refinement's Jacobian."""
        results = scratch[1].distanceResults
        out = np.zeros((self.n_pairs, 2, 3))
        for p in range(self.n_pairs) if rows is None else map(int, rows):  # Python ints: the vector proxy takes no numpy ones
            result = results[p]
            out[p, 0], out[p, 1] = result.normal, result.getNearestPoint2()
        return out

    def _tip_jacobians_m_per_deg(self, tip_points_m: np.ndarray, world_jacobians: np.ndarray, tips: list[int]) -> np.ndarray:
        """d tip / d motors (m, len(tips), 3, n_motors) of the tips at ``tip_points_m`` (m, len(tips), 3)
        from the postures' world Jacobians (m, 6, nv): the frame origin t moves by v + w x t =
        J_v - [t]x J_w over its supporting columns."""
        world = world_jacobians[:, None]  # (m, 1, 6, nv)
        skew = np.tensordot(tip_points_m, LEVI_CIVITA, axes=([2], [1]))  # (m, w, i, k): [t]x = eps_ijk t_j
        linear = world[:, :, :3] - skew @ world[:, :, 3:]
        return (linear * self._tip_supports[tips][None, :, None, :]) @ self._q_per_motor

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


def _supports(model: pin.Model, joints: Sequence[int]) -> np.ndarray:
    """(len(joints), nv): 1 in the velocity columns of the joints from the root to each joint."""
    out = np.zeros((len(joints), model.nv))
    for row, joint in enumerate(joints):
        for support in model.supports[joint][1:]:  # [0] is the universe
            out[row, model.joints[support].idx_v] = 1.0
    return out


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
        self._entries: LruCache[DistanceQuery] = LruCache(max_entries)
        self._hands: set[int] = set()  # the kinematics whose entries go with them
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def get(
        self,
        kinematics: KinematicTree,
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
            if key[0] not in self._hands:
                self._hands.add(key[0])
                weakref.finalize(kinematics, self._drop, key[0])

        def build() -> DistanceQuery:
            geometry = make_shape() if shape_key is not None else None
            return DistanceQuery(kinematics, key[1], geometry, object_parts=parts)

        return self._entries.get_or_build(key, build)

    def _drop(self, kinematics_id: int) -> None:
        with self._lock:
            self._hands.discard(kinematics_id)
        self._entries.discard(lambda key: key[0] == kinematics_id)


QUERIES = QueryCache()

"""Pinocchio and coal evaluated numerically at the decoded waypoints: fingertips and distances.

Why numerically: the PyPI ``pin`` wheel is built without ``pinocchio.casadi``, so the hand's
kinematics cannot be part of a CasADi graph. Each iterate therefore evaluates Pinocchio (and
coal through Pinocchio's GeometryModel) on the decoded postures, and the optimiser composes the
resulting derivatives d(term)/d(motor) with CasADi's exact decoder Jacobians d(motor)/d(z)
(chain rule in planner/optimise/problem.py; for IPOPT, a casadi.Callback in reference.py).

Collision geometry: a private copy of the hand's capsules plus the object as one more geometry
on the palm (universe) whose pose is written into GeometryData per waypoint. The pairs are the
configured finger-finger pairs and every finger capsule against the object, so one C++
``computeDistances`` call per waypoint gives them all.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from planner.kinematics import HandKinematics

PALM = "palm"
FINGER_FINGER = 0
FINGER_OBJECT = 1


class KinematicValues(NamedTuple):
    """At m postures: tips in metres, distances in mm, derivatives per motor degree."""

    tips_m: np.ndarray  # (m, n_tips, 3)
    tip_jacobians_m_per_deg: np.ndarray  # (m, n_tips, 3, n_motors)
    distances_mm: np.ndarray  # (m, n_pairs); +inf where a waypoint has no object
    distance_gradients_mm_per_deg: np.ndarray  # (m, n_pairs, n_motors); zero where not asked for


def geometry_parts(kinematics: HandKinematics) -> tuple[str, ...]:
    """The part (palm or fingertip name) each collision geometry is on, from the public model.

    A finger is the chain below one child joint of the universe, named by the fingertip frame
    on it (the rule HandKinematics uses; tests check both give the same distances).
    """
    model = kinematics.model

    def root(joint_id: int) -> int:
        return int(model.supports[joint_id][1]) if joint_id != 0 else 0

    chain = {}
    for frame_name, tip in zip(kinematics.fingertip_frames, kinematics.fingertip_names):
        chain[root(model.frames[model.getFrameId(frame_name)].parentJoint)] = tip
    parts = []
    for geom in kinematics.collision_model.geometryObjects:
        parts.append(PALM if geom.parentJoint == 0 else chain.get(root(geom.parentJoint), model.names[root(geom.parentJoint)]))
    return tuple(parts)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class KinematicTerms:
    """Fingertips, finger-finger and finger-object signed distances, with motor gradients.

    One instance per (hand, object shape, finger pairs); it holds only read-only models, and
    ``scratch()`` gives the per-request pin.Data / GeometryData, so requests may run in threads.
    """

    def __init__(
        self,
        kinematics: HandKinematics,
        finger_pairs: Sequence[tuple[str, str]],
        object_geometry: coal.CollisionGeometry | None,
    ) -> None:
        self.kinematics = kinematics
        model = kinematics.model
        self.model = model
        if model.nq != model.nv:
            raise ValueError("the optimiser expects hinge joints only (nq == nv)")
        self.n_motors = kinematics.n_motors
        self._q_offset = np.array(kinematics.q_offset_rad)
        self._q_per_motor = np.array(kinematics.q_per_motor_rad_per_deg)  # also dv/dmotor for hinges
        self.tip_names = kinematics.fingertip_names
        self._tip_ids = [model.getFrameId(f) for f in kinematics.fingertip_frames]

        parts = geometry_parts(kinematics)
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
        for a, b in finger_pairs:
            for name in (a, b):
                if name not in self.tip_names:
                    raise ValueError(f"finger_pairs: unknown finger {name!r}; valid: {', '.join(self.tip_names)}")
            for i, part_i in enumerate(parts):
                for j, part_j in enumerate(parts):
                    if part_i == a and part_j == b:
                        pairs.append((i, j))
                        kinds.append(FINGER_FINGER)
                        labels.append((a, b))
        if object_geometry is not None:
            for i, part in enumerate(parts):
                if part != PALM:
                    pairs.append((i, self.object_index))
                    kinds.append(FINGER_OBJECT)
                    labels.append((part, "object"))
        for i, j in pairs:
            geometry.addCollisionPair(pin.CollisionPair(i, j))
        self.geometry = geometry
        self.pairs = tuple(pairs)
        self.pair_kinds = np.array(kinds, dtype=np.int64)
        self.pair_labels = tuple(labels)
        self.n_pairs = len(pairs)
        self._parent_joint = [int(g.parentJoint) for g in geometry.geometryObjects]

    def scratch(self) -> tuple[pin.Data, pin.GeometryData]:
        data = self.model.createData()
        geometry_data = pin.GeometryData(self.geometry)
        for request in geometry_data.distanceRequests:
            request.enable_signed_distance = True  # penetration depth instead of 0 on overlap
        return data, geometry_data

    def configuration(self, motors_deg: np.ndarray) -> np.ndarray:
        return self._q_offset + motors_deg @ self._q_per_motor.T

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
        return 1000.0 * (jacobian[:3] - _skew(r) @ jacobian[3:])

    def evaluate(
        self,
        motors_deg: npt.ArrayLike,
        object_placements: Sequence[pin.SE3 | None] | None = None,
        gradient_below_mm: np.ndarray | None = None,
        scratch: tuple[pin.Data, pin.GeometryData] | None = None,
        distances: bool = True,
        tips: Sequence[int] | None = None,
    ) -> KinematicValues:
        """At postures (m, n_motors): tips, tip Jacobians, pair distances (and gradients).

        object_placements: the object's pose in the palm frame per posture (None: no object there).
        gradient_below_mm: (m, n_pairs); a pair's gradient is computed only where its distance is
        below this (the active penetrations); None computes none.
        tips: indices of the fingertips wanted (the others are left NaN); None: all.
        """
        motors = np.atleast_2d(np.asarray(motors_deg, dtype=np.float64))
        m = motors.shape[0]
        data, geometry_data = scratch if scratch is not None else self.scratch()
        q = self.configuration(motors)
        n_tips = len(self._tip_ids)
        wanted = range(n_tips) if tips is None else tips
        tip_frames = [(t, self._tip_ids[t]) for t in wanted]
        tips_m = np.full((m, n_tips, 3), np.nan)
        tip_jacobians = np.full((m, n_tips, 3, self.n_motors), np.nan)
        dist = np.full((m, self.n_pairs), np.inf)
        grads = np.zeros((m, self.n_pairs, self.n_motors))
        model = self.model
        for k in range(m):
            pin.computeJointJacobians(model, data, q[k])  # runs forward kinematics too
            pin.updateFramePlacements(model, data)
            for t, fid in tip_frames:
                tips_m[k, t] = data.oMf[fid].translation
                tip_jacobians[k, t] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3] @ self._q_per_motor
            if not distances or self.n_pairs == 0:
                continue
            pin.updateGeometryPlacements(model, data, self.geometry, geometry_data)
            placement = None if object_placements is None else object_placements[k]
            if self.object_index >= 0:
                if placement is not None:
                    geometry_data.oMg[self.object_index] = placement
                    active_pairs = self.n_pairs
                else:
                    active_pairs = int(np.sum(self.pair_kinds == FINGER_FINGER))
            else:
                active_pairs = self.n_pairs
            pin.computeDistances(self.geometry, geometry_data)
            results = geometry_data.distanceResults
            # Finger-finger pairs come first, so "no object" is a prefix of the pairs.
            if active_pairs == self.n_pairs:
                dist[k] = [result.min_distance for result in results]
            else:
                dist[k, :active_pairs] = [results[p].min_distance for p in range(active_pairs)]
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
        return KinematicValues(tips_m, tip_jacobians, dist * 1000.0, grads)


def object_placements_blended(start: pin.SE3, end: pin.SE3, times: npt.ArrayLike) -> list[pin.SE3]:
    """The object's pose at each time t in [0, 1], moving on the SE(3) geodesic from start to end."""
    return [pin.SE3.Interpolate(start, end, float(t)) for t in np.asarray(times)]

"""The coal pre-check on the kinematic model (Pinocchio + coal), before any simulation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from planner.hands import Hand
from planner.kinematics import FINGER_FINGER, FINGER_OBJECT
from planner.kinematics.placement import object_shape, shape_key
from planner.types import ObjectConfig, PrecheckReport


def precheck(hand: Hand, obj: ObjectConfig, positions_deg: np.ndarray, object_pose: np.ndarray, penetration_mm: float) -> PrecheckReport:
    """Finger-object and finger-finger distances at every waypoint.

    object_pose: the simulator's starting pose of the object (7: position m, quat w x y z, palm
    frame), kept fixed in the palm along the trajectory: the kinematic question is whether the
    commanded fingers would enter the object where it started, and hit each other.
    """
    shape, in_grasp_frame = object_shape(obj)
    w, x, y, z = object_pose[3:]
    grasp_frame = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.asarray(object_pose[:3]))
    placement = grasp_frame * in_grasp_frame
    # Every pair of fingers, and the fingers against the object: one batched query of the
    # hand's kinematics (the optimiser's), cached per object shape.
    query = hand.kinematics.distance_query(None, shape_key(obj), lambda: shape)
    positions = np.atleast_2d(positions_deg)
    values = query.evaluate(positions, [placement] * len(positions), tips=(), tip_jacobians=False)
    object_mm = query.min_by_kind_mm(values.distances_mm, FINGER_OBJECT)
    finger_mm = query.min_by_kind_mm(values.distances_mm, FINGER_FINGER)
    return PrecheckReport(
        min_finger_object_distance_mm=float(object_mm.min()),
        min_finger_finger_distance_mm=float(finger_mm.min()),
        penetrating_steps=tuple(int(k) for k in np.flatnonzero(object_mm < -penetration_mm)),
        colliding_steps=tuple(int(k) for k in np.flatnonzero(finger_mm < 0.0)),
    )

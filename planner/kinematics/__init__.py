"""Pinocchio model + coal geometry of a hand: fingertips, Jacobians, distances (pinocchio/coal only here)."""

from planner.kinematics.model import Coupling, HandKinematics
from planner.kinematics.query import FINGER_FINGER, FINGER_OBJECT, DistanceQuery, KinematicValues

__all__ = ["Coupling", "DistanceQuery", "FINGER_FINGER", "FINGER_OBJECT", "HandKinematics", "KinematicValues"]

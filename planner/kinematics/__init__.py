"""Pinocchio model + coal geometry of a hand: fingertips, Jacobians, distances, and the same
kinematics and distances as CasADi graphs (symbolic.py, distances.py) compiled to C for the
optimiser and the object placement (compiled_placement.py)."""

from planner.kinematics.model import Coupling, HandKinematics
from planner.kinematics.query import FINGER_FINGER, FINGER_OBJECT, DistanceQuery, KinematicValues

__all__ = ["Coupling", "DistanceQuery", "FINGER_FINGER", "FINGER_OBJECT", "HandKinematics", "KinematicValues"]

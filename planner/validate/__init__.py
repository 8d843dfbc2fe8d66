"""MuJoCo validation of regrasp trajectories (the only package that imports mujoco).

Validator(hand).validate(obj, positions_deg, runs, seed) places the object between the first
waypoint's fingertips, closes the hand onto it frozen, releases it, tracks every waypoint and
scores the final grasp with a disturbance-force ramp; see README.md of the hand, "Simulation".
"""

from planner.validate.report import PrecheckReport, RunReport, ValidationReport, WaypointContact
from planner.validate.settings import MAX_RUNS, ValidationSettings
from planner.validate.validator import Validator

__all__ = [
    "MAX_RUNS",
    "PrecheckReport",
    "RunReport",
    "ValidationReport",
    "ValidationSettings",
    "Validator",
    "WaypointContact",
]

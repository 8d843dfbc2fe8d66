"""MuJoCo validation of regrasp trajectories (the only package that imports mujoco).

Validator(hand).validate(obj, positions_deg, runs, seed) places the object between the first
waypoint's fingertips, closes the hand onto it frozen, releases it, tracks every waypoint and
scores the final grasp with a disturbance-force ramp; see README.md of the hand, "Simulation".

The reports and settings are plain values; only the Validator needs MuJoCo, so it is imported on
first use and ``import planner.validate.report`` (as the planning code does) does not load MuJoCo.
"""

from planner.validate.report import PrecheckReport, RunReport, ValidationReport, WaypointContact
from planner.validate.settings import MAX_RUNS, ValidationSettings

__all__ = [
    "MAX_RUNS",
    "PrecheckReport",
    "RunReport",
    "ValidationReport",
    "ValidationSettings",
    "Validator",
    "WaypointContact",
]


def __getattr__(name: str):
    if name == "Validator":
        from planner.validate.validator import Validator

        return Validator
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

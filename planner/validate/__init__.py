"""MuJoCo validation of regrasp trajectories (the only package that imports mujoco).

Validator(hand).validate(spec) (a ValidationSpec: planner/types.py) sizes the object to
the grasp held now (gripped.py), places it there (planner/kinematics/grasp_placement.py), closes
the hand onto it frozen, releases it to settle, sends every waypoint at its time, judges the held
rule over the whole execution and the final grasp with disturbance-force ramps; see README.md of
the hand, "Simulation", and ValidationSettings for every threshold.

The reports and settings are plain values; only the Validator needs MuJoCo, so it is imported on
first use; the report types are in planner/types.py.
"""

from planner.types import PrecheckReport, RunReport, ValidationReport, WaypointContact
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

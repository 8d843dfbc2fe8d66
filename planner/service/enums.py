"""Proto enum <-> planner value maps, in one place: the conversion and the client both use them
(the client without importing any planning code)."""

from __future__ import annotations

from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.types import PlannerKind

PLANNER_TO_PB = {
    PlannerKind.LINEAR: pb.LINEAR,
    PlannerKind.OPTIMISED: pb.OPTIMISED,
    PlannerKind.JOINT_LINEAR: pb.JOINT_LINEAR,
    PlannerKind.SIMULATED: pb.SIMULATED,
}
PLANNER_FROM_PB = {pb.PLANNER_UNSPECIFIED: PlannerKind.LINEAR, **{v: k for k, v in PLANNER_TO_PB.items()}}

"""A validation that also returns the recording of its run (ValidationReport.recording_mcap).

A request asking for the recording is wrapped in RecordedRequest, so the service's pool runs it
through record(): the plan or the validation as usual, then the recorded run (the earliest
failing one, or run 0) simulated once more and written as MCAP (planner/export). The wrapped
requests and their results are untouched, so nothing else in planning needs to know.
"""

from __future__ import annotations

import numpy as np
from dataclasses import dataclass

from planner.errors import InvalidRequest
from planner.export.types import PlanFile, TrajectoryData
from planner.planning.context import HandContext
from planner.planning.plan import plan_regrasp, validate_resolved
from planner.planning.spec import regrasp_validation, resolve_validation
from planner.planning.stop import NEVER, StopSignal
from planner.types import RegraspPlan, RegraspRequest, ValidateRequest, ValidationReport, ValidationSpec

# The largest recording a response carries, bytes. gRPC clients refuse a message over 4 MiB by
# default (grpc.max_receive_message_length); the cap leaves the rest of the response room. A
# 10-step iCub plan's recording is about 160 KB; past the cap the response says so
# (recording_left_out) and the report is returned without it.
MAX_RECORDING_BYTES = 3 * 1024 * 1024


@dataclass(frozen=True)
class RecordedRequest:
    """``inner`` (a plan with validate, or a ValidateTrajectory), answered with its recording."""

    inner: RegraspRequest | ValidateRequest

    @property
    def hand(self) -> str:
        return self.inner.hand


@dataclass(frozen=True)
class Recorded:
    result: RegraspPlan | ValidationReport
    recording_mcap: bytes  # b"" when left out
    left_out: str = ""  # why the recording is not in the response ("" when it is)


def validated_spec(plan: RegraspPlan, seed: int) -> ValidationSpec:
    """What plan_regrasp validated ``plan`` with: the plan's own times (a repair may have chosen
    a slower candidate), runs and object (spec.regrasp_validation)."""
    return regrasp_validation(plan.object, plan.positions_deg, plan.times_s, plan.initial_deg, plan.validation.runs, seed)


def record(
    request: RecordedRequest, ctx: HandContext, stop: StopSignal = NEVER, sim_threads: int | None = None,
    max_bytes: int = MAX_RECORDING_BYTES,
) -> Recorded:
    """Answer ``request.inner`` and record its validated run, left out past ``max_bytes``. Raises InvalidRequest."""
    from planner.export.mcap_io import mcap_bytes
    from planner.validate.recording import record_run

    inner = request.inner
    hand = ctx.hand
    if isinstance(inner, RegraspRequest):
        if not inner.validate:
            raise InvalidRequest("return_recording", "records a validated run: set validate = true too")
        plan = plan_regrasp(inner, ctx, stop, sim_threads)
        report = plan.validation
        stop.raise_if_stopped("recording")
        recording = record_run(ctx.validator, report, validated_spec(plan, inner.seed), stop=stop.raise_if_stopped)
        file = PlanFile(hand.name, TrajectoryData(hand.motor_names, np.radians(plan.positions_deg), np.asarray(plan.times_s)),
                        np.radians(plan.initial_deg), {"object": plan.object.name, "last_waypoint_grips": "true"}, recording)
        result: RegraspPlan | ValidationReport = plan
    else:
        stop.raise_if_stopped("request checks")
        r = resolve_validation(inner, ctx)
        report = validate_resolved(r, ctx, stop, sim_threads)
        stop.raise_if_stopped("recording")
        recording = record_run(ctx.validator, report, r.simulation, stop=stop.raise_if_stopped)
        held = None if r.current_deg is None else np.radians(r.current_deg)
        file = PlanFile(hand.name, TrajectoryData(hand.motor_names, np.radians(r.positions_deg), np.asarray(r.simulation.times_s)),
                        held, {"object": r.object.name, "last_waypoint_grips": str(r.last_waypoint_grips).lower()}, recording)
        result = report
    data = mcap_bytes(file)
    if len(data) > max_bytes:
        return Recorded(result, b"", (
            f"the recording is {len(data) / 2**20:.2f} MiB, over the {max_bytes / 2**20:g} MiB a response carries; "
            "ask for fewer steps or a shorter step_s, or record it in process (planner.validate.recording)"
        ))
    return Recorded(result, data)

"""The RegraspPlanner servicer: converts, hands the request to the planning pool, maps errors."""

from __future__ import annotations

import logging
import time
from concurrent.futures import TimeoutError as FutureTimeout

import grpc

from planner.errors import DeadlineExceeded, InvalidRequest, PlanningError
from planner.planning import ServedHands
from planner.service import convert
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.logs import RequestLog
from planner.service.pool import PlanningPool, is_cheap
from planner.service.status import status_for
from planner.types import PlannerKind

log = logging.getLogger("regrasp.service")

# Planners this build runs (DescribeHand lists them).
SERVED_PLANNERS = (PlannerKind.LINEAR, PlannerKind.OPTIMISED, PlannerKind.JOINT_LINEAR, PlannerKind.SIMULATED)
# A request without a client deadline still ends: the server's own limit, seconds.
MAX_REQUEST_S = 120.0
# Extra wait past the deadline for the worker's own DEADLINE_EXCEEDED before the front gives up.
RESULT_SLACK_S = 2.0


# A status's details past ~8 KB make the client reject the whole status: a safety net behind
# planner.errors.quoted, which already cuts the client's strings that messages quote.
MAX_DETAILS_CHARS = 1000


def _details(error: Exception) -> str:
    text = str(error)
    return text if len(text) <= MAX_DETAILS_CHARS else text[:MAX_DETAILS_CHARS] + "..."


def _planner_name(value: int) -> str:
    return pb.Planner.Name(value) if value in pb.Planner.values() else str(value)


class RegraspPlannerServicer(pb_grpc.RegraspPlannerServicer):
    def __init__(self, hands: ServedHands, pool: PlanningPool, request_log: RequestLog | None = None) -> None:
        self._hands = hands
        self._pool = pool
        self._log = request_log or RequestLog(as_json=False)

    def _run(self, plan_request, context: grpc.ServicerContext):
        """Admit, hand to a worker with the client's deadline, wait; raises PlanningError."""
        remaining = context.time_remaining()
        budget_s = MAX_REQUEST_S if remaining is None else min(remaining, MAX_REQUEST_S)
        deadline = time.monotonic() + budget_s
        admission = self._pool.admit(cheap=is_cheap(plan_request))
        try:
            context.add_callback(admission.cancel)
            future = self._pool.submit(plan_request, admission, deadline)
            try:
                return future.result(timeout=budget_s)
            except FutureTimeout:
                pass
            # Past the deadline: a request still queued fails at once; a running one gets a
            # moment for its worker's own answer (it stops at its next check).
            admission.expire()
            try:
                return future.result(timeout=RESULT_SLACK_S)
            except FutureTimeout:
                raise DeadlineExceeded("the request did not finish before the deadline") from None
        finally:
            admission.release()

    def _handle(self, rpc: str, convert_in, convert_out, request, context: grpc.ServicerContext, log_fields: dict):
        started = time.perf_counter()
        code = grpc.StatusCode.OK
        try:
            plan_request = convert_in(request)
            # An unknown hand is answered here, without taking a slot or a worker.
            self._hands.get(plan_request.hand)
            return convert_out(self._run(plan_request, context))
        except PlanningError as error:
            code = status_for(error)
            context.abort(code, _details(error))
        except Exception:
            code = grpc.StatusCode.INTERNAL
            log.exception("%s failed", rpc)
            context.abort(code, "internal error (logged on the server)")
        finally:
            self._log.emit(rpc=rpc, **log_fields, status=code.name, ms=round((time.perf_counter() - started) * 1e3, 2))

    def PlanRegrasp(self, request: pb.PlanRegraspRequest, context: grpc.ServicerContext) -> pb.PlanRegraspResponse:
        fields = dict(
            hand=request.hand, planner=_planner_name(request.planner), model=request.model or "cvae",
            steps=request.steps, validate=request.validate,
        )
        return self._handle(
            "PlanRegrasp", convert.recording_in(convert.request_from_pb), convert.recording_out(convert.plan_to_pb), request, context, fields
        )

    def ValidateTrajectory(self, request: pb.ValidateTrajectoryRequest, context: grpc.ServicerContext) -> pb.ValidationReport:
        fields = dict(hand=request.hand, waypoints=len(request.waypoints), runs=request.runs)
        return self._handle(
            "ValidateTrajectory", convert.recording_in(convert.validate_request_from_pb), convert.recording_out(convert.validation_to_pb),
            request, context, fields,
        )

    def DescribeHand(self, request: pb.DescribeHandRequest, context: grpc.ServicerContext) -> pb.HandDescription:
        started = time.perf_counter()
        code = grpc.StatusCode.OK
        try:
            try:
                ctx = self._hands.get(request.hand)
            except InvalidRequest as error:
                code = status_for(error)
                context.abort(code, _details(error))
            return convert.hand_description_to_pb(ctx, SERVED_PLANNERS, self._hands.names)
        finally:
            self._log.emit(rpc="DescribeHand", hand=request.hand, status=code.name, ms=round((time.perf_counter() - started) * 1e3, 2))

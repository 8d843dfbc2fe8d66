"""The RegraspPlanner servicer: converts, delegates to planner.planning, maps errors."""

from __future__ import annotations

import logging
import time

import grpc

from planner.errors import InvalidRequest, PlanningError
from planner.planning import HandContext, plan_regrasp
from planner.service import convert
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.status import status_for
from planner.types import PlannerKind

log = logging.getLogger("regrasp.service")

# Planners this build runs; the others answer UNIMPLEMENTED from the planning code.
SERVED_PLANNERS = (PlannerKind.LINEAR, PlannerKind.JOINT_LINEAR)


class RegraspPlannerServicer(pb_grpc.RegraspPlannerServicer):
    def __init__(self, ctx: HandContext) -> None:
        self._ctx = ctx

    def PlanRegrasp(self, request: pb.PlanRegraspRequest, context: grpc.ServicerContext) -> pb.PlanRegraspResponse:
        started = time.perf_counter()
        code = grpc.StatusCode.OK
        try:
            plan = plan_regrasp(convert.request_from_pb(request), self._ctx)
            return convert.plan_to_pb(plan)
        except PlanningError as error:
            code = status_for(error)
            context.abort(code, str(error))
        except Exception:
            code = grpc.StatusCode.INTERNAL
            log.exception("PlanRegrasp failed")
            context.abort(code, "internal error (logged on the server)")
        finally:
            log.info(
                "PlanRegrasp hand=%s planner=%s model=%s steps=%d validate=%s status=%s ms=%.2f",
                request.hand, pb.Planner.Name(request.planner) if request.planner in pb.Planner.values() else request.planner,
                request.model or "cvae", request.steps, request.validate, code.name,
                (time.perf_counter() - started) * 1e3,
            )

    def DescribeHand(self, request: pb.DescribeHandRequest, context: grpc.ServicerContext) -> pb.HandDescription:
        if request.hand != self._ctx.hand.name:
            error = InvalidRequest("hand", f"unknown hand {request.hand!r}; this server plans for {self._ctx.hand.name!r}")
            log.info("DescribeHand hand=%s status=INVALID_ARGUMENT", request.hand)
            context.abort(status_for(error), str(error))
        log.info("DescribeHand hand=%s status=OK", request.hand)
        return convert.hand_description_to_pb(self._ctx, SERVED_PLANNERS)

"""Each exception class maps to one gRPC status code, here and nowhere else."""

from __future__ import annotations

import grpc

from planner.errors import InvalidRequest, ModelNotFound, NotSupported, PlanningError

STATUS_OF: tuple[tuple[type[Exception], grpc.StatusCode], ...] = (
    (InvalidRequest, grpc.StatusCode.INVALID_ARGUMENT),
    (NotSupported, grpc.StatusCode.UNIMPLEMENTED),
    (ModelNotFound, grpc.StatusCode.FAILED_PRECONDITION),
    (PlanningError, grpc.StatusCode.INTERNAL),
)


def status_for(error: Exception) -> grpc.StatusCode:
    for cls, code in STATUS_OF:
        if isinstance(error, cls):
            return code
    return grpc.StatusCode.INTERNAL

"""A small Python client for the RegraspPlanner service.

The one module a program that talks to a server needs (planner.cli, planner.bench.load): it
hides gRPC, raising ServiceError for a failed call, and names the message types it returns.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from planner.service.enums import PLANNER_TO_PB
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc

# The messages the client returns, for callers' annotations.
HandDescription = pb.HandDescription
PlanRegraspResponse = pb.PlanRegraspResponse
# Messages and enum values for callers that build a request themselves (RegraspClient.send).
PlanRegraspRequest = pb.PlanRegraspRequest
ObjectSpec = pb.ObjectSpec
CustomObject = pb.CustomObject
SHAPES = {"ball": pb.BALL, "cylinder": pb.CYLINDER, "box": pb.BOX}
ValidateTrajectoryRequest = pb.ValidateTrajectoryRequest
ValidationReport = pb.ValidationReport
Waypoint = pb.Waypoint
JointPositions = pb.JointPositions
OptimiserWeights = pb.OptimiserWeights
# By solver name as the planner spells it (RegraspRequest.solver).
SOLVERS = {"osqp": pb.OSQP, "ipopt": pb.IPOPT}

# By planner name as PlannerKind spells it ("linear", "optimised", "joint_linear").
PLANNERS = {kind.value: value for kind, value in PLANNER_TO_PB.items()}

# UNAVAILABLE: no server answered yet, or the worker process running the call died and is being
# replaced. Every rpc is a pure function of its request, so gRPC may send it again (each try
# within the call's one deadline).
RETRY_UNAVAILABLE = json.dumps({
    "methodConfig": [{
        "name": [{"service": pb.DESCRIPTOR.services_by_name["RegraspPlanner"].full_name}],
        "retryPolicy": {
            "maxAttempts": 3, "initialBackoff": "0.2s", "maxBackoff": "2s", "backoffMultiplier": 2,
            "retryableStatusCodes": ["UNAVAILABLE"],
        },
    }]
})


class ServiceError(Exception):
    """A call the server answered with a status other than OK (or that never reached it)."""

    def __init__(self, code: str, details: str) -> None:
        super().__init__(f"{code}: {details}")
        self.code = code  # the gRPC status name, e.g. "INVALID_ARGUMENT"
        self.details = details


def planner_name(value: int) -> str:
    """The proto name of a Planner enum value, e.g. "LINEAR"."""
    return pb.Planner.Name(value)


def grasp_spec(grasp: str | Sequence[float]) -> pb.GraspSpec:
    """A grasp type name ("tripod") or a motor vector in degrees."""
    if isinstance(grasp, str):
        return pb.GraspSpec(library_grasp=grasp)
    return pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(grasp)))


class RegraspClient:
    """``tls_ca``: PEM CA certificates to trust (a server started with --tls-cert); with
    ``tls_cert`` and ``tls_key`` too, this client's own certificate (mutual TLS, --tls-client-ca)."""

    def __init__(
        self,
        address: str = "localhost:50051",
        timeout_s: float = 30.0,
        tls_ca: bytes | None = None,
        tls_cert: bytes | None = None,
        tls_key: bytes | None = None,
    ) -> None:
        options = [("grpc.service_config", RETRY_UNAVAILABLE)]
        if tls_ca is None and (tls_cert is not None or tls_key is not None):
            raise ValueError("a client certificate needs tls_ca, the CA that signed the server's")
        if tls_ca is None:
            self._channel = grpc.insecure_channel(address, options=options)
        else:
            credentials = grpc.ssl_channel_credentials(root_certificates=tls_ca, private_key=tls_key, certificate_chain=tls_cert)
            self._channel = grpc.secure_channel(address, credentials, options=options)
        self._stub = pb_grpc.RegraspPlannerStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)
        self._timeout_s = timeout_s

    def __enter__(self) -> "RegraspClient":
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def wait_ready(self, timeout_s: float) -> None:
        """Block until the channel connects; ServiceError("UNAVAILABLE", ...) after timeout_s seconds."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout_s)
        except grpc.FutureTimeoutError:
            raise ServiceError("UNAVAILABLE", f"no server answered within {timeout_s} s") from None

    def _call(self, method, request, timeout_s: float | None):
        try:
            return method(request, timeout=self._timeout_s if timeout_s is None else timeout_s)
        except grpc.RpcError as error:
            raise ServiceError(error.code().name, error.details() or "") from None

    def health(self, timeout_s: float | None = None) -> str:
        """The server's health for the planner service: "SERVING", "NOT_SERVING", or the gRPC
        status name of a failed check (e.g. "UNAVAILABLE" once the port is closed)."""
        request = health_pb2.HealthCheckRequest(service=pb.DESCRIPTOR.services_by_name["RegraspPlanner"].full_name)
        try:
            response = self._health.Check(request, timeout=self._timeout_s if timeout_s is None else timeout_s)
        except grpc.RpcError as error:
            return error.code().name
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    def describe(self, hand: str = "icub", timeout_s: float | None = None) -> pb.HandDescription:
        return self._call(self._stub.DescribeHand, pb.DescribeHandRequest(hand=hand), timeout_s)

    def plan(
        self,
        initial: str | Sequence[float],
        target: str | Sequence[float],
        configuration_id: int,
        hand: str = "icub",
        planner: str = "linear",
        steps: int = 10,
        size_offset: float | None = None,
        validate: bool = False,
        model: str = "",
        runs: int = 0,
        seed: int = 0,
        timeout_s: float | None = None,
        *,
        step_s: float | None = None,
        decoded_ends: bool = False,
        repair: bool = False,
        solver: str = "osqp",
        weights: dict[str, float] | None = None,
        return_recording: bool = False,
        search: dict[str, float | int | str] | None = None,
    ) -> pb.PlanRegraspResponse:
        """``timeout_s``: this call's deadline (None: the client's). ``weights``: OPTIMISED's cost
        weights by OptimiserWeights field name (the rest take their defaults). ``search``:
        SIMULATED's knobs by SearchSettings field name. Raises ServiceError."""
        request = pb.PlanRegraspRequest(
            hand=hand,
            initial=grasp_spec(initial),
            target=grasp_spec(target),
            object=pb.ObjectSpec(configuration_id=configuration_id),
            planner=PLANNERS[planner],
            steps=steps,
            validate=validate,
            model=model,
            runs=runs,
            seed=seed,
            decoded_ends=decoded_ends,
            repair=repair,
            solver=SOLVERS[solver],
            return_recording=return_recording,
        )
        if size_offset is not None:
            request.size_offset = size_offset
        if step_s is not None:
            request.step_s = step_s
        if weights is not None:
            request.weights.CopyFrom(pb.OptimiserWeights(**weights))
        if search is not None:
            request.search.CopyFrom(pb.SearchSettings(**search))
        return self._call(self._stub.PlanRegrasp, request, timeout_s)

    def send(self, request: pb.PlanRegraspRequest, timeout_s: float | None = None) -> pb.PlanRegraspResponse:
        """A request message built by the caller (custom objects, weights, timing). Raises ServiceError."""
        return self._call(self._stub.PlanRegrasp, request, timeout_s)

    def validate(self, request: pb.ValidateTrajectoryRequest, timeout_s: float | None = None) -> pb.ValidationReport:
        """ValidateTrajectory on a request message built by the caller. Raises ServiceError."""
        return self._call(self._stub.ValidateTrajectory, request, timeout_s)

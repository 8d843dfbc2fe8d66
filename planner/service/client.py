"""A small Python client for the RegraspPlanner service."""

from __future__ import annotations

from collections.abc import Sequence

import grpc

from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc

PLANNERS = {"linear": pb.LINEAR, "optimised": pb.OPTIMISED, "joint_linear": pb.JOINT_LINEAR}


def grasp_spec(grasp: str | Sequence[float]) -> pb.GraspSpec:
    """A grasp type name ("tripod") or a motor vector in degrees."""
    if isinstance(grasp, str):
        return pb.GraspSpec(library_grasp=grasp)
    return pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(grasp)))


class RegraspClient:
    def __init__(self, address: str = "localhost:50051", timeout_s: float = 30.0) -> None:
        self._channel = grpc.insecure_channel(address)
        self._stub = pb_grpc.RegraspPlannerStub(self._channel)
        self._timeout_s = timeout_s

    def __enter__(self) -> "RegraspClient":
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def describe(self, hand: str = "icub") -> pb.HandDescription:
        return self._stub.DescribeHand(pb.DescribeHandRequest(hand=hand), timeout=self._timeout_s)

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
    ) -> pb.PlanRegraspResponse:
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
        )
        if size_offset is not None:
            request.size_offset = size_offset
        return self._stub.PlanRegrasp(request, timeout=self._timeout_s)

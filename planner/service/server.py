"""Create the gRPC server: the planner service, standard health checking and reflection."""

from __future__ import annotations

from concurrent import futures

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from planner.planning import HandContext
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.servicer import RegraspPlannerServicer

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["RegraspPlanner"].full_name


def create_server(ctx: HandContext, address: str = "[::]:50051", max_workers: int = 8) -> tuple[grpc.Server, int, health.HealthServicer]:
    """Bind (port 0 picks a free one) and return (server, port, health). Not started."""
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=max_workers))
    pb_grpc.add_RegraspPlannerServicer_to_server(RegraspPlannerServicer(ctx), server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME), server
    )
    port = server.add_insecure_port(address)
    if port == 0:
        raise RuntimeError(f"could not bind {address}")
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return server, port, health_servicer

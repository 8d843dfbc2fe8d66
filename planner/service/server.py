"""Create the gRPC server: the planner service, standard health checking and reflection."""

from __future__ import annotations

from concurrent import futures
from dataclasses import dataclass

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from planner.planning import HandContext
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.pool import PlanningPool
from planner.service.servicer import RegraspPlannerServicer, RequestLog

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["RegraspPlanner"].full_name
MAX_REQUEST_BYTES = 1 << 20  # 1 MiB: a 1000-step request of joints is ~80 kB
MAX_RESPONSE_BYTES = 16 << 20


@dataclass
class RunningServer:
    server: grpc.Server
    port: int
    health: health.HealthServicer
    pool: PlanningPool

    def stop(self, grace_s: float | None) -> None:
        """Health NOT_SERVING, refuse new calls, let in-flight ones finish within grace_s."""
        self.health.enter_graceful_shutdown()
        self.server.stop(grace_s).wait()
        self.pool.shutdown()


def create_server(
    ctx: HandContext, pool: PlanningPool, address: str = "[::]:50051", log_json: bool = False
) -> RunningServer:
    """Bind (port 0 picks a free one); not started. ``pool`` runs the plans."""
    max_in_flight = pool.config.max_in_flight
    # Threads beyond the admitted plans keep health checks and DescribeHand answering while the
    # planners are saturated; gRPC's own cap refuses anything past that with RESOURCE_EXHAUSTED.
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_in_flight + 4, thread_name_prefix="grpc"),
        maximum_concurrent_rpcs=max_in_flight + 8,
        options=[
            ("grpc.max_receive_message_length", MAX_REQUEST_BYTES),
            ("grpc.max_send_message_length", MAX_RESPONSE_BYTES),
        ],
    )
    pb_grpc.add_RegraspPlannerServicer_to_server(RegraspPlannerServicer(ctx, pool, RequestLog(log_json)), server)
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
    return RunningServer(server, port, health_servicer, pool)

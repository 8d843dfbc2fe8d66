"""Create the gRPC server: the planner service, standard health checking and (optionally) reflection."""

from __future__ import annotations

import threading
import time
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection, reflection_pb2_grpc

from planner.planning import ServedHands
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.pool import PlanningPool
from planner.service.logs import RequestLog
from planner.service.servicer import RegraspPlannerServicer

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["RegraspPlanner"].full_name
HEALTH_NAME = health_pb2.DESCRIPTOR.services_by_name["Health"].full_name
MAX_REQUEST_BYTES = 1 << 20  # 1 MiB: a 1000-step request of joints is ~80 kB
MAX_RESPONSE_BYTES = 16 << 20
# Threads for the plans beyond the admitted ones: they answer the calls refused at admission.
SPARE_PLAN_THREADS = 4
# Health checks and DescribeHand run on threads of their own, so no number of planning calls
# can queue them or hold their threads.
LIGHT_THREADS = 4
# Health Watch streams, each holding a thread of their own pool while open. grpc_health's
# non-blocking Watch would hold none, but its set() then waits for each stream's write while
# holding the lock a closing stream needs on gRPC's event thread: the server deadlocks when the
# pool changes health as a watcher leaves. The blocking Watch only queues the new status.
WATCH_STREAMS = 16
# A reflection stream holds a thread for as long as its client keeps it open; these streams get
# threads of their own, and one more is refused (RESOURCE_EXHAUSTED) rather than left waiting.
REFLECTION_STREAMS = 2
# After the calls have ended, how long a worker may take to notice its call was cancelled (one
# solver iteration or one rollout chunk) before it is terminated.
WORKER_STOP_S = 1.5


class BindError(RuntimeError):
    """The address cannot be listened on (in use by another process, or not an address here)."""


@dataclass(frozen=True)
class Tls:
    """PEM bytes of the server's certificate chain and key; with ``client_ca`` set, clients must
    present a certificate signed by it (mutual TLS)."""

    cert_chain: bytes
    private_key: bytes
    client_ca: bytes | None = None

    @classmethod
    def from_files(cls, cert: Path, key: Path, client_ca: Path | None = None) -> "Tls":
        return cls(cert.read_bytes(), key.read_bytes(), None if client_ca is None else client_ca.read_bytes())

    def credentials(self) -> grpc.ServerCredentials:
        return grpc.ssl_server_credentials(
            [(self.private_key, self.cert_chain)], root_certificates=self.client_ca, require_client_auth=self.client_ca is not None
        )


@dataclass
class RunningServer:
    server: grpc.Server
    port: int
    health: health.HealthServicer
    pool: PlanningPool
    executors: tuple[futures.ThreadPoolExecutor, ...] = ()

    def stop(self, grace_s: float | None, drain_s: float = 0.0) -> None:
        """Drain so that clients can see it: health NOT_SERVING at once, and for drain_s (within
        grace_s) calls are still taken, so a load balancer or client watching health moves away
        first; then the port closes, in-flight calls finish or are cancelled at grace_s (their
        workers stop at their next check, planner/planning/stop.py), and the workers exit."""
        self.health.enter_graceful_shutdown()
        if drain_s > 0:
            time.sleep(drain_s if grace_s is None else min(drain_s, grace_s))
        self.server.stop(None if grace_s is None else max(0.0, grace_s - drain_s)).wait()
        self.pool.shutdown(timeout_s=WORKER_STOP_S)
        for executor in self.executors:
            executor.shutdown(wait=False, cancel_futures=True)


def _on_threads(behavior, executor: futures.ThreadPoolExecutor):
    """``behavior`` (a servicer's bound method) run on ``executor`` instead of the server's
    threads: gRPC takes a handler's ``experimental_thread_pool`` attribute as its pool. A new
    function per server, since the attribute on a method would be its class's, shared by all."""

    def handler(*args, **kwargs):
        return behavior(*args, **kwargs)

    handler.experimental_thread_pool = executor
    # a handler that answers through a callback (gRPC's non-blocking mode) stays one
    handler.experimental_non_blocking = getattr(behavior, "experimental_non_blocking", False)
    return handler


def _bounded_streams(behavior, streams: int, what: str):
    """A streaming handler that lets at most ``streams`` calls of ``behavior`` run at once and
    refuses one more (RESOURCE_EXHAUSTED) instead of queueing it behind streams that stay open."""
    slots = threading.BoundedSemaphore(streams)

    def handler(request, context):
        if not slots.acquire(blocking=False):
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, f"{streams} {what} open; close one and retry")
        try:
            yield from behavior(request, context)
        finally:
            slots.release()

    return handler


def create_server(
    hands: ServedHands,
    pool: PlanningPool,
    address: str = "127.0.0.1:50051",
    log_json: bool = False,
    tls: Tls | None = None,
    reflection_on: bool = False,
) -> RunningServer:
    """Bind ``address`` (port 0 picks a free one; BindError if it cannot be had: port sharing is
    off, so a second server on a busy port fails here); not started. ``pool`` runs the plans and
    drives health: NOT_SERVING while it has no worker that can take a request."""
    # a thread for every request the pool may admit (heavy and cheap), and spares that refuse the rest
    admitted = pool.config.max_in_flight + pool.config.max_cheap_in_flight
    plans = futures.ThreadPoolExecutor(max_workers=admitted + SPARE_PLAN_THREADS, thread_name_prefix="grpc-plan")
    light = futures.ThreadPoolExecutor(max_workers=LIGHT_THREADS, thread_name_prefix="grpc-light")
    executors = [plans, light]
    # No server-wide cap on concurrent RPCs (gRPC's would count health checks with the plans):
    # the pool's admission refuses plans past max_in_flight at once, on the spare threads.
    server = grpc.server(
        plans,
        options=[
            ("grpc.max_receive_message_length", MAX_REQUEST_BYTES),
            ("grpc.max_send_message_length", MAX_RESPONSE_BYTES),
            ("grpc.so_reuseport", 0),
        ],
    )
    servicer = RegraspPlannerServicer(hands, pool, RequestLog(log_json))
    # add_..._to_server reads each rpc off the servicer: this one's DescribeHand runs on `light`.
    servicer.DescribeHand = _on_threads(servicer.DescribeHand, light)
    pb_grpc.add_RegraspPlannerServicer_to_server(servicer, server)
    health_servicer = health.HealthServicer(experimental_non_blocking=False)
    health_servicer.Check = _on_threads(health_servicer.Check, light)
    # one thread more than streams allowed: it refuses the extra ones instead of queueing them
    watchers = futures.ThreadPoolExecutor(max_workers=WATCH_STREAMS + 1, thread_name_prefix="grpc-watch")
    executors.append(watchers)
    health_servicer.Watch = _on_threads(_bounded_streams(health_servicer.Watch, WATCH_STREAMS, "health watches"), watchers)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    if reflection_on:
        # one thread more than streams allowed: it refuses the extra ones instead of queueing them
        streams = futures.ThreadPoolExecutor(max_workers=REFLECTION_STREAMS + 1, thread_name_prefix="grpc-reflection")
        executors.append(streams)
        reflector = reflection.ReflectionServicer((SERVICE_NAME, HEALTH_NAME, reflection.SERVICE_NAME))
        reflector.ServerReflectionInfo = _on_threads(
            _bounded_streams(reflector.ServerReflectionInfo, REFLECTION_STREAMS, "reflection streams"), streams
        )
        reflection_pb2_grpc.add_ServerReflectionServicer_to_server(reflector, server)
    try:
        port = server.add_insecure_port(address) if tls is None else server.add_secure_port(address, tls.credentials())
    except RuntimeError as error:  # grpcio >= 1.51 raises; older ones returned 0
        raise BindError(f"cannot listen on {address}: in use by another process or not an address of this machine") from error
    if port == 0:
        raise BindError(f"cannot listen on {address}: in use by another process or not an address of this machine")

    last_status: list[int] = []

    def on_pool_change(serving: bool) -> None:
        status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
        if last_status == [status]:
            return  # set() would send every Watch the same status again
        last_status[:] = [status]
        for name in ("", SERVICE_NAME):
            health_servicer.set(name, status)

    pool.add_listener(on_pool_change)
    return RunningServer(server, port, health_servicer, pool, tuple(executors))

"""The server under saturation, shutdown and malformed input, through real servers and sockets."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import threading
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, REPO_ROOT
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.planning import ServedHands
from planner.service.pool import PlanningPool, PoolConfig
from planner.service.ports import free_port
from planner.service.server import create_server

SERVICE = "regrasp.v1.RegraspPlanner"


def slow_request() -> pb.PlanRegraspRequest:
    # 1000 steps: ~65 ms of decoding and Pinocchio metrics in one worker
    return pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), steps=1000,
    )


def health_status(channel: grpc.Channel) -> int:
    return health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=SERVICE), timeout=5).status


@pytest.fixture()
def small_server(ctx):
    """One worker process and room for two requests in flight."""
    served = ServedHands.of(ctx)
    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=1, max_in_flight=2), served)
    running = create_server(served, pool, "127.0.0.1:0")
    running.server.start()
    yield running
    running.stop(0)


def test_saturated_server_refuses_with_resource_exhausted_and_stays_healthy(small_server):
    address = f"127.0.0.1:{small_server.port}"
    results: list[str] = []
    lock = threading.Lock()

    def call() -> None:
        with grpc.insecure_channel(address) as ch:
            try:
                pb_grpc.RegraspPlannerStub(ch).PlanRegrasp(slow_request(), timeout=30)
                code = "OK"
            except grpc.RpcError as error:
                code = error.code().name
        with lock:
            results.append(code)

    threads = [threading.Thread(target=call) for _ in range(10)]
    for t in threads:
        t.start()
    with grpc.insecure_channel(address) as ch:
        assert health_status(ch) == health_pb2.HealthCheckResponse.SERVING  # answers while saturated
        for t in threads:
            t.join()
        assert "RESOURCE_EXHAUSTED" in results and "OK" in results
        assert set(results) <= {"OK", "RESOURCE_EXHAUSTED"}
        assert small_server.pool.in_flight == 0  # every slot came back
        stub = pb_grpc.RegraspPlannerStub(ch)
        assert len(stub.PlanRegrasp(slow_request(), timeout=30).waypoints) == 1001


def test_client_cancellation_frees_the_slot(small_server):
    address = f"127.0.0.1:{small_server.port}"
    with grpc.insecure_channel(address) as ch:
        stub = pb_grpc.RegraspPlannerStub(ch)
        future = stub.PlanRegrasp.future(slow_request(), timeout=30)
        future.cancel()
        deadline = time.monotonic() + 10
        while small_server.pool.in_flight and time.monotonic() < deadline:
            time.sleep(0.01)
        assert small_server.pool.in_flight == 0
        assert len(stub.PlanRegrasp(slow_request(), timeout=30).waypoints) == 1001


def heavy_request() -> pb.PlanRegraspRequest:
    # OPTIMISED over 100 steps with 16 simulated runs (within the cost limits): seconds of work in one worker
    return pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), planner=pb.OPTIMISED, steps=100, validate=True, runs=16,
    )


def test_a_deadline_passing_in_the_server_stops_the_work_and_the_server_recovers(small_server, caplog):
    caplog.set_level(logging.INFO, logger="regrasp.service")
    address = f"127.0.0.1:{small_server.port}"
    with grpc.insecure_channel(address) as ch:
        grpc.channel_ready_future(ch).result(timeout=10)
        stub = pb_grpc.RegraspPlannerStub(ch)
        # 300 ms: ample to reach a local server, a small part of the request's work there
        with pytest.raises(grpc.RpcError) as info:
            stub.PlanRegrasp(heavy_request(), timeout=0.3)
        assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED

        def logged() -> list[str]:
            return [
                r.getMessage() for r in caplog.records
                if r.name == "regrasp.service" and "rpc=PlanRegrasp" in r.getMessage() and "steps=100 " in r.getMessage()
            ]

        # The servicer logs a request when its handler returns: the line shows the server took
        # the request and ended it. Had it ignored the deadline it would log status=OK once the
        # whole plan was done.
        give_up = time.monotonic() + 120
        while not logged() and time.monotonic() < give_up:
            time.sleep(0.05)
        assert len(logged()) == 1, logged()
        status = dict(field.split("=", 1) for field in logged()[0].split())["status"]
        # The deadline's own code, though gRPC also runs the call's cancel callback when it passes.
        assert status == "DEADLINE_EXCEEDED", logged()
        assert small_server.pool.in_flight == 0  # the slot came back
        assert health_status(ch) == health_pb2.HealthCheckResponse.SERVING
        answer = stub.PlanRegrasp(pb.PlanRegraspRequest(
            hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
            object=pb.ObjectSpec(configuration_id=2), planner=pb.OPTIMISED, validate=True, runs=1,
        ), timeout=60)
        assert len(answer.waypoints) == 11 and answer.validation.runs == 1


def test_oversized_message_is_refused(stub):
    huge = slow_request()
    huge.initial.CopyFrom(pb.GraspSpec(joints=pb.JointPositions(positions_deg=[1.0] * 200_000)))
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(huge, timeout=10)
    assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED


def test_sigterm_drains_in_flight_requests_then_exits_zero():
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1", "--log-json", "--grace-s", "20"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
            grpc.channel_ready_future(ch).result(timeout=60)
            stub = pb_grpc.RegraspPlannerStub(ch)
            futures = [stub.PlanRegrasp.future(slow_request(), timeout=60) for _ in range(6)]
            time.sleep(0.1)  # let them arrive
            proc.send_signal(signal.SIGTERM)
            # queued behind one worker, they take ~0.4 s: all finish inside the grace period
            assert [len(f.result().waypoints) for f in futures] == [1001] * 6
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    lines = [json.loads(line) for line in output.splitlines() if line.startswith("{")]
    plans = [entry for entry in lines if entry.get("rpc") == "PlanRegrasp"]
    assert len(plans) == 6 and all(p["status"] == "OK" for p in plans)
    assert set(plans[0]) >= {"hand", "planner", "model", "steps", "validate", "status", "ms"}


FIELDS = (
    "hand", "initial", "target", "object", "steps", "size_offset", "model", "planner",
    "object.custom", "object.configuration_id",
)

finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-300, 300))
grasp = st.one_of(
    st.none(),
    st.builds(lambda v: pb.GraspSpec(joints=pb.JointPositions(positions_deg=v)), st.lists(finite_or_not, max_size=12)),
    st.builds(lambda s: pb.GraspSpec(library_grasp=s), st.one_of(st.sampled_from(["tripod", "lateral", "tip_pinch"]), st.text(max_size=12))),
)
obj = st.one_of(
    st.none(),
    st.builds(lambda i: pb.ObjectSpec(configuration_id=i), st.integers(-3, 25)),
    st.builds(
        lambda shape, dims, label: pb.ObjectSpec(custom=pb.CustomObject(shape=shape, dimensions_mm=dims, size_label=label)),
        st.integers(0, 5), st.lists(finite_or_not, max_size=4), finite_or_not,
    ),
)


@st.composite
def requests(draw) -> pb.PlanRegraspRequest:
    r = pb.PlanRegraspRequest(
        hand=draw(st.one_of(st.just("icub"), st.text(max_size=6))),
        planner=draw(st.sampled_from([0, 1, 3, 3, 7])),
        steps=draw(st.integers(-5, 1200)),
        model=draw(st.sampled_from(["", "cvae", "pca?"])),
    )
    for name, value in (("initial", draw(grasp)), ("target", draw(grasp)), ("object", draw(obj))):
        if value is not None:
            getattr(r, name).CopyFrom(value)
    if draw(st.booleans()):
        r.size_offset = draw(finite_or_not)
    return r


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(request=requests())
def test_random_requests_get_a_plan_or_a_named_invalid_argument(stub, request):
    try:
        response = stub.PlanRegrasp(request, timeout=30)
    except grpc.RpcError as error:
        assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, (error.code(), error.details())
        assert error.details().split(":")[0].startswith(FIELDS), error.details()
        return
    assert len(response.waypoints) == (request.steps or 10) + 1


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=st.binary(max_size=200))
def test_random_bytes_never_crash_the_server(channel, payload):
    call = channel.unary_unary(f"/{SERVICE}/PlanRegrasp", request_serializer=None, response_deserializer=None)
    try:
        call(payload, timeout=10)
    except grpc.RpcError as error:
        assert error.code() in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.INTERNAL), error.code()
    assert health_status(channel) == health_pb2.HealthCheckResponse.SERVING


def test_cheap_plans_take_the_fast_lane_process(ctx):
    """LINEAR without validation runs in its own process, so it never queues behind simulations."""
    from planner.service.pool import is_cheap
    from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest

    served = ServedHands.of(ctx)

    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=1, max_in_flight=4, fast_lane_workers=1), served)
    try:
        assert len(pool.worker_pids) == 2
        cheap = RegraspRequest("icub", LibraryGrasp("tripod"), LibraryGrasp("palmar_pinch"), ConfigurationRef(2))
        heavy = RegraspRequest("icub", LibraryGrasp("tripod"), LibraryGrasp("palmar_pinch"), ConfigurationRef(2), PlannerKind.OPTIMISED, 40, validate=True, runs=3)
        assert is_cheap(cheap) and not is_cheap(heavy)
        admissions = [pool.admit(), pool.admit()]
        heavy_future = pool.submit(heavy, admissions[0], None)
        cheap_future = pool.submit(cheap, admissions[1], None)
        # the cheap plan is answered while the heavy one still occupies the main worker
        assert len(cheap_future.result(timeout=60).positions_deg) == 11
        assert not heavy_future.done()  # ~1 s of simulation: with one FIFO the cheap plan would wait for it
        assert heavy_future.result(timeout=120).validation is not None
        for a in admissions:
            a.release()
    finally:
        pool.shutdown()

"""Faults and exposure through real servers on 127.0.0.1: dead workers, a busy port, TLS,
bursts that must not starve health checks, hostile strings in logs."""

from __future__ import annotations

import json
import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from concurrent import futures

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from planner.bench.faults import child_pids
from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, REPO_ROOT
from planner.service.client import RegraspClient
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.planning import ServedHands
from planner.service.pool import FAST, MAIN, PlanningPool, PoolConfig
from planner.service.ports import free_port
from planner.service.server import REFLECTION_STREAMS, Tls, create_server

SERVICE = "regrasp.v1.RegraspPlanner"
SERVING, NOT_SERVING = health_pb2.HealthCheckResponse.SERVING, health_pb2.HealthCheckResponse.NOT_SERVING


def plan_request(**fields) -> pb.PlanRegraspRequest:
    return pb.PlanRegraspRequest(**{
        "hand": "icub", "initial": pb.GraspSpec(library_grasp="tripod"), "target": pb.GraspSpec(library_grasp="palmar_pinch"),
        "object": pb.ObjectSpec(configuration_id=2), **fields,
    })


def heavy_request() -> pb.PlanRegraspRequest:
    # OPTIMISED over 100 steps with 16 simulated runs (within the cost limits): seconds in one worker
    return plan_request(planner=pb.OPTIMISED, steps=100, validate=True, runs=16)


def wait_until(condition, what: str, timeout_s: float = 60.0) -> None:
    """Poll ``condition`` until true; fail after timeout_s (a bound on a hang, not a timing claim)."""
    give_up = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < give_up, f"gave up waiting for {what}"
        time.sleep(0.01)


def health_status(channel: grpc.Channel) -> int:
    return health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(service=SERVICE), timeout=5).status


def start_server(ctx, **pool_fields):
    served = ServedHands.of(ctx)
    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, **pool_fields), served)
    try:
        running = create_server(served, pool, "127.0.0.1:0")
    except BaseException:
        pool.shutdown()
        raise
    running.server.start()
    return running


@pytest.fixture()
def one_worker_server(ctx):
    """One main worker and one fast-lane worker: which process runs a call is known."""
    running = start_server(ctx, workers=1, max_in_flight=4, fast_lane_workers=1)
    yield running
    running.stop(0)


# -- A dead worker is replaced ---------------------------------------------------------------------


def test_a_killed_worker_is_replaced_and_only_its_call_gets_unavailable(one_worker_server):
    pool = one_worker_server.pool
    (victim,) = pool.pids(MAIN)
    with grpc.insecure_channel(f"127.0.0.1:{one_worker_server.port}") as ch:
        stub = pb_grpc.RegraspPlannerStub(ch)
        in_flight = stub.PlanRegrasp.future(heavy_request(), timeout=60)
        # begun, not only sent: a worker killed before it reads a request has it run elsewhere
        wait_until(lambda: victim in pool.running_pids, "the heavy call to start in the worker")
        os.kill(victim, signal.SIGKILL)
        assert in_flight.exception(timeout=30).code() == grpc.StatusCode.UNAVAILABLE
        assert "retry" in in_flight.exception().details()
        # The next heavy call waits for the replacement rather than failing.
        answer = stub.PlanRegrasp(plan_request(planner=pb.OPTIMISED, validate=True, runs=1), timeout=60)
        assert len(answer.waypoints) == 11 and answer.validation.runs == 1
        (replacement,) = pool.pids(MAIN)
        assert replacement != victim
        assert health_status(ch) == SERVING
        assert pool.in_flight == 0  # the killed call's slot came back


def test_health_is_not_serving_only_while_no_main_worker_can_serve(one_worker_server):
    pool = one_worker_server.pool
    with grpc.insecure_channel(f"127.0.0.1:{one_worker_server.port}") as ch:
        watch = health_pb2_grpc.HealthStub(ch).Watch(health_pb2.HealthCheckRequest(service=SERVICE), timeout=60)
        seen = [next(watch).status]
        assert seen == [SERVING]
        os.kill(pool.pids(MAIN)[0], signal.SIGKILL)
        for response in watch:
            seen.append(response.status)
            if seen[-1] == SERVING:
                break
        watch.cancel()
        assert seen == [SERVING, NOT_SERVING, SERVING]
        # the fast lane's death leaves the main lane serving cheap calls: health stays SERVING
        (fast,) = pool.pids(FAST)
        os.kill(fast, signal.SIGKILL)
        give_up = time.monotonic() + 60
        while not (pool.pids(FAST) and pool.pids(FAST) != (fast,)):
            assert health_status(ch) == SERVING
            assert time.monotonic() < give_up, "no new fast-lane worker"


def test_cheap_plans_keep_answering_when_the_fast_lane_dies(one_worker_server):
    pool = one_worker_server.pool
    (fast,) = pool.pids(FAST)
    with grpc.insecure_channel(f"127.0.0.1:{one_worker_server.port}") as ch:
        stub = pb_grpc.RegraspPlannerStub(ch)
        assert len(stub.PlanRegrasp(plan_request(), timeout=10).waypoints) == 11
        os.kill(fast, signal.SIGKILL)
        # sent at once after the kill: the main lane (or the replacement) answers, never INTERNAL
        for _ in range(20):
            assert len(stub.PlanRegrasp(plan_request(), timeout=30).waypoints) == 11
        wait_until(lambda: pool.pids(FAST) and pool.pids(FAST) != (fast,), "a new fast-lane worker")
        assert len(stub.PlanRegrasp(plan_request(), timeout=10).waypoints) == 11


def test_the_client_retries_a_call_whose_worker_died(one_worker_server):
    pool = one_worker_server.pool
    (victim,) = pool.pids(MAIN)
    result: dict = {}

    def call() -> None:
        with RegraspClient(f"127.0.0.1:{one_worker_server.port}", timeout_s=60) as client:
            result["plan"] = client.plan("tripod", "palmar_pinch", 2, planner="optimised", steps=100, validate=True, runs=3)

    thread = threading.Thread(target=call)
    thread.start()
    wait_until(lambda: victim in pool.running_pids, "the call to start in the worker")
    os.kill(victim, signal.SIGKILL)
    thread.join(timeout=90)
    assert not thread.is_alive()
    assert len(result["plan"].waypoints) == 101 and result["plan"].validation.runs == 3
    assert pool.pids(MAIN) != (victim,)


# -- Deadlines and cancellation reach inside the work; cost limits -----------------------------------


def test_a_long_optimisation_stops_at_its_deadline_and_frees_the_worker(one_worker_server):
    pool = one_worker_server.pool
    with grpc.insecure_channel(f"127.0.0.1:{one_worker_server.port}") as ch:
        stub = pb_grpc.RegraspPlannerStub(ch)
        with pytest.raises(grpc.RpcError) as info:
            stub.PlanRegrasp(plan_request(planner=pb.OPTIMISED, steps=1000), timeout=1.0)
        assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        # the worker gives the solve up at its next iteration and takes the next call
        wait_until(lambda: not pool.busy_pids and pool.in_flight == 0, "the worker to drop the expired solve", timeout_s=20)
        answer = stub.PlanRegrasp(plan_request(planner=pb.OPTIMISED), timeout=30)
        assert len(answer.waypoints) == 11 and answer.solver.status != "cancelled"


def test_a_storm_of_cancelled_requests_frees_every_slot_and_worker(ctx):
    # no fast lane: the cheap plan afterwards needs the main worker the storm occupied
    running = start_server(ctx, workers=1, max_in_flight=4, fast_lane_workers=0)
    pool = running.pool
    try:
        with grpc.insecure_channel(f"127.0.0.1:{running.port}") as ch:
            stub = pb_grpc.RegraspPlannerStub(ch)
            storm = [stub.PlanRegrasp.future(heavy_request(), timeout=120) for _ in range(4)]
            wait_until(lambda: pool.in_flight == 4 and pool.busy_pids, "the storm to fill every slot")
            with pytest.raises(grpc.RpcError) as info:
                stub.PlanRegrasp(heavy_request(), timeout=10)
            assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            # cheap plans have slots of their own: admitted, and queued for the busy worker
            cheap = stub.PlanRegrasp.future(plan_request(), timeout=60)
            for call in storm:
                call.cancel()
            # each one's worker stops at its next check (one solver iteration or one rollout chunk)
            assert len(cheap.result(timeout=20).waypoints) == 11
            wait_until(lambda: pool.in_flight == 0 and not pool.busy_pids, "the cancelled calls to let go", timeout_s=20)
            assert len(stub.PlanRegrasp(plan_request(), timeout=10).waypoints) == 11
            assert all(call.cancelled() for call in storm)
    finally:
        running.stop(0)


def test_cost_limits_are_described_and_refused_past_them_naming_the_field(stub):
    described = stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10)
    assert described.max_ipopt_steps == 300 and described.max_simulated_run_s == 600
    cases = {
        "steps": plan_request(planner=pb.OPTIMISED, solver=pb.IPOPT, steps=described.max_ipopt_steps + 1),
        # 16 runs of a 1000-step plan: about 16 x 306 s simulated
        "runs": plan_request(steps=1000, validate=True, runs=16),
    }
    for field, request in cases.items():
        with pytest.raises(grpc.RpcError) as info:
            stub.PlanRegrasp(request, timeout=10)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert info.value.details().startswith(f"{field}:"), info.value.details()
    # ValidateTrajectory counts its own times: 1001 waypoints 0.3 s apart, twice, is past the limit
    plan = stub.PlanRegrasp(plan_request(steps=1000), timeout=10)
    with pytest.raises(grpc.RpcError) as info:
        stub.ValidateTrajectory(pb.ValidateTrajectoryRequest(
            hand="icub", object=pb.ObjectSpec(configuration_id=2), waypoints=plan.waypoints, runs=2,
        ), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("runs:")
    assert "run-seconds" in info.value.details()
    # at the limit's side: the IPOPT reference on its largest accepted plan still answers
    answer = stub.PlanRegrasp(plan_request(planner=pb.OPTIMISED, solver=pb.IPOPT, steps=5), timeout=60)
    assert answer.solver.method == "ipopt" and len(answer.waypoints) == 6


# -- Workers die with the server; draining a client can see ------------------------------------------


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _server_script(*flags: str) -> tuple[subprocess.Popen, int]:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--port", str(port), "--log-json", *flags],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    return proc, port


def test_workers_exit_when_the_server_is_killed():
    proc, port = _server_script("--workers", "1", "--fast-lane", "1")
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
            grpc.channel_ready_future(ch).result(timeout=120)
            wait_until(lambda: health_status(ch) == SERVING, "the workers to load", timeout_s=120)
            workers = child_pids(proc.pid)
            assert len(workers) >= 2  # the main and the fast-lane worker
            in_flight = pb_grpc.RegraspPlannerStub(ch).PlanRegrasp.future(heavy_request(), timeout=60)
            time.sleep(0.5)  # a worker is computing when its server dies
            proc.kill()
            proc.wait(timeout=10)
            wait_until(lambda: not any(_running(p) for p in workers), "the orphaned workers to exit", timeout_s=20)
            assert in_flight.exception(timeout=30) is not None
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)


def test_sigterm_says_not_serving_before_the_port_closes_then_cancels_at_grace_and_exits_zero():
    grace_s, drain_s = 3.0, 1.0
    proc, port = _server_script("--workers", "1", "--fast-lane", "0", "--grace-s", str(grace_s), "--drain-s", str(drain_s))
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
            grpc.channel_ready_future(ch).result(timeout=120)
            wait_until(lambda: health_status(ch) == SERVING, "the worker to load", timeout_s=120)
            stub = pb_grpc.RegraspPlannerStub(ch)
            quick = stub.PlanRegrasp.future(plan_request(), timeout=30)
            assert len(quick.result().waypoints) == 11
            # seconds of work each, queued on one worker: some still running when the grace period ends
            long_calls = [stub.PlanRegrasp.future(heavy_request(), timeout=60) for _ in range(4)]
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            signalled = time.monotonic()
            seen = []
            while proc.poll() is None and time.monotonic() - signalled < 30:
                try:
                    seen.append(health_status(ch))
                except grpc.RpcError as error:
                    seen.append(error.code().name)
                    break  # the port closed
                time.sleep(0.05)
            assert NOT_SERVING in seen, seen  # seen while the port was still open
            codes = {call.exception(timeout=30).code() if call.exception(timeout=30) else grpc.StatusCode.OK for call in long_calls}
            assert codes & {grpc.StatusCode.CANCELLED, grpc.StatusCode.UNAVAILABLE}, codes
            assert codes <= {grpc.StatusCode.OK, grpc.StatusCode.CANCELLED, grpc.StatusCode.UNAVAILABLE}, codes
        proc.wait(timeout=30)
        exited_s = time.monotonic() - signalled
    finally:
        if proc.poll() is None:
            proc.kill()
        output, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, output
    # a bound on a hang, far above the goal of grace + 2 s (planner.bench.load --faults measures it)
    assert exited_s < grace_s + 10, exited_s


# -- B: a busy port ---------------------------------------------------------------------------------


def test_server_script_on_a_busy_port_exits_with_an_error():
    # The occupant shares ports the way gRPC does by default (SO_REUSEPORT on): a server that
    # kept that default would join it silently instead of failing.
    occupant = grpc.server(futures.ThreadPoolExecutor(max_workers=1))
    port = occupant.add_insecure_port("127.0.0.1:0")
    occupant.start()
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1", "--fast-lane", "0", "--log-json"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        output, _ = proc.communicate(timeout=60)  # it fails at the bind, before any worker starts
    except subprocess.TimeoutExpired:
        proc.kill()
        output, _ = proc.communicate()
        pytest.fail(f"server.py kept running on a busy port:\n{output}")
    finally:
        occupant.stop(0)
    assert proc.returncode == 1, output
    lines = output.splitlines()
    entries = [json.loads(line) for line in lines]  # --log-json: nothing but JSON
    errors = [e for e in entries if e["level"] == "ERROR"]
    assert len(errors) == 1 and f"cannot listen on 127.0.0.1:{port}" in errors[0]["message"], lines
    assert not any("serving" in e["message"] for e in entries)


# -- C: loopback by default, TLS beyond it ----------------------------------------------------------


@pytest.mark.parametrize("host", ["0.0.0.0", "[::]", "example.org"])
def test_server_script_refuses_a_non_loopback_host_without_tls(host):
    result = subprocess.run(
        [sys.executable, str(REPO_ROOT / "server.py"), "--host", host, "--port", "1"], capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert f"--host {host} listens beyond this machine" in result.stderr and "--tls-cert" in result.stderr


def test_server_script_listens_on_loopback_without_reflection_by_default():
    from server import grpc_address, is_loopback, parse_args

    defaults = parse_args([])
    assert (defaults.host, defaults.reflection, defaults.tls_cert) == ("127.0.0.1", False, None)
    assert [is_loopback(h) for h in ("127.0.0.1", "127.1.2.3", "::1", "[::1]", "localhost")] == [True] * 5
    assert [is_loopback(h) for h in ("0.0.0.0", "[::]", "10.0.0.1", "example.org")] == [False] * 4
    assert [grpc_address(h, 5) for h in ("127.0.0.1", "::1", "[::1]")] == ["127.0.0.1:5", "[::1]:5", "[::1]:5"]


def _openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def certificates(tmp_path_factory) -> dict[str, bytes]:
    """A CA, a server certificate for IP 127.0.0.1 and a client certificate, both signed by it."""
    d = tmp_path_factory.mktemp("tls")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=test-ca", cwd=d)
    (d / "server.ext").write_text("subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    (d / "client.ext").write_text("extendedKeyUsage=clientAuth\n")
    for name in ("server", "client"):
        _openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)
    return {path.name: path.read_bytes() for path in d.iterdir()} | {"dir": d}


@pytest.fixture()
def tls_server(ctx, certificates, request):
    """A server with TLS (mutual when the test is parametrised with True), planning in its threads."""
    mutual = getattr(request, "param", False)
    tls = Tls(certificates["server.pem"], certificates["server.key"], certificates["ca.pem"] if mutual else None)
    served = ServedHands.of(ctx)
    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=0, max_in_flight=2), served)
    running = create_server(served, pool, "127.0.0.1:0", tls=tls)
    running.server.start()
    yield running
    running.stop(0)


def test_tls_server_answers_a_client_that_trusts_its_ca(tls_server, certificates):
    credentials = grpc.ssl_channel_credentials(root_certificates=certificates["ca.pem"])
    with grpc.secure_channel(f"127.0.0.1:{tls_server.port}", credentials) as ch:
        assert len(pb_grpc.RegraspPlannerStub(ch).PlanRegrasp(plan_request(), timeout=10).waypoints) == 11
    with grpc.insecure_channel(f"127.0.0.1:{tls_server.port}") as ch:  # plaintext is not served
        with pytest.raises(grpc.RpcError) as info:
            pb_grpc.RegraspPlannerStub(ch).PlanRegrasp(plan_request(), timeout=5)
        assert info.value.code() == grpc.StatusCode.UNAVAILABLE


@pytest.mark.parametrize("tls_server", [True], indirect=True)
def test_mutual_tls_wants_a_client_certificate_signed_by_the_ca(tls_server, certificates):
    address = f"127.0.0.1:{tls_server.port}"
    without = grpc.ssl_channel_credentials(root_certificates=certificates["ca.pem"])
    with grpc.secure_channel(address, without) as ch:
        with pytest.raises(grpc.RpcError) as info:
            pb_grpc.RegraspPlannerStub(ch).PlanRegrasp(plan_request(), timeout=5)
        assert info.value.code() == grpc.StatusCode.UNAVAILABLE
    with_cert = grpc.ssl_channel_credentials(
        root_certificates=certificates["ca.pem"], private_key=certificates["client.key"], certificate_chain=certificates["client.pem"]
    )
    with grpc.secure_channel(address, with_cert) as ch:
        assert len(pb_grpc.RegraspPlannerStub(ch).PlanRegrasp(plan_request(), timeout=10).waypoints) == 11


@pytest.mark.parametrize("tls_server", [True], indirect=True)
def test_the_python_client_and_the_cli_speak_mutual_tls(tls_server, certificates):
    address = f"127.0.0.1:{tls_server.port}"
    with RegraspClient(address, tls_ca=certificates["ca.pem"], tls_cert=certificates["client.pem"], tls_key=certificates["client.key"]) as client:
        assert len(client.plan("tripod", "palmar_pinch", 2).waypoints) == 11
        assert client.health() == "SERVING"
    with RegraspClient(address, tls_ca=certificates["ca.pem"]) as client:  # no client certificate
        assert client.health(timeout_s=5) == "UNAVAILABLE"
    d = certificates["dir"]
    out = subprocess.run(
        [sys.executable, "-m", "planner.cli", "--address", address, "--tls-ca", str(d / "ca.pem"),
         "--tls-cert", str(d / "client.pem"), "--tls-key", str(d / "client.key"), "describe"],
        capture_output=True, text=True, timeout=60, cwd=REPO_ROOT,
    )
    assert out.returncode == 0 and "motor thumb_oppose" in out.stdout, out.stdout + out.stderr


def test_server_script_with_tls_reflection_and_json_logs(certificates):
    """server.py's TLS and --reflection flags reach the server, and --log-json writes only JSON,
    a request line with a hostile hand string included."""
    d = certificates["dir"]
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1", "--fast-lane", "0", "--tls-cert", str(d / "server.pem"), "--tls-key", str(d / "server.key"),
         "--tls-client-ca", str(d / "ca.pem"), "--reflection", "--log-json"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        credentials = grpc.ssl_channel_credentials(
            root_certificates=certificates["ca.pem"], private_key=certificates["client.key"], certificate_chain=certificates["client.pem"]
        )
        with grpc.secure_channel(f"127.0.0.1:{port}", credentials) as ch:
            grpc.channel_ready_future(ch).result(timeout=90)
            stub = pb_grpc.RegraspPlannerStub(ch)
            assert len(stub.PlanRegrasp(plan_request(), timeout=30).waypoints) == 11
            with pytest.raises(grpc.RpcError):
                stub.PlanRegrasp(plan_request(hand="icub\nforged line"), timeout=30)
            from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

            reflect = reflection_pb2_grpc.ServerReflectionStub(ch)
            answers = reflect.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=10)
            assert SERVICE in {s.name for r in answers for s in r.list_services_response.service}
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, output
    entries = [json.loads(line) for line in output.splitlines()]  # every line is JSON
    serving = [e for e in entries if e["message"].startswith("serving")]
    assert len(serving) == 1 and "tls=True mutual_tls=True reflection=True" in serving[0]["message"]
    plans = [e for e in entries if e.get("rpc") == "PlanRegrasp"]
    assert [(p["hand"], p["status"]) for p in plans] == [("icub", "OK"), ("icub\nforged line", "INVALID_ARGUMENT")]
    assert entries[-1]["message"] == "stopped"


# -- F: health and DescribeHand have threads of their own ------------------------------------------


def test_health_and_describe_answer_during_a_burst_of_plans_and_open_reflection_streams(ctx):
    served = ServedHands.of(ctx)
    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=1, max_in_flight=2, fast_lane_workers=0), served)
    running = create_server(served, pool, "127.0.0.1:0", reflection_on=True)
    running.server.start()
    from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

    release = threading.Event()

    def idle_requests():
        yield reflection_pb2.ServerReflectionRequest(list_services="")
        release.wait(60)  # the stream stays open, holding a server thread, until the test ends

    address = f"127.0.0.1:{running.port}"
    channels = [grpc.insecure_channel(address) for _ in range(3)]
    streams, watches = [], []
    try:
        ch = channels[0]
        for _ in range(12):  # past the old limit of max_in_flight + 8 concurrent RPCs
            streams.append(reflection_pb2_grpc.ServerReflectionStub(channels[1]).ServerReflectionInfo(idle_requests(), timeout=60))
        # open health watches (as client-side health checking keeps): each an RPC in progress
        watches.extend(
            health_pb2_grpc.HealthStub(channels[1]).Watch(health_pb2.HealthCheckRequest(service=SERVICE), timeout=60) for _ in range(12)
        )
        assert [next(w).status for w in watches] == [SERVING] * 12
        stub = pb_grpc.RegraspPlannerStub(channels[2])
        burst = [stub.PlanRegrasp.future(plan_request(steps=1000), timeout=60) for _ in range(40)]
        for _ in range(5):
            assert health_status(ch) == SERVING
            described = pb_grpc.RegraspPlannerStub(ch).DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=5)
            assert described.hand == "icub"
        codes = [f.exception(timeout=60).code().name if f.exception(timeout=60) else "OK" for f in burst]
        assert "OK" in codes and "RESOURCE_EXHAUSTED" in codes and set(codes) <= {"OK", "RESOURCE_EXHAUSTED"}
        # as many streams as the limit answered; the others were refused, not left waiting
        outcomes = []
        for s in streams:
            try:
                outcomes.append("listed" if SERVICE in {x.name for x in next(s).list_services_response.service} else "?")
            except grpc.RpcError as error:
                outcomes.append(error.code().name)
        assert sorted(outcomes) == ["RESOURCE_EXHAUSTED"] * (len(streams) - REFLECTION_STREAMS) + ["listed"] * REFLECTION_STREAMS
    finally:
        release.set()
        for s in streams + watches:
            s.cancel()
        for c in channels:
            c.close()
        running.stop(0)


# -- D, E: client strings in messages and logs -------------------------------------------------------


@pytest.mark.parametrize("field", ["hand", "model", "initial.library_grasp"])
def test_long_or_control_strings_are_cut_and_escaped_in_the_error(stub, field):
    hostile = "x\n\x00\x1b[31m" + "y" * 100_000
    if field == "initial.library_grasp":
        request = plan_request()
        request.initial.library_grasp = hostile
    else:
        request = plan_request(**{field: hostile})
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request, timeout=10)
    details = info.value.details()
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and details.startswith(field + ":"), details[:200]
    assert len(details) < 1000 and f"({len(hostile)} characters)" in details
    assert "\\n\\x00\\x1b[31m" in details and not any(c in details for c in "\n\x00\x1b")


def test_a_newline_in_hand_or_model_cannot_forge_a_request_log_line(stub, caplog):
    caplog.set_level(logging.INFO, logger="regrasp.service")
    forged = "icub status=OK\nrpc=PlanRegrasp hand=icub status=OK"
    with pytest.raises(grpc.RpcError):
        stub.PlanRegrasp(plan_request(hand=forged), timeout=10)
    with pytest.raises(grpc.RpcError):
        stub.PlanRegrasp(plan_request(model="cvae\nrpc=x " + "m" * 10_000), timeout=10)

    def logged() -> list[str]:
        return [r.getMessage() for r in caplog.records if r.name == "regrasp.service" and "INVALID_ARGUMENT" in r.getMessage()]

    wait_until(lambda: len(logged()) >= 2, "the two request lines")
    for line in logged()[-2:]:
        assert "\n" not in line and len(line) < 400
        # split as a shell (or logfmt) would: one field per key, the forged ones inside a value
        fields = [token.split("=", 1) for token in shlex.split(line)]
        assert [k for k, _ in fields] == ["rpc", "hand", "planner", "model", "steps", "validate", "status", "ms"], line
        assert dict(fields)["status"] == "INVALID_ARGUMENT"
    hand_line, model_line = logged()[-2:]
    assert dict(t.split("=", 1) for t in shlex.split(hand_line))["hand"] == "icub status=OK\\nrpc=PlanRegrasp hand=icub status=OK"
    assert dict(t.split("=", 1) for t in shlex.split(model_line))["model"].endswith("m... (10011 characters)")


def test_json_log_lines_carry_tracebacks_and_cut_long_messages():
    from planner.service.logs import MAX_MESSAGE_CHARS, JsonFormatter

    try:
        raise ValueError("boom")
    except ValueError:
        record = logging.LogRecord("regrasp.test", logging.ERROR, __file__, 1, "failed %s", ("x" * 10 * MAX_MESSAGE_CHARS,), sys.exc_info())
    line = JsonFormatter().format(record)
    assert "\n" not in line
    entry = json.loads(line)
    assert entry["level"] == "ERROR" and entry["logger"] == "regrasp.test"
    assert entry["traceback"].rstrip().endswith("ValueError: boom")
    assert len(entry["message"]) < 2 * MAX_MESSAGE_CHARS

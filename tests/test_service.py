"""The service through a real server on a free port and a real channel."""

from __future__ import annotations

import math
import signal
import subprocess
import sys

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from planner.hands import REPO_ROOT
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.ports import free_port

TRIPOD = pb.GraspSpec(library_grasp="tripod")
PINCH = pb.GraspSpec(library_grasp="palmar_pinch")


def good_request(**overrides) -> pb.PlanRegraspRequest:
    req = pb.PlanRegraspRequest(hand="icub", initial=TRIPOD, target=PINCH, object=pb.ObjectSpec(configuration_id=2))
    for key, value in overrides.items():
        if isinstance(value, pb.GraspSpec | pb.ObjectSpec | pb.OptimiserWeights):
            getattr(req, key).CopyFrom(value)
        else:
            setattr(req, key, value)
    return req


def joints(values) -> pb.GraspSpec:
    return pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(values)))


def test_plan_regrasp_returns_the_trajectory_and_metrics(stub):
    response = stub.PlanRegrasp(good_request(steps=10), timeout=10)
    assert len(response.waypoints) == 11
    assert all(len(w.positions_deg) == 9 and len(w.latent) == 2 for w in response.waypoints)
    assert response.planner == pb.LINEAR
    assert response.model == "cvae"
    assert response.encode_condition.size_label == 0.5
    assert response.decode_condition.size_label == pytest.approx(0.0)  # default offset -0.5
    q = np.array([w.positions_deg for w in response.waypoints])
    jumps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert response.metrics.max_joint_jump_deg == pytest.approx(jumps.max())
    assert response.plan_ms > 0


def test_unspecified_planner_means_linear_and_zero_steps_means_ten(stub):
    response = stub.PlanRegrasp(good_request(planner=pb.PLANNER_UNSPECIFIED, steps=0), timeout=10)
    assert response.planner == pb.LINEAR and len(response.waypoints) == 11


def test_waypoints_carry_their_times_from_the_start(stub, ctx):
    default = stub.PlanRegrasp(good_request(steps=4), timeout=10)
    step_s = ctx.validation_settings.step_s  # unset step_s: the validator's default
    assert [w.time_from_start_s for w in default.waypoints] == pytest.approx([k * step_s for k in range(5)])
    slower = stub.PlanRegrasp(good_request(steps=4, step_s=0.5), timeout=10)
    assert [w.time_from_start_s for w in slower.waypoints] == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    # the timing changes nothing of the path
    assert [w.positions_deg for w in slower.waypoints] == [w.positions_deg for w in default.waypoints]


def test_joint_linear_has_no_latent(stub):
    response = stub.PlanRegrasp(good_request(planner=pb.JOINT_LINEAR), timeout=10)
    assert all(len(w.latent) == 0 for w in response.waypoints)
    assert response.metrics.initial_error_deg == 0.0


@pytest.mark.parametrize("model", ["vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"])
def test_every_shipped_model_plans_and_takes_no_size_offset(stub, model):
    response = stub.PlanRegrasp(good_request(model=model), timeout=10)
    assert response.model == model and len(response.waypoints) == 11
    assert response.decode_condition.size_label == response.encode_condition.size_label  # no offset applied
    _expect_invalid(stub, good_request(model=model, size_offset=-0.5), "size_offset")


def test_size_offset_zero_keeps_the_label(stub):
    response = stub.PlanRegrasp(good_request(size_offset=0.0), timeout=10)
    assert response.decode_condition.size_label == 0.5


def test_custom_object_with_joint_postures(stub, ctx):
    a = ctx.library.lookup(3, "tripod", "x").positions_deg
    b = ctx.library.lookup(3, "tip_pinch", "x").positions_deg
    req = pb.PlanRegraspRequest(
        hand="icub", initial=joints(a), target=joints(b),
        object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], size_label=0.2, material="rubber")),
    )
    response = stub.PlanRegrasp(req, timeout=10)
    assert len(response.waypoints) == 11
    assert response.encode_condition.shape == pb.BALL
    assert response.encode_condition.size_label == pytest.approx(0.2, abs=1e-12)
    assert response.decode_condition.size_label == pytest.approx(0.2 - 0.5, abs=1e-12)  # default offset -0.5
    # the labels reached the CVAE: the latent ends are the custom ball's encodings at 0.2, and the
    # interior is decoded at 0.2 with the firmer -0.3 faded in (condition vectors built here:
    # [size label, one-hot ball/cylinder/box]; the fade a triangle, planner/anchor.py)
    cvae = ctx.synergies["cvae"]
    own, firmer = np.array([0.2, 1.0, 0.0, 0.0]), np.array([-0.3, 1.0, 0.0, 0.0])
    z_a, z_b = cvae.encode(a, own), cvae.encode(b, own)
    latent = np.array([w.latent for w in response.waypoints])
    np.testing.assert_allclose(latent[[0, -1]], np.vstack([z_a, z_b]).reshape(2, -1), atol=1e-9)
    positions = np.array([w.positions_deg for w in response.waypoints])
    np.testing.assert_array_equal(positions[0], a)  # anchored: it starts where the hand is
    np.testing.assert_array_equal(positions[-1], b)
    plain, firm = cvae.decode(latent, own), cvae.decode(latent, firmer)
    t = np.linspace(0.0, 1.0, 11)[:, None]
    expected = plain + (1 - np.abs(2 * t - 1)) * (firm - plain) + (1 - t) * (a - plain[0]) + t * (b - plain[-1])
    np.testing.assert_allclose(positions, expected, atol=1e-9)


def test_describe_hand_lists_what_a_client_needs(stub):
    d = stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10)
    assert [m.name for m in d.motors][:2] == ["hand_finger", "thumb_oppose"] and len(d.motors) == 9
    assert len(d.objects) == 20
    medium_ball = next(o for o in d.objects if o.id == 2)
    assert medium_ball.size_label == 0.5 and medium_ball.shape == pb.BALL and medium_ball.in_training
    assert "tripod" in medium_ball.library_grasps
    assert "palmar_pinch" in d.grasp_types and len(d.fingertips) == 5
    assert set(d.planners) == {pb.LINEAR, pb.OPTIMISED, pb.JOINT_LINEAR, pb.SIMULATED}
    assert list(d.models) == ["cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"]


def _expect_invalid(stub, request, field: str) -> None:
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request, timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT, info.value.details()
    assert info.value.details().startswith(field + ":"), info.value.details()


TRIPOD_DEG = [24.6, 44.9, 22.6, 9.6, 1.0, 57.6, 6.2, 83.8, 20.9]


@pytest.mark.parametrize(
    "request_, field",
    [
        (good_request(hand="allegro"), "hand"),
        (good_request(hand=""), "hand"),
        (pb.PlanRegraspRequest(hand="icub", target=PINCH, object=pb.ObjectSpec(configuration_id=2)), "initial"),
        (pb.PlanRegraspRequest(hand="icub", initial=TRIPOD, object=pb.ObjectSpec(configuration_id=2)), "target"),
        (pb.PlanRegraspRequest(hand="icub", initial=TRIPOD, target=PINCH), "object"),
        (good_request(initial=pb.GraspSpec()), "initial"),
        (good_request(initial=joints(TRIPOD_DEG[:8])), "initial.joints.positions_deg"),
        (good_request(target=joints(TRIPOD_DEG + [0.0])), "target.joints.positions_deg"),
        (good_request(initial=joints(TRIPOD_DEG[:3] + [math.nan] + TRIPOD_DEG[4:])), "initial.joints.positions_deg"),
        (good_request(target=joints([math.inf] + TRIPOD_DEG[1:])), "target.joints.positions_deg"),
        (good_request(initial=joints(TRIPOD_DEG[:8] + [280.0])), "initial.joints.positions_deg"),
        (good_request(initial=joints([-20.0] + TRIPOD_DEG[1:])), "initial.joints.positions_deg"),
        (good_request(steps=-1), "steps"),
        (good_request(steps=1001), "steps"),
        (good_request(object=pb.ObjectSpec(configuration_id=21)), "object.configuration_id"),
        (good_request(object=pb.ObjectSpec(configuration_id=0)), "object.configuration_id"),
        (good_request(target=pb.GraspSpec(library_grasp="power_grip")), "target.library_grasp"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], size_label=3.0))), "object.custom.size_label"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], size_label=math.nan))), "object.custom.size_label"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.SHAPE_UNSPECIFIED, dimensions_mm=[50.0]))), "object.custom.shape"),
        (good_request(planner=pb.JOINT_LINEAR, decoded_ends=True), "decoded_ends"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BOX, dimensions_mm=[-1.0, 2, 3]))), "object.custom.dimensions_mm"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BOX, dimensions_mm=[30.0, 30.0, 30.0], size_label=0.0)), initial=pb.GraspSpec(library_grasp="tripod")), "initial.library_grasp"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BOX, dimensions_mm=[30.0], size_label=0.0))), "object.custom.dimensions_mm"),
        (good_request(size_offset=math.nan), "size_offset"),
        (good_request(size_offset=-5.0), "size_offset"),
        (good_request(step_s=0.0), "step_s"),
        (good_request(step_s=0.04), "step_s"),
        (good_request(step_s=5.5), "step_s"),
        (good_request(step_s=-0.3), "step_s"),
        (good_request(step_s=math.nan), "step_s"),
        (good_request(step_s=math.inf), "step_s"),
        (good_request(model="gplvm_sigmoid"), "model"),
        (good_request(planner=42), "planner"),
        # weights OSQP cannot set up (1e308) and any past the documented bound of 1e6
        (good_request(planner=pb.OPTIMISED, weights=pb.OptimiserWeights(joint_jump=1e308)), "weights.joint_jump"),
        (good_request(planner=pb.OPTIMISED, weights=pb.OptimiserWeights(aperture=1.000001e6)), "weights.aperture"),
        (good_request(planner=pb.OPTIMISED, weights=pb.OptimiserWeights(collision=-1.0)), "weights.collision"),
        (good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], size_label=0.2, material="unobtainium"))), "object.custom.material"),
        (good_request(validate=True, object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], size_label=0.2, material="steel"))), "object.custom.material"),
    ],
)
def test_bad_input_is_invalid_argument_naming_the_field(stub, request_, field):
    _expect_invalid(stub, request_, field)


def test_weights_up_to_the_bound_are_solved(stub):
    bound = pb.OptimiserWeights(joint_jump=1e6, max_jump=1e6, aperture=1e6, prior=1e6, collision=1e6)
    response = stub.PlanRegrasp(good_request(planner=pb.OPTIMISED, weights=bound), timeout=30)
    assert len(response.waypoints) == 11 and response.solver.status != "failed"


def test_an_unknown_material_lists_the_hands_materials(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(good_request(object=pb.ObjectSpec(custom=pb.CustomObject(shape=pb.BALL, dimensions_mm=[50.0], material="steel"))), timeout=10)
    assert info.value.details() == "object.custom.material: unknown material 'steel'; valid: sponge, rubber, wood, metal"


def test_step_s_out_of_range_says_the_accepted_range(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(good_request(step_s=10.0), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith("step_s:") and "[0.05, 5.0] s" in info.value.details()


def test_library_grasp_missing_on_that_object_lists_the_recorded_ones(stub, ctx):
    config_id, missing = next(
        (c, t) for c in sorted(ctx.hand.configurations) for t in ctx.hand.grasp_types.values()
        if t not in ctx.library.grasp_types_for(c)
    )
    recorded = ctx.library.grasp_types_for(config_id)
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(good_request(object=pb.ObjectSpec(configuration_id=config_id), target=pb.GraspSpec(library_grasp=missing)), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith("target.library_grasp:")
    assert all(t in info.value.details() for t in recorded)


def test_describe_unknown_hand_is_invalid(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.DescribeHand(pb.DescribeHandRequest(hand="allegro"), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("hand:")


def test_server_stays_healthy_after_bad_input(stub, channel):
    for steps in (-5, 5000):
        with pytest.raises(grpc.RpcError):
            stub.PlanRegrasp(good_request(steps=steps), timeout=10)
    health = health_pb2_grpc.HealthStub(channel)
    assert health.Check(health_pb2.HealthCheckRequest(service="regrasp.v1.RegraspPlanner"), timeout=5).status == health_pb2.HealthCheckResponse.SERVING
    assert len(stub.PlanRegrasp(good_request(), timeout=10).waypoints) == 11


def _listed_services(channel) -> set[str]:
    from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

    stub = reflection_pb2_grpc.ServerReflectionStub(channel)
    responses = stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5)
    return {s.name for r in responses for s in r.list_services_response.service}


def test_reflection_is_off_unless_asked_for(channel):
    with pytest.raises(grpc.RpcError) as info:
        _listed_services(channel)
    assert info.value.code() == grpc.StatusCode.UNIMPLEMENTED


def test_reflection_lists_the_service_when_turned_on(ctx):
    from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
    from planner.planning import ServedHands
    from planner.service.pool import PlanningPool, PoolConfig
    from planner.service.server import create_server

    served = ServedHands.of(ctx)

    pool = PlanningPool(PoolConfig(("icub",), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR, workers=0, max_in_flight=2), served)
    running = create_server(served, pool, "127.0.0.1:0", reflection_on=True)
    running.server.start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{running.port}") as ch:
            names = _listed_services(ch)
    finally:
        running.stop(0)
    assert "regrasp.v1.RegraspPlanner" in names and "grpc.health.v1.Health" in names


def test_server_script_serves_two_hands_and_exits_cleanly_on_sigterm(tmp_path):
    """server.py as a user runs it (make serve): a real process, a real port, both hands, SIGTERM -> exit 0."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--hand", "shadow", "--port", str(port), "--host", "127.0.0.1"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
            grpc.channel_ready_future(ch).result(timeout=60)
            from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc

            stub = regrasp_pb2_grpc.RegraspPlannerStub(ch)
            assert len(stub.PlanRegrasp(good_request(), timeout=10).waypoints) == 11
            shadow = stub.PlanRegrasp(good_request(hand="shadow"), timeout=10)
            assert len(shadow.waypoints[0].positions_deg) == 21
            assert list(stub.DescribeHand(pb.DescribeHandRequest(hand="shadow"), timeout=10).served_hands) == ["icub", "shadow"]
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert "serving hands=icub,shadow" in output, output
    # one key=value line per request: exactly the two plans above, as sent (planner and steps
    # left unset), answered OK
    requests = [
        dict(field.split("=", 1) for field in line.split(" regrasp.service ", 1)[1].split())
        for line in output.splitlines()
        if " regrasp.service " in line and "rpc=PlanRegrasp" in line
    ]
    assert [r["hand"] for r in requests] == ["icub", "shadow"], output
    for logged in requests:
        assert {k: logged[k] for k in ("planner", "model", "steps", "validate", "status")} == {
            "planner": "PLANNER_UNSPECIFIED", "model": "cvae", "steps": "0", "validate": "False", "status": "OK",
        }, output
        assert float(logged["ms"]) > 0
    assert any(line.endswith("regrasp.server stopped") for line in output.splitlines()), output  # drained, not killed


def test_cli_prints_a_trajectory_table(server_address):
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "--address", server_address, "plan", "--from", "tripod", "--to", "palmar_pinch", "--object", "2"],
        capture_output=True, text=True, timeout=60, cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("step") and len([l for l in lines if l.strip()[:2].strip().isdigit()]) == 11
    assert "max jump" in result.stdout


def test_cli_prints_the_solver_and_validation_reports(server_address):
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "--address", server_address, "plan", "--from", "tripod", "--to", "palmar_pinch",
         "--object", "2", "--planner", "optimised", "--validate", "--runs", "1"],
        capture_output=True, text=True, timeout=120, cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    assert "solver osqp:" in result.stdout and "validation: " in result.stdout and "runs held" in result.stdout
    assert "step  10:" in result.stdout


def test_cli_reports_bad_input_without_a_traceback(server_address):
    result = subprocess.run(
        [sys.executable, "-m", "planner.cli", "--address", server_address, "plan", "--from", "tripod", "--to", "nope", "--object", "2"],
        capture_output=True, text=True, timeout=60, cwd=REPO_ROOT,
    )
    assert result.returncode == 1
    assert "INVALID_ARGUMENT: target.library_grasp" in result.stderr

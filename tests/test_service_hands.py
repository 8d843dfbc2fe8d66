"""One server, two hands (server.py --hand icub --hand shadow): every request names its hand.

Through the session's real server (tests/conftest.py serves both hands); server.py itself with
two --hand flags is tests/test_service.py's server-script test.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb

SHADOW_BALL = 2  # medium ball: tripod and palmar pinch recorded on the Shadow hand too


def shadow_request(**fields) -> pb.PlanRegraspRequest:
    req = pb.PlanRegraspRequest(
        hand="shadow", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=SHADOW_BALL),
    )
    for k, v in fields.items():
        setattr(req, k, v)
    return req


def test_each_hand_is_described_with_its_own_motors_and_the_served_hands(stub, shadow_ctx):
    icub = stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10)
    shadow = stub.DescribeHand(pb.DescribeHandRequest(hand="shadow"), timeout=10)
    assert list(icub.served_hands) == list(shadow.served_hands) == ["icub", "shadow"]
    assert (icub.hand, shadow.hand) == ("icub", "shadow")
    assert len(icub.motors) == 9
    assert [m.name for m in shadow.motors] == list(shadow_ctx.hand.motor_names) and len(shadow.motors) == 21
    assert [m.name for m in shadow.motors][:4] == ["FFJ1", "FFJ2", "FFJ3", "FFJ4"]
    assert list(shadow.fingertips) == list(shadow_ctx.hand.kinematics.fingertip_names)
    assert list(shadow.models) == ["cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf"]
    assert "tripod" in next(o for o in shadow.objects if o.id == SHADOW_BALL).library_grasps


@pytest.mark.parametrize("planner", [pb.LINEAR, pb.OPTIMISED, pb.JOINT_LINEAR])
def test_a_shadow_plan_starts_at_the_held_grasp_and_ends_at_the_target(stub, shadow_ctx, planner):
    response = stub.PlanRegrasp(shadow_request(planner=planner, steps=8), timeout=60)
    q = np.array([w.positions_deg for w in response.waypoints])
    assert q.shape == (9, 21) and response.planner == planner
    library = shadow_ctx.library
    np.testing.assert_allclose(q[0], library.lookup(SHADOW_BALL, "tripod", "x").positions_deg, atol=0.01)
    np.testing.assert_allclose(q[-1], library.lookup(SHADOW_BALL, "palmar_pinch", "x").positions_deg, atol=0.01)
    times = [w.time_from_start_s for w in response.waypoints]
    assert times[0] == 0.0 and all(b > a for a, b in zip(times, times[1:]))
    jumps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert response.metrics.max_joint_jump_deg == pytest.approx(jumps.max())


def test_a_shadow_plan_is_validated_in_the_shadow_scene(stub):
    response = stub.PlanRegrasp(shadow_request(validate=True, runs=2), timeout=60)
    v = response.validation
    assert v.runs == 2 and len(v.run_reports) == 2
    # a record per waypoint simulated: every one when a run held, at least up to the failure
    # otherwise (the simulation stops once every run has failed)
    for run in v.run_reports:
        assert len(run.waypoints) == len(response.waypoints) if v.held_runs else len(run.waypoints) > run.first_failing_step
    assert len(v.waypoints) <= len(response.waypoints)
    assert v.held_runs == sum(r.held for r in v.run_reports)
    # the contacts it reports are the Shadow hand's fingers
    fingers = {f for r in v.run_reports for c in r.waypoints for f in c.fingers_in_contact}
    assert fingers <= {"thumb", "first", "middle", "ring", "little", "palm"} and fingers


def test_validate_trajectory_holds_a_recorded_shadow_grasp_from_it(stub, shadow_ctx):
    held = shadow_ctx.library.lookup(SHADOW_BALL, "tripod", "x").positions_deg
    request = pb.ValidateTrajectoryRequest(
        hand="shadow", object=pb.ObjectSpec(configuration_id=SHADOW_BALL),
        waypoints=[pb.Waypoint(positions_deg=list(map(float, held)))], runs=1,
    )
    request.current.positions_deg.extend(map(float, held))
    report = stub.ValidateTrajectory(request, timeout=60)
    assert report.runs == 1 and len(report.run_reports) == 1
    # a recorded grasp opened fully must be dropped: the Shadow scene can fail a grasp
    opened = shadow_ctx.hand.lower_deg.copy()
    request.waypoints[0].positions_deg[:] = list(map(float, opened))
    assert not stub.ValidateTrajectory(request, timeout=60).success


def test_a_posture_of_the_wrong_hand_names_the_field_and_the_motor_count(stub, ctx):
    icub_tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    request = shadow_request()
    request.initial.CopyFrom(pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(map(float, icub_tripod)))))
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request, timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith("initial.joints.positions_deg:") and "21 motors" in info.value.details()


def test_an_unknown_hand_lists_the_served_ones_on_every_rpc_and_the_server_stays_healthy(stub, channel):
    calls = (
        lambda: stub.PlanRegrasp(shadow_request(hand="allegro"), timeout=10),
        lambda: stub.ValidateTrajectory(pb.ValidateTrajectoryRequest(hand="allegro"), timeout=10),
        lambda: stub.DescribeHand(pb.DescribeHandRequest(hand="allegro"), timeout=10),
    )
    for call in calls:
        with pytest.raises(grpc.RpcError) as info:
            call()
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert info.value.details() == "hand: unknown hand 'allegro'; this server serves: icub, shadow"
    health = health_pb2_grpc.HealthStub(channel)
    assert health.Check(health_pb2.HealthCheckRequest(service="regrasp.v1.RegraspPlanner"), timeout=5).status == health_pb2.HealthCheckResponse.SERVING
    assert len(stub.PlanRegrasp(shadow_request(), timeout=10).waypoints) == 11


def test_interleaved_requests_for_both_hands_get_each_hand_its_own_plan(stub):
    """The workers hold both hands: concurrent requests for either are answered as they are alone."""
    icub = pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), planner=pb.OPTIMISED,
    )
    shadow = shadow_request(planner=pb.OPTIMISED)
    alone = {r.hand: np.array([w.positions_deg for w in stub.PlanRegrasp(r, timeout=60).waypoints]) for r in (icub, shadow)}
    with ThreadPoolExecutor(4) as pool:
        requests = [icub, shadow] * 3
        answers = list(pool.map(lambda r: stub.PlanRegrasp(r, timeout=60), requests))
    for request, answer in zip(requests, answers):
        np.testing.assert_allclose(np.array([w.positions_deg for w in answer.waypoints]), alone[request.hand], atol=1e-6)

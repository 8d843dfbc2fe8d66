"""Validation through the real server: PlanRegrasp with validate = true, and ValidateTrajectory."""

from __future__ import annotations

import math

import grpc
import numpy as np
import pytest

from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb


def plan_request(**fields) -> pb.PlanRegraspRequest:
    req = pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), validate=True,
    )
    for k, v in fields.items():
        setattr(req, k, v)
    return req


def validate_request(postures, configuration_id: int = 2, runs: int = 1, seed: int = 0) -> pb.ValidateTrajectoryRequest:
    return pb.ValidateTrajectoryRequest(
        hand="icub", object=pb.ObjectSpec(configuration_id=configuration_id),
        waypoints=[pb.Waypoint(positions_deg=list(map(float, q))) for q in postures], runs=runs, seed=seed,
    )


def test_plan_with_validation_returns_a_consistent_report(stub):
    response = stub.PlanRegrasp(plan_request(), timeout=60)
    v = response.validation
    assert v.runs == 3 and len(v.run_reports) == 3  # runs = 0 means 3
    assert v.held_runs == sum(r.held for r in v.run_reports)
    assert v.success == (v.held_runs == v.runs)
    assert len(v.waypoints) == len(response.waypoints) == 11
    assert [c.step for c in v.waypoints] == list(range(11))
    assert v.first_failing_step == (-1 if v.success else min(r.first_failing_step for r in v.run_reports if not r.held))
    assert v.grip_margin_n == pytest.approx(np.median([r.grip_margin_n for r in v.run_reports]))
    assert v.sim_ms > 0 and response.plan_ms >= v.sim_ms
    # what the report says about contacts follows its own success rule
    for run in v.run_reports:
        if run.held:
            assert all("thumb" in c.fingers_in_contact and len(set(c.fingers_in_contact) - {"thumb", "palm"}) >= 1 for c in run.waypoints)


def test_plan_without_validation_has_no_report(stub):
    assert not stub.PlanRegrasp(plan_request(validate=False), timeout=10).HasField("validation")


def test_validation_is_deterministic_for_a_seed(stub):
    a = stub.PlanRegrasp(plan_request(runs=2, seed=7), timeout=60).validation
    b = stub.PlanRegrasp(plan_request(runs=2, seed=7), timeout=60).validation
    a.sim_ms = b.sim_ms = 0.0
    assert a == b


def test_recorded_grasp_held_still_keeps_the_object(stub, ctx):
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    report = stub.ValidateTrajectory(validate_request([grasp, grasp, grasp], runs=2), timeout=60)
    assert report.success and report.held_runs == 2 and report.first_failing_step == -1
    assert report.grip_margin_n > 0


def test_hand_opening_midway_fails_at_that_waypoint(stub, ctx):
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    open_hand = ctx.hand.lower_deg.copy()
    open_hand[:2] = grasp[:2]  # keep abduction and opposition: only the fingers open
    report = stub.ValidateTrajectory(validate_request([grasp, grasp, open_hand, open_hand], runs=2), timeout=60)
    assert not report.success and report.held_runs == 0
    assert report.first_failing_step == 2
    assert report.failure_reason


@pytest.mark.parametrize(
    "waypoints, runs, config, field",
    [
        ([], 1, 2, "waypoints"),
        ([[10.0] * 9, [10.0] * 8], 1, 2, "waypoints[1].positions_deg"),
        ([[10.0] * 8 + [math.nan]], 1, 2, "waypoints[0].positions_deg"),
        ([[10.0] * 8 + [400.0]], 1, 2, "waypoints[0].positions_deg"),
        ([[10.0] * 9], -1, 2, "runs"),
        ([[10.0] * 9], 17, 2, "runs"),
        ([[10.0] * 9], 1, 99, "object.configuration_id"),
    ],
)
def test_validate_trajectory_bad_input_names_the_field(stub, waypoints, runs, config, field):
    with pytest.raises(grpc.RpcError) as info:
        stub.ValidateTrajectory(validate_request(waypoints, config, runs), timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith(field + ":"), info.value.details()


def test_plan_runs_out_of_range_is_invalid(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(runs=100), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("runs:")


def test_validation_deadline_is_deadline_exceeded_and_the_server_recovers(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(steps=400, runs=8), timeout=0.3)
    assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    assert len(stub.PlanRegrasp(plan_request(runs=1), timeout=60).waypoints) == 11


def test_each_run_reports_its_grip_margin_along_all_six_directions(stub, ctx):
    settings = ctx.validation_settings
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    report = stub.ValidateTrajectory(validate_request([grasp, grasp, grasp], runs=2), timeout=60)
    assert report.held_runs >= 1  # else there is no margin to check
    for run in report.run_reports:
        margins = np.array(run.margin_by_direction_n)
        if not run.held:
            assert margins.size == 0 and run.grip_margin_n == 0.0
            continue
        assert margins.shape == (len(settings.margin_directions),) == (6,)
        assert np.all(np.isfinite(margins)) and np.all(margins >= 0.0)
        assert np.all(margins <= settings.margin_max_force_n)  # a grasp that never slips scores the ramp's top
        # the run's grip margin is its weakest direction
        assert run.grip_margin_n == margins.min()

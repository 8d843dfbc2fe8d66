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


def validate_request(
    postures, configuration_id: int = 2, runs: int = 1, seed: int = 0, times_s=None, current=None, step_s=None
) -> pb.ValidateTrajectoryRequest:
    """``times_s``: one time_from_start_s per posture (None: left unset); ``current``: the held posture."""
    times_s = [0.0] * len(postures) if times_s is None else times_s
    req = pb.ValidateTrajectoryRequest(
        hand="icub", object=pb.ObjectSpec(configuration_id=configuration_id),
        waypoints=[pb.Waypoint(positions_deg=list(map(float, q)), time_from_start_s=t) for q, t in zip(postures, times_s)],
        runs=runs, seed=seed,
    )
    if current is not None:
        req.current.positions_deg.extend(map(float, current))
    if step_s is not None:
        req.step_s = step_s
    return req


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


def _expect_invalid_validation(stub, request, field: str) -> str:
    with pytest.raises(grpc.RpcError) as info:
        stub.ValidateTrajectory(request, timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT, info.value.details()
    assert info.value.details().startswith(field + ":"), info.value.details()
    return info.value.details()


@pytest.mark.parametrize(
    "current",
    [[10.0] * 8, [10.0] * 10, [10.0] * 8 + [math.nan], [10.0] * 8 + [400.0]],
    ids=["short", "long", "nan", "past_limit"],
)
def test_validate_trajectory_current_is_checked_as_a_posture(stub, current):
    _expect_invalid_validation(stub, validate_request([[10.0] * 9] * 2, current=current), "current.positions_deg")


@pytest.mark.parametrize(
    "times_s, field, why",
    [
        ([0.0, 0.6, 0.3], "waypoints[2].time_from_start_s", "after waypoints[1]"),
        ([0.0, 0.3, 0.3], "waypoints[2].time_from_start_s", "after waypoints[1]"),
        ([0.0, 0.3, 0.305], "waypoints[2].time_from_start_s", "0.01 s"),
        ([-0.1, 0.3, 0.6], "waypoints[0].time_from_start_s", "before the start"),
        ([0.0, math.nan, 0.6], "waypoints[1].time_from_start_s", "not finite"),
        ([0.0, 0.3, math.inf], "waypoints[2].time_from_start_s", "not finite"),
        ([0.0, 300.0, 601.0], "waypoints[2].time_from_start_s", "600"),
    ],
)
def test_validate_trajectory_times_must_increase_from_zero(stub, times_s, field, why):
    details = _expect_invalid_validation(stub, validate_request([[10.0] * 9] * 3, times_s=times_s), field)
    assert why in details


@pytest.mark.parametrize("step_s", [0.01, 6.0, math.nan])
def test_validate_trajectory_step_s_out_of_range_is_invalid(stub, step_s):
    _expect_invalid_validation(stub, validate_request([[10.0] * 9] * 2, step_s=step_s), "step_s")


def test_given_times_are_the_reported_waypoint_times(stub, ctx):
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    times_s = [0.2, 0.5, 1.1]
    report = stub.ValidateTrajectory(validate_request([grasp] * 3, runs=2, times_s=times_s, current=grasp), timeout=60)
    assert [c.time_s for c in report.waypoints] == pytest.approx(times_s)
    for run in report.run_reports:
        assert [c.time_s for c in run.waypoints] == pytest.approx(times_s)
    # the grasp held throughout, from the same posture before the plan, keeps the object
    assert report.success and report.failed_rule == "" and report.failure_time_s == -1.0


def test_without_times_waypoints_are_step_s_apart(stub, ctx):
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    report = stub.ValidateTrajectory(validate_request([grasp] * 3, step_s=0.4), timeout=60)
    assert [c.time_s for c in report.waypoints] == pytest.approx([0.0, 0.4, 0.8])


def test_validate_trajectory_simulates_the_named_object_as_plan_regrasp_does(stub, ctx):
    # tripod -> palmar pinch on the medium ball, validated again by the client
    plan = stub.PlanRegrasp(plan_request(runs=1), timeout=60)
    request = pb.ValidateTrajectoryRequest(
        hand="icub", object=pb.ObjectSpec(configuration_id=2), waypoints=plan.waypoints, runs=1, seed=0,
        current=pb.JointPositions(positions_deg=plan.waypoints[0].positions_deg), last_waypoint_grips=True,
    )
    both = stub.ValidateTrajectory(request, timeout=60)
    # as PlanRegrasp validated it: the same object, the same verdict
    assert both.simulated_width_mm == plan.validation.simulated_width_mm
    assert (both.held_runs, both.failed_rule, both.failure_reason) == (
        plan.validation.held_runs, plan.validation.failed_rule, plan.validation.failure_reason
    )
    # the object is the one the request names, at its own width, whatever the grasps enclose
    request.last_waypoint_grips = False
    alone = stub.ValidateTrajectory(request, timeout=60)
    assert alone.simulated_width_mm == both.simulated_width_mm == ctx.hand.configurations[2].opposition_width_mm


def test_plan_validation_reports_the_times_of_the_plan(stub):
    response = stub.PlanRegrasp(plan_request(steps=4, runs=1, step_s=0.4), timeout=60)
    planned = [w.time_from_start_s for w in response.waypoints]
    assert planned == pytest.approx([0.0, 0.4, 0.8, 1.2, 1.6])
    assert [c.time_s for c in response.validation.waypoints] == pytest.approx(planned)


def test_a_failed_validation_says_which_rule_broke_and_when(stub, ctx):
    grasp = ctx.library.lookup(2, "tripod", "x").positions_deg
    open_hand = ctx.hand.lower_deg.copy()
    open_hand[:2] = grasp[:2]  # keep abduction and opposition: only the fingers open
    times_s = [0.0, 0.3, 0.6, 0.9]
    report = stub.ValidateTrajectory(validate_request([grasp, grasp, open_hand, open_hand], runs=1, times_s=times_s), timeout=60)
    assert not report.success and report.failed_rule
    run = report.run_reports[0]
    assert (run.failed_rule, run.failure_time_s) == (report.failed_rule, report.failure_time_s)
    # the fingers start opening after waypoint 1 (0.3 s): the grasp held until then
    assert report.failure_time_s > times_s[1]


def test_plan_runs_out_of_range_is_invalid(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(runs=100), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("runs:")


def test_validation_deadline_is_deadline_exceeded_and_the_server_recovers(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(steps=100, runs=16), timeout=0.3)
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


@pytest.mark.parametrize(("dimensions_mm", "bad"), [([0.5], 0), ([1e300], 0), ([30.0, 0.1], 1), ([30.0, 30.0, 400.0], 2)])
def test_a_custom_object_the_validator_cannot_simulate_is_invalid_and_says_the_range(stub, dimensions_mm, bad):
    shape = {1: pb.BALL, 2: pb.CYLINDER, 3: pb.BOX}[len(dimensions_mm)]
    custom = pb.ObjectSpec(custom=pb.CustomObject(shape=shape, dimensions_mm=dimensions_mm, size_label=0.0))
    tripod = [30.0, 60.0, 40.0, 10.0, 20.0, 60.0, 10.0, 80.0, 20.0]
    requests = [
        pb.PlanRegraspRequest(
            hand="icub", initial=pb.GraspSpec(joints=pb.JointPositions(positions_deg=tripod)),
            target=pb.GraspSpec(joints=pb.JointPositions(positions_deg=tripod)), object=custom, validate=True,
        ),
        pb.ValidateTrajectoryRequest(hand="icub", object=custom, waypoints=[pb.Waypoint(positions_deg=tripod)]),
    ]
    for request, call in zip(requests, (stub.PlanRegrasp, stub.ValidateTrajectory)):
        with pytest.raises(grpc.RpcError) as info:
            call(request, timeout=30)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert info.value.details().startswith(f"object.custom.dimensions_mm[{bad}]")
        assert "5 to 250 mm" in info.value.details()
    # without validation the same object still plans: the limit is the simulator's
    plan = stub.PlanRegrasp(pb.PlanRegraspRequest(
        hand="icub", initial=requests[0].initial, target=requests[0].target, object=custom,
    ), timeout=30)
    assert len(plan.waypoints) == 11


# -- plan-validate-repair ------------------------------------------------------------------------


def test_repair_candidates_come_cheapest_first_with_the_objects_own_label_leading(ctx):
    from planner.planning.repair import candidates
    from planner.planning.spec import resolve
    from planner.service.convert import request_from_pb
    from planner.types import PlannerKind

    resolved = resolve(request_from_pb(plan_request(planner=pb.OPTIMISED, runs=2, repair=True)), ctx)
    changes = [c.change for c in candidates(resolved, ctx)]
    # the object's own label first (the request decodes at the default -0.5), the joint-space
    # line, then firmer labels, the grip term, a slower execution
    assert changes == [
        "size offset +0.00", "JOINT_LINEAR instead", "size offset -0.75", "size offset -1.00", "grip weight 5", "grip weight 50", "step_s 0.45 s",
    ]
    # the two that hold differently from the request lead; a stop rule may end the repair after them
    assert [c.leading for c in candidates(resolved, ctx)] == [True, True] + [False] * 5
    joint_line = candidates(resolved, ctx)[1].request
    assert joint_line.planner == PlannerKind.JOINT_LINEAR and joint_line.decode_condition == resolved.condition
    slower = candidates(resolved, ctx)[-1].request
    assert slower.times_s[1] - slower.times_s[0] == pytest.approx(1.5 * 0.3)


@pytest.mark.parametrize("planner", [pb.OPTIMISED, pb.LINEAR, pb.JOINT_LINEAR])
def test_no_repair_runs_more_validations_than_the_cost_limit_counts(ctx, planner):
    from planner.planning.repair import candidates
    from planner.planning.spec import MAX_REPAIR_ATTEMPTS, resolve
    from planner.service.convert import request_from_pb

    resolved = resolve(request_from_pb(plan_request(planner=planner, runs=2, repair=True)), ctx)
    assert 1 + len(candidates(resolved, ctx)) + 1 <= MAX_REPAIR_ATTEMPTS  # the last resort, SIMULATED, too


def test_repair_lists_every_attempt_and_stops_when_neither_the_request_nor_the_leading_candidates_hold(stub, ctx):
    # the target opens every flexion motor: no candidate can keep the object
    hand = ctx.hand
    opened = [m.min_deg if m.role == "flexion" else v for m, v in zip(hand.motors, ctx.library.lookup(2, "palmar_pinch", "x").positions_deg)]
    request = plan_request(planner=pb.OPTIMISED, runs=2, repair=True)
    request.target.CopyFrom(pb.GraspSpec(joints=pb.JointPositions(positions_deg=opened)))
    answer = stub.PlanRegrasp(request, timeout=120)
    attempts = list(answer.repair_attempts)
    # none held a run: the refinements of a plan that nearly holds are not tried (repair.nothing_held),
    # the search with the physics in the loop is, last
    assert [a.change for a in attempts] == ["as requested", "size offset +0.00", "JOINT_LINEAR instead", "SIMULATED instead"]
    assert [a.planner for a in attempts] == [pb.OPTIMISED, pb.OPTIMISED, pb.JOINT_LINEAR, pb.SIMULATED]
    assert all(a.runs == 2 and a.held_runs == 0 and a.failed_rule for a in attempts)
    (chosen,) = [a for a in attempts if a.chosen]
    assert chosen.held_runs == answer.validation.held_runs == 0
    assert math.isclose(chosen.size_offset, answer.decode_condition.size_label - answer.encode_condition.size_label, abs_tol=1e-9)


def test_a_plan_that_holds_needs_no_repair_and_repair_needs_validate(stub):
    # at its own size label this tripod -> palmar pinch on the medium ball holds as requested
    answer = stub.PlanRegrasp(plan_request(planner=pb.LINEAR, runs=1, repair=True, size_offset=0.0), timeout=60)
    assert answer.validation.success and len(answer.repair_attempts) == 0
    # at the default offset it drops the object: the attempts list the request first, as it failed
    answer = stub.PlanRegrasp(plan_request(planner=pb.LINEAR, runs=1, repair=True), timeout=60)
    first = answer.repair_attempts[0]
    assert first.change == "as requested" and first.held_runs < first.runs and len(answer.repair_attempts) >= 2
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(validate=False, repair=True), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("repair:")
    # the cost limit counts every attempt a repair may make
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(plan_request(steps=100, runs=16, repair=True), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("runs:")
    assert len(stub.PlanRegrasp(plan_request(steps=100, runs=16), timeout=60).waypoints) == 101


def test_repair_tries_nothing_when_the_grasp_held_now_does_not_hold_by_itself(stub, ctx):
    hand = ctx.hand
    opened = [m.min_deg if m.role == "flexion" else v for m, v in zip(hand.motors, ctx.library.lookup(2, "tripod", "x").positions_deg)]
    request = plan_request(runs=2, repair=True)
    request.initial.CopyFrom(pb.GraspSpec(joints=pb.JointPositions(positions_deg=opened)))
    answer = stub.PlanRegrasp(request, timeout=60)
    assert [(a.change, a.failed_rule, a.chosen) for a in answer.repair_attempts] == [("as requested", "settle", True)]
    assert answer.validation.held_runs == 0


def test_a_run_lost_in_the_settle_is_lost_by_every_candidate_so_repair_tries_none(stub, ctx, data_dir):
    from planner.bench.pairs import paper_pairs
    from planner.data import load_grasp_data
    from planner.planning import plan_regrasp
    from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest

    def request(pair, seed, offset):
        return RegraspRequest(
            "icub", JointsGrasp(tuple(pair.initial_deg)), JointsGrasp(tuple(pair.target_deg)),
            ConfigurationRef(pair.configuration_id), PlannerKind.LINEAR, 10, offset, validate=True, runs=3, seed=seed,
        )

    # the first paper-protocol pair (draw 0) whose grasp held now loses the object in the settle
    # in some runs but not all
    found = None
    for seed, pair in enumerate(paper_pairs(ctx.hand, load_grasp_data(ctx.hand, data_dir), 5, 0)):
        runs = plan_regrasp(request(pair, seed, -0.5), ctx).validation.run_reports
        settle = [r.failed_rule == "settle" for r in runs]
        if any(settle) and not all(settle):
            found = seed, pair, settle
            break
    assert found is not None
    seed, pair, settle = found
    # another candidate (the object's own label, another path to the same target) loses the same runs there
    other = plan_regrasp(request(pair, seed, 0.0), ctx).validation.run_reports
    assert [r.failed_rule == "settle" for r in other] == settle
    answer = stub.PlanRegrasp(
        pb.PlanRegraspRequest(
            hand="icub", initial=pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(pair.initial_deg))),
            target=pb.GraspSpec(joints=pb.JointPositions(positions_deg=list(pair.target_deg))),
            object=pb.ObjectSpec(configuration_id=pair.configuration_id), planner=pb.LINEAR, steps=10,
            size_offset=-0.5, validate=True, runs=3, seed=seed, repair=True,
        ),
        timeout=60,
    )
    assert [(a.change, a.chosen) for a in answer.repair_attempts] == [("as requested", True)]
    assert not answer.validation.success

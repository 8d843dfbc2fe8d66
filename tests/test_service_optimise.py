"""The OPTIMISED planner through the real server."""

from __future__ import annotations

import math

import grpc
import numpy as np
import pytest

from planner.planning.metrics import joint_jumps_deg
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb

# A small fixed set of (configuration, initial type, target type) regrasps on training objects.
PAIRS = [
    (2, "tripod", "palmar_pinch"),
    (3, "tip_pinch", "tripod"),
    (5, "palmar_pinch", "tip_pinch"),
    (7, "tripod", "lateral"),
    (9, "tip_pinch", "palmar_pinch"),
    (16, "tripod", "tip_pinch"),
]


def request(config: int, a: str, b: str, planner=pb.OPTIMISED, **fields) -> pb.PlanRegraspRequest:
    r = pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp=a), target=pb.GraspSpec(library_grasp=b),
        object=pb.ObjectSpec(configuration_id=config), planner=planner,
    )
    for k, v in fields.items():
        if isinstance(v, pb.OptimiserWeights):
            r.weights.CopyFrom(v)
        else:
            setattr(r, k, v)
    return r


@pytest.fixture(scope="module")
def plans(stub, ctx):
    # every pair is a recorded regrasp: a library change that drops one fails here, not silently
    for config, a, b in PAIRS:
        assert {a, b} <= set(ctx.library.grasp_types_for(config)), (config, a, b)
    return {
        pair: {p: stub.PlanRegrasp(request(*pair, planner=p), timeout=60) for p in (pb.LINEAR, pb.OPTIMISED, pb.JOINT_LINEAR)}
        for pair in PAIRS
    }


def positions(response) -> np.ndarray:
    return np.array([w.positions_deg for w in response.waypoints])


def test_optimised_keeps_the_encoded_ends_and_has_steps_plus_one_waypoints(plans):
    for results in plans.values():
        line, opt = results[pb.LINEAR], results[pb.OPTIMISED]
        assert len(opt.waypoints) == 11 and opt.planner == pb.OPTIMISED
        np.testing.assert_allclose(opt.waypoints[0].latent, line.waypoints[0].latent, atol=1e-12)
        np.testing.assert_allclose(opt.waypoints[-1].latent, line.waypoints[-1].latent, atol=1e-12)
        np.testing.assert_allclose(positions(opt)[[0, -1]], positions(line)[[0, -1]], atol=1e-9)


def test_optimised_objective_never_exceeds_the_straight_lines(plans):
    for results in plans.values():
        report = results[pb.OPTIMISED].solver
        assert report.method == "osqp" and report.status
        assert report.cost_after["total"] <= report.cost_before["total"] * (1 + 1e-12)
        assert set(report.cost_after) >= {"joint_jump", "max_jump", "aperture", "prior", "collision", "total"}


def test_reported_metrics_agree_with_the_returned_waypoints(plans, mujoco_aperture_deviation_mm):
    assert len(plans) == len(PAIRS)
    for results in plans.values():
        opt = results[pb.OPTIMISED]
        q = positions(opt)
        steps = [np.sqrt(np.sum((q[i + 1] - q[i]) ** 2)) for i in range(len(q) - 1)]
        assert opt.metrics.max_joint_jump_deg == pytest.approx(max(steps), rel=1e-9)
        assert opt.metrics.mean_joint_jump_deg == pytest.approx(sum(steps) / len(steps), rel=1e-9)
        # the aperture from MuJoCo's fingertip sites, not planner.kinematics
        assert opt.metrics.aperture_deviation_mm == pytest.approx(mujoco_aperture_deviation_mm(q), rel=1e-6, abs=1e-6)


def test_planner_comparison_orders_the_metrics(plans):
    """On the fixed pairs OPTIMISED beats the straight line on what it optimises."""
    line_jump = np.median([r[pb.LINEAR].metrics.max_joint_jump_deg for r in plans.values()])
    opt_jump = np.median([r[pb.OPTIMISED].metrics.max_joint_jump_deg for r in plans.values()])
    line_ap = np.median([r[pb.LINEAR].metrics.aperture_deviation_mm for r in plans.values()])
    opt_ap = np.median([r[pb.OPTIMISED].metrics.aperture_deviation_mm for r in plans.values()])
    assert opt_jump < line_jump
    assert opt_ap < line_ap
    # the joint-space line is exact at both ends and has equal jumps
    for r in plans.values():
        jl = r[pb.JOINT_LINEAR]
        jumps = joint_jumps_deg(positions(jl))
        assert jumps.max() == pytest.approx(jumps.min())


def test_ipopt_reference_is_selectable_and_close_to_osqp(stub):
    osqp = stub.PlanRegrasp(request(2, "tripod", "palmar_pinch"), timeout=60).solver
    ipopt = stub.PlanRegrasp(request(2, "tripod", "palmar_pinch", solver=pb.IPOPT), timeout=120).solver
    assert ipopt.method == "ipopt"
    assert ipopt.cost_after["total"] <= ipopt.cost_before["total"] * (1 + 1e-12)
    # the two solve the same objective: they agree within a few per cent on this pair
    assert osqp.cost_after["total"] == pytest.approx(ipopt.cost_after["total"], rel=0.05)


def test_weights_change_the_plan_and_zero_aperture_weight_loosens_it(stub):
    default = stub.PlanRegrasp(request(2, "tripod", "palmar_pinch"), timeout=60)
    no_aperture = stub.PlanRegrasp(request(2, "tripod", "palmar_pinch", weights=pb.OptimiserWeights(aperture=0.0)), timeout=60)
    assert no_aperture.solver.cost_after["aperture"] == 0.0
    assert no_aperture.metrics.aperture_deviation_mm > default.metrics.aperture_deviation_mm


@pytest.mark.parametrize("weights, field", [
    (pb.OptimiserWeights(aperture=-1.0), "weights.aperture"),
    (pb.OptimiserWeights(joint_jump=math.nan), "weights.joint_jump"),
    (pb.OptimiserWeights(prior=math.inf), "weights.prior"),
])
def test_bad_weights_are_invalid_argument_naming_the_field(stub, weights, field):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request(2, "tripod", "palmar_pinch", weights=weights), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith(field + ":"), info.value.details()


def test_unknown_solver_enum_is_invalid(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request(2, "tripod", "palmar_pinch", solver=9), timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("solver:")


def test_same_request_same_optimised_plan(stub):
    a = stub.PlanRegrasp(request(3, "tip_pinch", "tripod"), timeout=60)
    b = stub.PlanRegrasp(request(3, "tip_pinch", "tripod"), timeout=60)
    np.testing.assert_array_equal(positions(a), positions(b))


def test_optimised_with_validation_under_a_short_deadline_is_deadline_exceeded(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(request(2, "tripod", "palmar_pinch", steps=300, validate=True), timeout=0.1)
    assert info.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED

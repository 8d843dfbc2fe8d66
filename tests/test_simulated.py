"""SIMULATED: the search with the object's dynamics (planner/search/), on the real hand, models and
MuJoCo scenes, and through a real server."""

from __future__ import annotations

import dataclasses

import grpc
import numpy as np
import pytest

from planner.errors import InvalidRequest
from planner.planning import plan_regrasp
from planner.planning.repair import SIMULATED_CHANGE, candidates, last_resort
from planner.planning.spec import MAX_REPAIR_ATTEMPTS, resolve
from planner.search.cem import CrossEntropy
from planner.search.config import FIRST_SCENE_RUN, resolve_search
from planner.search.paths import hat_basis, joint_path
from planner.search.simulated import search_plan
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.types import (
    ConfigurationRef,
    CustomObject,
    JointsGrasp,
    LibraryGrasp,
    PlannerKind,
    RegraspRequest,
    SearchSettings,
    ValidationSpec,
    uniform_times_s,
)
from planner.validate.settings import MAX_RUNS

# A small budget: one iteration of 4 candidates in 1 scene, then a second.
SMALL = SearchSettings(candidates=4, scenes=1, rollouts=8)


def request(**fields) -> RegraspRequest:
    base = dict(
        hand="icub", initial=LibraryGrasp("tripod"), target=LibraryGrasp("palmar_pinch"), object=ConfigurationRef(2),
        planner=PlannerKind.SIMULATED, search=SMALL,
    )
    return RegraspRequest(**{**base, **fields})


@pytest.fixture(scope="module")
def simulated_plan(ctx):
    return plan_regrasp(request(validate=True, runs=2), ctx)


def test_a_simulated_plan_is_anchored_within_limits_and_reports_its_search(simulated_plan, ctx):
    plan = simulated_plan
    hand = ctx.hand
    tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    pinch = ctx.library.lookup(2, "palmar_pinch", "x").positions_deg
    np.testing.assert_array_equal(plan.positions_deg[0], tripod)
    np.testing.assert_array_equal(plan.positions_deg[-1], pinch)
    inner = plan.positions_deg[1:-1]
    assert np.all(inner >= hand.lower_deg - 1e-9) and np.all(inner <= hand.upper_deg + 1e-9)
    s = plan.search
    assert plan.planner == PlannerKind.SIMULATED and s.space == "joint" and s.status == "budget"
    assert s.iterations == 2 and s.rollouts <= 8 and s.candidates == 8
    # the search's scenes are never the validation's runs
    assert s.first_scene_run == FIRST_SCENE_RUN >= MAX_RUNS
    assert set(s.warm_costs) == {"linear", "joint_linear", "optimised"}
    # the warm starts are candidates too: the chosen plan costs no more than any of them
    assert s.cost <= min(s.warm_costs.values()) + 1e-12
    assert plan.latent is None or s.chosen in ("warm start linear", "warm start optimised")
    assert 0 <= s.held_scenes <= s.scenes and s.simulated_s > 0
    assert plan.validation is not None and plan.validation.runs == 2


def test_nothing_is_searched_when_the_grasp_held_now_drops_the_object(ctx):
    hand = ctx.hand
    tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    opened = tuple(m.min_deg if m.role == "flexion" else v for m, v in zip(hand.motors, tripod))
    plan = plan_regrasp(request(initial=JointsGrasp(opened)), ctx)
    s = plan.search
    assert s.status == "settle" and s.rollouts == 0 and s.held_scenes == 0 and s.chosen == "warm start joint_linear"
    np.testing.assert_array_equal(plan.positions_deg[0], opened)


def test_the_same_request_gives_the_same_plan(simulated_plan, ctx):
    again = plan_regrasp(request(validate=True, runs=2), ctx)
    np.testing.assert_array_equal(again.positions_deg, simulated_plan.positions_deg)
    assert again.search.chosen == simulated_plan.search.chosen and again.search.cost == simulated_plan.search.cost


def test_a_synergy_search_answers_latent_points_unless_the_joint_line_wins(ctx):
    plan = plan_regrasp(request(search=dataclasses.replace(SMALL, space="synergy")), ctx)
    assert plan.search.space == "synergy"
    joint_line = plan.search.chosen == "warm start joint_linear"
    assert (plan.latent is None) == joint_line and (plan.model == "") == joint_line


@pytest.mark.parametrize(
    "search, field",
    [
        (SearchSettings(space="latent"), "search.space"),
        (SearchSettings(candidates=3), "search.candidates"),
        (SearchSettings(candidates=65), "search.candidates"),
        (SearchSettings(scenes=9), "search.scenes"),
        (SearchSettings(rollouts=3), "search.rollouts"),
        (SearchSettings(candidates=16, scenes=3, rollouts=40), "search.rollouts"),  # fewer than one iteration
        (SearchSettings(timestep_s=0.01), "search.timestep_s"),
        (SearchSettings(timestep_s=float("nan")), "search.timestep_s"),
    ],
)
def test_knobs_outside_their_ranges_are_rejected_naming_the_field(ctx, search, field):
    with pytest.raises(InvalidRequest) as info:
        resolve(request(search=search), ctx)
    assert info.value.field == field


def test_search_knobs_are_only_for_simulated_and_its_plans_are_anchored(ctx):
    with pytest.raises(InvalidRequest) as info:
        resolve(request(planner=PlannerKind.LINEAR), ctx)
    assert info.value.field == "search"
    with pytest.raises(InvalidRequest) as info:
        resolve(request(decoded_ends=True), ctx)
    assert info.value.field == "decoded_ends"
    # the cost limits: steps in all, and one iteration's batch
    with pytest.raises(InvalidRequest) as info:
        resolve(request(steps=100, search=SearchSettings(rollouts=2048)), ctx)
    assert info.value.field == "search.rollouts"
    with pytest.raises(InvalidRequest) as info:
        resolve(request(search=SearchSettings(candidates=64, scenes=8, rollouts=512)), ctx)
    assert info.value.field == "search.candidates"
    # a search simulates its object: a custom one is checked as for a validation
    with pytest.raises(InvalidRequest) as info:
        resolve(request(object=CustomObject("ball", (500.0,), 0.5)), ctx)
    assert info.value.field == "object.custom.dimensions_mm[0]"
    # its OPTIMISED warm start's solver is checked as OPTIMISED's
    with pytest.raises(InvalidRequest) as info:
        resolve(request(solver="snopt"), ctx)
    assert info.value.field == "solver"
    assert resolve(request(search=None), ctx).search == resolve_search(None)


def test_the_search_stops_at_the_deadline_between_iterations(ctx):
    r = resolve(request(search=SearchSettings(candidates=4, scenes=1, rollouts=40)), ctx)
    path = joint_path(ctx.hand, r.initial_deg, r.target_deg, r.steps)
    line = path.positions(np.zeros(path.dim))[0]
    calls = []

    def time_left_s():  # plenty before the first iteration, none after
        calls.append(1)
        return 100.0 if len(calls) == 1 else 0.001

    found = search_plan(ctx.validator, path, {"joint_linear": (line, None)}, r.object, r.times_s, 0, r.search, time_left_s=time_left_s)
    assert found.report.status == "deadline" and found.report.iterations == 1 and found.report.rollouts == 4


def test_an_iteration_past_the_deadline_is_abandoned_between_its_chunks(ctx):
    r = resolve(request(search=SearchSettings(candidates=4, scenes=1, rollouts=8)), ctx)
    path = joint_path(ctx.hand, r.initial_deg, r.target_deg, r.steps)
    line = path.positions(np.zeros(path.dim))[0]
    found = search_plan(ctx.validator, path, {"joint_linear": (line, None)}, r.object, r.times_s, 0, r.search, time_left_s=lambda: -1.0)
    assert found.report.status == "deadline" and found.report.iterations == 0 and found.report.rollouts == 0
    np.testing.assert_array_equal(found.positions_deg, line)


def test_the_settled_start_is_the_validators_own_simulation_up_to_time_zero(ctx):
    validator = ctx.validator
    obj = ctx.hand.configurations[2]
    tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    pinch = ctx.library.lookup(2, "palmar_pinch", "x").positions_deg
    spec = ValidationSpec(obj, np.linspace(tripod, pinch, 11), uniform_times_s(11, 0.3), tripod, 2, 5, last_grips=True)
    full = validator.simulate(spec, range(2))
    start = validator.settled_start(spec, range(2), validator.settings)
    assert start.states.shape[1] == full.schedule.exec_start
    np.testing.assert_array_equal(start.states, full.states[:, : full.schedule.exec_start])
    # continued: each candidate runs the rest of the protocol (no margin ramps) from those states
    (cont,) = validator.continued(start, validator.settings, tripod, [spec.positions_deg], spec.times_s)
    assert cont.states.shape[1] == full.schedule.nstep
    outcomes = [validator.outcome(cont, r) for r in range(2)]
    assert all(o.held == (o.failed_rule == "") for o in outcomes)


def test_continued_stops_the_runs_that_failed(ctx):
    validator = ctx.validator
    hand = ctx.hand
    obj = hand.configurations[2]
    tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    opened = np.array([m.min_deg if m.role == "flexion" else v for m, v in zip(hand.motors, tripod)])
    times = uniform_times_s(2, 0.3)
    spec = ValidationSpec(obj, np.vstack([tripod, opened]), times, tripod, 2, 0)
    start = validator.settled_start(spec, range(2), validator.settings)
    (dropped,) = validator.continued(start, validator.settings, tripod, [spec.positions_deg], times, chunk_steps=100)
    outcomes = [validator.outcome(dropped, r) for r in range(2)]
    assert not any(o.held for o in outcomes)
    # the runs stopped once broken: what was not simulated is NaN, and counts as the grip lost
    assert np.isnan(dropped.states[:, -1]).all()
    assert all(o.grip_deficit > 0.5 for o in outcomes)


def test_hat_basis_is_zero_at_both_ends_and_a_partition_inside():
    basis = hat_basis(10, 5)
    assert basis.shape == (11, 5)
    assert np.all(basis[0] == 0) and np.all(basis[-1] == 0)
    assert np.all(basis >= 0) and np.all(basis.sum(axis=1) <= 1 + 1e-12)


def test_the_cross_entropy_method_keeps_its_elites_and_converges():
    target = np.array([1.0, -2.0, 0.5])
    cem = CrossEntropy(np.ones(3), n_elite=4, seed=0)
    best = np.inf
    for _ in range(30):
        thetas = cem.ask(16)
        costs = np.sum((thetas - target) ** 2, axis=1)
        best = min(best, costs.min())
        cem.tell(thetas, costs)
    assert np.linalg.norm(cem.mean - target) < 0.05 and best < 1e-2


def test_repair_tries_simulated_last_and_the_cost_limit_counts_it(ctx):
    r = resolve(request(planner=PlannerKind.OPTIMISED, search=None, validate=True, repair=True, runs=1), ctx)
    final = last_resort(r, ctx)
    assert final.change == SIMULATED_CHANGE and final.request.planner == PlannerKind.SIMULATED
    assert final.request.search == resolve_search(None) and final.request.solver == "osqp"
    # a plan the default search cannot afford: no last resort, rather than a search past its limit
    long = resolve(request(planner=PlannerKind.OPTIMISED, search=None, validate=True, repair=True, runs=1, steps=200), ctx)
    assert last_resort(long, ctx) is None
    assert 1 + len(candidates(r, ctx)) + 1 <= MAX_REPAIR_ATTEMPTS
    assert last_resort(resolve(request(validate=True, repair=True), ctx), ctx) is None


def test_simulated_through_the_server(stub):
    description = stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10)
    assert pb.SIMULATED in description.planners
    limits = description.search_limits
    assert limits.default_space == "joint" and limits.min_candidates <= limits.default_candidates <= limits.max_candidates
    assert limits.max_search_steps == 480_000 and limits.max_iteration_row_steps == 250_000
    message = pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), planner=pb.SIMULATED,
        search=pb.SearchSettings(candidates=4, scenes=1, rollouts=4),
    )
    answer = stub.PlanRegrasp(message, timeout=60)
    assert answer.planner == pb.SIMULATED and answer.HasField("search") and len(answer.waypoints) == 11
    assert answer.search.rollouts <= 4 and answer.search.first_scene_run == FIRST_SCENE_RUN
    message.search.candidates = 100
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(message, timeout=10)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and info.value.details().startswith("search.candidates:")
    assert stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10).hand == "icub"  # still healthy

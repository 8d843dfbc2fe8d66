"""The seam: ``plan_regrasp`` is the last thing before the service and knows nothing of gRPC."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from planner.kinematics.grasp_placement import start_compiling as start_placement_builds
from planner.optimise import OptimisedPath, OptimiserSettings, optimise_path
from planner.optimise.path import start_compiling as start_optimiser_builds
from planner.planning.context import HandContext
from planner.planning.linear import joint_line, synergy_line
from planner.planning.metrics import plan_metrics
from planner.planning.repair import repair
from planner.planning.spec import ResolvedRequest, ResolvedValidation, resolve, resolve_validation
from planner.planning.stop import NEVER, StopSignal
from planner.search.paths import joint_path, synergy_path
from planner.search.simulated import SearchResult, search_plan
from planner.types import OptimiserWeights, PlannerKind, RegraspPlan, RegraspRequest, ValidateRequest, ValidationReport, frozen_array
from planner.validate.gripped import object_as_gripped


def start_compiling(ctx: HandContext) -> None:
    """Start building, in the background, the optimiser's compiled evaluations for every object
    kind of the hand (planner/compiled.py), and the object placement's
    (planner/kinematics/grasp_placement.py): a server's workers call this at start-up."""
    start_optimiser_builds(ctx.hand, {synergy.latent_dim for synergy in ctx.synergies.values()})
    hand = ctx.hand
    start_placement_builds(hand.kinematics, hand.fingers.thumb, hand.configurations.values())


def plan_regrasp(
    request: RegraspRequest, ctx: HandContext, stop: StopSignal = NEVER, sim_threads: int | None = None
) -> RegraspPlan:
    """Plan ``request`` on the hand of ``ctx`` (the service picks the context by ``request.hand``).

    Raises InvalidRequest, or DeadlineExceeded/Cancelled when ``stop`` fires.
    ``sim_threads``: rollout threads for the validation (None: the validator's default).
    """
    started = time.perf_counter()
    stop.raise_if_stopped("request checks")
    r = resolve(request, ctx)

    def plan_resolved(resolved: ResolvedRequest) -> RegraspPlan:
        return _plan(resolved, ctx, stop, sim_threads)

    plan = plan_resolved(r)
    if r.repair and not plan.validation.success:
        plan = repair(plan, r, ctx, stop, plan_resolved)
    return replace(plan, plan_ms=(time.perf_counter() - started) * 1e3)


def _plan(r: ResolvedRequest, ctx: HandContext, stop: StopSignal, sim_threads: int | None) -> RegraspPlan:
    """One plan of a resolved request, validated when it asks for that."""
    started = time.perf_counter()
    solver = search = None
    if r.planner == PlannerKind.JOINT_LINEAR:
        latent = None
        positions = joint_line(r.initial_deg, r.target_deg, r.steps)
    elif r.planner == PlannerKind.OPTIMISED:
        path = _optimised(r, ctx, stop)
        # a deadline or cancellation cut the solve short: answer that, not a half-optimised plan
        stop.raise_if_stopped("optimisation")
        latent, positions, solver = path.latent, path.positions_deg, path.report
    elif r.planner == PlannerKind.SIMULATED:
        found = _simulated(r, ctx, stop, sim_threads)
        # cancelled, or an iteration ran past the deadline: the best plan so far would come too late
        stop.raise_if_stopped("simulated search")
        latent, positions, search = found.latent, found.positions_deg, found.report
    else:
        latent, positions = _linear(r, ctx)
    stop.raise_if_stopped("planning")
    metrics = plan_metrics(ctx.hand, positions, r.initial_deg, r.target_deg)
    validation = None
    if r.validate:
        validation = ctx.validator.validate(r.validation(positions), stop=stop.raise_if_stopped, threads=sim_threads)
    return RegraspPlan(
        planner=r.planner,
        model=r.model if latent is not None else "",
        positions_deg=frozen_array(positions),
        times_s=r.times_s,
        latent=None if latent is None else frozen_array(latent),
        initial_deg=r.initial_deg,
        target_deg=r.target_deg,
        object=r.object,
        condition=r.condition,
        decode_condition=r.decode_condition,
        metrics=metrics,
        solver=solver,
        plan_ms=(time.perf_counter() - started) * 1e3,
        validation=validation,
        search=search,
    )


def _linear(r: ResolvedRequest, ctx: HandContext) -> tuple[np.ndarray, np.ndarray]:
    """LINEAR's (latent, positions): Algorithm 1 on the request's model."""
    shapes = ctx.hand.shapes
    return synergy_line(
        ctx.synergies[r.model], r.initial_deg, r.target_deg, r.condition.vector(shapes), r.decode_condition.vector(shapes),
        r.steps, anchored=r.anchored,
    )


def _optimised(r: ResolvedRequest, ctx: HandContext, stop: StopSignal, weights: OptimiserWeights | None = None) -> OptimisedPath:
    shapes = ctx.hand.shapes
    # The object as the validator simulates it (the named one; resized to the plan's ends when opted in)
    obj = object_as_gripped(ctx.hand, ctx.validation_settings, r.object, r.initial_deg, r.target_deg).obj if r.object else None
    return optimise_path(
        ctx.hand, ctx.synergies[r.model], obj, r.initial_deg, r.target_deg,
        r.condition.vector(shapes), r.decode_condition.vector(shapes), r.steps,
        weights=weights or r.weights or OptimiserWeights(), settings=OptimiserSettings(solver=r.solver),
        initial_grasp_type=r.initial_type, target_grasp_type=r.target_type, should_stop=stop.should_stop,
        anchored=r.anchored, time_left_s=stop.time_left_s,
    )


# Left before the deadline for the validation of the plan a SIMULATED search returns, per
# simulated run-second of it: about twice the measured p50 (3 runs of a 10-step plan, 25.8
# run-seconds, p50 256 ms and p90 384 ms on postures never seen: README, "Measured numbers").
VALIDATION_S_PER_RUN_S = 0.025


def _simulated(r: ResolvedRequest, ctx: HandContext, stop: StopSignal, sim_threads: int | None) -> SearchResult:
    """SIMULATED: the search of planner/search/, warm-started from LINEAR, JOINT_LINEAR and OPTIMISED."""
    shapes = ctx.hand.shapes
    hand = ctx.hand
    warm: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
    latent, positions = _linear(r, ctx)
    warm["linear"] = (positions, latent)
    warm["joint_linear"] = (joint_line(r.initial_deg, r.target_deg, r.steps), None)
    optimised = _optimised(r, ctx, stop)
    stop.raise_if_stopped("simulated search's warm start")
    warm["optimised"] = (optimised.positions_deg, optimised.latent)
    if r.search.space == "synergy":
        path = synergy_path(
            hand, ctx.synergies[r.model], r.initial_deg, r.target_deg, r.condition.vector(shapes), r.decode_condition.vector(shapes), r.steps,
        )
    else:
        path = joint_path(hand, r.initial_deg, r.target_deg, r.steps)
    return search_plan(
        ctx.validator, path, warm, r.object, r.times_s, r.seed, r.search,
        should_stop=stop.should_stop, time_left_s=stop.time_left_s,
        reserve_s=VALIDATION_S_PER_RUN_S * r.runs * ctx.validation_settings.run_seconds(float(r.times_s[-1])) if r.validate else 0.0,
        threads=sim_threads,
    )


def validate_trajectory(
    request: ValidateRequest, ctx: HandContext, stop: StopSignal = NEVER, sim_threads: int | None = None
) -> ValidationReport:
    """Simulate a client's waypoints on the hand holding the object. Raises InvalidRequest."""
    stop.raise_if_stopped("request checks")
    return validate_resolved(resolve_validation(request, ctx), ctx, stop, sim_threads)


def validate_resolved(
    r: ResolvedValidation, ctx: HandContext, stop: StopSignal = NEVER, sim_threads: int | None = None
) -> ValidationReport:
    """The validation of a checked ValidateTrajectory request."""
    return ctx.validator.validate(r.simulation, stop=stop.raise_if_stopped, threads=sim_threads)

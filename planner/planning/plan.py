"""The seam: ``plan_regrasp`` is the last thing before the service and knows nothing of gRPC."""

from __future__ import annotations

import time
from dataclasses import replace

from planner.optimise import OptimiserSettings, optimise_path
from planner.planning.context import HandContext
from planner.planning.linear import joint_line, synergy_line
from planner.planning.metrics import plan_metrics
from planner.planning.repair import repair
from planner.planning.spec import ResolvedRequest, ResolvedValidation, resolve, resolve_validation
from planner.planning.stop import NEVER, StopSignal
from planner.types import PlannerKind, RegraspPlan, RegraspRequest, ValidateRequest, ValidationReport, frozen_array
from planner.validate.gripped import object_as_gripped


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
    shapes = ctx.hand.shapes
    solver = None
    if r.planner == PlannerKind.JOINT_LINEAR:
        latent = None
        positions = joint_line(r.initial_deg, r.target_deg, r.steps)
    elif r.planner == PlannerKind.OPTIMISED:
        # The object as the validator simulates it (the named one; resized to the plan's ends when opted in)
        obj = object_as_gripped(ctx.hand, ctx.validation_settings, r.object, r.initial_deg, r.target_deg).obj if r.object else None
        path = optimise_path(
            ctx.hand, ctx.synergies[r.model], obj, r.initial_deg, r.target_deg,
            r.condition.vector(shapes), r.decode_condition.vector(shapes), r.steps,
            weights=r.weights, settings=OptimiserSettings(solver=r.solver),
            initial_grasp_type=r.initial_type, target_grasp_type=r.target_type, should_stop=stop.should_stop,
            anchored=r.anchored, time_left_s=stop.time_left_s,
        )
        # a deadline or cancellation cut the solve short: answer that, not a half-optimised plan
        stop.raise_if_stopped("optimisation")
        latent, positions, solver = path.latent, path.positions_deg, path.report
    else:
        synergy = ctx.synergies[r.model]
        latent, positions = synergy_line(
            synergy,
            r.initial_deg,
            r.target_deg,
            r.condition.vector(shapes),
            r.decode_condition.vector(shapes),
            r.steps,
            anchored=r.anchored,
        )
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

"""Message <-> dataclass conversion. No planning here."""

from __future__ import annotations

from planner.planning.context import HandContext
from planner.planning.resolve import MAX_STEPS
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.errors import InvalidRequest
from planner.types import (
    Condition,
    ConfigurationRef,
    CustomObject,
    GraspSpec,
    JointsGrasp,
    LibraryGrasp,
    ObjectSpec,
    PlannerKind,
    RegraspPlan,
    RegraspRequest,
    ValidateRequest,
)
from planner.validate.report import ValidationReport, WaypointContact

PLANNER_FROM_PB = {
    pb.PLANNER_UNSPECIFIED: PlannerKind.LINEAR,
    pb.LINEAR: PlannerKind.LINEAR,
    pb.OPTIMISED: PlannerKind.OPTIMISED,
    pb.JOINT_LINEAR: PlannerKind.JOINT_LINEAR,
}
PLANNER_TO_PB = {
    PlannerKind.LINEAR: pb.LINEAR,
    PlannerKind.OPTIMISED: pb.OPTIMISED,
    PlannerKind.JOINT_LINEAR: pb.JOINT_LINEAR,
}
SHAPE_TO_PB = {"ball": pb.BALL, "cylinder": pb.CYLINDER, "box": pb.BOX}
SHAPE_FROM_PB = {v: k for k, v in SHAPE_TO_PB.items()}


def grasp_from_pb(msg: pb.GraspSpec, present: bool) -> GraspSpec | None:
    kind = msg.WhichOneof("grasp") if present else None
    if kind == "joints":
        return JointsGrasp(tuple(msg.joints.positions_deg))
    if kind == "library_grasp":
        return LibraryGrasp(msg.library_grasp)
    return None


def object_from_pb(msg: pb.ObjectSpec, present: bool) -> ObjectSpec | None:
    kind = msg.WhichOneof("object") if present else None
    if kind == "configuration_id":
        return ConfigurationRef(msg.configuration_id)
    if kind == "custom":
        c = msg.custom
        if c.shape not in SHAPE_FROM_PB:
            raise InvalidRequest("object.custom.shape", f"give one of {', '.join(s.upper() for s in SHAPE_TO_PB)}")
        return CustomObject(
            shape=SHAPE_FROM_PB[c.shape],
            dimensions_mm=tuple(c.dimensions_mm),
            size_label=c.size_label,
            material=c.material,
            opposition_width_mm=c.opposition_width_mm,
        )
    return None


def request_from_pb(msg: pb.PlanRegraspRequest) -> RegraspRequest:
    if msg.planner not in PLANNER_FROM_PB:
        raise InvalidRequest("planner", f"unknown planner enum value {msg.planner}")
    return RegraspRequest(
        hand=msg.hand,
        initial=grasp_from_pb(msg.initial, msg.HasField("initial")),
        target=grasp_from_pb(msg.target, msg.HasField("target")),
        object=object_from_pb(msg.object, msg.HasField("object")),
        planner=PLANNER_FROM_PB[msg.planner],
        steps=msg.steps,
        size_offset=msg.size_offset if msg.HasField("size_offset") else None,
        validate=msg.validate,
        model=msg.model,
        runs=msg.runs,
        seed=msg.seed,
        weights=weights_from_pb(msg.weights) if msg.HasField("weights") else None,
        solver=SOLVER_FROM_PB.get(msg.solver, str(msg.solver)),
    )


SOLVER_FROM_PB = {pb.SOLVER_UNSPECIFIED: "osqp", pb.OSQP: "osqp", pb.IPOPT: "ipopt"}


def weights_from_pb(msg: pb.OptimiserWeights):
    from dataclasses import fields

    from planner.optimise import OptimiserWeights

    given = {f.name: getattr(msg, f.name) for f in fields(OptimiserWeights) if msg.HasField(f.name)}
    return OptimiserWeights(**given)


def solver_to_pb(report) -> pb.SolverReport:
    return pb.SolverReport(
        method=report.method, status=report.status, iterations=report.iterations, converged=report.converged,
        fell_back_to_linear=report.fell_back_to_linear, cost_before=report.cost_before, cost_after=report.cost_after,
        solve_ms=report.solve_ms, min_finger_object_distance_mm=report.min_finger_object_distance_mm,
        min_finger_finger_distance_mm=report.min_finger_finger_distance_mm, message=report.message,
    )


def validate_request_from_pb(msg: pb.ValidateTrajectoryRequest) -> ValidateRequest:
    return ValidateRequest(
        hand=msg.hand,
        object=object_from_pb(msg.object, msg.HasField("object")),
        waypoints=tuple(tuple(w.positions_deg) for w in msg.waypoints),
        runs=msg.runs,
        seed=msg.seed,
    )


def _contact_to_pb(c: WaypointContact) -> pb.WaypointContact:
    return pb.WaypointContact(
        step=c.step, fingers_in_contact=list(c.fingers_in_contact), n_contacts=c.n_contacts,
        normal_force_n=c.normal_force_n, displacement_mm=c.displacement_mm, rotation_deg=c.rotation_deg,
        max_displacement_mm=c.max_displacement_mm,
    )


def validation_to_pb(report: ValidationReport) -> pb.ValidationReport:
    failing = [r for r in report.run_reports if not r.held]
    shown = min(failing, key=lambda r: r.first_failing_step) if failing else report.run_reports[0]
    p = report.precheck
    return pb.ValidationReport(
        runs=report.runs,
        held_runs=report.held_runs,
        success=report.success,
        first_failing_step=report.first_failing_step,
        failure_reason=report.failure_reason,
        grip_margin_n=report.grip_margin_n,
        waypoints=[_contact_to_pb(c) for c in shown.waypoints],
        run_reports=[
            pb.RunReport(
                held=r.held, first_failing_step=r.first_failing_step, failure_reason=r.failure_reason,
                waypoints=[_contact_to_pb(c) for c in r.waypoints], grip_margin_n=r.grip_margin_n,
                mass_kg=r.mass_kg, friction=r.friction,
            )
            for r in report.run_reports
        ],
        precheck=pb.PrecheckReport(
            min_finger_object_distance_mm=p.min_finger_object_distance_mm,
            min_finger_finger_distance_mm=p.min_finger_finger_distance_mm,
            penetrating_steps=list(p.penetrating_steps),
            colliding_steps=list(p.colliding_steps),
        ),
        sim_ms=report.sim_ms,
    )


def condition_to_pb(condition: Condition) -> pb.Condition:
    return pb.Condition(size_label=condition.size_label, shape=SHAPE_TO_PB.get(condition.shape, pb.SHAPE_UNSPECIFIED))


def plan_to_pb(plan: RegraspPlan) -> pb.PlanRegraspResponse:
    m = plan.metrics
    waypoints = [
        pb.Waypoint(
            positions_deg=plan.positions_deg[i].tolist(),
            latent=[] if plan.latent is None else plan.latent[i].tolist(),
        )
        for i in range(len(plan.positions_deg))
    ]
    return pb.PlanRegraspResponse(
        waypoints=waypoints,
        metrics=pb.PlanMetrics(
            max_joint_jump_deg=m.max_joint_jump_deg,
            mean_joint_jump_deg=m.mean_joint_jump_deg,
            initial_error_deg=m.initial_error_deg,
            target_error_deg=m.target_error_deg,
            aperture_deviation_mm=m.aperture_deviation_mm,
            max_limit_excess_deg=m.max_limit_excess_deg,
        ),
        planner=PLANNER_TO_PB[plan.planner],
        model=plan.model,
        encode_condition=condition_to_pb(plan.condition),
        decode_condition=condition_to_pb(plan.decode_condition),
        plan_ms=plan.plan_ms,
        validation=None if plan.validation is None else validation_to_pb(plan.validation),
        solver=None if plan.solver is None else solver_to_pb(plan.solver),
    )


def hand_description_to_pb(ctx: HandContext, planners: tuple[PlannerKind, ...]) -> pb.HandDescription:
    hand = ctx.hand
    return pb.HandDescription(
        hand=hand.name,
        description=hand.description,
        motors=[pb.Motor(name=m.name, min_deg=m.min_deg, max_deg=m.max_deg) for m in hand.motors],
        limit_tolerance_deg=hand.limit_tolerance_deg,
        fingertips=list(hand.kinematics.fingertip_names),
        grasp_types=list(hand.grasp_types.values()),
        objects=[
            pb.ObjectConfiguration(
                id=c.id,
                name=c.name,
                shape=SHAPE_TO_PB[c.shape],
                dimensions_mm=list(c.dimensions_mm),
                size_label=c.size_label,
                opposition_width_mm=c.opposition_width_mm,
                material=c.material,
                in_training=c.in_training,
                library_grasps=list(ctx.library.grasp_types_for(c.id)),
            )
            for c in hand.configurations.values()
        ],
        planners=[PLANNER_TO_PB[p] for p in planners],
        models=list(ctx.synergies),
        default_size_offset=hand.default_size_offset,
        size_label_min=hand.size_label_range[0],
        size_label_max=hand.size_label_range[1],
        max_steps=MAX_STEPS,
        max_runs=ctx.validator.settings.max_runs,
    )

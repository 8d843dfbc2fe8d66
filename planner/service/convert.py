"""Message <-> dataclass conversion. No planning here."""

from __future__ import annotations

import dataclasses

from planner.compiled import backend
from planner.planning.context import HandContext
from planner.planning.spec import MAX_IPOPT_STEPS, MAX_STEPS
from planner.search import config as search_config
from planner.service.enums import PLANNER_FROM_PB, PLANNER_TO_PB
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
    OptimiserWeights,
    PlannerKind,
    RegraspPlan,
    RegraspRequest,
    RunReport,
    SEARCH_SPACES,
    SearchSettings,
    SolverReport,
    ValidateRequest,
    ValidationReport,
)
from planner.planning.recorded import Recorded, RecordedRequest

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
        step_s=msg.step_s if msg.HasField("step_s") else None,
        decoded_ends=msg.decoded_ends,
        repair=msg.repair,
        search=search_from_pb(msg.search) if msg.HasField("search") else None,
    )


def search_from_pb(msg: pb.SearchSettings) -> SearchSettings:
    # proto3 scalars: 0 / "" mean unset, as the resolver reads None
    return SearchSettings(
        space=msg.space or None, candidates=msg.candidates or None, scenes=msg.scenes or None,
        rollouts=msg.rollouts or None, timestep_s=msg.timestep_s or None,
    )


def search_limits_to_pb() -> pb.SearchLimits:
    return pb.SearchLimits(
        spaces=list(SEARCH_SPACES), default_space=search_config.DEFAULT_SPACE,
        default_candidates=search_config.CANDIDATES[0], min_candidates=search_config.CANDIDATES[1], max_candidates=search_config.CANDIDATES[2],
        default_scenes=search_config.SCENES[0], min_scenes=search_config.SCENES[1], max_scenes=search_config.SCENES[2],
        default_rollouts=search_config.ROLLOUTS[0], min_rollouts=search_config.ROLLOUTS[1], max_rollouts=search_config.ROLLOUTS[2],
        default_timestep_s=search_config.TIMESTEP_S[0], min_timestep_s=search_config.TIMESTEP_S[1], max_timestep_s=search_config.TIMESTEP_S[2],
        max_search_steps=search_config.MAX_SEARCH_STEPS, hold_s=search_config.SEARCH_HOLD_S,
        max_iteration_row_steps=search_config.MAX_ITERATION_ROW_STEPS,
    )


SOLVER_FROM_PB = {pb.SOLVER_UNSPECIFIED: "osqp", pb.OSQP: "osqp", pb.IPOPT: "ipopt"}


def weights_from_pb(msg: pb.OptimiserWeights) -> OptimiserWeights:
    given = {f.name: getattr(msg, f.name) for f in dataclasses.fields(OptimiserWeights) if msg.HasField(f.name)}
    return OptimiserWeights(**given)


def solver_to_pb(report: SolverReport) -> pb.SolverReport:
    return _message(pb.SolverReport, report)


def validate_request_from_pb(msg: pb.ValidateTrajectoryRequest) -> ValidateRequest:
    times_s = tuple(w.time_from_start_s for w in msg.waypoints)
    # proto3 cannot tell an unset double from 0: all zeros means the client gave no times (a
    # NaN is != 0, so it counts as given and is rejected by the checks).
    given = any(t != 0.0 for t in times_s)
    return ValidateRequest(
        hand=msg.hand,
        object=object_from_pb(msg.object, msg.HasField("object")),
        waypoints=tuple(tuple(w.positions_deg) for w in msg.waypoints),
        runs=msg.runs,
        seed=msg.seed,
        current_deg=tuple(msg.current.positions_deg) if msg.HasField("current") else None,
        times_s=times_s if given else None,
        step_s=msg.step_s if msg.HasField("step_s") else None,
        last_waypoint_grips=msg.last_waypoint_grips,
    )


def _message(cls, value, **overrides):
    """A message from a frozen dataclass whose field names it shares; ``overrides`` give the
    fields that need converting (nested messages). A dataclass field the message lacks raises
    rather than vanish on the wire: add it to the .proto (or convert it in ``overrides``)."""
    names = set(cls.DESCRIPTOR.fields_by_name)
    fields = {f.name for f in dataclasses.fields(value)}
    unmapped = sorted(fields - names - set(overrides))
    if unmapped:
        raise TypeError(
            f"{type(value).__name__} field(s) {', '.join(unmapped)} have no field in message "
            f"{cls.DESCRIPTOR.full_name}; add them to protos/regrasp/v1/regrasp.proto"
        )
    return cls(**{**{name: getattr(value, name) for name in fields if name not in overrides}, **overrides})


def _run_to_pb(run: RunReport) -> pb.RunReport:
    return _message(pb.RunReport, run, waypoints=[_message(pb.WaypointContact, c) for c in run.waypoints])


def validation_to_pb(report: ValidationReport) -> pb.ValidationReport:
    failing = [r for r in report.run_reports if not r.held]
    shown = min(failing, key=lambda r: r.first_failing_step) if failing else report.run_reports[0]
    return _message(
        pb.ValidationReport,
        report,
        waypoints=[_message(pb.WaypointContact, c) for c in shown.waypoints],
        run_reports=[_run_to_pb(r) for r in report.run_reports],
        precheck=_message(pb.PrecheckReport, report.precheck),
    )


def condition_to_pb(condition: Condition) -> pb.Condition:
    return pb.Condition(size_label=condition.size_label, shape=SHAPE_TO_PB.get(condition.shape, pb.SHAPE_UNSPECIFIED))


def plan_to_pb(plan: RegraspPlan) -> pb.PlanRegraspResponse:
    waypoints = [
        pb.Waypoint(
            positions_deg=plan.positions_deg[i].tolist(),
            latent=[] if plan.latent is None else plan.latent[i].tolist(),
            time_from_start_s=float(plan.times_s[i]),
        )
        for i in range(len(plan.positions_deg))
    ]
    return pb.PlanRegraspResponse(
        waypoints=waypoints,
        metrics=_message(pb.PlanMetrics, plan.metrics),
        planner=PLANNER_TO_PB[plan.planner],
        model=plan.model,
        encode_condition=condition_to_pb(plan.condition),
        decode_condition=condition_to_pb(plan.decode_condition),
        plan_ms=plan.plan_ms,
        validation=None if plan.validation is None else validation_to_pb(plan.validation),
        solver=None if plan.solver is None else solver_to_pb(plan.solver),
        repair_attempts=[_message(pb.RepairAttempt, a, planner=PLANNER_TO_PB[a.planner]) for a in plan.repair_attempts],
        search=None if plan.search is None else _message(pb.SearchReport, plan.search),
    )


def hand_description_to_pb(
    ctx: HandContext, planners: tuple[PlannerKind, ...], served_hands: tuple[str, ...]
) -> pb.HandDescription:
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
        max_runs=ctx.validation_settings.max_runs,
        max_ipopt_steps=MAX_IPOPT_STEPS,
        max_simulated_run_s=ctx.validation_settings.max_simulated_run_s,
        served_hands=list(served_hands),
        search_limits=search_limits_to_pb(),
        evaluation_backend=backend().describe(),
    )


def recording_in(convert_in):
    """``convert_in`` for a request message with ``return_recording``: the converted request,
    wrapped in RecordedRequest when the client asks for the recording (planner/planning/recorded.py)."""

    def converted(msg):
        request = convert_in(msg)
        return RecordedRequest(request) if msg.return_recording else request

    return converted


def recording_out(convert_out):
    """``convert_out`` that also accepts a Recorded result: its recording goes into the
    response's ValidationReport (recording_mcap, or recording_left_out with the reason)."""

    def converted(result):
        if not isinstance(result, Recorded):
            return convert_out(result)
        message = convert_out(result.result)
        report = message.validation if isinstance(message, pb.PlanRegraspResponse) else message
        report.recording_mcap = result.recording_mcap
        report.recording_left_out = result.left_out
        return message

    return converted

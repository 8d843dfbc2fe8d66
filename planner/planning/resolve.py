"""Check a request field by field and turn it into concrete postures and conditions.

Every rejection names the field as the proto spells it, so a gRPC client can find it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.errors import InvalidRequest
from planner.optimise import OptimiserWeights
from planner.optimise.config import METHODS
from planner.planning.context import HandContext
from planner.types import (
    Condition,
    ConfigurationRef,
    CustomObject,
    GraspSpec,
    JointsGrasp,
    LibraryGrasp,
    ObjectConfig,
    PlannerKind,
    RegraspRequest,
    ValidateRequest,
    frozen_array,
)

MAX_STEPS = 1000
DEFAULT_STEPS = 10
DEFAULT_RUNS = 3  # paper 000 ran each trajectory 3 times


@dataclass(frozen=True)
class ResolvedRequest:
    planner: PlannerKind
    model: str
    steps: int
    object: ObjectConfig
    condition: Condition
    decode_condition: Condition
    initial_deg: np.ndarray
    target_deg: np.ndarray
    validate: bool
    runs: int
    seed: int
    weights: object | None  # OptimiserWeights, checked; None unless OPTIMISED
    solver: str
    initial_type: str | None  # grasp type names when given as library grasps (they pick the opposing fingers)
    target_type: str | None


def _finite(value: float) -> bool:
    return math.isfinite(value)


def resolve_object(spec: object, ctx: HandContext) -> ObjectConfig:
    hand = ctx.hand
    if spec is None:
        raise InvalidRequest("object", "required: give configuration_id or custom")
    if isinstance(spec, ConfigurationRef):
        return hand.configuration(spec.configuration_id, "object.configuration_id")
    if isinstance(spec, CustomObject):
        if spec.shape not in hand.shapes:
            raise InvalidRequest("object.custom.shape", f"unknown shape {spec.shape!r}; valid: {', '.join(hand.shapes)}")
        if not spec.dimensions_mm or not all(_finite(d) and d > 0 for d in spec.dimensions_mm):
            raise InvalidRequest("object.custom.dimensions_mm", "need one or more finite, positive lengths in mm")
        lo, hi = hand.size_label_range
        if not (_finite(spec.size_label) and lo <= spec.size_label <= hi):
            raise InvalidRequest("object.custom.size_label", f"{spec.size_label} is outside [{lo}, {hi}]")
        if not (_finite(spec.opposition_width_mm) and spec.opposition_width_mm >= 0):
            raise InvalidRequest("object.custom.opposition_width_mm", "must be finite and >= 0 (0: the smallest dimension)")
        want = {"ball": 1, "cylinder": 2, "box": 3}[spec.shape]
        if len(spec.dimensions_mm) != want:
            raise InvalidRequest(
                "object.custom.dimensions_mm",
                f"a {spec.shape} needs {want} values (ball: diameter; cylinder: diameter, length; box: x along the opposition, y, z)",
            )
        # A custom cylinder is grasped across its diameter; x of the box is the opposition axis.
        width = spec.opposition_width_mm or spec.dimensions_mm[0]
        return ObjectConfig(
            0, "custom", spec.shape, tuple(spec.dimensions_mm), spec.material, width, spec.size_label, False,
            geometry_mm=tuple(spec.dimensions_mm),
        )
    raise InvalidRequest("object", f"unsupported object spec {type(spec).__name__}")


def check_posture(values: object, field: str, ctx: HandContext) -> np.ndarray:
    """A motor vector: right length, finite, within the limits plus the documented tolerance."""
    hand = ctx.hand
    q = np.asarray(values, dtype=np.float64)
    if q.shape != (hand.n_motors,):
        raise InvalidRequest(field, f"has {q.size} values; the {hand.name} hand has {hand.n_motors} motors ({', '.join(hand.motor_names)})")
    if not np.all(np.isfinite(q)):
        bad = [hand.motor_names[i] for i in np.flatnonzero(~np.isfinite(q))]
        raise InvalidRequest(field, f"non-finite value for {', '.join(bad)}")
    excess = hand.limit_excess_deg(q)
    worst = int(np.argmax(excess))
    if excess[worst] > hand.limit_tolerance_deg:
        m = hand.motors[worst]
        raise InvalidRequest(
            field,
            f"{m.name} = {q[worst]:.3f} deg is outside its limits [{m.min_deg}, {m.max_deg}] "
            f"by more than the tolerance of {hand.limit_tolerance_deg} deg",
        )
    return frozen_array(q)


def check_runs(runs: int, ctx: HandContext) -> int:
    limit = ctx.validation_settings.max_runs
    if runs < 0 or runs > limit:
        raise InvalidRequest("runs", f"{runs} is outside [0, {limit}] (0 means {DEFAULT_RUNS})")
    return runs or DEFAULT_RUNS


def resolve_grasp(spec: GraspSpec | None, field: str, obj: ObjectConfig, ctx: HandContext) -> np.ndarray:
    hand = ctx.hand
    if spec is None:
        raise InvalidRequest(field, "required: give joints or library_grasp")
    if isinstance(spec, LibraryGrasp):
        name_field = f"{field}.library_grasp"
        hand.grasp_type_id(spec.grasp_type, name_field)
        if obj.id == 0:
            raise InvalidRequest(name_field, "library grasps need object.configuration_id (a custom object has none)")
        return ctx.library.lookup(obj.id, spec.grasp_type, name_field).positions_deg
    if isinstance(spec, JointsGrasp):
        return check_posture(spec.positions_deg, f"{field}.joints.positions_deg", ctx)
    raise InvalidRequest(field, f"unsupported grasp spec {type(spec).__name__}")


def resolve(request: RegraspRequest, ctx: HandContext) -> ResolvedRequest:
    hand = ctx.hand
    if request.hand != hand.name:
        raise InvalidRequest("hand", f"unknown hand {request.hand!r}; this server plans for {hand.name!r}")
    if request.steps < 0 or request.steps > MAX_STEPS:
        raise InvalidRequest("steps", f"{request.steps} is outside [0, {MAX_STEPS}] (0 means {DEFAULT_STEPS})")
    steps = request.steps or DEFAULT_STEPS
    model = request.model or "cvae"
    if model not in ctx.synergies:
        raise InvalidRequest("model", f"unknown model {model!r}; valid: {', '.join(ctx.synergies)}")
    obj = resolve_object(request.object, ctx)
    initial = resolve_grasp(request.initial, "initial", obj, ctx)
    target = resolve_grasp(request.target, "target", obj, ctx)

    condition = Condition(obj.size_label, obj.shape)
    if request.planner != PlannerKind.JOINT_LINEAR and not ctx.synergies[model].conditional:
        # The size label conditions nothing in PCA, AE, VAE or a GPLVM: an offset would be a no-op.
        if request.size_offset is not None and request.size_offset != 0.0:
            raise InvalidRequest("size_offset", f"model {model!r} is not conditional; leave size_offset unset or 0")
        size_offset = 0.0
    else:
        size_offset = hand.default_size_offset if request.size_offset is None else request.size_offset
    if not _finite(size_offset):
        raise InvalidRequest("size_offset", "must be finite")
    decode_condition = condition.shifted(size_offset)
    lo, hi = hand.size_label_range
    if not lo <= decode_condition.size_label <= hi:
        raise InvalidRequest(
            "size_offset",
            f"size label {obj.size_label} + offset {size_offset} = {decode_condition.size_label} is outside [{lo}, {hi}]",
        )
    weights = None
    if request.planner == PlannerKind.OPTIMISED:
        weights = (request.weights or OptimiserWeights()).validated("weights")
        if request.solver not in METHODS:
            raise InvalidRequest("solver", f"unknown solver {request.solver!r}; valid: {', '.join(METHODS)}")
    runs = check_runs(request.runs, ctx)
    return ResolvedRequest(
        planner=request.planner,
        model=model,
        steps=steps,
        object=obj,
        condition=condition,
        decode_condition=decode_condition,
        initial_deg=initial,
        target_deg=target,
        validate=request.validate,
        runs=runs,
        seed=request.seed,
        weights=weights,
        solver=request.solver,
        initial_type=request.initial.grasp_type if isinstance(request.initial, LibraryGrasp) else None,
        target_type=request.target.grasp_type if isinstance(request.target, LibraryGrasp) else None,
    )


@dataclass(frozen=True)
class ResolvedValidation:
    object: ObjectConfig
    positions_deg: np.ndarray  # (n_waypoints, n_motors)
    runs: int
    seed: int


def resolve_validation(request: ValidateRequest, ctx: HandContext) -> ResolvedValidation:
    hand = ctx.hand
    if request.hand != hand.name:
        raise InvalidRequest("hand", f"unknown hand {request.hand!r}; this server plans for {hand.name!r}")
    obj = resolve_object(request.object, ctx)
    if not request.waypoints:
        raise InvalidRequest("waypoints", "need at least one waypoint")
    if len(request.waypoints) > MAX_STEPS + 1:
        raise InvalidRequest("waypoints", f"{len(request.waypoints)} waypoints; at most {MAX_STEPS + 1}")
    positions = np.stack(
        [check_posture(w, f"waypoints[{i}].positions_deg", ctx) for i, w in enumerate(request.waypoints)]
    )
    return ResolvedValidation(obj, frozen_array(positions), check_runs(request.runs, ctx), request.seed)

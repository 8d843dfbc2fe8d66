"""The checked request: every field of a client's request checked and defaulted here, once, and
the API's limits (the .proto and README state the same numbers).

``resolve`` turns a RegraspRequest into a ResolvedRequest, ``resolve_validation`` a
ValidateRequest into a ResolvedValidation. Both keep the user's scalars (``size_offset``,
``step_s``, ``runs``) as fields and derive the rest from them (``decode_condition``,
``times_s``, the validator's ValidationSpec) as properties, so a repair's candidate is
``dataclasses.replace(spec, ...)`` of one field, and nothing downstream checks a value again or
recovers one by arithmetic from another. Every rejection names the field as the proto spells it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.errors import InvalidRequest, quoted
from planner.planning.context import HandContext
from planner.search.config import MAX_ITERATION_ROW_STEPS, MAX_SEARCH_STEPS, SEARCH_HOLD_S, SearchConfig, resolve_search
from planner.types import (
    SOLVERS,
    Condition,
    ConfigurationRef,
    CustomObject,
    GraspSpec,
    JointsGrasp,
    LibraryGrasp,
    ObjectConfig,
    OptimiserWeights,
    PlannerKind,
    RegraspRequest,
    ValidateRequest,
    ValidationSpec,
    frozen_array,
    uniform_times_s,
)

MAX_STEPS = 1000
DEFAULT_STEPS = 10
DEFAULT_RUNS = 3  # paper 000 ran each trajectory 3 times
DEFAULT_MODEL = "cvae"
# Waypoint timing accepted from a client. 0.05 s is 25 simulator steps at the 2 ms timestep.
STEP_S_RANGE = (0.05, 5.0)
MIN_TIME_GAP_S = 0.01  # between consecutive given times: five simulator steps
MAX_TIME_S = 600.0  # the last given time
# IPOPT, the reference solver, on the symbolic NLP (planner/optimise/symbolic/): its memory is
# bounded (peak RSS 148 MB at 10 steps, 168 MB at 300, 219 MB at 1000), but one of its
# iterations takes about 0.3 s at 300 steps and 1.4 s at 1000, and a deadline is honoured only
# between iterations. Past this it is refused.
MAX_IPOPT_STEPS = 300
# The most validations one repaired request may run, the one as requested included: the
# simulation cost limit counts them all. planner/planning/repair.py keeps to it (a test checks).
MAX_REPAIR_ATTEMPTS = 9


@dataclass(frozen=True)
class ResolvedRequest:
    """A PlanRegrasp request, checked: the user's values, defaulted, and what follows from them."""

    planner: PlannerKind
    model: str
    steps: int
    object: ObjectConfig
    condition: Condition  # the object's own (encoding)
    initial_deg: np.ndarray
    target_deg: np.ndarray
    validate: bool
    runs: int
    seed: int
    weights: OptimiserWeights | None  # None unless OPTIMISED or SIMULATED (its OPTIMISED warm start)
    solver: str  # one of SOLVERS (OPTIMISED)
    step_s: float  # s between consecutive waypoints
    size_offset: float  # added to the size label when decoding (0 for a model that is not conditional)
    anchored: bool  # the plan's ends are the requested postures (not the decoded ones)
    repair: bool  # a validated plan that drops the object is replanned (planner/planning/repair.py)
    initial_type: str | None  # grasp type names when given as library grasps (they pick the opposing fingers)
    target_type: str | None
    search: SearchConfig | None = None  # SIMULATED's knobs, checked; None for the other planners

    @property
    def decode_offset(self) -> float:
        """The size offset the plan is decoded at: the request's, or 0 for JOINT_LINEAR, which decodes nothing."""
        return 0.0 if self.planner == PlannerKind.JOINT_LINEAR else self.size_offset

    @property
    def decode_condition(self) -> Condition:
        return self.condition.shifted(self.decode_offset)

    @cached_property
    def times_s(self) -> np.ndarray:
        """When each waypoint is commanded, s from the start: k * step_s, shape (steps + 1,)."""
        return uniform_times_s(self.steps + 1, self.step_s)

    def validation(self, positions_deg: np.ndarray) -> ValidationSpec:
        """What the validator simulates for the plan ``positions_deg`` (regrasp_validation)."""
        return regrasp_validation(self.object, positions_deg, self.times_s, self.initial_deg, self.runs, self.seed)


def regrasp_validation(
    obj: ObjectConfig, positions_deg: np.ndarray, times_s: np.ndarray, initial_deg: np.ndarray, runs: int, seed: int
) -> ValidationSpec:
    """How a regrasp plan is validated: from the grasp the hand holds (the requested initial
    posture, not the first waypoint: the move onto the plan is part of the verdict), the last
    waypoint gripping the object (a regrasp ends in a grasp)."""
    return ValidationSpec(obj, frozen_array(positions_deg), frozen_array(times_s), frozen_array(initial_deg), runs, seed, last_grips=True)


@dataclass(frozen=True)
class ResolvedValidation:
    """A ValidateTrajectory request, checked."""

    object: ObjectConfig
    positions_deg: np.ndarray  # (n_waypoints, n_motors)
    runs: int
    seed: int
    step_s: float  # s between waypoints where the client gave no times
    given_times_s: np.ndarray | None  # the client's waypoint times, (n_waypoints,); None: k * step_s
    current_deg: np.ndarray | None  # the posture held before waypoint 0, (n_motors,); None = waypoint 0
    last_waypoint_grips: bool = False  # the last waypoint is a grasp of the object (sizes it too)

    @cached_property
    def simulation(self) -> ValidationSpec:
        """What the validator simulates: the client's times, or k * step_s; from ``current_deg``, or waypoint 0."""
        return ValidationSpec.of(
            self.object, self.positions_deg, self.runs, self.seed, self.step_s, self.current_deg, self.given_times_s,
            self.last_waypoint_grips,
        )


def _finite(value: float) -> bool:
    return math.isfinite(value)


def check_material(material: str, field: str, ctx: HandContext) -> None:
    """A custom object's material among the hand's (robots/<hand>/materials.toml); "" means the
    validator's default. Checked here, where the field's proto name is known."""
    names = tuple(ctx.hand.materials)
    if material and names and material not in names:
        raise InvalidRequest(field, f"unknown material {quoted(material)}; valid: {', '.join(names)}")


def resolve_object(spec: object, ctx: HandContext) -> ObjectConfig:
    hand = ctx.hand
    if spec is None:
        raise InvalidRequest("object", "required: give configuration_id or custom")
    if isinstance(spec, ConfigurationRef):
        return hand.configuration(spec.configuration_id, "object.configuration_id")
    if isinstance(spec, CustomObject):
        if spec.shape not in hand.shapes:
            raise InvalidRequest("object.custom.shape", f"unknown shape {quoted(spec.shape)}; valid: {', '.join(hand.shapes)}")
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
        check_material(spec.material, "object.custom.material", ctx)
        # A custom cylinder is grasped across its diameter; x of the box is the opposition axis.
        width = spec.opposition_width_mm or spec.dimensions_mm[0]
        return ObjectConfig(
            0, "custom", spec.shape, tuple(spec.dimensions_mm), spec.material, width, spec.size_label, False,
            geometry_mm=tuple(spec.dimensions_mm),
        )
    raise InvalidRequest("object", f"unsupported object spec {type(spec).__name__}")


def check_simulatable(spec: object, obj: ObjectConfig, ctx: HandContext) -> None:
    """A custom object's dimensions within what the validator can simulate (ValidationSettings)."""
    if not isinstance(spec, CustomObject):
        return  # the data set's objects are all simulated by the tests
    settings = ctx.validation_settings
    lo, hi = settings.min_object_dimension_mm, settings.max_object_dimension_mm
    for k, d in enumerate(obj.geometry_mm):
        if not lo <= d <= hi:
            raise InvalidRequest(
                f"object.custom.dimensions_mm[{k}]", f"{d:g} mm cannot be simulated; validation takes {lo:g} to {hi:g} mm"
            )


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


def check_simulation_cost(runs: int, times_s: np.ndarray, ctx: HandContext, field: str, attempts: int = 1) -> None:
    """Refuse a validation that would simulate more than the settings' max_simulated_run_s
    (``attempts``: validations the request may run, a repair's candidates included)."""
    settings = ctx.validation_settings
    per_run_s = settings.run_seconds(float(times_s[-1]))
    total_s = attempts * runs * per_run_s
    if total_s > settings.max_simulated_run_s:
        times = f"{attempts} attempts x " if attempts > 1 else ""
        raise InvalidRequest(
            field,
            f"{times}{runs} runs x {per_run_s:.1f} s simulated each = {total_s:.0f} run-seconds, more than "
            f"the {settings.max_simulated_run_s:g} one request may ask for: fewer runs, fewer steps or a shorter step_s",
        )


def check_step_s(step_s: float | None, ctx: HandContext) -> float:
    """Seconds between waypoints: the given one within STEP_S_RANGE, or the validator's default."""
    # ctx.validation_settings is plain data: reading it does not build the (MuJoCo) validator.
    if step_s is None:
        return ctx.validation_settings.step_s
    lo, hi = STEP_S_RANGE
    if not (_finite(step_s) and lo <= step_s <= hi):
        raise InvalidRequest("step_s", f"{step_s} s is outside [{lo}, {hi}] s (unset means {ctx.validation_settings.step_s} s)")
    return float(step_s)


def check_times_s(times_s: tuple[float, ...], n_waypoints: int) -> np.ndarray:
    """A client's waypoint times: one per waypoint, finite, from >= 0, increasing by >= MIN_TIME_GAP_S, up to MAX_TIME_S."""
    if len(times_s) != n_waypoints:
        raise InvalidRequest("waypoints", f"{len(times_s)} times for {n_waypoints} waypoints")
    for k, t in enumerate(times_s):
        field = f"waypoints[{k}].time_from_start_s"
        if not _finite(t):
            raise InvalidRequest(field, f"{t} is not finite")
        if k == 0 and t < 0:
            raise InvalidRequest(field, f"{t} s is before the start (times are >= 0 s)")
        if k > 0 and not t - times_s[k - 1] >= MIN_TIME_GAP_S:
            raise InvalidRequest(
                field,
                f"{t} s is not at least {MIN_TIME_GAP_S} s after waypoints[{k - 1}] ({times_s[k - 1]} s): "
                "times must increase (all 0 = unset: then k * step_s)",
            )
        if t > MAX_TIME_S:
            raise InvalidRequest(field, f"{t} s is past the longest trajectory accepted, {MAX_TIME_S} s")
    return frozen_array(times_s)


def resolve_grasp(spec: GraspSpec | None, field: str, obj: ObjectConfig, ctx: HandContext) -> np.ndarray:
    hand = ctx.hand
    if spec is None:
        raise InvalidRequest(field, "required: give joints or library_grasp")
    if isinstance(spec, LibraryGrasp):
        name_field = f"{field}.library_grasp"
        if spec.grasp_type not in hand.grasp_types.values():
            raise InvalidRequest(
                name_field, f"unknown grasp type {quoted(spec.grasp_type)}; valid: {', '.join(hand.grasp_types.values())}"
            )
        if obj.id == 0:
            raise InvalidRequest(name_field, "library grasps need object.configuration_id (a custom object has none)")
        return ctx.library.lookup(obj.id, spec.grasp_type, name_field).positions_deg
    if isinstance(spec, JointsGrasp):
        return check_posture(spec.positions_deg, f"{field}.joints.positions_deg", ctx)
    raise InvalidRequest(field, f"unsupported grasp spec {type(spec).__name__}")


def check_size_offset(request: RegraspRequest, model: str, obj: ObjectConfig, ctx: HandContext) -> float:
    """The offset the request decodes at: its own, the hand's default when unset, 0 for a model
    the size label does not condition; the offset label within the hand's range."""
    hand = ctx.hand
    if request.planner != PlannerKind.JOINT_LINEAR and not ctx.synergies[model].conditional:
        # The size label conditions nothing in PCA, AE, VAE or a GPLVM: an offset would be a no-op.
        if request.size_offset is not None and request.size_offset != 0.0:
            raise InvalidRequest("size_offset", f"model {model!r} is not conditional; leave size_offset unset or 0")
        return 0.0
    size_offset = hand.default_size_offset if request.size_offset is None else request.size_offset
    if not _finite(size_offset):
        raise InvalidRequest("size_offset", "must be finite")
    # JOINT_LINEAR decodes nothing, but a repair may decode it (OPTIMISED instead): checked alike.
    label = obj.size_label + size_offset
    lo, hi = hand.size_label_range
    if not lo <= label <= hi:
        raise InvalidRequest("size_offset", f"size label {obj.size_label} + offset {size_offset} = {label} is outside [{lo}, {hi}]")
    return size_offset


def check_optimiser(request: RegraspRequest, steps: int) -> OptimiserWeights | None:
    """OPTIMISED's weights (the documented defaults when unset) and solver, and SIMULATED's (its
    OPTIMISED warm start); None for the other planners."""
    if request.planner not in (PlannerKind.OPTIMISED, PlannerKind.SIMULATED):
        return None
    weights = (request.weights or OptimiserWeights()).validated("weights")
    if request.solver not in SOLVERS:
        raise InvalidRequest("solver", f"unknown solver {quoted(request.solver)}; valid: {', '.join(SOLVERS)}")
    if request.solver == "ipopt" and steps > MAX_IPOPT_STEPS:
        raise InvalidRequest(
            "steps", f"{steps} steps: the IPOPT reference takes at most {MAX_IPOPT_STEPS} (one iteration takes seconds beyond); use OSQP"
        )
    return weights


def search_steps(search: SearchConfig, times_s: np.ndarray, ctx: HandContext) -> tuple[int, int]:
    """(every step a SIMULATED search may simulate, one iteration's rows x steps): each scene's close
    and settle, then each rollout's plan and its hold, at the planning timestep (planner/search/)."""
    settle_s = ctx.validation_settings.settle_seconds
    rollout_s = float(times_s[-1]) + SEARCH_HOLD_S
    total = (search.scenes * settle_s + search.rollouts * rollout_s) / search.timestep_s
    per_iteration = search.candidates * search.scenes * (settle_s + rollout_s) / search.timestep_s
    return int(round(total)), int(round(per_iteration))


def check_search_cost(search: SearchConfig, times_s: np.ndarray, ctx: HandContext) -> None:
    total, per_iteration = search_steps(search, times_s, ctx)
    if total > MAX_SEARCH_STEPS:
        raise InvalidRequest(
            "search.rollouts",
            f"{search.rollouts} rollouts of {float(times_s[-1]) + SEARCH_HOLD_S:.1f} s and {search.scenes} settles at "
            f"{search.timestep_s:g} s = {total} steps, more than the {MAX_SEARCH_STEPS} one search may simulate: fewer rollouts "
            "or steps, a shorter step_s or a coarser search.timestep_s",
        )
    if per_iteration > MAX_ITERATION_ROW_STEPS:
        raise InvalidRequest(
            "search.candidates",
            f"{search.candidates} candidates x {search.scenes} scenes x {per_iteration // (search.candidates * search.scenes)} steps "
            f"= {per_iteration} row-steps in one iteration, more than {MAX_ITERATION_ROW_STEPS}: fewer candidates or scenes, "
            "fewer steps or a coarser search.timestep_s",
        )


def check_search(request: RegraspRequest) -> SearchConfig | None:
    """SIMULATED's knobs (resolve_search); None for the other planners, which take none."""
    if request.planner != PlannerKind.SIMULATED:
        if request.search is not None:
            raise InvalidRequest("search", f"only for the SIMULATED planner, not {request.planner.name}")
        return None
    return resolve_search(request.search, "search")


def resolve(request: RegraspRequest, ctx: HandContext) -> ResolvedRequest:
    """``request`` checked on the hand of ``ctx`` (the service picks the context by request.hand)."""
    if request.steps < 0 or request.steps > MAX_STEPS:
        raise InvalidRequest("steps", f"{request.steps} is outside [0, {MAX_STEPS}] (0 means {DEFAULT_STEPS})")
    steps = request.steps or DEFAULT_STEPS
    model = request.model or DEFAULT_MODEL
    if model not in ctx.synergies:
        raise InvalidRequest("model", f"unknown model {quoted(model)}; valid: {', '.join(ctx.synergies)}")
    obj = resolve_object(request.object, ctx)
    if request.validate or request.planner == PlannerKind.SIMULATED:  # SIMULATED simulates it to plan
        check_simulatable(request.object, obj, ctx)
    initial = resolve_grasp(request.initial, "initial", obj, ctx)
    target = resolve_grasp(request.target, "target", obj, ctx)
    if request.decoded_ends and request.planner == PlannerKind.JOINT_LINEAR:
        raise InvalidRequest("decoded_ends", "JOINT_LINEAR decodes nothing: its ends are the requested postures")
    if request.decoded_ends and request.planner == PlannerKind.SIMULATED:
        raise InvalidRequest("decoded_ends", "SIMULATED searches between the requested postures: its plans are anchored")
    size_offset = check_size_offset(request, model, obj, ctx)
    weights = check_optimiser(request, steps)
    search = check_search(request)
    runs = check_runs(request.runs, ctx)
    if request.repair and not request.validate:
        raise InvalidRequest("repair", "repairs what validation finds: set validate too")
    resolved = ResolvedRequest(
        planner=request.planner,
        model=model,
        steps=steps,
        object=obj,
        condition=Condition(obj.size_label, obj.shape),
        initial_deg=initial,
        target_deg=target,
        validate=request.validate,
        runs=runs,
        seed=request.seed,
        weights=weights,
        solver=request.solver,
        step_s=check_step_s(request.step_s, ctx),
        size_offset=size_offset,
        anchored=not request.decoded_ends,
        repair=request.repair,
        initial_type=request.initial.grasp_type if isinstance(request.initial, LibraryGrasp) else None,
        target_type=request.target.grasp_type if isinstance(request.target, LibraryGrasp) else None,
        search=search,
    )
    if search is not None:
        check_search_cost(search, resolved.times_s, ctx)
    if request.validate:
        check_simulation_cost(runs, resolved.times_s, ctx, "runs", MAX_REPAIR_ATTEMPTS if request.repair else 1)
    return resolved


def resolve_validation(request: ValidateRequest, ctx: HandContext) -> ResolvedValidation:
    """``request`` checked on the hand of ``ctx``."""
    obj = resolve_object(request.object, ctx)
    check_simulatable(request.object, obj, ctx)
    if not request.waypoints:
        raise InvalidRequest("waypoints", "need at least one waypoint")
    if len(request.waypoints) > MAX_STEPS + 1:
        raise InvalidRequest("waypoints", f"{len(request.waypoints)} waypoints; at most {MAX_STEPS + 1}")
    positions = np.stack(
        [check_posture(w, f"waypoints[{i}].positions_deg", ctx) for i, w in enumerate(request.waypoints)]
    )
    current = None if request.current_deg is None else check_posture(request.current_deg, "current.positions_deg", ctx)
    resolved = ResolvedValidation(
        obj,
        frozen_array(positions),
        check_runs(request.runs, ctx),
        request.seed,
        # step_s is checked even when the waypoints carry times: a wrong value is wrong either way.
        step_s=check_step_s(request.step_s, ctx),
        given_times_s=None if request.times_s is None else check_times_s(request.times_s, len(positions)),
        current_deg=current,
        last_waypoint_grips=request.last_waypoint_grips,
    )
    check_simulation_cost(resolved.runs, resolved.simulation.times_s, ctx, "runs")
    return resolved

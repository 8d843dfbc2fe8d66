"""Frozen values passed between the stages: hand -> synergy -> planner -> validator -> service.

Arrays inside frozen dataclasses are made read-only on construction so a value cannot be
changed behind the back of whoever holds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

import numpy as np
import numpy.typing as npt

from planner.errors import InvalidRequest


def frozen_array(values: npt.ArrayLike) -> np.ndarray:
    """A float64 copy of ``values`` that cannot be written to."""
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


# OPTIMISED's solvers (RegraspRequest.solver, OptimiserSettings.solver): "osqp", the SQP with one
# OSQP QP per iteration; "ipopt", the same NLP written symbolically in CasADi, the reference.
SOLVERS = ("osqp", "ipopt")


class PlannerKind(str, Enum):
    LINEAR = "linear"  # paper 000 Algorithm 1: straight line in the synergy space
    OPTIMISED = "optimised"  # latent waypoints optimised (CasADi + OSQP)
    JOINT_LINEAR = "joint_linear"  # straight line in motor space, no synergy
    SIMULATED = "simulated"  # searched with the object's dynamics in the validator's scene (planner/search/)


@dataclass(frozen=True)
class Motor:
    name: str
    min_deg: float
    max_deg: float
    role: str  # "flexion", "abduction" or "opposition" (hand.toml [[motors]] role)


@dataclass(frozen=True)
class Material:
    """An object material (robots/<hand>/materials.toml): what the validator simulates it with."""

    density_kg_m3: float
    friction: float  # MuJoCo sliding friction coefficient
    torsional_friction_m: float
    rolling_friction_m: float


@dataclass(frozen=True)
class ObjectConfig:
    """An object and the side it is grasped from (a 'configuration' of the data set)."""

    id: int  # 1..20 for the data set's configurations, 0 for a client's custom object
    name: str
    shape: str  # "ball" | "cylinder" | "box"
    dimensions_mm: tuple[float, ...]
    material: str
    opposition_width_mm: float
    size_label: float
    in_training: bool
    # The shape in the grasp frame (x = opposition axis): ball [diameter]; cylinder
    # [diameter, length]; box [x, y, z]. See robots/<hand>/objects.toml.
    geometry_mm: tuple[float, ...] = ()
    opposition_along_axis: bool = False  # cylinders: a "top" grasp opposes along the axis


@dataclass(frozen=True)
class Condition:
    """The CVAE's conditioning variable c = (size label, one-hot shape)."""

    size_label: float
    shape: str

    def vector(self, shapes: tuple[str, ...]) -> np.ndarray:
        """c as the model sees it: shape (1 + len(shapes),)."""
        one_hot = [1.0 if s == self.shape else 0.0 for s in shapes]
        return np.array([self.size_label, *one_hot], dtype=np.float64)

    def shifted(self, size_offset: float) -> "Condition":
        return Condition(size_label=self.size_label + size_offset, shape=self.shape)


@dataclass(frozen=True)
class JointsGrasp:
    """A posture given as motor angles, in the hand's motor order."""

    positions_deg: tuple[float, ...]


@dataclass(frozen=True)
class LibraryGrasp:
    """A grasp type name (e.g. "tripod") looked up in the grasp library on the request's object."""

    grasp_type: str


GraspSpec = JointsGrasp | LibraryGrasp


@dataclass(frozen=True)
class ConfigurationRef:
    configuration_id: int


@dataclass(frozen=True)
class CustomObject:
    shape: str
    dimensions_mm: tuple[float, ...]
    size_label: float
    material: str = ""
    opposition_width_mm: float = 0.0


ObjectSpec = ConfigurationRef | CustomObject


# Units of the weights: the cost is a sum of squared residuals, each in its own unit, so a weight
# is "cost per unit squared" of its term (per deg², mm² or latent unit²). The defaults were chosen
# on the paper-protocol benchmark (python -m planner.bench.optimise): with them the jump terms and
# the aperture term of a typical straight line are of the same order (about 1e3 each), and the
# prior and collision terms act as guards (about 1e1-1e2). Aperture 4 -> 10 took the median
# aperture deviation from 0.50x to 0.32x the straight line's at the same max-jump ratio (0.56x).
# The largest weight accepted: 1e5 times the largest default, ample to make one term dominate.
# Beyond it the QP's matrices lose the other terms to rounding, and near 1e308 their entries
# overflow to inf and OSQP's setup fails.
MAX_WEIGHT = 1e6


@dataclass(frozen=True)
class OptimiserWeights:
    """Weights of the latent-waypoint objective; every one in [0, MAX_WEIGHT] (0 switches a term off).

    joint_jump: per deg² of sum_i ||q_{i+1} - q_i||² (all N jumps).
    max_jump:   per deg² of max_i ||q_{i+1} - q_i||², through a slack s >= every squared jump,
                so no single step dominates; 0 drops the slack and its constraints.
    aperture:   per mm² of sum over interior waypoints and opposing fingers of (D - D*)², D the
                thumb-to-fingertip distance, D* its linear blend between the endpoints' values.
    prior:      per latent unit² of sum over interior waypoints of ||z_i||² (the N(0, I) prior's
                negative log density up to a factor 2): keeps waypoints where the CVAE saw data.
    collision:  per mm² of sum of squared penetrations deeper than the endpoints' own (finger-
                object and finger-finger; see collision_thresholds_mm in planner/optimise/problem.py for why "deeper").
    grip:       per mm² of sum over interior waypoints and holding fingers (the thumb and its
                opposing fingers of either grasp) of how far the finger is from the object beyond
                the straight blend of its end distances plus settings.grip_band_mm (0 inside).
                Off (0) by default: measured in report/measurements.md.
    """

    joint_jump: float = 1.0
    max_jump: float = 2.0
    aperture: float = 10.0
    prior: float = 10.0
    collision: float = 2.0
    grip: float = 0.0

    def validated(self, field_prefix: str = "weights") -> "OptimiserWeights":
        """self, or InvalidRequest naming the first weight that is negative, not finite or above MAX_WEIGHT."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidRequest(f"{field_prefix}.{f.name}", f"must be a number, got {type(value).__name__}")
            if not (math.isfinite(value) and 0 <= value <= MAX_WEIGHT):
                raise InvalidRequest(f"{field_prefix}.{f.name}", f"must be in [0, {MAX_WEIGHT:g}], got {value}")
        return self


# Where SIMULATED searches: offsets of the synergy path's latent points at a few knots, or of the
# joint-space line's motors (planner/search/paths.py).
SEARCH_SPACES = ("synergy", "joint")


@dataclass(frozen=True)
class SearchSettings:
    """SIMULATED's knobs; None takes the documented default (planner/search/config.py), and the
    ranges are checked where the request is (planner/planning/spec.py)."""

    space: str | None = None  # one of SEARCH_SPACES (None: "joint")
    candidates: int | None = None  # plans simulated per iteration
    scenes: int | None = None  # perturbed scenes each candidate is simulated in
    rollouts: int | None = None  # the budget: candidate x scene rollouts over the whole search
    timestep_s: float | None = None  # the planning model's timestep (the validator's is 2 ms)


@dataclass(frozen=True)
class RegraspRequest:
    """What a client asks for, free of any wire format."""

    hand: str
    initial: GraspSpec | None
    target: GraspSpec | None
    object: ObjectSpec | None
    planner: PlannerKind = PlannerKind.LINEAR
    steps: int = 10
    size_offset: float | None = None  # None -> the hand's default (-0.5, paper 000)
    validate: bool = False
    model: str = "cvae"
    runs: int = 0  # validation runs; 0 -> 3
    seed: int = 0  # validation perturbation seed
    weights: OptimiserWeights | None = None  # OPTIMISED: None -> the documented defaults
    solver: str = "osqp"  # OPTIMISED: one of SOLVERS
    step_s: float | None = None  # s between consecutive waypoints; None -> the context's ValidationSettings.step_s
    decoded_ends: bool = False  # True: paper 000's unanchored plan (waypoints 0 and N decoded)
    repair: bool = False  # with validate: a plan that drops the object is replanned (planner/planning/repair.py)
    search: SearchSettings | None = None  # SIMULATED's knobs; None -> the defaults


@dataclass(frozen=True)
class ValidateRequest:
    """Simulate a client's waypoints (ValidateTrajectory)."""

    hand: str
    object: ObjectSpec | None
    waypoints: tuple[tuple[float, ...], ...]
    runs: int = 0
    seed: int = 0
    current_deg: tuple[float, ...] | None = None  # the posture held before waypoint 0; None -> waypoint 0
    # When each waypoint is commanded, s from the start of execution, one per waypoint; None ->
    # k * step_s, and step_s None -> the context's ValidationSettings.step_s.
    times_s: tuple[float, ...] | None = None
    step_s: float | None = None
    # The last waypoint is a grasp of the object (a regrasp's target, as PlanRegrasp's plans end
    # in): the simulated object is sized to reach it too (planner/validate/gripped.py).
    last_waypoint_grips: bool = False


# --- the validator's input (ValidationSpec) and results: free of MuJoCo types -----------------


@dataclass(frozen=True)
class WaypointContact:
    """The object at the end of one waypoint's window (see ValidationSettings for the windows)."""

    step: int  # waypoint index, 0 = the first waypoint
    fingers_in_contact: tuple[str, ...]  # finger names (and "palm") touching the object
    n_contacts: int  # MuJoCo contact points between the object and the hand
    normal_force_n: float  # sum of the contact normal forces on the object, N
    displacement_mm: float  # object origin relative to the palm, vs its settled pose, mm
    rotation_deg: float  # object orientation relative to the palm, vs its settled pose, deg
    max_displacement_mm: float = 0.0  # largest displacement since the settled start up to this waypoint, mm
    time_s: float = 0.0  # the waypoint's time from the start of execution, s


@dataclass(frozen=True)
class RunReport:
    """One simulated execution of the trajectory (one seeded perturbation)."""

    held: bool
    first_failing_step: int  # -1 when none
    failure_reason: str  # "" when held
    waypoints: tuple[WaypointContact, ...]
    grip_margin_n: float  # min over directions of the force the final grasp sustains; 0 if dropped
    margin_by_direction_n: tuple[float, ...] = ()  # in ValidationSettings.margin_directions order
    mass_kg: float = 0.0  # the perturbed object mass of this run
    friction: float = 0.0  # the perturbed sliding friction of this run
    # The held rule that failed first (settings.RULES), "" when held, and when (seconds from the
    # start of execution; 0.0 for "settle", the grasp held before it; -1.0 when none).
    failed_rule: str = ""
    failure_time_s: float = -1.0
    required_margin_n: float = 0.0  # the disturbance the final grasp must resist in every direction, N


@dataclass(frozen=True)
class PrecheckReport:
    """Coal distances on the kinematic model along the commanded trajectory, before simulating.

    The object sits where the validator places it for the first waypoint (fixed in the palm).
    Recorded postures close 10-56 mm tighter than the object, so finger-object penetration is
    expected where the fingers squeeze; the pre-check reports it and never gates the simulation.
    """

    min_finger_object_distance_mm: float  # negative = penetration depth
    min_finger_finger_distance_mm: float  # negative = the commanded fingers overlap
    penetrating_steps: tuple[int, ...]  # waypoints where a finger enters the object deeper than the settings' bound
    colliding_steps: tuple[int, ...] = ()  # waypoints where two fingers' capsules overlap


@dataclass(frozen=True)
class ValidationReport:
    runs: int
    held_runs: int
    success: bool  # every run held
    first_failing_step: int  # earliest failing waypoint over the runs, -1 when none
    failure_reason: str  # of the run that fails earliest; "" on success (a sentence with the numbers)
    grip_margin_n: float  # median over runs of each run's grip margin (a dropped run counts 0), N
    run_reports: tuple[RunReport, ...]
    precheck: PrecheckReport
    sim_ms: float  # wall time of the whole validation, ms
    failed_rule: str = ""  # of the run that fails earliest; "" on success
    failure_time_s: float = -1.0  # of the run that fails earliest, s from the start of execution; -1.0 on success
    # The object's extent along the opposition axis as simulated: what the held grasp encloses plus
    # a squeeze, narrowed or widened from its nominal width (planner/validate/gripped.py).
    simulated_width_mm: float = 0.0


@dataclass(frozen=True)
class ValidationSpec:
    """What the validator simulates, every value checked and defaulted (planner/planning/spec.py)."""

    object: ObjectConfig
    positions_deg: np.ndarray  # the waypoints, shape (n_waypoints, n_motors)
    times_s: np.ndarray  # when each waypoint is commanded, s from the start of execution, shape (n_waypoints,)
    current_deg: np.ndarray  # the posture the hand holds the object in before waypoint 0, shape (n_motors,)
    runs: int  # perturbed executions
    seed: int  # of the perturbations: the same (seed, run) is the same perturbation
    # The last waypoint is a grasp of the object (a regrasp's target): the object is sized to
    # reach it too (planner/validate/gripped.py); False: the grasp held now alone sizes it.
    last_grips: bool = False

    @classmethod
    def of(
        cls,
        obj: ObjectConfig,
        positions_deg: npt.ArrayLike,
        runs: int,
        seed: int,
        step_s: float,
        current_deg: npt.ArrayLike | None = None,
        times_s: npt.ArrayLike | None = None,
        last_grips: bool = False,
    ) -> "ValidationSpec":
        """A spec from its parts: the hand holds waypoint 0 when ``current_deg`` is None, the
        waypoints come ``step_s`` apart when ``times_s`` is None. Nothing is checked here: a
        client's request is checked in planner/planning/spec.py, which builds its spec with this."""
        positions = frozen_array(np.atleast_2d(positions_deg))
        held = positions[0] if current_deg is None else frozen_array(current_deg)
        times = uniform_times_s(len(positions), step_s) if times_s is None else frozen_array(times_s)
        return cls(obj, positions, times, held, runs, seed, last_grips)


def uniform_times_s(n_waypoints: int, step_s: float) -> np.ndarray:
    """k * step_s for k = 0 .. n_waypoints - 1: waypoint 0 at the start. Shape (n_waypoints,)."""
    return frozen_array(np.arange(n_waypoints) * step_s)


# --- the optimiser's and the repair's results --------------------------------------------------


@dataclass(frozen=True)
class SolverReport:
    """What the solver did; cost dicts have one entry per term (OptimiserWeights names) and "total"."""

    method: str
    # converged | max_iterations | cancelled | no_improvement | failed. "failed": OSQP returned a
    # status other than solved, or IPOPT did not succeed; the plan is then the straight line
    # unless the SQP had already accepted decreasing steps (fell_back_to_linear tells which).
    status: str
    iterations: int
    converged: bool
    fell_back_to_linear: bool  # True: positions are the straight line (Algorithm 1)
    cost_before: dict[str, float]  # the straight line's
    cost_after: dict[str, float]  # the returned plan's
    solve_ms: float
    min_finger_object_distance_mm: float  # along the returned plan; +inf when the object has no geometry
    min_finger_finger_distance_mm: float  # over settings.finger_pairs along the returned plan
    accepted_steps: int = 0
    message: str = ""


@dataclass(frozen=True)
class RepairAttempt:
    """One candidate a repair tried, with its verdict (planner/planning/repair.py)."""

    change: str  # what differs from the request ("as requested", "size offset -0.75", ...)
    planner: PlannerKind
    size_offset: float  # the size-label offset the plan was decoded at (0 for JOINT_LINEAR, which decodes nothing)
    grip_weight: float  # OPTIMISED's grip term; 0 for the other planners
    step_s: float  # s between waypoints
    held_runs: int
    runs: int
    failed_rule: str  # of the run that failed earliest; "" when every run held
    grip_margin_n: float
    chosen: bool = False


@dataclass(frozen=True)
class PlanMetrics:
    """Per-plan figures; definitions in planner/planning/metrics.py."""

    max_joint_jump_deg: float  # over every commanded move: from the held grasp to waypoint 0, then each step
    mean_joint_jump_deg: float  # over the plan's steps
    initial_error_deg: float  # first waypoint vs requested initial posture, L2 over motors (0 when anchored)
    target_error_deg: float  # last waypoint vs requested target posture, L2 over motors (0 when anchored)
    aperture_deviation_mm: float
    max_limit_excess_deg: float  # how far any waypoint goes past a motor limit (0 when inside)
    start_jump_deg: float = 0.0  # the first command's move from the held grasp (the requested initial), L2


@dataclass(frozen=True)
class SearchReport:
    """What SIMULATED's search did (planner/search/simulated.py). Its scenes are perturbations of
    the request's seed with run indices first_scene_run.., disjoint from the validation's 0..runs-1,
    so the held estimate here and the response's validation are independent."""

    space: str  # "synergy" or "joint"
    status: str  # "budget" (spent), "deadline" (stopped to answer in time), "stopped" (cancelled: the plan then raises), "settle" (no scene held the grasp held now: nothing to search)
    iterations: int
    rollouts: int  # candidate x scene rollouts simulated
    candidates: int  # plans scored, the warm starts included
    scenes: int  # perturbed scenes each candidate was simulated in
    first_scene_run: int
    timestep_s: float  # the planning model's
    chosen: str  # which plan won: "warm start linear", "warm start joint_linear", "warm start optimised" or "iteration K"
    cost: float  # its search cost (mean over scenes; lower is better)
    held_scenes: int  # scenes in which it held, by the held rule without the grip-margin ramps, at the planning timestep
    warm_costs: dict[str, float]  # each warm start's cost
    warm_held_scenes: dict[str, int]  # and its held scenes
    search_ms: float
    simulated_s: float  # simulated seconds over every settle and rollout


@dataclass(frozen=True)
class RegraspPlan:
    """A trajectory of ``steps + 1`` waypoints including both ends."""

    planner: PlannerKind
    model: str
    positions_deg: np.ndarray  # shape (steps + 1, n_motors)
    times_s: np.ndarray  # when each waypoint is commanded, s from the start: k * step_s, shape (steps + 1,)
    latent: np.ndarray | None  # shape (steps + 1, latent_dim); None for JOINT_LINEAR
    initial_deg: np.ndarray  # the requested initial posture, shape (n_motors,)
    target_deg: np.ndarray  # the requested target posture, shape (n_motors,)
    object: ObjectConfig
    condition: Condition  # the object's condition (encoding)
    decode_condition: Condition  # after the size offset (decoding)
    metrics: PlanMetrics
    solver: SolverReport | None = None  # OPTIMISED only
    plan_ms: float = 0.0
    validation: ValidationReport | None = None
    repair_attempts: tuple[RepairAttempt, ...] = ()  # every candidate tried (planner/planning/repair.py); () without repair
    search: SearchReport | None = None  # SIMULATED only

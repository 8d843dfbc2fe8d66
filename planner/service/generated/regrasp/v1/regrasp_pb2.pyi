from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Planner(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    PLANNER_UNSPECIFIED: _ClassVar[Planner]
    LINEAR: _ClassVar[Planner]
    OPTIMISED: _ClassVar[Planner]
    JOINT_LINEAR: _ClassVar[Planner]
    SIMULATED: _ClassVar[Planner]

class Shape(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SHAPE_UNSPECIFIED: _ClassVar[Shape]
    BALL: _ClassVar[Shape]
    CYLINDER: _ClassVar[Shape]
    BOX: _ClassVar[Shape]

class Solver(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SOLVER_UNSPECIFIED: _ClassVar[Solver]
    OSQP: _ClassVar[Solver]
    IPOPT: _ClassVar[Solver]
PLANNER_UNSPECIFIED: Planner
LINEAR: Planner
OPTIMISED: Planner
JOINT_LINEAR: Planner
SIMULATED: Planner
SHAPE_UNSPECIFIED: Shape
BALL: Shape
CYLINDER: Shape
BOX: Shape
SOLVER_UNSPECIFIED: Solver
OSQP: Solver
IPOPT: Solver

class JointPositions(_message.Message):
    __slots__ = ("positions_deg",)
    POSITIONS_DEG_FIELD_NUMBER: _ClassVar[int]
    positions_deg: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, positions_deg: _Optional[_Iterable[float]] = ...) -> None: ...

class GraspSpec(_message.Message):
    __slots__ = ("joints", "library_grasp")
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_GRASP_FIELD_NUMBER: _ClassVar[int]
    joints: JointPositions
    library_grasp: str
    def __init__(self, joints: _Optional[_Union[JointPositions, _Mapping]] = ..., library_grasp: _Optional[str] = ...) -> None: ...

class CustomObject(_message.Message):
    __slots__ = ("shape", "dimensions_mm", "size_label", "material", "opposition_width_mm")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DIMENSIONS_MM_FIELD_NUMBER: _ClassVar[int]
    SIZE_LABEL_FIELD_NUMBER: _ClassVar[int]
    MATERIAL_FIELD_NUMBER: _ClassVar[int]
    OPPOSITION_WIDTH_MM_FIELD_NUMBER: _ClassVar[int]
    shape: Shape
    dimensions_mm: _containers.RepeatedScalarFieldContainer[float]
    size_label: float
    material: str
    opposition_width_mm: float
    def __init__(self, shape: _Optional[_Union[Shape, str]] = ..., dimensions_mm: _Optional[_Iterable[float]] = ..., size_label: _Optional[float] = ..., material: _Optional[str] = ..., opposition_width_mm: _Optional[float] = ...) -> None: ...

class ObjectSpec(_message.Message):
    __slots__ = ("configuration_id", "custom")
    CONFIGURATION_ID_FIELD_NUMBER: _ClassVar[int]
    CUSTOM_FIELD_NUMBER: _ClassVar[int]
    configuration_id: int
    custom: CustomObject
    def __init__(self, configuration_id: _Optional[int] = ..., custom: _Optional[_Union[CustomObject, _Mapping]] = ...) -> None: ...

class PlanRegraspRequest(_message.Message):
    __slots__ = ("hand", "initial", "target", "object", "planner", "steps", "size_offset", "validate", "model", "runs", "seed", "weights", "solver", "step_s", "decoded_ends", "repair", "return_recording", "search")
    HAND_FIELD_NUMBER: _ClassVar[int]
    INITIAL_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    PLANNER_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    SIZE_OFFSET_FIELD_NUMBER: _ClassVar[int]
    VALIDATE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    WEIGHTS_FIELD_NUMBER: _ClassVar[int]
    SOLVER_FIELD_NUMBER: _ClassVar[int]
    STEP_S_FIELD_NUMBER: _ClassVar[int]
    DECODED_ENDS_FIELD_NUMBER: _ClassVar[int]
    REPAIR_FIELD_NUMBER: _ClassVar[int]
    RETURN_RECORDING_FIELD_NUMBER: _ClassVar[int]
    SEARCH_FIELD_NUMBER: _ClassVar[int]
    hand: str
    initial: GraspSpec
    target: GraspSpec
    object: ObjectSpec
    planner: Planner
    steps: int
    size_offset: float
    validate: bool
    model: str
    runs: int
    seed: int
    weights: OptimiserWeights
    solver: Solver
    step_s: float
    decoded_ends: bool
    repair: bool
    return_recording: bool
    search: SearchSettings
    def __init__(self, hand: _Optional[str] = ..., initial: _Optional[_Union[GraspSpec, _Mapping]] = ..., target: _Optional[_Union[GraspSpec, _Mapping]] = ..., object: _Optional[_Union[ObjectSpec, _Mapping]] = ..., planner: _Optional[_Union[Planner, str]] = ..., steps: _Optional[int] = ..., size_offset: _Optional[float] = ..., validate: _Optional[bool] = ..., model: _Optional[str] = ..., runs: _Optional[int] = ..., seed: _Optional[int] = ..., weights: _Optional[_Union[OptimiserWeights, _Mapping]] = ..., solver: _Optional[_Union[Solver, str]] = ..., step_s: _Optional[float] = ..., decoded_ends: _Optional[bool] = ..., repair: _Optional[bool] = ..., return_recording: _Optional[bool] = ..., search: _Optional[_Union[SearchSettings, _Mapping]] = ...) -> None: ...

class SearchSettings(_message.Message):
    __slots__ = ("space", "candidates", "scenes", "rollouts", "timestep_s")
    SPACE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    SCENES_FIELD_NUMBER: _ClassVar[int]
    ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    TIMESTEP_S_FIELD_NUMBER: _ClassVar[int]
    space: str
    candidates: int
    scenes: int
    rollouts: int
    timestep_s: float
    def __init__(self, space: _Optional[str] = ..., candidates: _Optional[int] = ..., scenes: _Optional[int] = ..., rollouts: _Optional[int] = ..., timestep_s: _Optional[float] = ...) -> None: ...

class SearchReport(_message.Message):
    __slots__ = ("space", "status", "iterations", "rollouts", "candidates", "scenes", "first_scene_run", "timestep_s", "chosen", "cost", "held_scenes", "warm_costs", "warm_held_scenes", "search_ms", "simulated_s")
    class WarmCostsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class WarmHeldScenesEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    SPACE_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    SCENES_FIELD_NUMBER: _ClassVar[int]
    FIRST_SCENE_RUN_FIELD_NUMBER: _ClassVar[int]
    TIMESTEP_S_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_FIELD_NUMBER: _ClassVar[int]
    COST_FIELD_NUMBER: _ClassVar[int]
    HELD_SCENES_FIELD_NUMBER: _ClassVar[int]
    WARM_COSTS_FIELD_NUMBER: _ClassVar[int]
    WARM_HELD_SCENES_FIELD_NUMBER: _ClassVar[int]
    SEARCH_MS_FIELD_NUMBER: _ClassVar[int]
    SIMULATED_S_FIELD_NUMBER: _ClassVar[int]
    space: str
    status: str
    iterations: int
    rollouts: int
    candidates: int
    scenes: int
    first_scene_run: int
    timestep_s: float
    chosen: str
    cost: float
    held_scenes: int
    warm_costs: _containers.ScalarMap[str, float]
    warm_held_scenes: _containers.ScalarMap[str, int]
    search_ms: float
    simulated_s: float
    def __init__(self, space: _Optional[str] = ..., status: _Optional[str] = ..., iterations: _Optional[int] = ..., rollouts: _Optional[int] = ..., candidates: _Optional[int] = ..., scenes: _Optional[int] = ..., first_scene_run: _Optional[int] = ..., timestep_s: _Optional[float] = ..., chosen: _Optional[str] = ..., cost: _Optional[float] = ..., held_scenes: _Optional[int] = ..., warm_costs: _Optional[_Mapping[str, float]] = ..., warm_held_scenes: _Optional[_Mapping[str, int]] = ..., search_ms: _Optional[float] = ..., simulated_s: _Optional[float] = ...) -> None: ...

class SearchLimits(_message.Message):
    __slots__ = ("spaces", "default_space", "default_candidates", "min_candidates", "max_candidates", "default_scenes", "min_scenes", "max_scenes", "default_rollouts", "min_rollouts", "max_rollouts", "default_timestep_s", "min_timestep_s", "max_timestep_s", "max_search_steps", "hold_s", "max_iteration_row_steps")
    SPACES_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_SPACE_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    MIN_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    MAX_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_SCENES_FIELD_NUMBER: _ClassVar[int]
    MIN_SCENES_FIELD_NUMBER: _ClassVar[int]
    MAX_SCENES_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    MIN_ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    MAX_ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_TIMESTEP_S_FIELD_NUMBER: _ClassVar[int]
    MIN_TIMESTEP_S_FIELD_NUMBER: _ClassVar[int]
    MAX_TIMESTEP_S_FIELD_NUMBER: _ClassVar[int]
    MAX_SEARCH_STEPS_FIELD_NUMBER: _ClassVar[int]
    HOLD_S_FIELD_NUMBER: _ClassVar[int]
    MAX_ITERATION_ROW_STEPS_FIELD_NUMBER: _ClassVar[int]
    spaces: _containers.RepeatedScalarFieldContainer[str]
    default_space: str
    default_candidates: int
    min_candidates: int
    max_candidates: int
    default_scenes: int
    min_scenes: int
    max_scenes: int
    default_rollouts: int
    min_rollouts: int
    max_rollouts: int
    default_timestep_s: float
    min_timestep_s: float
    max_timestep_s: float
    max_search_steps: int
    hold_s: float
    max_iteration_row_steps: int
    def __init__(self, spaces: _Optional[_Iterable[str]] = ..., default_space: _Optional[str] = ..., default_candidates: _Optional[int] = ..., min_candidates: _Optional[int] = ..., max_candidates: _Optional[int] = ..., default_scenes: _Optional[int] = ..., min_scenes: _Optional[int] = ..., max_scenes: _Optional[int] = ..., default_rollouts: _Optional[int] = ..., min_rollouts: _Optional[int] = ..., max_rollouts: _Optional[int] = ..., default_timestep_s: _Optional[float] = ..., min_timestep_s: _Optional[float] = ..., max_timestep_s: _Optional[float] = ..., max_search_steps: _Optional[int] = ..., hold_s: _Optional[float] = ..., max_iteration_row_steps: _Optional[int] = ...) -> None: ...

class OptimiserWeights(_message.Message):
    __slots__ = ("joint_jump", "max_jump", "aperture", "prior", "collision", "grip")
    JOINT_JUMP_FIELD_NUMBER: _ClassVar[int]
    MAX_JUMP_FIELD_NUMBER: _ClassVar[int]
    APERTURE_FIELD_NUMBER: _ClassVar[int]
    PRIOR_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FIELD_NUMBER: _ClassVar[int]
    GRIP_FIELD_NUMBER: _ClassVar[int]
    joint_jump: float
    max_jump: float
    aperture: float
    prior: float
    collision: float
    grip: float
    def __init__(self, joint_jump: _Optional[float] = ..., max_jump: _Optional[float] = ..., aperture: _Optional[float] = ..., prior: _Optional[float] = ..., collision: _Optional[float] = ..., grip: _Optional[float] = ...) -> None: ...

class SolverReport(_message.Message):
    __slots__ = ("method", "status", "iterations", "converged", "fell_back_to_linear", "cost_before", "cost_after", "solve_ms", "min_finger_object_distance_mm", "min_finger_finger_distance_mm", "message", "accepted_steps")
    class CostBeforeEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class CostAfterEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    METHOD_FIELD_NUMBER: _ClassVar[int]
    STATUS_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    CONVERGED_FIELD_NUMBER: _ClassVar[int]
    FELL_BACK_TO_LINEAR_FIELD_NUMBER: _ClassVar[int]
    COST_BEFORE_FIELD_NUMBER: _ClassVar[int]
    COST_AFTER_FIELD_NUMBER: _ClassVar[int]
    SOLVE_MS_FIELD_NUMBER: _ClassVar[int]
    MIN_FINGER_OBJECT_DISTANCE_MM_FIELD_NUMBER: _ClassVar[int]
    MIN_FINGER_FINGER_DISTANCE_MM_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_STEPS_FIELD_NUMBER: _ClassVar[int]
    method: str
    status: str
    iterations: int
    converged: bool
    fell_back_to_linear: bool
    cost_before: _containers.ScalarMap[str, float]
    cost_after: _containers.ScalarMap[str, float]
    solve_ms: float
    min_finger_object_distance_mm: float
    min_finger_finger_distance_mm: float
    message: str
    accepted_steps: int
    def __init__(self, method: _Optional[str] = ..., status: _Optional[str] = ..., iterations: _Optional[int] = ..., converged: _Optional[bool] = ..., fell_back_to_linear: _Optional[bool] = ..., cost_before: _Optional[_Mapping[str, float]] = ..., cost_after: _Optional[_Mapping[str, float]] = ..., solve_ms: _Optional[float] = ..., min_finger_object_distance_mm: _Optional[float] = ..., min_finger_finger_distance_mm: _Optional[float] = ..., message: _Optional[str] = ..., accepted_steps: _Optional[int] = ...) -> None: ...

class Waypoint(_message.Message):
    __slots__ = ("positions_deg", "latent", "time_from_start_s")
    POSITIONS_DEG_FIELD_NUMBER: _ClassVar[int]
    LATENT_FIELD_NUMBER: _ClassVar[int]
    TIME_FROM_START_S_FIELD_NUMBER: _ClassVar[int]
    positions_deg: _containers.RepeatedScalarFieldContainer[float]
    latent: _containers.RepeatedScalarFieldContainer[float]
    time_from_start_s: float
    def __init__(self, positions_deg: _Optional[_Iterable[float]] = ..., latent: _Optional[_Iterable[float]] = ..., time_from_start_s: _Optional[float] = ...) -> None: ...

class PlanMetrics(_message.Message):
    __slots__ = ("max_joint_jump_deg", "mean_joint_jump_deg", "initial_error_deg", "target_error_deg", "aperture_deviation_mm", "max_limit_excess_deg", "start_jump_deg")
    MAX_JOINT_JUMP_DEG_FIELD_NUMBER: _ClassVar[int]
    MEAN_JOINT_JUMP_DEG_FIELD_NUMBER: _ClassVar[int]
    INITIAL_ERROR_DEG_FIELD_NUMBER: _ClassVar[int]
    TARGET_ERROR_DEG_FIELD_NUMBER: _ClassVar[int]
    APERTURE_DEVIATION_MM_FIELD_NUMBER: _ClassVar[int]
    MAX_LIMIT_EXCESS_DEG_FIELD_NUMBER: _ClassVar[int]
    START_JUMP_DEG_FIELD_NUMBER: _ClassVar[int]
    max_joint_jump_deg: float
    mean_joint_jump_deg: float
    initial_error_deg: float
    target_error_deg: float
    aperture_deviation_mm: float
    max_limit_excess_deg: float
    start_jump_deg: float
    def __init__(self, max_joint_jump_deg: _Optional[float] = ..., mean_joint_jump_deg: _Optional[float] = ..., initial_error_deg: _Optional[float] = ..., target_error_deg: _Optional[float] = ..., aperture_deviation_mm: _Optional[float] = ..., max_limit_excess_deg: _Optional[float] = ..., start_jump_deg: _Optional[float] = ...) -> None: ...

class Condition(_message.Message):
    __slots__ = ("size_label", "shape")
    SIZE_LABEL_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    size_label: float
    shape: Shape
    def __init__(self, size_label: _Optional[float] = ..., shape: _Optional[_Union[Shape, str]] = ...) -> None: ...

class PlanRegraspResponse(_message.Message):
    __slots__ = ("waypoints", "metrics", "planner", "model", "encode_condition", "decode_condition", "plan_ms", "validation", "solver", "repair_attempts", "search")
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    PLANNER_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    ENCODE_CONDITION_FIELD_NUMBER: _ClassVar[int]
    DECODE_CONDITION_FIELD_NUMBER: _ClassVar[int]
    PLAN_MS_FIELD_NUMBER: _ClassVar[int]
    VALIDATION_FIELD_NUMBER: _ClassVar[int]
    SOLVER_FIELD_NUMBER: _ClassVar[int]
    REPAIR_ATTEMPTS_FIELD_NUMBER: _ClassVar[int]
    SEARCH_FIELD_NUMBER: _ClassVar[int]
    waypoints: _containers.RepeatedCompositeFieldContainer[Waypoint]
    metrics: PlanMetrics
    planner: Planner
    model: str
    encode_condition: Condition
    decode_condition: Condition
    plan_ms: float
    validation: ValidationReport
    solver: SolverReport
    repair_attempts: _containers.RepeatedCompositeFieldContainer[RepairAttempt]
    search: SearchReport
    def __init__(self, waypoints: _Optional[_Iterable[_Union[Waypoint, _Mapping]]] = ..., metrics: _Optional[_Union[PlanMetrics, _Mapping]] = ..., planner: _Optional[_Union[Planner, str]] = ..., model: _Optional[str] = ..., encode_condition: _Optional[_Union[Condition, _Mapping]] = ..., decode_condition: _Optional[_Union[Condition, _Mapping]] = ..., plan_ms: _Optional[float] = ..., validation: _Optional[_Union[ValidationReport, _Mapping]] = ..., solver: _Optional[_Union[SolverReport, _Mapping]] = ..., repair_attempts: _Optional[_Iterable[_Union[RepairAttempt, _Mapping]]] = ..., search: _Optional[_Union[SearchReport, _Mapping]] = ...) -> None: ...

class RepairAttempt(_message.Message):
    __slots__ = ("change", "planner", "size_offset", "grip_weight", "step_s", "held_runs", "runs", "failed_rule", "grip_margin_n", "chosen")
    CHANGE_FIELD_NUMBER: _ClassVar[int]
    PLANNER_FIELD_NUMBER: _ClassVar[int]
    SIZE_OFFSET_FIELD_NUMBER: _ClassVar[int]
    GRIP_WEIGHT_FIELD_NUMBER: _ClassVar[int]
    STEP_S_FIELD_NUMBER: _ClassVar[int]
    HELD_RUNS_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    FAILED_RULE_FIELD_NUMBER: _ClassVar[int]
    GRIP_MARGIN_N_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_FIELD_NUMBER: _ClassVar[int]
    change: str
    planner: Planner
    size_offset: float
    grip_weight: float
    step_s: float
    held_runs: int
    runs: int
    failed_rule: str
    grip_margin_n: float
    chosen: bool
    def __init__(self, change: _Optional[str] = ..., planner: _Optional[_Union[Planner, str]] = ..., size_offset: _Optional[float] = ..., grip_weight: _Optional[float] = ..., step_s: _Optional[float] = ..., held_runs: _Optional[int] = ..., runs: _Optional[int] = ..., failed_rule: _Optional[str] = ..., grip_margin_n: _Optional[float] = ..., chosen: _Optional[bool] = ...) -> None: ...

class WaypointContact(_message.Message):
    __slots__ = ("step", "fingers_in_contact", "n_contacts", "normal_force_n", "displacement_mm", "rotation_deg", "max_displacement_mm", "time_s")
    STEP_FIELD_NUMBER: _ClassVar[int]
    FINGERS_IN_CONTACT_FIELD_NUMBER: _ClassVar[int]
    N_CONTACTS_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    DISPLACEMENT_MM_FIELD_NUMBER: _ClassVar[int]
    ROTATION_DEG_FIELD_NUMBER: _ClassVar[int]
    MAX_DISPLACEMENT_MM_FIELD_NUMBER: _ClassVar[int]
    TIME_S_FIELD_NUMBER: _ClassVar[int]
    step: int
    fingers_in_contact: _containers.RepeatedScalarFieldContainer[str]
    n_contacts: int
    normal_force_n: float
    displacement_mm: float
    rotation_deg: float
    max_displacement_mm: float
    time_s: float
    def __init__(self, step: _Optional[int] = ..., fingers_in_contact: _Optional[_Iterable[str]] = ..., n_contacts: _Optional[int] = ..., normal_force_n: _Optional[float] = ..., displacement_mm: _Optional[float] = ..., rotation_deg: _Optional[float] = ..., max_displacement_mm: _Optional[float] = ..., time_s: _Optional[float] = ...) -> None: ...

class RunReport(_message.Message):
    __slots__ = ("held", "first_failing_step", "failure_reason", "waypoints", "grip_margin_n", "mass_kg", "friction", "margin_by_direction_n", "failed_rule", "failure_time_s", "required_margin_n")
    HELD_FIELD_NUMBER: _ClassVar[int]
    FIRST_FAILING_STEP_FIELD_NUMBER: _ClassVar[int]
    FAILURE_REASON_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    GRIP_MARGIN_N_FIELD_NUMBER: _ClassVar[int]
    MASS_KG_FIELD_NUMBER: _ClassVar[int]
    FRICTION_FIELD_NUMBER: _ClassVar[int]
    MARGIN_BY_DIRECTION_N_FIELD_NUMBER: _ClassVar[int]
    FAILED_RULE_FIELD_NUMBER: _ClassVar[int]
    FAILURE_TIME_S_FIELD_NUMBER: _ClassVar[int]
    REQUIRED_MARGIN_N_FIELD_NUMBER: _ClassVar[int]
    held: bool
    first_failing_step: int
    failure_reason: str
    waypoints: _containers.RepeatedCompositeFieldContainer[WaypointContact]
    grip_margin_n: float
    mass_kg: float
    friction: float
    margin_by_direction_n: _containers.RepeatedScalarFieldContainer[float]
    failed_rule: str
    failure_time_s: float
    required_margin_n: float
    def __init__(self, held: _Optional[bool] = ..., first_failing_step: _Optional[int] = ..., failure_reason: _Optional[str] = ..., waypoints: _Optional[_Iterable[_Union[WaypointContact, _Mapping]]] = ..., grip_margin_n: _Optional[float] = ..., mass_kg: _Optional[float] = ..., friction: _Optional[float] = ..., margin_by_direction_n: _Optional[_Iterable[float]] = ..., failed_rule: _Optional[str] = ..., failure_time_s: _Optional[float] = ..., required_margin_n: _Optional[float] = ...) -> None: ...

class PrecheckReport(_message.Message):
    __slots__ = ("min_finger_object_distance_mm", "min_finger_finger_distance_mm", "penetrating_steps", "colliding_steps")
    MIN_FINGER_OBJECT_DISTANCE_MM_FIELD_NUMBER: _ClassVar[int]
    MIN_FINGER_FINGER_DISTANCE_MM_FIELD_NUMBER: _ClassVar[int]
    PENETRATING_STEPS_FIELD_NUMBER: _ClassVar[int]
    COLLIDING_STEPS_FIELD_NUMBER: _ClassVar[int]
    min_finger_object_distance_mm: float
    min_finger_finger_distance_mm: float
    penetrating_steps: _containers.RepeatedScalarFieldContainer[int]
    colliding_steps: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, min_finger_object_distance_mm: _Optional[float] = ..., min_finger_finger_distance_mm: _Optional[float] = ..., penetrating_steps: _Optional[_Iterable[int]] = ..., colliding_steps: _Optional[_Iterable[int]] = ...) -> None: ...

class ValidationReport(_message.Message):
    __slots__ = ("runs", "held_runs", "success", "first_failing_step", "failure_reason", "grip_margin_n", "waypoints", "run_reports", "precheck", "sim_ms", "failed_rule", "failure_time_s", "simulated_width_mm", "recording_mcap", "recording_left_out")
    RUNS_FIELD_NUMBER: _ClassVar[int]
    HELD_RUNS_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    FIRST_FAILING_STEP_FIELD_NUMBER: _ClassVar[int]
    FAILURE_REASON_FIELD_NUMBER: _ClassVar[int]
    GRIP_MARGIN_N_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    RUN_REPORTS_FIELD_NUMBER: _ClassVar[int]
    PRECHECK_FIELD_NUMBER: _ClassVar[int]
    SIM_MS_FIELD_NUMBER: _ClassVar[int]
    FAILED_RULE_FIELD_NUMBER: _ClassVar[int]
    FAILURE_TIME_S_FIELD_NUMBER: _ClassVar[int]
    SIMULATED_WIDTH_MM_FIELD_NUMBER: _ClassVar[int]
    RECORDING_MCAP_FIELD_NUMBER: _ClassVar[int]
    RECORDING_LEFT_OUT_FIELD_NUMBER: _ClassVar[int]
    runs: int
    held_runs: int
    success: bool
    first_failing_step: int
    failure_reason: str
    grip_margin_n: float
    waypoints: _containers.RepeatedCompositeFieldContainer[WaypointContact]
    run_reports: _containers.RepeatedCompositeFieldContainer[RunReport]
    precheck: PrecheckReport
    sim_ms: float
    failed_rule: str
    failure_time_s: float
    simulated_width_mm: float
    recording_mcap: bytes
    recording_left_out: str
    def __init__(self, runs: _Optional[int] = ..., held_runs: _Optional[int] = ..., success: _Optional[bool] = ..., first_failing_step: _Optional[int] = ..., failure_reason: _Optional[str] = ..., grip_margin_n: _Optional[float] = ..., waypoints: _Optional[_Iterable[_Union[WaypointContact, _Mapping]]] = ..., run_reports: _Optional[_Iterable[_Union[RunReport, _Mapping]]] = ..., precheck: _Optional[_Union[PrecheckReport, _Mapping]] = ..., sim_ms: _Optional[float] = ..., failed_rule: _Optional[str] = ..., failure_time_s: _Optional[float] = ..., simulated_width_mm: _Optional[float] = ..., recording_mcap: _Optional[bytes] = ..., recording_left_out: _Optional[str] = ...) -> None: ...

class ValidateTrajectoryRequest(_message.Message):
    __slots__ = ("hand", "object", "waypoints", "runs", "seed", "current", "step_s", "last_waypoint_grips", "return_recording")
    HAND_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    CURRENT_FIELD_NUMBER: _ClassVar[int]
    STEP_S_FIELD_NUMBER: _ClassVar[int]
    LAST_WAYPOINT_GRIPS_FIELD_NUMBER: _ClassVar[int]
    RETURN_RECORDING_FIELD_NUMBER: _ClassVar[int]
    hand: str
    object: ObjectSpec
    waypoints: _containers.RepeatedCompositeFieldContainer[Waypoint]
    runs: int
    seed: int
    current: JointPositions
    step_s: float
    last_waypoint_grips: bool
    return_recording: bool
    def __init__(self, hand: _Optional[str] = ..., object: _Optional[_Union[ObjectSpec, _Mapping]] = ..., waypoints: _Optional[_Iterable[_Union[Waypoint, _Mapping]]] = ..., runs: _Optional[int] = ..., seed: _Optional[int] = ..., current: _Optional[_Union[JointPositions, _Mapping]] = ..., step_s: _Optional[float] = ..., last_waypoint_grips: _Optional[bool] = ..., return_recording: _Optional[bool] = ...) -> None: ...

class DescribeHandRequest(_message.Message):
    __slots__ = ("hand",)
    HAND_FIELD_NUMBER: _ClassVar[int]
    hand: str
    def __init__(self, hand: _Optional[str] = ...) -> None: ...

class Motor(_message.Message):
    __slots__ = ("name", "min_deg", "max_deg")
    NAME_FIELD_NUMBER: _ClassVar[int]
    MIN_DEG_FIELD_NUMBER: _ClassVar[int]
    MAX_DEG_FIELD_NUMBER: _ClassVar[int]
    name: str
    min_deg: float
    max_deg: float
    def __init__(self, name: _Optional[str] = ..., min_deg: _Optional[float] = ..., max_deg: _Optional[float] = ...) -> None: ...

class ObjectConfiguration(_message.Message):
    __slots__ = ("id", "name", "shape", "dimensions_mm", "size_label", "opposition_width_mm", "material", "in_training", "library_grasps")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    DIMENSIONS_MM_FIELD_NUMBER: _ClassVar[int]
    SIZE_LABEL_FIELD_NUMBER: _ClassVar[int]
    OPPOSITION_WIDTH_MM_FIELD_NUMBER: _ClassVar[int]
    MATERIAL_FIELD_NUMBER: _ClassVar[int]
    IN_TRAINING_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_GRASPS_FIELD_NUMBER: _ClassVar[int]
    id: int
    name: str
    shape: Shape
    dimensions_mm: _containers.RepeatedScalarFieldContainer[float]
    size_label: float
    opposition_width_mm: float
    material: str
    in_training: bool
    library_grasps: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, id: _Optional[int] = ..., name: _Optional[str] = ..., shape: _Optional[_Union[Shape, str]] = ..., dimensions_mm: _Optional[_Iterable[float]] = ..., size_label: _Optional[float] = ..., opposition_width_mm: _Optional[float] = ..., material: _Optional[str] = ..., in_training: _Optional[bool] = ..., library_grasps: _Optional[_Iterable[str]] = ...) -> None: ...

class HandDescription(_message.Message):
    __slots__ = ("hand", "description", "motors", "limit_tolerance_deg", "fingertips", "grasp_types", "objects", "planners", "models", "default_size_offset", "size_label_min", "size_label_max", "max_steps", "max_runs", "max_ipopt_steps", "max_simulated_run_s", "served_hands", "search_limits", "evaluation_backend")
    HAND_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    MOTORS_FIELD_NUMBER: _ClassVar[int]
    LIMIT_TOLERANCE_DEG_FIELD_NUMBER: _ClassVar[int]
    FINGERTIPS_FIELD_NUMBER: _ClassVar[int]
    GRASP_TYPES_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    PLANNERS_FIELD_NUMBER: _ClassVar[int]
    MODELS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_SIZE_OFFSET_FIELD_NUMBER: _ClassVar[int]
    SIZE_LABEL_MIN_FIELD_NUMBER: _ClassVar[int]
    SIZE_LABEL_MAX_FIELD_NUMBER: _ClassVar[int]
    MAX_STEPS_FIELD_NUMBER: _ClassVar[int]
    MAX_RUNS_FIELD_NUMBER: _ClassVar[int]
    MAX_IPOPT_STEPS_FIELD_NUMBER: _ClassVar[int]
    MAX_SIMULATED_RUN_S_FIELD_NUMBER: _ClassVar[int]
    SERVED_HANDS_FIELD_NUMBER: _ClassVar[int]
    SEARCH_LIMITS_FIELD_NUMBER: _ClassVar[int]
    EVALUATION_BACKEND_FIELD_NUMBER: _ClassVar[int]
    hand: str
    description: str
    motors: _containers.RepeatedCompositeFieldContainer[Motor]
    limit_tolerance_deg: float
    fingertips: _containers.RepeatedScalarFieldContainer[str]
    grasp_types: _containers.RepeatedScalarFieldContainer[str]
    objects: _containers.RepeatedCompositeFieldContainer[ObjectConfiguration]
    planners: _containers.RepeatedScalarFieldContainer[Planner]
    models: _containers.RepeatedScalarFieldContainer[str]
    default_size_offset: float
    size_label_min: float
    size_label_max: float
    max_steps: int
    max_runs: int
    max_ipopt_steps: int
    max_simulated_run_s: float
    served_hands: _containers.RepeatedScalarFieldContainer[str]
    search_limits: SearchLimits
    evaluation_backend: str
    def __init__(self, hand: _Optional[str] = ..., description: _Optional[str] = ..., motors: _Optional[_Iterable[_Union[Motor, _Mapping]]] = ..., limit_tolerance_deg: _Optional[float] = ..., fingertips: _Optional[_Iterable[str]] = ..., grasp_types: _Optional[_Iterable[str]] = ..., objects: _Optional[_Iterable[_Union[ObjectConfiguration, _Mapping]]] = ..., planners: _Optional[_Iterable[_Union[Planner, str]]] = ..., models: _Optional[_Iterable[str]] = ..., default_size_offset: _Optional[float] = ..., size_label_min: _Optional[float] = ..., size_label_max: _Optional[float] = ..., max_steps: _Optional[int] = ..., max_runs: _Optional[int] = ..., max_ipopt_steps: _Optional[int] = ..., max_simulated_run_s: _Optional[float] = ..., served_hands: _Optional[_Iterable[str]] = ..., search_limits: _Optional[_Union[SearchLimits, _Mapping]] = ..., evaluation_backend: _Optional[str] = ...) -> None: ...

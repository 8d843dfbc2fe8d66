"""Frozen values passed between the stages: hand -> synergy -> planner -> validator -> service.

Arrays inside frozen dataclasses are made read-only on construction so a value cannot be
changed behind the back of whoever holds it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # the report types live with their stages; importing them here would load MuJoCo
    from planner.optimise.config import OptimiserWeights, SolverReport
    from planner.validate.report import ValidationReport


def frozen_array(values: npt.ArrayLike) -> np.ndarray:
    """A float64 copy of ``values`` that cannot be written to."""
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


class PlannerKind(str, Enum):
    LINEAR = "linear"  # paper 000 Algorithm 1: straight line in the synergy space
    OPTIMISED = "optimised"  # latent waypoints optimised (CasADi + OSQP)
    JOINT_LINEAR = "joint_linear"  # straight line in motor space, no synergy


@dataclass(frozen=True)
class Motor:
    name: str
    min_deg: float
    max_deg: float
    role: str  # "flexion", "abduction" or "opposition" (hand.toml [[motors]] role)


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
    solver: str = "osqp"  # OPTIMISED: "osqp" (SQP) or "ipopt" (the reference)
    step_s: float | None = None  # s between consecutive waypoints; None -> the context's ValidationSettings.step_s
    decoded_ends: bool = False  # True: paper 000's unanchored plan (waypoints 0 and N decoded)
    repair: bool = False  # with validate: a plan that drops the object is replanned (planner/planning/repair.py)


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
    repair_attempts: tuple = ()  # RepairAttempt per candidate tried (planner/planning/repair.py); () without repair

"""The values the file formats carry, free of any format (MCAP and JSON write the same ones)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.errors import PlanningError


class FileError(PlanningError):
    """A plan or recording file that cannot be used; the message names the file's part at fault."""

    def __init__(self, part: str, message: str) -> None:
        super().__init__(f"{part}: {message}")
        self.part = part


@dataclass(frozen=True)
class TrajectoryData:
    """A joint trajectory as JointTrajectory carries it: one row per waypoint."""

    joint_names: tuple[str, ...]  # the hand's motors, in the order of each row
    positions_rad: np.ndarray  # shape (n_waypoints, n_joints)
    times_s: np.ndarray  # time_from_start of each waypoint, s, shape (n_waypoints,)


@dataclass(frozen=True)
class Verdict:
    """The validation's verdict on the recorded run (planner.types.RunReport's fields)."""

    held: bool
    failed_rule: str  # "" when held
    failing_step: int  # waypoint index, -1 when held
    failure_time_s: float  # s from the start of execution, -1 when held
    reason: str  # "" when held
    held_runs: int  # over the whole validation
    runs: int


@dataclass(frozen=True)
class RunRecording:
    """One simulated run, sampled every ``sample_s`` from the plan's time 0 (the settled grasp).

    Times are seconds from the start of execution; every array has one row per sample.
    """

    run: int  # which run of the validation (the earliest failing one, or 0 when all held)
    times_s: np.ndarray  # (n,)
    commanded_names: tuple[str, ...]  # the hand's motors
    commanded_rad: np.ndarray  # (n, n_motors): the motor command in force at each sample
    joint_names: tuple[str, ...]  # the simulated hand's joints (its MJCF's names)
    joint_rad: np.ndarray  # (n, n_joints)
    joint_velocity_rad_s: np.ndarray  # (n, n_joints)
    object_position_m: np.ndarray  # (n, 3), palm frame
    object_quat_wxyz: np.ndarray  # (n, 4), palm frame
    fingers: tuple[str, ...]  # the hand's fingers (hand.toml [fingers])
    normal_force_n: np.ndarray  # (n, n_fingers): each finger's strongest contact normal force, as the held rule reads it
    contact_point_m: np.ndarray  # (n, n_fingers, 3): force-weighted mean contact point, palm frame (NaN: no contact)
    contact_normal: np.ndarray  # (n, n_fingers, 3): unit direction of the finger's push on the object (0: no contact)
    verdict: Verdict
    object_joint: str  # the object's free joint in the scene model
    scene_mjb: bytes = field(repr=False)  # the simulated scene, hand and object as gripped (MuJoCo binary model)
    scene_mjcf: str = ""  # the hand's MJCF it was built from, relative to the repository (robots/<hand>/scene.xml)
    sample_s: float = 0.02

    def index_at(self, time_s: float) -> int:
        """The last sample at or before ``time_s`` (the first sample before the recording starts)."""
        return max(0, int(np.searchsorted(self.times_s, time_s + 1e-9, side="right")) - 1)


@dataclass(frozen=True)
class PlanFile:
    """What ``plan --out`` writes and ``validate --trajectory`` / ``view`` read."""

    hand: str
    trajectory: TrajectoryData
    # The grasp held before waypoint 0 (PlanRegrasp's initial; ValidateTrajectory's current),
    # motor order, rad; None when the file does not say.
    held_rad: np.ndarray | None = None
    info: dict[str, str] = field(default_factory=dict)  # planner, model, object, ...: for people, not parsed
    recording: RunRecording | None = None

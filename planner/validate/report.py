"""The validator's results: frozen values, free of MuJoCo types, for the service to convert."""

from __future__ import annotations

from dataclasses import dataclass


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

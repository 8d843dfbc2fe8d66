"""Documented defaults of the validation protocol, and the object materials."""

from __future__ import annotations

from dataclasses import dataclass

# Directions (palm frame) along which the grip margin force is ramped. The palm frame is the
# world frame of the scene and gravity pulls along +z there (palm down), so +z is "pulled out
# of the hand", -z "pushed into the palm"; x runs along the fingers, y across the hand.
SIX_DIRECTIONS = ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0))

MAX_RUNS = 16  # more gives little over the seeded perturbations and costs linear time


GRAVITY_M_S2 = 9.81
# The held rule's parts, as a failure names them (ValidationSettings documents each threshold).
RULES = ("settle", "contact", "displacement", "at_rest", "disturbance", "diverged")


@dataclass(frozen=True)
class ValidationSettings:
    """Protocol timings, the held rule and the perturbations (robots/<hand>/README.md, "Simulation").

    Phases of one run: the hand closes from a pre-shape (the held posture's abduction and
    opposition, every flexion motor open) to the held posture (the request's `current` or
    initial) in close_s, the object frozen in its placement for the first close_frozen_fraction
    of it and free from then on, and holds that posture closed_hold_s more; the object settles
    in that grasp (damped from its release to damped_settle_s after the close's hold, then
    settle_s undamped). Then the plan executes: time 0 is the end of the settle, waypoint k is
    sent to the position servos at its time (time_from_start_s; k * step_s by default), and the
    last is held for hold_s after its time.
    """

    timestep_s: float = 0.002  # as hand.xml; verdicts at 1 ms agree (python -m planner.bench.validate)
    close_s: float = 0.4
    # Frozen while the fingers approach it (the placement is where they will meet it), the object
    # is let go three quarters of the way through the close, so it moves to where the closing
    # fingers balance, as a real object under a slowly closing hand does, instead of taking their
    # whole preload at once on release. Chosen on every third training grasp of both hands (3 runs
    # each, held runs): frozen through the close and closed_hold_s (the previous protocol) iCub
    # 306/330, Shadow 254/273; let go at 0 / 0.25 / 0.4 / 0.5 / 0.6 / 0.75 / 1.0 of the close, iCub
    # 303 / 310 / 312 / 314 / 313 / 312 / 307; the Shadow at 0.5 / 0.75: 247 / 254 (its balls lose
    # 8 runs at 0.5). 0.75 holds the most on the two together (566 against 560 frozen, 561 at 0.5),
    # the opened grasps still dropping (iCub opened fully / 20 deg: 99.1 / 95.8%, Shadow 100 /
    # 100%). The settle's damping with it (iCub, 0.5): 5 / 10 / 20 N s/m 312 / 314 / 313; a close of
    # 0.8 s 313. Above 1 the weld holds on into the closed hold: 1 + closed_hold_s / close_s is
    # the previous protocol (frozen until the hold ends).
    close_frozen_fraction: float = 0.75
    closed_hold_s: float = 0.1
    # Released, the object first settles with viscous damping on its free joint (from its release
    # to damped_settle_s after the close's hold), then without (settle_s). The placement is only
    # the kinematic estimate, so the squeezing fingers' contacts are rarely antipodal there; let go
    # undamped, the preloaded contacts fling the object away (0.4 m/s seen) before the servos can
    # follow, which a hand closing slowly on a real object never does. The damping lets it slide
    # quasi-statically to where the fingers balance, if there is such a place; the undamped part
    # then checks it stays.
    damped_settle_s: float = 0.3
    settle_damping_n_s_per_m: float = 10.0
    settle_damping_nm_s_per_rad: float = 0.01
    settle_s: float = 0.3
    step_s: float = 0.3  # default time between consecutive waypoints (the plan's timing)
    # The final hold: long enough that a slowly sliding grip shows (a wedge sliding 11 mm in
    # 0.5 s slid 25 mm by 5 s), and it must end at rest.
    hold_s: float = 1.5
    # --- the held rule, checked over the whole execution, never reset ---
    # Contact: sampled every contact_sample_s; the thumb and at least one other finger must each
    # press with at least min_contact_force_n (the strongest contact's normal force). A finger
    # resting on the object without pressing is no grip: 0.2 N is about 2% of the median squeeze.
    contact_sample_s: float = 0.02
    min_contact_force_n: float = 0.2
    # Displacement relative to the palm from the settled start (time 0): a regrasp may move the
    # object a little, not out of the grasp. 10 mm, or 15% of the opposition width if larger.
    displacement_bound_mm: float = 10.0
    displacement_bound_width_fraction: float = 0.15
    # A regrasp moves the object on purpose: where the last waypoint holds it (the placement of
    # that grasp, planner/kinematics/grasp_placement.py) is a median 26 mm (iCub) / 22 mm (Shadow)
    # from where the held grasp holds it on the paper-protocol pairs, past the bound on 50-55 of 60
    # pairs, so a fixed bound around the start fails a regrasp that ends exactly in its target
    # grasp. With this on, the bound is around the planned travel instead: the object stays within
    # it of the straight segment from its settled start to the start plus that travel (so it may
    # stay put, or move as far as the plan moves it and in that direction, not elsewhere; it need
    # not arrive: the placement is a kinematic estimate, the object ends where the fingers
    # balance). Static holds (one waypoint, the grasp held) plan no travel, so the rule is the
    # fixed bound there. False: the fixed bound around the start (the previous rule).
    displacement_follows_plan: bool = True
    # At rest: over the hold's last rest_window_s the object moves at most rest_speed_mm_s on average.
    rest_window_s: float = 0.5
    rest_speed_mm_s: float = 2.0
    # During the settle (before time 0) the object only has to stay in the hand (it slides to
    # where the fingers balance); past this it has left the grasp held now.
    settle_bound_mm: float = 35.0
    # Disturbance: the final grasp must resist disturbance_weight_factor times the object's weight
    # along each of the six palm directions (gravity plus an arm accelerating the object at 1 g in
    # any direction). The grip margin ramp measures the force each direction resists.
    disturbance_weight_factor: float = 2.0
    # Grip margin: a force on the object's centre ramped from 0 to margin_max_force_n over
    # margin_ramp_s along each direction; the margin is the force when the object has slipped
    # margin_slip_mm from where the ramp began. A grasp that never slips scores the maximum.
    margin_slip_mm: float = 10.0
    margin_max_force_n: float = 10.0
    margin_ramp_s: float = 0.5
    # Light viscous damping on the object during the ramp: a few-gram object pushed out at up to
    # 10 N otherwise accelerates until MuJoCo diverges (its warnings flooded the logs). Light, so
    # the margin moves little (measured in report/measurements.md).
    margin_damping_n_s_per_m: float = 0.5
    margin_damping_nm_s_per_rad: float = 0.0005
    margin_directions: tuple[tuple[float, float, float], ...] = SIX_DIRECTIONS
    # Seeded perturbations, independent per run (uniform within the bounds): the object's start
    # position per axis and its rotation about a random axis (a real hand never holds an object
    # exactly where the model says), its mass and friction (no masses are published; friction
    # tables span about +-30%), and each actuator's position gain (servo calibration).
    position_bound_mm: float = 3.0
    rotation_bound_deg: float = 5.0
    mass_rel: float = 0.3
    friction_rel: float = 0.3
    actuator_gain_rel: float = 0.1
    # A client's custom object must fit what the simulated hand can hold: below 5 mm a capsule
    # finger (radius 6.5 mm) cannot pinch it and its mass and inertia approach MuJoCo's minimum;
    # above 250 mm (about twice the open hand's span) no grasp of this hand encloses it.
    min_object_dimension_mm: float = 5.0
    max_object_dimension_mm: float = 250.0
    # The object is simulated as the request names it: its size, its material, its mass. Opt in
    # (True) for the previous calibration device, kept for comparison: the object resized to the
    # grasp held (planner/validate/gripped.py), narrowed along the
    # opposition axis to the gap the held (`current`) fingers enclose plus resize_squeeze_mm on
    # each side, at least resize_min_width_fraction of its width, its mass kept. Chosen on every
    # third training grasp (110 grasps, 3 runs each; held / dropped opened fully / opened 20 deg):
    # nominal size 69.4 / 100 / 90.6%; squeeze 5 mm 73.6 / 100 / 100%, 8 mm 75.8 / 100 / 99.7%,
    # 12 mm 76.1 / 100 / 99.1%; squeeze 5 with fraction 0.75: 76.7 / 100 / 93.3% (a looser hand
    # then still holds). One width per configuration (its median grasp's) held 54.2%: the grasps
    # of one object differ too much. False (the default): every object at its nominal size.
    resize_object_to_grip: bool = False
    resize_squeeze_mm: float = 8.0
    resize_min_width_fraction: float = 0.6
    # Widened where the held fingers enclose less than the squeeze inside it (the rigid fingers
    # stop short of where the robot's touched the object): to the held gap plus the squeeze, at
    # most this multiple of its width. At the nominal size, how shallow the thumb or its opposer
    # sits at the held posture predicted the hold (every third training grasp, the placement on
    # the narrowed object): 4 mm or deeper 91-100% of runs held, 2-4 mm 85%, 0-2 mm 53%, short of
    # the surface 21%. Chosen on every third training grasp (held / dropped opened fully / opened
    # 20 deg; at impratio 10, with any last posture sizing the object): not widened 75.8 / 100 / 90.6%; squeeze 5 mm 81.5 / 100 / 90.6%, 8 mm 83.3 / 100 /
    # 90.6%, 10 mm 82.4 / 100 / 90.0%, 12 mm 84.2 / 100 / 88.2%; widened instead until the
    # shallower finger sits 4 / 6 / 8 mm deep (a placement each): 83.0 / 85.2 / 83.6% held but
    # opened 20 deg dropped 87.6 / 86.1 / 86.1%. 8 mm is the narrowing's own squeeze. It widens 106
    # of the 330 iCub and 167 of the 271 Shadow training grasps; the cap binds on 25 and 28 of
    # them, grasps whose fingers stop far off the object (up to 61 mm apart on the 14 mm box),
    # which no squeeze makes a grip of. 1.0: never wider than the object (the previous rule).
    resize_max_width_fraction: float = 1.5
    # A regrasp's last grasp must reach the object too: the wider of the gaps the held grasp and
    # the plan's last posture enclose sets the width. Narrowed by the held grasp alone, the
    # paper-protocol pairs (pair seed 0) lost contact more often at looser targets: LINEAR 12.8%,
    # JOINT_LINEAR 13.3% held runs against 17.2 / 16.7% with both ends (15.0 / 16.1% nominal).
    # Only a last waypoint the caller says is a grasp of the object counts (PlanRegrasp's target;
    # ValidateTrajectory's last_waypoint_grips): sized by any last posture, an opening hand was
    # simulated with an object its opened fingers still squeeze, and the opened training grasps
    # dropped 99.5% (fully) and 91.2% (20 deg) against 100% and 98.4% by the held grasp alone.
    resize_by_both_ends: bool = True
    # Pre-check: finger-object penetration deeper than this (mm) marks a step.
    precheck_penetration_mm: float = 20.0
    max_runs: int = MAX_RUNS
    # The most simulation one request may ask for: runs x simulated seconds per run (the protocol's
    # phases, the trajectory and the grip-margin ramps). One worker's cost grows linearly with it:
    # 16 runs of a 100-step plan (570 run-seconds) took 4.0 s and peaked at 480 MB
    # (README.md, "Serving"), so a request is bounded to a few seconds and half a gigabyte.
    max_simulated_run_s: float = 600.0

    @property
    def settle_seconds(self) -> float:
        """Simulated seconds of a run before the plan's time 0: the close, its hold and both settles."""
        return self.close_s + self.closed_hold_s + self.damped_settle_s + self.settle_s

    def run_seconds(self, last_time_s: float) -> float:
        """Simulated seconds of one run whose last waypoint is commanded at ``last_time_s``."""
        return self.settle_seconds + float(last_time_s) + self.hold_s + self.margin_ramp_s * len(self.margin_directions)

    def displacement_limit_mm(self, opposition_width_mm: float) -> float:
        return max(self.displacement_bound_mm, self.displacement_bound_width_fraction * opposition_width_mm)

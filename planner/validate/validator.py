"""Validator: runs a commanded trajectory on the simulated hand holding the object.

Built once per hand at start-up; validate() is safe to call from many threads at once: the
shared compiled models are only read (each run copies its model to perturb it) and every run
gets a fresh MjData. The simulation itself runs in mujoco.rollout's C++ threads (``workers``
of them per call) with the GIL released. Two shortcuts change no verdict: a validation stops
simulating once every run has failed (simulate, until_all_failed), and plans that start alike
share their damped settle (_settled).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import threading
import time
from typing import NamedTuple
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np

from planner.cache import LruCache
from planner.hands import Hand
from planner.types import ObjectConfig, RunReport, ValidationReport, ValidationSpec, WaypointContact
from planner.validate.contacts import object_contacts
from planner.kinematics.grasp_placement import place_object
from planner.validate.gripped import GrippedObject, object_as_gripped
from planner.validate.precheck import precheck
from planner.validate.protocol import (
    CONTROL_SPEC,
    Layout,
    Schedule,
    initial_state,
    layout,
    margin_control,
    schedule,
)

_mujoco_log = logging.getLogger("regrasp.mujoco")


def _log_mujoco_warning(message: str) -> None:
    # MuJoCo writes its warnings to stdout and MUJOCO_LOG.TXT, which would break a server's
    # JSON-only logs (--log-json). Nearly all come from an object already dropped and tumbling
    # away ("simulation is unstable"), a run whose verdict already says so (rule "diverged" or an
    # earlier failure): debug level.
    _mujoco_log.debug("%s", message.strip())


mujoco.set_mju_user_warning(_log_mujoco_warning)
from planner.validate.scene import SceneModel, build_scene, damped_model, joint_ctrl_rad, material_of, perturbed_model
from planner.validate.settings import GRAVITY_M_S2, RULES, ValidationSettings

DEFAULT_WORKERS = 2  # this machine's cores; see README.md "Simulation" for the measurement


@dataclass(frozen=True)
class Perturbation:
    pose: np.ndarray  # (7,) object start pose, palm frame
    mass_factor: float
    friction_factor: float
    gain_factors: np.ndarray  # (nu,) per actuator position gain


def _off_path_mm(object_xyz: np.ndarray, settled: np.ndarray, travel_m: np.ndarray) -> np.ndarray:
    """Per step, the distance (mm) from the segment settled -> settled + travel (no travel: from
    the settled pose)."""
    length_sq = float(travel_m @ travel_m)
    if length_sq == 0.0:
        return np.linalg.norm(object_xyz - settled, axis=1) * 1e3
    along = np.clip((object_xyz - settled) @ travel_m / length_sq, 0.0, 1.0)
    return np.linalg.norm(object_xyz - (settled + along[:, None] * travel_m), axis=1) * 1e3


def _rotation_angle_deg(q_ref: np.ndarray, q: np.ndarray) -> float:
    """Angle of the rotation from unit quaternion q_ref to q (w x y z), degrees, in [0, 180]."""
    rotation_vector = np.empty(3)
    mujoco.mju_subQuat(rotation_vector, q, q_ref)
    return float(np.degrees(np.linalg.norm(rotation_vector)))


def perturbation(nominal_pose: np.ndarray, settings: ValidationSettings, seed: int, run: int, n_actuators: int) -> Perturbation:
    """Run ``run``'s seeded perturbation, uniform within the settings' bounds and independent of
    the other runs': the same (seed, run) always gives the same one."""
    rng = np.random.default_rng([seed, run])
    position = nominal_pose[:3] + rng.uniform(-1.0, 1.0, 3) * settings.position_bound_mm * 1e-3
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(-1.0, 1.0) * settings.rotation_bound_deg)
    turn = np.empty(4)
    mujoco.mju_axisAngle2Quat(turn, axis, angle)
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, turn, nominal_pose[3:])
    mass = 1.0 + rng.uniform(-settings.mass_rel, settings.mass_rel)
    friction = 1.0 + rng.uniform(-settings.friction_rel, settings.friction_rel)
    gains = 1.0 + rng.uniform(-settings.actuator_gain_rel, settings.actuator_gain_rel, n_actuators)
    return Perturbation(np.concatenate([position, quat]), float(mass), float(friction), gains)


class _Trace(NamedTuple):
    failures: list  # (step, rule, reason) of every rule broken so far
    diverged_step: int
    displacement_mm: np.ndarray  # (steps simulated,) from the settled start
    object_quat: np.ndarray
    start: int  # the state at the plan's time 0
    off_path_ratio: float = 0.0  # Validator.outcome's smooth terms (RunOutcome)
    grip_deficit: float = 0.0
    end_speed_ratio: float = 0.0


@dataclass(frozen=True, eq=False)
class Simulation:
    """The raw result of simulate(): every run's states (runs, nstep, nstate) and sensors."""

    scene: SceneModel
    layout: Layout
    schedule: Schedule
    models: list
    states: np.ndarray
    sensors: np.ndarray  # (runs, nstep, nsensordata)
    perturbations: list
    nominal_pose: np.ndarray
    # where the object should move, palm frame (m): the last waypoint's placement minus the held
    # grasp's (zeros when the rule does not follow the plan: ValidationSettings.displacement_follows_plan)
    planned_travel_m: np.ndarray
    gripped: GrippedObject  # the object as simulated (ValidationSettings.resize_object_to_grip)

    @property
    def opposition_width_mm(self) -> float:
        """The object's own width along the opposition axis (the displacement bound scales with it)."""
        return self.gripped.nominal_width_mm


@dataclass(frozen=True, eq=False)
class _Setup:
    scene: SceneModel
    layout: Layout
    schedule: Schedule
    models: list
    damped: list  # the models with the settle's damping on the object
    states0: np.ndarray
    perturbations: list
    nominal_pose: np.ndarray
    travel_m: np.ndarray
    gripped: GrippedObject
    settle_key: tuple  # what the damped settle depends on besides the perturbations and controls

    def simulation(self, parts: list[tuple[np.ndarray, np.ndarray]]) -> Simulation:
        states = np.concatenate([p[0] for p in parts], axis=1)
        sensors = np.concatenate([p[1] for p in parts], axis=1)
        return Simulation(
            self.scene, self.layout, self.schedule, self.models, states, sensors, self.perturbations,
            self.nominal_pose, self.travel_m, self.gripped,
        )


@dataclass(frozen=True, eq=False)
class CandidateBatch:
    """Validator.candidate_batch: one schedule per candidate and the rollout's rows."""

    plans: list  # Schedule per candidate
    models: list  # per row
    states0: np.ndarray  # (rows, nstate): each run's settled state at the plan's time 0
    control: np.ndarray  # (rows, n_exec, ncontrol): from the plan's time 0 on


@dataclass(frozen=True)
class RunOutcome:
    """One run judged by the held rule without the grip-margin ramps (Validator.outcome), and its
    distance from each part's bound: 1 is at the bound, above it broken."""

    held: bool
    failed_rule: str  # the first part broken; empty when held
    off_path_ratio: float  # the largest distance off the planned travel over its bound
    grip_deficit: float  # mean over the contact samples of how far the thumb and the best other finger press below twice the force needed (0: both press twice that)
    end_speed_ratio: float  # the object's speed over the hold's last window over its bound (0 when not simulated to the end)


# Compiled scenes of clients' custom objects kept (about 0.5 MB each), least recently used
# dropped first; the data set's objects are always kept.
MAX_CUSTOM_SCENES = 16
# Damped settles kept (Validator._settled; about 1 MB each at 3 runs), least recently used dropped first.
MAX_SETTLES = 16


def _scene_key(obj: ObjectConfig) -> tuple:
    return (obj.shape, tuple(obj.geometry_mm), obj.opposition_along_axis, obj.material)


# The smooth grip term (RunOutcome.grip_deficit) asks twice the held rule's force of each finger:
# a search that stopped at the bound would keep candidates one perturbation away from losing it.
_GRIP_TARGET_FACTOR = 2.0
_UNJUDGED_RATIO = 10.0  # off_path_ratio of a run with no step to judge (diverged in the settle)

# 1000 steps = 2 s simulated, about 25-75 ms of wall time per run on this machine: the grain of
# a deadline and of stopping once every run has failed. Smaller chunks would stop failed runs
# sooner, but each chunk restarts MuJoCo's solver from a cold warm-start (rollout returns no
# qacc_warmstart), which moves a chaotic run's verdict: 250 flipped 1 of 36 runs.
ROLLOUT_CHUNK_STEPS = 1000


class Validator:
    """Built once per hand at start-up (compiles/caches what it can); safe for concurrent use: fresh MjData per run."""

    def __init__(self, hand: Hand, settings: ValidationSettings = ValidationSettings(), workers: int = DEFAULT_WORKERS) -> None:
        if workers < 1:
            raise ValueError(f"workers: {workers} < 1")
        self.hand = hand
        self.settings = settings
        self.workers = workers
        self._scene_xml = str(hand.folder / "scene.xml")
        self._scenes: dict[tuple, SceneModel] = {}  # the data set's objects, kept
        self._custom_scenes: LruCache[SceneModel] = LruCache(MAX_CUSTOM_SCENES)  # clients' objects
        self._settles: LruCache[tuple[np.ndarray, np.ndarray]] = LruCache(MAX_SETTLES)  # _settled's
        for obj in hand.configurations.values():  # every data-set object, compiled now
            key = _scene_key(obj)
            self._scenes[key] = self._build(obj)

    def scene(self, obj: ObjectConfig) -> SceneModel:
        """The compiled scene for ``obj``, built on first use and cached by shape, size and material."""
        key = _scene_key(obj)
        return self._scenes.get(key) or self._custom_scenes.get_or_build(key, lambda: self._build(obj))

    @property
    def n_custom_scenes(self) -> int:
        return len(self._custom_scenes)

    def _build(self, obj: ObjectConfig) -> SceneModel:
        built = build_scene(self._scene_xml, obj, material_of(obj, self.hand.materials), self.hand.coupling, self.hand.fingers)
        built.model.opt.timestep = self.settings.timestep_s
        return built

    def validate(
        self, spec: ValidationSpec, stop: Callable[[str], None] | None = None, threads: int | None = None
    ) -> ValidationReport:
        """Simulate ``spec.runs`` perturbed executions of the waypoints: the hand closes onto the
        object in ``spec.current_deg`` and settles, then each waypoint is commanded at its time.

        ``spec`` is checked and defaulted where it was made (planner/planning/spec.py); nothing
        here checks it again. ``stop(where)`` is called between the phases and rollout chunks,
        and raises to abandon the run. ``threads``: rollout threads for this call (None: the
        validator's ``workers``).
        """
        stop = stop or (lambda where: None)
        threads = threads or self.workers
        started = time.perf_counter()
        stop("validation set-up")
        sim = self.simulate(spec, range(spec.runs), stop, threads, until_all_failed=True)
        reports = [self._analyse_run(sim, r) for r in range(spec.runs)]
        reports = self._with_margins(sim, reports, threads)
        stop("grip margin")
        executed = np.vstack([spec.current_deg, spec.positions_deg])  # the pre-check covers the start transition too
        check = precheck(self.hand, sim.gripped.obj, executed, sim.nominal_pose, self.settings.precheck_penetration_mm)
        return _summarise(reports, check, (time.perf_counter() - started) * 1e3, sim.gripped.width_mm)

    # --- simulation ---------------------------------------------------------------------------

    def simulate(
        self,
        spec: ValidationSpec,
        runs: "range | list[int]",
        stop: Callable[[str], None] | None = None,
        threads: int | None = None,
        until_all_failed: bool = False,
    ) -> "Simulation":
        """Roll out the protocol for the given run indices (of ``spec``'s seed); also used by the renderer.

        The execution runs in chunks of ROLLOUT_CHUNK_STEPS so that ``stop`` (a deadline or a
        cancellation) is honoured within one chunk's wall time, even on long trajectories.
        until_all_failed: stop after the chunk in which every run has broken a rule (the states
        then end there): a failed run's verdict and first failure do not depend on what follows
        (``_trace``), and most failing plans fail in their first second of 4.
        """
        stop = stop or (lambda where: None)
        setup = self._setup(spec, runs, self.settings)
        plan = setup.schedule
        parts = [self._settle_part(setup, threads)]

        def so_far() -> Simulation:
            return setup.simulation(parts)

        for begin in range(plan.damped_end, plan.nstep, ROLLOUT_CHUNK_STEPS):
            stop("simulation")
            end = min(begin + ROLLOUT_CHUNK_STEPS, plan.nstep)
            parts.append(self._rollout(setup.models, parts[-1][0][:, -1], plan.control[None, begin:end], threads))
            if until_all_failed and end < plan.nstep:
                partial = so_far()
                if all(self._trace(partial, r).failures for r in range(len(setup.models))):
                    return partial  # every run has failed for good: the rest cannot change a verdict
        return so_far()

    def _setup(self, spec: ValidationSpec, runs: "range | list[int]", settings: ValidationSettings) -> "_Setup":
        """Everything a simulation of ``spec`` needs before stepping: the scene of the object as
        simulated, the protocol's controls at ``settings``' timestep, and each run's perturbed model."""
        positions, current = spec.positions_deg, spec.current_deg
        gripped = self.gripped(spec.object, current, positions[-1] if spec.last_grips else None)
        simulated = gripped.obj
        scene = self.scene(simulated)
        lay = layout(scene.model)
        open_deg = self.hand.preshape_deg(current)
        open_qpos = joint_ctrl_rad(scene, self.hand.coupling, open_deg)
        # The placement the optimiser and the pre-check use too (planner/kinematics/grasp_placement.py).
        thumb = self.hand.fingers.thumb
        nominal_pose = place_object(self.hand.kinematics, thumb, simulated, current, open_deg).position_quat_wxyz
        travel_m = np.zeros(3)
        if settings.displacement_follows_plan and not np.array_equal(positions[-1], current):
            last = positions[-1]
            last_pose = place_object(self.hand.kinematics, thumb, simulated, last, self.hand.preshape_deg(last))
            travel_m = last_pose.pose.translation - nominal_pose[:3]
        plan = schedule(scene, self.hand.coupling, current, positions, spec.times_s, open_deg, settings, lay)
        nu = scene.model.nu
        perturbations = [perturbation(nominal_pose, settings, spec.seed, r, nu) for r in runs]
        models = [
            perturbed_model(scene, p.mass_factor * gripped.mass_factor, p.friction_factor, p.pose, p.gain_factors)
            for p in perturbations
        ]
        for m in models:  # a planning model may step coarser than the validator (planner/search/)
            m.opt.timestep = settings.timestep_s
        states0 = np.stack([initial_state(scene, m, open_qpos, p.pose) for m, p in zip(models, perturbations)])
        damped = [
            damped_model(scene, m, settings.settle_damping_n_s_per_m, settings.settle_damping_nm_s_per_rad) for m in models
        ]
        settle_key = (_scene_key(simulated), gripped.mass_factor, settings.timestep_s)
        return _Setup(scene, lay, plan, models, damped, states0, perturbations, nominal_pose, travel_m, gripped, settle_key)

    def _settle_part(self, setup: "_Setup", threads: int | None) -> tuple[np.ndarray, np.ndarray]:
        """The damped settle: up to the end of the damped settle with the damped models."""
        control = setup.schedule.control[None, : setup.schedule.damped_end]
        return self._settled(setup.settle_key, setup.perturbations, setup.damped, setup.states0, control, threads)

    # --- a plan searched in simulation (planner/search/) ----------------------------------------

    def settled_start(
        self, spec: ValidationSpec, runs: "range | list[int]", settings: ValidationSettings, threads: int | None = None
    ) -> "Simulation":
        """The runs simulated up to the plan's time 0 (the grasp held now closed and settled), at
        ``settings``' timestep and hold: what every candidate of a search starts from, simulated
        once. ``spec``'s waypoints set the schedule's length (candidates share its times) and its
        last waypoint the planned travel."""
        setup = self._setup(spec, runs, settings)
        plan = setup.schedule
        parts = [self._settle_part(setup, threads)]
        parts.append(self._rollout(setup.models, parts[-1][0][:, -1], plan.control[None, plan.damped_end : plan.exec_start], threads))
        return setup.simulation(parts)

    def continued(
        self,
        start: "Simulation",
        settings: ValidationSettings,
        current_deg: np.ndarray,
        candidates_deg: list[np.ndarray],
        times_s: np.ndarray,
        threads: int | None = None,
        chunk_steps: int | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> list["Simulation"] | None:
        """Each candidate's waypoints executed from ``start`` (settled_start) in every run: one
        rollout of candidates x runs rows at a time, on this thread's persistent pool of
        ``threads`` (rollout_pool). Returns a Simulation per candidate, the whole protocol but
        the grip-margin ramps, so ``outcome`` judges it by the held rule.

        chunk_steps: roll out that many steps at a time and stop the rows that have broken the
        held rule (a failure is final: _trace); their later states are NaN, which the rule reads
        as a divergence at that step, so what was not simulated counts as the grip lost.
        should_stop: polled between chunks; when it says so the batch is abandoned (None).
        """
        batch = self.candidate_batch(start, settings, current_deg, candidates_deg, times_s)
        plans, models, control = batch.plans, batch.models, batch.control
        runs = len(start.models)
        rows, n_exec = control.shape[:2]
        current = batch.states0.copy()
        # Every row's whole run in one array, the shared start copied in once: a candidate's
        # Simulation is then a view, not a copy per chunk.
        n_start = start.states.shape[1]  # the plan's time 0 (settled_start)
        states = np.full((rows, n_start + n_exec, start.states.shape[2]), np.nan)
        sensors = np.zeros((rows, n_start + n_exec, start.sensors.shape[2]))
        states[:, :n_start] = np.tile(start.states, (len(plans), 1, 1))
        sensors[:, :n_start] = np.tile(start.sensors, (len(plans), 1, 1))
        alive = np.ones(rows, dtype=bool)
        chunk = chunk_steps or n_exec

        def candidate(k: int, upto: int) -> Simulation:
            sl = slice(k * runs, (k + 1) * runs)
            return dataclasses.replace(start, schedule=plans[k], states=states[sl, : n_start + upto], sensors=sensors[sl, : n_start + upto])

        for begin in range(0, n_exec, chunk):
            if begin and should_stop is not None and should_stop():
                return None
            end = min(begin + chunk, n_exec)
            live = np.flatnonzero(alive)
            nthread = max(1, min(threads or self.workers, live.size))
            datas = [mujoco.MjData(models[0]) for _ in range(nthread)]
            part_states, part_sensors = rollout_pool(nthread).rollout(
                [models[i] for i in live], datas, current[live], control[live, begin:end], control_spec=CONTROL_SPEC
            )
            states[live, n_start + begin : n_start + end] = part_states
            sensors[live, n_start + begin : n_start + end] = part_sensors
            current[live] = part_states[:, -1]
            if end < n_exec:
                for k in sorted({int(i) // runs for i in live}):
                    sim = candidate(k, end)
                    for r in range(runs):
                        if alive[k * runs + r] and self._trace(sim, r).failures:
                            alive[k * runs + r] = False
                if not alive.any():
                    break
        return [candidate(k, n_exec) for k in range(len(plans))]

    def candidate_batch(
        self, start: "Simulation", settings: ValidationSettings, current_deg: np.ndarray, candidates_deg: list[np.ndarray], times_s: np.ndarray
    ) -> "CandidateBatch":
        """The rows ``continued`` rolls out: candidate-major, each candidate in every run of ``start``."""
        runs, exec_start = len(start.models), start.schedule.exec_start
        open_deg = self.hand.preshape_deg(current_deg)
        plans = [schedule(start.scene, self.hand.coupling, current_deg, c, times_s, open_deg, settings, start.layout) for c in candidates_deg]
        control = np.concatenate([np.repeat(p.control[None, exec_start:], runs, axis=0) for p in plans])
        return CandidateBatch(plans, start.models * len(plans), np.tile(start.states[:, -1], (len(plans), 1)), control)

    def plain_rollout(
        self, models: list[mujoco.MjModel], states0: np.ndarray, control: np.ndarray, threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """mujoco.rollout.rollout alone (fresh MjData, no pool kept): what planner.bench.simulated
        compares the search's own throughput against."""
        return self._rollout(models, states0, control, threads)

    def outcome(self, sim: "Simulation", r: int) -> "RunOutcome":
        """Run ``r`` of ``sim`` judged by the held rule (every part but the grip-margin ramps), and
        how far it is from breaking each part: the smooth terms a search ranks candidates by."""
        trace = self._trace(sim, r)
        return RunOutcome(
            held=not trace.failures,
            failed_rule=_first(trace.failures)[1] if trace.failures else "",
            off_path_ratio=trace.off_path_ratio,
            grip_deficit=trace.grip_deficit,
            end_speed_ratio=trace.end_speed_ratio,
        )

    def _settled(
        self, scene_key: tuple, perturbations: list, damped: list, states0: np.ndarray, control: np.ndarray, threads: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The damped settle's rollout, shared by plans that start alike.

        It depends only on the scene (scene_key: the simulated object and its mass factor), each
        run's perturbation, the initial states and the commands up to the end of the damped
        settle (closing on the grasp held now), not on the plan: the candidates of a repair, and
        a plan validated again, start from the same states. Keyed by those inputs' bytes, so a
        hit returns what the rollout would; the arrays are shared, so read-only.
        """
        digest = hashlib.blake2b(repr(scene_key).encode(), digest_size=20)
        for p in perturbations:
            digest.update(np.concatenate([p.pose, [p.mass_factor, p.friction_factor], p.gain_factors]).tobytes())
        digest.update(np.ascontiguousarray(states0).tobytes())
        digest.update(np.ascontiguousarray(control).tobytes())

        def rollout() -> tuple[np.ndarray, np.ndarray]:
            found = self._rollout(damped, states0, control, threads)
            for array in found:
                array.setflags(write=False)
            return found

        return self._settles.get_or_build(digest.digest(), rollout)

    def gripped(self, obj: ObjectConfig, current_deg: np.ndarray, last_deg: np.ndarray | None = None) -> GrippedObject:
        """The object as the grasp held now (and the plan's last) grips it (planner/validate/gripped.py)."""
        return object_as_gripped(self.hand, self.settings, obj, current_deg, last_deg)

    def _rollout(
        self, models: list[mujoco.MjModel], states0: np.ndarray, control: np.ndarray, threads: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(states (runs, nstep, nstate), sensordata (runs, nstep, nsensordata))."""
        nthread = max(1, min(threads or self.workers, len(models)))
        datas = [mujoco.MjData(models[0]) for _ in range(nthread)]
        return mujoco.rollout.rollout(models, datas, states0, control, control_spec=CONTROL_SPEC)

    def _trace(self, sim: Simulation, r: int) -> "_Trace":
        """The held rule on one run, on the steps simulated so far (all of them once simulate()
        has returned, or fewer when it stopped early): the rules that failed, as (step, rule,
        reason), each found at the first step it is broken. Every rule but at_rest (judged on
        the last steps of the hold) and disturbance (after the hold) is judged step by step, so
        a failure found on a prefix of the run is the one the whole run would report."""
        scene, lay, plan = sim.scene, sim.layout, sim.schedule
        states, sensors = sim.states[r], sim.sensors[r]
        n = states.shape[0]
        settings = self.settings
        fingers = scene.fingers
        object_xyz = states[:, lay.qpos + scene.object_qpos : lay.qpos + scene.object_qpos + 3]
        object_quat = states[:, lay.qpos + scene.object_qpos + 3 : lay.qpos + scene.object_qpos + 7]
        diverged_step = first_reset_step(states, plan.nstep)
        available = min(n, diverged_step)  # the steps with a state to judge
        normal_n = finger_normal_forces_n(scene, sensors)  # (nstep, n_fingers)
        thumb = fingers.names.index(fingers.thumb)
        others = [k for k in range(len(fingers.names)) if k != thumb]
        thumb_n, other_n = normal_n[:, thumb], normal_n[:, others].max(axis=1)
        grip = (thumb_n >= settings.min_contact_force_n) & (other_n >= settings.min_contact_force_n)
        start = plan.exec_start - 1  # the state at time 0: the settled grasp held now
        failures: list[tuple[int, str, str]] = []  # (step, rule, reason)
        if n <= start:  # still settling: nothing to judge yet
            return _Trace(failures, diverged_step, np.zeros(n), object_quat, start)
        settled = object_xyz[start]
        limit_mm = settings.displacement_limit_mm(sim.opposition_width_mm)
        displacement_mm = np.linalg.norm(object_xyz - settled, axis=1) * 1e3

        if diverged_step < plan.nstep:
            failures.append((diverged_step, "diverged", "simulation diverged (MuJoCo reset the state)"))
        released = object_xyz[plan.release_step : start + 1]
        released_mm = np.linalg.norm(released - released[0], axis=1) * 1e3
        if released_mm.max() > settings.settle_bound_mm:
            failures.append((start, "settle", (
                f"the grasp held before the plan lets the object go: it moved {released_mm.max():.1f} mm "
                f"while settling (bound {settings.settle_bound_mm:g} mm)"
            )))
        elif not grip[start]:
            failures.append((start, "settle", "the grasp held before the plan does not grip: " + _grip_text(thumb_n[start], other_n[start], settings)))
        every = max(1, round(settings.contact_sample_s / plan.timestep_s))
        samples = np.arange(start, available, every)
        lost = samples[~grip[samples]]
        if lost.size:
            k = int(lost[0])
            failures.append((k, "contact", "grip lost: " + _grip_text(thumb_n[k], other_n[k], settings)))
        off_path_mm = _off_path_mm(object_xyz, settled, sim.planned_travel_m)
        moved = np.flatnonzero(off_path_mm[start:available] > limit_mm)
        if moved.size:
            k = start + int(moved[0])
            if not sim.planned_travel_m.any():
                reason = f"the object moved {displacement_mm[k]:.1f} mm from its settled pose (bound {limit_mm:.1f} mm)"
            else:
                reason = (
                    f"the object moved {off_path_mm[k]:.1f} mm off its planned travel ({np.linalg.norm(sim.planned_travel_m) * 1e3:.1f} mm "
                    f"from the settled pose towards the last grasp's place; bound {limit_mm:.1f} mm)"
                )
            failures.append((k, "displacement", reason))
        rest_steps = max(1, round(settings.rest_window_s / plan.timestep_s))
        if diverged_step >= plan.nstep and n == plan.nstep:
            speed = float(np.linalg.norm(object_xyz[-1] - object_xyz[-1 - rest_steps]) * 1e3 / settings.rest_window_s)
            if speed > settings.rest_speed_mm_s:
                failures.append((plan.nstep - 1, "at_rest", (
                    f"still sliding at the end of the hold: {speed:.1f} mm/s over its last {settings.rest_window_s:g} s "
                    f"(bound {settings.rest_speed_mm_s:g} mm/s)"
                )))
        else:
            speed = 0.0
        # The smooth terms (RunOutcome): steps past a divergence count as the grip fully lost.
        judged = off_path_mm[start:available]
        off_path_ratio = float(judged.max() / limit_mm) if judged.size else _UNJUDGED_RATIO
        every_sample = np.arange(start, n, every)
        target_n = _GRIP_TARGET_FACTOR * settings.min_contact_force_n
        short = np.ones(every_sample.size)
        ok = every_sample < available
        short[ok] = 0.5 * (
            np.clip(1.0 - thumb_n[every_sample[ok]] / target_n, 0.0, 1.0) + np.clip(1.0 - other_n[every_sample[ok]] / target_n, 0.0, 1.0)
        )
        grip_deficit = float(short.mean()) if short.size else 1.0
        return _Trace(
            failures, diverged_step, displacement_mm, object_quat, start,
            off_path_ratio, grip_deficit, speed / settings.rest_speed_mm_s,
        )

    def _analyse_run(self, sim: Simulation, r: int) -> RunReport:
        """The held rule on one run (ValidationSettings documents every threshold)."""
        scene, lay, plan, model = sim.scene, sim.layout, sim.schedule, sim.models[r]
        states = sim.states[r]
        trace = self._trace(sim, r)
        failures, displacement_mm, object_quat, start = trace.failures, trace.displacement_mm, trace.object_quat, trace.start
        first = _first(failures) if failures else None
        settings = self.settings

        data = mujoco.MjData(model)
        waypoints = []
        for k, (step, t) in enumerate(zip(plan.waypoint_steps, plan.waypoint_times_s)):
            if step >= min(trace.diverged_step, states.shape[0]):  # diverged, or not simulated (stopped early)
                break
            ctrl = plan.control[step, lay.ctrl : lay.ctrl + model.nu]
            contacts = object_contacts(scene, model, data, states[step], ctrl)
            waypoints.append(
                WaypointContact(
                    step=k,
                    fingers_in_contact=contacts.parts,
                    n_contacts=contacts.n_contacts,
                    normal_force_n=contacts.normal_force_n,
                    displacement_mm=float(displacement_mm[step]),
                    rotation_deg=float(_rotation_angle_deg(object_quat[start], object_quat[step])),
                    max_displacement_mm=float(displacement_mm[start : step + 1].max()),
                    time_s=float(t),
                )
            )
        mass = float(model.body_mass[scene.object_body])
        friction = float(model.geom_friction[scene.object_geom, 0])
        required_n = settings.disturbance_weight_factor * mass * GRAVITY_M_S2
        if first is None:
            return RunReport(True, -1, "", tuple(waypoints), 0.0, (), mass, friction, "", -1.0, required_n)
        step, rule, reason = first
        at = 0 if rule == "settle" else _waypoint_at(plan, step)
        when = 0.0 if rule == "settle" else float(plan.time_s(step))
        return RunReport(False, at, reason, tuple(waypoints), 0.0, (), mass, friction, rule, when, required_n)

    def _with_margins(self, sim: Simulation, reports: list[RunReport], threads: int | None = None) -> list[RunReport]:
        """Grip margins of the held runs' final grasps, all directions in one rollout; a grasp
        that does not resist the required disturbance in every direction fails the rule."""
        scene, lay, plan, models, states = sim.scene, sim.layout, sim.schedule, sim.models, sim.states
        held = [r for r, report in enumerate(reports) if report.held]
        if not held:
            return reports
        settings = self.settings
        directions = np.array(settings.margin_directions, dtype=np.float64)
        control, force_n = margin_control(scene, lay, plan.final_ctrl, directions, settings)
        n_dir = len(directions)
        # Damped like the settle: a slip starts at the same force (the ramp is quasi-static), but a
        # few-gram object pushed out at up to 10 N no longer accelerates until MuJoCo diverges.
        ramp_models = {
            r: damped_model(scene, models[r], settings.margin_damping_n_s_per_m, settings.margin_damping_nm_s_per_rad)
            for r in held
        }
        batch_models = [ramp_models[r] for r in held for _ in range(n_dir)]
        starts = np.stack([states[r, -1] for r in held for _ in range(n_dir)])
        batch_control = np.concatenate([control] * len(held))
        ramps, _ = self._rollout(batch_models, starts, batch_control, threads)
        sl = slice(lay.qpos + scene.object_qpos, lay.qpos + scene.object_qpos + 3)
        slip_mm = np.linalg.norm(ramps[:, :, sl] - starts[:, None, sl], axis=2) * 1e3
        slipped = slip_mm > settings.margin_slip_mm
        first = np.where(slipped.any(axis=1), slipped.argmax(axis=1), -1)
        margins = np.where(first >= 0, force_n[np.maximum(first, 0)], settings.margin_max_force_n)
        margins[~np.all(np.isfinite(ramps), axis=(1, 2))] = 0.0
        out = list(reports)
        for i, r in enumerate(held):
            by_direction = tuple(float(m) for m in margins[i * n_dir : (i + 1) * n_dir])
            report = dataclasses.replace(reports[r], grip_margin_n=min(by_direction), margin_by_direction_n=by_direction)
            weakest = int(np.argmin(by_direction))
            if by_direction[weakest] < report.required_margin_n:
                report = dataclasses.replace(
                    report,
                    held=False,
                    first_failing_step=len(plan.waypoint_steps) - 1,
                    failed_rule="disturbance",
                    failure_time_s=float(plan.time_s(plan.nstep - 1)),
                    failure_reason=(
                        f"the final grasp resists {by_direction[weakest]:.2f} N along {_direction_name(directions[weakest])}, "
                        f"less than the {report.required_margin_n:.2f} N required "
                        f"({settings.disturbance_weight_factor:g} x the object's weight)"
                    ),
                )
            out[r] = report
        return out


_pools = threading.local()


def rollout_pool(nthread: int) -> mujoco.rollout.Rollout:
    """A persistent mujoco.rollout thread pool of ``nthread`` threads for the calling thread: a
    search rolls out a batch per iteration, and starting threads for each cost more than the
    batch's smaller steps. One per calling thread, since a pool runs one rollout at a time."""
    pools = _pools.__dict__.setdefault("by_nthread", {})
    if nthread not in pools:
        pools[nthread] = mujoco.rollout.Rollout(nthread=nthread)
    return pools[nthread]


def _first(failures: list[tuple[int, str, str]]) -> tuple[int, str, str]:
    """The failure a run reports: the earliest, ties broken in RULES order."""
    order = {rule: i for i, rule in enumerate(RULES)}
    return min(failures, key=lambda f: (f[0], order[f[1]]))


def first_reset_step(states: np.ndarray, otherwise: int) -> int:
    """The first step of a run's states (nstep, nstate) after MuJoCo reset a diverging simulation
    (and warned): time then jumps back, or the state is no longer finite; ``otherwise`` where it
    never did. Seen only after an object was dropped and tumbles away; a failure before that
    point keeps its reason."""
    reset = np.flatnonzero((np.diff(states[:, 0]) <= 0.0) | ~np.all(np.isfinite(states[1:]), axis=1))
    return int(reset[0]) + 1 if reset.size else otherwise


def finger_normal_forces_n(scene: SceneModel, sensors: np.ndarray) -> np.ndarray:
    """Per step and finger, the strongest contact's normal force on the object (N; 0 without
    contact), from a run's contact sensors (nstep, nsensordata): what the held rule reads."""
    found = sensors[:, scene.contact_sensor_adr] > 0
    return np.where(found, sensors[:, scene.contact_sensor_adr + 1], 0.0)


def _grip_text(thumb_n: float, other_n: float, settings: ValidationSettings) -> str:
    return (
        f"the thumb presses {thumb_n:.2f} N and the best other finger {other_n:.2f} N "
        f"(each needs {settings.min_contact_force_n:g} N)"
    )


def _waypoint_at(plan: Schedule, step: int) -> int:
    """The waypoint commanded during ``step`` (the last one sent by then)."""
    sent_s = (step - plan.exec_start) * plan.timestep_s + 1e-9
    return max(0, int(np.searchsorted(plan.waypoint_times_s, sent_s, side="right")) - 1)


def _direction_name(direction: np.ndarray) -> str:
    axis = int(np.argmax(np.abs(direction)))
    return ("+" if direction[axis] > 0 else "-") + "xyz"[axis] + " (palm frame)"


def _summarise(reports: list[RunReport], check, sim_ms: float, simulated_width_mm: float) -> ValidationReport:
    failing = [r for r in reports if not r.held]
    earliest = min(failing, key=lambda r: r.failure_time_s) if failing else None
    return ValidationReport(
        runs=len(reports),
        held_runs=len(reports) - len(failing),
        success=not failing,
        first_failing_step=earliest.first_failing_step if earliest else -1,
        failure_reason=earliest.failure_reason if earliest else "",
        grip_margin_n=float(np.median([r.grip_margin_n for r in reports])),
        run_reports=tuple(reports),
        precheck=check,
        sim_ms=sim_ms,
        failed_rule=earliest.failed_rule if earliest else "",
        failure_time_s=earliest.failure_time_s if earliest else -1.0,
        simulated_width_mm=simulated_width_mm,
    )

"""Validator: runs a commanded trajectory on the simulated hand holding the object.

Built once per hand at start-up; validate() is safe to call from many threads at once: the
shared compiled models are only read (each run copies its model to perturb it) and every run
gets a fresh MjData. The simulation itself runs in mujoco.rollout's C++ threads (``workers``
of them per call) with the GIL released.
"""

from __future__ import annotations

from collections.abc import Callable

import threading
import time
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np
import numpy.typing as npt

from planner.errors import InvalidRequest
from planner.hands import Hand
from planner.kinematics import Coupling
from planner.types import ObjectConfig
from planner.validate.contacts import object_contacts
from planner.validate.placement import place_object
from planner.validate.precheck import precheck
from planner.validate.protocol import (
    CONTROL_SPEC,
    Layout,
    Schedule,
    initial_state,
    layout,
    margin_control,
    open_posture_deg,
    schedule,
)
from planner.validate.report import RunReport, ValidationReport, WaypointContact
from planner.validate.scene import PALM, SceneModel, build_scene, damped_model, joint_ctrl_rad, material_of, opposition_width_m, perturbed_model
from planner.validate.settings import ValidationSettings, load_materials

DEFAULT_WORKERS = 2  # this machine's cores; see README.md "Simulation" for the measurement


@dataclass(frozen=True)
class Perturbation:
    pose: np.ndarray  # (7,) object start pose, palm frame
    mass_factor: float
    friction_factor: float


def _rotation_angle_deg(q_ref: np.ndarray, q: np.ndarray) -> float:
    """Angle of the rotation from unit quaternion q_ref to q (w x y z), degrees, in [0, 180]."""
    rotation_vector = np.empty(3)
    mujoco.mju_subQuat(rotation_vector, q, q_ref)
    return float(np.degrees(np.linalg.norm(rotation_vector)))


def perturbation(nominal_pose: np.ndarray, settings: ValidationSettings, seed: int, run: int) -> Perturbation:
    """Run ``run``'s seeded perturbation: the same (seed, run) always gives the same one."""
    rng = np.random.default_rng([seed, run])
    position = nominal_pose[:3] + rng.normal(0.0, settings.position_sigma_mm * 1e-3, 3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.normal(0.0, settings.rotation_sigma_deg))
    turn = np.empty(4)
    mujoco.mju_axisAngle2Quat(turn, axis, angle)
    quat = np.empty(4)
    mujoco.mju_mulQuat(quat, turn, nominal_pose[3:])
    mass = 1.0 + rng.uniform(-settings.mass_rel, settings.mass_rel)
    friction = 1.0 + rng.uniform(-settings.friction_rel, settings.friction_rel)
    return Perturbation(np.concatenate([position, quat]), float(mass), float(friction))


@dataclass(frozen=True, eq=False)
class Simulation:
    """The raw result of simulate(): every run's states, shape (runs, nstep, nstate)."""

    scene: SceneModel
    layout: Layout
    schedule: Schedule
    models: list
    states: np.ndarray
    perturbations: list
    nominal_pose: np.ndarray


# 1000 steps = 2 s simulated, about 25-75 ms of wall time per run on this machine.
ROLLOUT_CHUNK_STEPS = 1000


class Validator:
    """Built once per hand at start-up (compiles/caches what it can); safe for concurrent use: fresh MjData per run."""

    def __init__(self, hand: Hand, settings: ValidationSettings = ValidationSettings(), workers: int = DEFAULT_WORKERS) -> None:
        if workers < 1:
            raise ValueError(f"workers: {workers} < 1")
        self.hand = hand
        self.settings = settings
        self.workers = workers
        self._coupling = Coupling.from_toml(hand.hand_toml)
        self._materials = load_materials(hand.folder / "materials.toml")
        self._scene_xml = str(hand.folder / "scene.xml")
        self._scenes: dict[tuple, SceneModel] = {}
        self._lock = threading.Lock()
        for obj in hand.configurations.values():  # every data-set object, compiled now
            self.scene(obj)

    def scene(self, obj: ObjectConfig) -> SceneModel:
        """The compiled scene for ``obj``, built on first use and cached by shape, size and material."""
        key = (obj.shape, tuple(obj.geometry_mm), obj.opposition_along_axis, obj.material)
        with self._lock:
            cached = self._scenes.get(key)
        if cached is not None:
            return cached
        built = build_scene(self._scene_xml, obj, material_of(obj, self._materials), self._coupling, self.hand.fingers)
        built.model.opt.timestep = self.settings.timestep_s
        with self._lock:
            return self._scenes.setdefault(key, built)

    def validate(
        self,
        obj: ObjectConfig,
        positions_deg: npt.ArrayLike,
        runs: int = 3,
        seed: int = 0,
        grasp_type: str | None = None,
        stop: Callable[[str], None] | None = None,
        threads: int | None = None,
    ) -> ValidationReport:
        """Simulate ``runs`` perturbed executions of the waypoints (n_waypoints, n_motors), degrees.

        grasp_type is accepted for the caller's records; the placement rule is geometric
        (planner/validate/placement.py) and does not need it. ``stop(where)`` is called between
        the phases (a rollout runs in C++ and is not interrupted) and raises to abandon the run.
        ``threads``: rollout threads for this call (None: the validator's ``workers``).
        """
        stop = stop or (lambda where: None)
        threads = threads or self.workers
        started = time.perf_counter()
        settings = self.settings
        if not 1 <= runs <= settings.max_runs:
            raise InvalidRequest("runs", f"{runs} is outside [1, {settings.max_runs}]")
        positions = np.atleast_2d(np.asarray(positions_deg, dtype=np.float64))
        if positions.shape[1] != self.hand.n_motors or positions.shape[0] < 1:
            raise InvalidRequest("waypoints", f"need (n >= 1, {self.hand.n_motors}) motor angles, got {positions.shape}")
        if not obj.geometry_mm:
            raise InvalidRequest("object", f"object {obj.name!r} has no geometry_mm to simulate")
        stop("validation set-up")
        sim = self.simulate(obj, positions, range(runs), seed, stop, threads)
        scene, lay, plan, models, states, perturbations = (
            sim.scene, sim.layout, sim.schedule, sim.models, sim.states, sim.perturbations
        )
        nominal_pose = sim.nominal_pose
        reports = [
            self._analyse_run(scene, lay, plan, models[r], states[r], perturbations[r]) for r in range(runs)
        ]
        reports = self._with_margins(scene, lay, plan, models, states, reports, threads)
        stop("grip margin")
        check = precheck(self.hand, obj, positions, nominal_pose, settings.precheck_penetration_mm)
        return _summarise(reports, check, (time.perf_counter() - started) * 1e3)

    # --- simulation ---------------------------------------------------------------------------

    def simulate(
        self,
        obj: ObjectConfig,
        positions_deg: np.ndarray,
        runs: "range | list[int]",
        seed: int,
        stop: Callable[[str], None] | None = None,
        threads: int | None = None,
    ) -> "Simulation":
        """Roll out the protocol for the given run indices; also used by the renderer.

        The tracking part runs in chunks of ROLLOUT_CHUNK_STEPS so that ``stop`` (a deadline or
        a cancellation) is honoured within one chunk's wall time, even on long trajectories.
        """
        stop = stop or (lambda where: None)
        settings = self.settings
        positions = np.atleast_2d(np.asarray(positions_deg, dtype=np.float64))
        scene = self.scene(obj)
        lay = layout(scene.model)
        first_qpos = joint_ctrl_rad(scene, self._coupling, positions[0])
        open_deg = open_posture_deg(self.hand.lower_deg, positions[0], self.hand.preshape_kept_motors)
        open_qpos = joint_ctrl_rad(scene, self._coupling, open_deg)
        nominal_pose = place_object(scene, first_qpos, open_qpos, opposition_width_m(obj))
        plan = schedule(scene, self._coupling, positions, open_deg, settings, lay)
        perturbations = [perturbation(nominal_pose, settings, seed, r) for r in runs]
        models = [perturbed_model(scene, p.mass_factor, p.friction_factor, p.pose) for p in perturbations]
        states0 = np.stack([initial_state(scene, m, open_qpos, p.pose) for m, p in zip(models, perturbations)])
        damped = [
            damped_model(scene, m, settings.settle_damping_n_s_per_m, settings.settle_damping_nm_s_per_rad) for m in models
        ]
        # Two segments: up to the end of the damped settle with the damped models, then on.
        head = self._rollout(damped, states0, plan.control[None, : plan.damped_end], threads)
        parts = [head]
        for begin in range(plan.damped_end, plan.control.shape[0], ROLLOUT_CHUNK_STEPS):
            stop("simulation")
            end = min(begin + ROLLOUT_CHUNK_STEPS, plan.control.shape[0])
            parts.append(self._rollout(models, parts[-1][:, -1], plan.control[None, begin:end], threads))
        states = np.concatenate(parts, axis=1)
        return Simulation(scene, lay, plan, models, states, perturbations, nominal_pose)

    def _rollout(
        self, models: list[mujoco.MjModel], states0: np.ndarray, control: np.ndarray, threads: int | None = None
    ) -> np.ndarray:
        nthread = max(1, min(threads or self.workers, len(models)))
        datas = [mujoco.MjData(models[0]) for _ in range(nthread)]
        state, _ = mujoco.rollout.rollout(models, datas, states0, control, control_spec=CONTROL_SPEC)
        return state

    def _analyse_run(
        self, scene: SceneModel, lay: Layout, plan: Schedule, model: mujoco.MjModel, states: np.ndarray, p: Perturbation
    ) -> RunReport:
        settings = self.settings
        object_qpos = states[:, lay.qpos + scene.object_qpos : lay.qpos + scene.object_qpos + 7]
        # MuJoCo resets a diverging simulation (and warns): time then jumps back. Seen only after
        # an object was dropped and tumbles away; a failure before that point keeps its reason.
        reset = np.flatnonzero((np.diff(states[:, 0]) <= 0.0) | ~np.all(np.isfinite(states[1:]), axis=1))
        diverged_step = int(reset[0]) if reset.size else states.shape[0]
        data = mujoco.MjData(model)
        settled = object_qpos[plan.window_end[0]]
        waypoints, failing, reason = [], -1, ""
        for k, (start, end) in enumerate(zip(plan.window_start, plan.window_end)):
            if end >= diverged_step:
                if failing < 0:
                    failing, reason = k, "simulation diverged (MuJoCo reset the state)"
                break
            # Drift in the first window is measured from the released pose: the object may fall
            # before it ever settles.
            reference = object_qpos[plan.release_step] if k == 0 else settled
            drift_mm = np.linalg.norm(object_qpos[start : end + 1, :3] - reference[:3], axis=1) * 1e3
            ctrl = plan.control[end, lay.ctrl : lay.ctrl + model.nu]
            contacts = object_contacts(scene, model, data, states[end], ctrl)
            waypoints.append(
                WaypointContact(
                    step=k,
                    fingers_in_contact=contacts.parts,
                    n_contacts=contacts.n_contacts,
                    normal_force_n=contacts.normal_force_n,
                    displacement_mm=float(np.linalg.norm(object_qpos[end, :3] - settled[:3]) * 1e3),
                    rotation_deg=float(_rotation_angle_deg(settled[3:], object_qpos[end, 3:])),
                    max_displacement_mm=float(drift_mm.max()),
                )
            )
            if failing < 0:
                reason = _failure(contacts.parts, float(drift_mm.max()), settings.drift_bound_mm, scene.fingers.thumb)
                if reason:
                    failing = k
        mass = float(model.body_mass[scene.object_body])
        friction = float(model.geom_friction[scene.object_geom, 0])
        return RunReport(failing < 0, failing, reason, tuple(waypoints), 0.0, (), mass, friction)

    def _with_margins(
        self,
        scene: SceneModel,
        lay: Layout,
        plan: Schedule,
        models: list[mujoco.MjModel],
        states: np.ndarray,
        reports: list[RunReport],
        threads: int | None = None,
    ) -> list[RunReport]:
        """Grip margins of the held runs' final grasps, all directions in one rollout."""
        held = [r for r, report in enumerate(reports) if report.held]
        if not held:
            return reports
        settings = self.settings
        directions = np.array(settings.margin_directions, dtype=np.float64)
        control, force_n = margin_control(scene, lay, plan.final_ctrl, directions, settings)
        n_dir = len(directions)
        batch_models = [models[r] for r in held for _ in range(n_dir)]
        starts = np.stack([states[r, -1] for r in held for _ in range(n_dir)])
        batch_control = np.concatenate([control] * len(held))
        ramps = self._rollout(batch_models, starts, batch_control, threads)
        sl = slice(lay.qpos + scene.object_qpos, lay.qpos + scene.object_qpos + 3)
        slip_mm = np.linalg.norm(ramps[:, :, sl] - starts[:, None, sl], axis=2) * 1e3
        slipped = slip_mm > settings.margin_slip_mm
        first = np.where(slipped.any(axis=1), slipped.argmax(axis=1), -1)
        margins = np.where(first >= 0, force_n[np.maximum(first, 0)], settings.margin_max_force_n)
        margins[~np.all(np.isfinite(ramps), axis=(1, 2))] = 0.0
        out = list(reports)
        for i, r in enumerate(held):
            by_direction = tuple(float(m) for m in margins[i * n_dir : (i + 1) * n_dir])
            out[r] = RunReport(
                reports[r].held,
                reports[r].first_failing_step,
                reports[r].failure_reason,
                reports[r].waypoints,
                min(by_direction),
                by_direction,
                reports[r].mass_kg,
                reports[r].friction,
            )
        return out


def _failure(parts: tuple[str, ...], max_drift_mm: float, bound_mm: float, thumb: str) -> str:
    """Why a waypoint fails the success rule, or "" when it passes; ``thumb``: the hand's thumb."""
    if max_drift_mm > bound_mm:
        return f"object left the hand: drifted {max_drift_mm:.1f} mm from its settled pose (bound {bound_mm:g} mm)"
    others = [p for p in parts if p not in (thumb, PALM)]
    if thumb not in parts:
        return f"the thumb does not touch the object (touching: {', '.join(parts) or 'nothing'})"
    if not others:
        return "only the thumb touches the object"
    return ""


def _summarise(reports: list[RunReport], check, sim_ms: float) -> ValidationReport:
    failing = [r for r in reports if not r.held]
    earliest = min(failing, key=lambda r: r.first_failing_step) if failing else None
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
    )

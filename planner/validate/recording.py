"""One validated run, resampled for a file (planner/export): what a viewer replays and a reader
checks, taken from the same rollout the verdict came from.

The run is simulated again alone (its perturbation depends only on the seed and its index, and
a rollout row does not depend on the other rows), so recording costs one run's simulation, not
the validation's, and the verdict stays the validation's own.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from planner.export.types import RunRecording, Verdict
from planner.types import ValidationReport, ValidationSpec
from planner.validate.protocol import STATE_SPEC, commanded_motors_deg
from planner.validate.scene import OBJECT_BODY
from planner.validate.validator import Validator, finger_normal_forces_n, first_reset_step


def recorded_run(report: ValidationReport) -> int:
    """The run a file records: the earliest failing one (by failure time, then index), or run 0
    when all held, as the report's failure fields describe it."""
    failing = [(r.failure_time_s, i) for i, r in enumerate(report.run_reports) if not r.held]
    return min(failing)[1] if failing else 0


def scene_bytes(model: mujoco.MjModel) -> bytes:
    """The compiled scene as MuJoCo's binary model (mj_saveModel): hand, object as gripped and
    its meshes in one self-contained blob, which mujoco.MjModel.from_binary_path reads back."""
    buffer = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer.tobytes()


def record_run(
    validator: Validator, report: ValidationReport, spec: ValidationSpec, stop: Callable[[str], None] | None = None
) -> RunRecording:
    """The recording of ``report``'s recorded run (recorded_run), simulated from the ``spec``
    the validation was given: every contact sample (ValidationSettings.contact_sample_s) from the
    plan's time 0 until the run ends, or MuJoCo reset a diverged state. ``stop(where)`` as for validate."""
    run = recorded_run(report)
    positions, times, current = spec.positions_deg, spec.times_s, spec.current_deg
    sim = validator.simulate(spec, [run], stop, threads=1, until_all_failed=True)
    scene, lay, plan, model = sim.scene, sim.layout, sim.schedule, sim.models[0]
    states, sensors = sim.states[0], sim.sensors[0]
    settings = validator.settings
    end = first_reset_step(states, states.shape[0])
    every = max(1, round(settings.contact_sample_s / plan.timestep_s))
    steps = np.arange(plan.exec_start - 1, end, every)
    sample_times = np.asarray(plan.time_s(steps), dtype=np.float64)

    # The command in force during the step that produced each state (the held posture at time 0).
    commanded_deg = commanded_motors_deg(current, positions, times, sample_times - plan.timestep_s + 1e-9)
    joints = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    qpos_adr = lay.qpos + model.jnt_qposadr[joints]
    qvel_adr = lay.qpos + model.nq + model.jnt_dofadr[joints]
    obj_adr = lay.qpos + scene.object_qpos
    fingers = scene.fingers.names
    normal_n = finger_normal_forces_n(scene, sensors[steps])
    points, normals = _contact_geometry(scene, model, states[steps], plan.control[steps, lay.ctrl : lay.ctrl + model.nu], fingers)

    r = report.run_reports[run]
    verdict = Verdict(
        held=r.held, failed_rule=r.failed_rule, failing_step=r.first_failing_step, failure_time_s=r.failure_time_s,
        reason=r.failure_reason, held_runs=report.held_runs, runs=report.runs,
    )
    return RunRecording(
        run=run,
        times_s=sample_times,
        commanded_names=validator.hand.motor_names,
        commanded_rad=np.radians(commanded_deg),
        joint_names=tuple(model.joint(j).name for j in joints),
        joint_rad=states[steps][:, qpos_adr],
        joint_velocity_rad_s=states[steps][:, qvel_adr],
        object_position_m=states[steps, obj_adr : obj_adr + 3],
        object_quat_wxyz=states[steps, obj_adr + 3 : obj_adr + 7],
        fingers=fingers,
        normal_force_n=normal_n,
        contact_point_m=points,
        contact_normal=normals,
        verdict=verdict,
        object_joint=OBJECT_BODY,
        scene_mjb=scene_bytes(scene.model),
        scene_mjcf=f"robots/{validator.hand.folder.name}/scene.xml",
        sample_s=plan.timestep_s * every,
    )


def _contact_geometry(scene, model: mujoco.MjModel, states: np.ndarray, ctrl: np.ndarray, fingers: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Per sample and finger: the force-weighted mean contact point on the object (NaN without
    contact) and the unit direction the finger pushes the object in (zeros without)."""
    n, nf = states.shape[0], len(fingers)
    points = np.full((n, nf, 3), np.nan)
    normals = np.zeros((n, nf, 3))
    data = mujoco.MjData(model)
    force = np.zeros(6)
    index = {f: k for k, f in enumerate(fingers)}
    for s in range(n):
        mujoco.mj_setState(model, data, states[s], STATE_SPEC)
        data.ctrl[:] = ctrl[s]
        data.eq_active[:] = 0
        mujoco.mj_forward(model, data)
        centre = data.xpos[scene.object_body]
        weight = np.zeros(nf)
        position_sum = np.zeros((nf, 3))
        push_sum = np.zeros((nf, 3))
        for i in range(data.ncon):
            contact = data.contact[i]
            g1, g2 = int(contact.geom[0]), int(contact.geom[1])
            if scene.object_geom not in (g1, g2) or contact.exclude != 0:
                continue
            k = index.get(scene.geom_part[g2 if g1 == scene.object_geom else g1])
            if k is None:  # the palm, or a geom no finger owns
                continue
            mujoco.mj_contactForce(model, data, i, force)
            if force[0] <= 0.0:
                continue
            normal = np.array(contact.frame[:3])
            # The frame's normal points from geom 1 to geom 2; the finger pushes towards the object's centre.
            if normal @ (centre - contact.pos) < 0:
                normal = -normal
            weight[k] += force[0]
            position_sum[k] += force[0] * contact.pos
            push_sum[k] += force[0] * normal
        touching = weight > 0
        points[s, touching] = position_sum[touching] / weight[touching, None]
        lengths = np.linalg.norm(push_sum[touching], axis=1, keepdims=True)
        normals[s, touching] = push_sum[touching] / np.maximum(lengths, 1e-12)
    return points, normals

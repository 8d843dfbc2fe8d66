"""The run protocol as open-loop controls for mujoco.rollout, and the state layout it returns.

Every run of a validation is one row of a single rollout call: MuJoCo steps the rows on its
own C++ threads with the GIL released, so concurrent validations do not serialise on Python.
The controls are the actuator targets, the applied object force (grip margin) and the freeze
weld's active flag, so the whole protocol (freeze, release, settle, waypoints) needs no Python per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from planner.kinematics import Coupling
from planner.validate.scene import SceneModel, joint_ctrl_rad
from planner.validate.settings import ValidationSettings

STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
CONTROL_SPEC = (
    mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED | mujoco.mjtState.mjSTATE_EQ_ACTIVE
)


@dataclass(frozen=True)
class Layout:
    """Offsets into MuJoCo's state and control vectors (mj_stateSize, in the mjtState bit order)."""

    nstate: int
    qpos: int  # offset of qpos in a FULLPHYSICS state
    ncontrol: int
    ctrl: int  # offsets in a CONTROL_SPEC vector
    xfrc: int
    eq_active: int


def layout(model: mujoco.MjModel) -> Layout:
    time_size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
    ctrl_size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_CTRL)
    xfrc_size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_XFRC_APPLIED)
    return Layout(
        nstate=mujoco.mj_stateSize(model, STATE_SPEC),
        qpos=time_size,
        ncontrol=mujoco.mj_stateSize(model, CONTROL_SPEC),
        ctrl=0,
        xfrc=ctrl_size,
        eq_active=ctrl_size + xfrc_size,
    )


@dataclass(frozen=True)
class Schedule:
    """Controls of one run, shape (nstep, ncontrol), and the steps that mark its phases.

    State row j of a rollout is the state after step j, at time (j + 1) * dt from the start of
    the run; "execution" starts at exec_start, time 0 of the plan (the waypoints' times).
    """

    control: np.ndarray
    release_step: int  # first step with the object free (the weld off)
    damped_end: int  # first step after the damped settle (the model switches to the undamped one)
    exec_start: int  # first step of the execution: the plan's time 0
    waypoint_steps: np.ndarray  # (n_waypoints,) the step at which each waypoint's time falls
    waypoint_times_s: np.ndarray  # (n_waypoints,) the waypoints' times from the start of execution
    hold_start: int  # first step of the final hold (the last waypoint reached)
    final_ctrl: np.ndarray  # (nu,) actuator targets of the last waypoint
    timestep_s: float

    @property
    def nstep(self) -> int:
        return self.control.shape[0]

    def time_s(self, step: int | np.ndarray) -> float | np.ndarray:
        """Seconds from the start of execution at the end of ``step`` (negative before it)."""
        return (np.asarray(step) + 1 - self.exec_start) * self.timestep_s


def _steps(duration_s: float, timestep_s: float) -> int:
    return max(1, round(duration_s / timestep_s))


def commanded_motors_deg(current_deg: np.ndarray, positions_deg: np.ndarray, times_s: np.ndarray, at_s: np.ndarray) -> np.ndarray:
    """The motor command at each time of ``at_s``: waypoint k from its time on (each waypoint is
    sent to the position servos at its time_from_start, as a robot streaming the plan does),
    the held posture before the first waypoint's time."""
    k = np.searchsorted(times_s, at_s, side="right") - 1
    knots = np.vstack([current_deg, positions_deg])
    return knots[k + 1]


def schedule(
    scene: SceneModel,
    coupling: Coupling,
    current_deg: np.ndarray,
    positions_deg: np.ndarray,
    times_s: np.ndarray,
    open_deg: np.ndarray,
    settings: ValidationSettings,
    lay: Layout,
) -> Schedule:
    """Close onto the object at the held posture (frozen while the fingers approach it, then free)
    -> settle -> send each waypoint at its time -> hold the last for hold_s."""
    dt = settings.timestep_s
    n_close = _steps(settings.close_s, dt)
    n_closed = _steps(settings.closed_hold_s, dt)
    n_damped = _steps(settings.damped_settle_s, dt)
    n_settle = n_damped + _steps(settings.settle_s, dt)
    release = round(settings.close_frozen_fraction * n_close)
    closed = n_close + n_closed
    exec_start = closed + n_settle
    hold_start = exec_start + round(float(times_s[-1]) / dt)
    n_exec = hold_start - exec_start + _steps(settings.hold_s, dt)
    # Motor-space interpolation from open to the held posture (the coupling is affine, so this
    # is also a straight line in joint space).
    fractions = np.arange(1, n_close + 1)[:, None] / n_close
    closing_deg = open_deg + fractions * (current_deg - open_deg)
    held_deg = np.repeat(current_deg[None], n_closed + n_settle, axis=0)
    # Execution step j starts at time j dt (tiny slack: a waypoint due at j dt is sent at step j).
    executed_deg = commanded_motors_deg(current_deg, positions_deg, times_s, np.arange(n_exec) * dt + 1e-9)
    motors_deg = np.concatenate([closing_deg, held_deg, executed_deg])
    control = np.zeros((motors_deg.shape[0], lay.ncontrol))
    control[:, lay.ctrl + scene.hand_ctrl] = joint_ctrl_rad(scene, coupling, motors_deg)
    control[:release, lay.eq_active + scene.freeze_eq] = 1.0
    waypoint_steps = exec_start - 1 + np.round(times_s / dt).astype(int)
    final_ctrl = control[-1, lay.ctrl : lay.ctrl + scene.model.nu].copy()
    return Schedule(control, release, closed + n_damped, exec_start, waypoint_steps, np.asarray(times_s, dtype=np.float64).copy(), hold_start, final_ctrl, dt)


def initial_state(scene: SceneModel, model: mujoco.MjModel, hand_qpos_rad: np.ndarray, object_pose: np.ndarray) -> np.ndarray:
    """FULLPHYSICS state at rest: the hand at ``hand_qpos_rad`` (coupling row order), the object at its pose."""
    data = mujoco.MjData(model)
    data.qpos[scene.hand_qpos] = hand_qpos_rad
    data.qpos[scene.object_qpos : scene.object_qpos + 7] = object_pose
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state


def margin_control(
    scene: SceneModel, lay: Layout, final_ctrl: np.ndarray, directions: np.ndarray, settings: ValidationSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (n_directions, nstep, ncontrol) ramping a force on the object, and the force per step (nstep,)."""
    nstep = _steps(settings.margin_ramp_s, settings.timestep_s)
    force_n = settings.margin_max_force_n * np.arange(1, nstep + 1) / nstep
    control = np.zeros((len(directions), nstep, lay.ncontrol))
    control[:, :, lay.ctrl : lay.ctrl + scene.model.nu] = final_ctrl
    column = lay.xfrc + 6 * scene.object_body
    control[:, :, column : column + 3] = force_n[None, :, None] * directions[:, None, :]
    return control, force_n

"""Forward kinematics as a CasADi graph, generated from the hand's Pinocchio model tree (see planner/optimise/symbolic/__init__.py)."""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import casadi
import coal
import numpy as np
import pinocchio as pin

from planner.compiled import Compiled, ThreadCalls, compiled_later, sx_function
from planner.kinematics import HandKinematics


@dataclass(frozen=True, eq=False)
class SymbolicKinematics:
    """motors_deg (n_motors,) -> tips_m (3, n_tips), capsule_start_m, capsule_end_m (3, n_capsules)."""

    function: casadi.Function
    tip_names: tuple[str, ...]
    capsule_geometries: tuple[int, ...]  # collision-model index of each capsule column
    capsule_radii_m: np.ndarray  # (n_capsules,)


def _rotation_about(axis: np.ndarray, angle: casadi.SX) -> casadi.SX:
    """Rodrigues: exp([axis]x angle) for a unit axis."""
    k = casadi.DM(pin.skew(axis))
    return casadi.DM.eye(3) + casadi.sin(angle) * k + (1 - casadi.cos(angle)) * casadi.mtimes(k, k)


def _joint_rotation(joint: pin.JointModel, angle: casadi.SX) -> casadi.SX:
    c, s = casadi.cos(angle), casadi.sin(angle)
    kind = joint.shortname()
    # Written out for the aligned axes: the same products Pinocchio forms, so the two agree to rounding.
    if kind == "JointModelRZ":
        return casadi.vertcat(casadi.horzcat(c, -s, 0), casadi.horzcat(s, c, 0), casadi.horzcat(0, 0, 1))
    if kind == "JointModelRY":
        return casadi.vertcat(casadi.horzcat(c, 0, s), casadi.horzcat(0, 1, 0), casadi.horzcat(-s, 0, c))
    if kind == "JointModelRX":
        return casadi.vertcat(casadi.horzcat(1, 0, 0), casadi.horzcat(0, c, -s), casadi.horzcat(0, s, c))
    if kind == "JointModelRevoluteUnaligned":
        return _rotation_about(np.asarray(joint.extract().axis, dtype=np.float64), angle)
    raise NotImplementedError(f"symbolic kinematics: joint type {kind} (hinges only)")


def _build_kinematics(kinematics: HandKinematics) -> SymbolicKinematics:
    model = kinematics.model
    if model.nq != model.nv:
        raise NotImplementedError("symbolic kinematics: hinge joints only (nq == nv)")
    motors = casadi.SX.sym("motors_deg", kinematics.n_motors)
    q = casadi.DM(kinematics.q_offset_rad) + casadi.mtimes(casadi.DM(kinematics.q_per_motor_rad_per_deg), motors)
    rotations: list[casadi.SX] = [casadi.SX.eye(3)]
    origins: list[casadi.SX] = [casadi.SX.zeros(3)]
    for j in range(1, model.njoints):  # parents precede children in Pinocchio's joint order
        joint, parent, placement = model.joints[j], model.parents[j], model.jointPlacements[j]
        r_parent = rotations[parent]
        rotations.append(casadi.mtimes(casadi.mtimes(r_parent, casadi.DM(placement.rotation)), _joint_rotation(joint, q[joint.idx_q])))
        origins.append(origins[parent] + casadi.mtimes(r_parent, casadi.DM(placement.translation)))

    def point(joint_id: int, local: np.ndarray) -> casadi.SX:
        return origins[joint_id] + casadi.mtimes(rotations[joint_id], casadi.DM(local))

    tips = []
    for name in kinematics.fingertip_frames:
        frame = model.frames[model.getFrameId(name)]
        tips.append(point(frame.parentJoint, frame.placement.translation))
    columns, radii, starts, ends = [], [], [], []
    for g, geom in enumerate(kinematics.collision_model.geometryObjects):
        if not isinstance(geom.geometry, coal.Capsule):
            continue  # the palm box: fixed, and in no pair the optimiser uses
        half = geom.geometry.halfLength * geom.placement.rotation[:, 2]
        starts.append(point(geom.parentJoint, geom.placement.translation - half))
        ends.append(point(geom.parentJoint, geom.placement.translation + half))
        columns.append(g)
        radii.append(float(geom.geometry.radius))
    function = sx_function(
        "hand_kinematics", [motors], [casadi.horzcat(*tips), casadi.horzcat(*starts), casadi.horzcat(*ends)],
        ["motors_deg"], ["tips_m", "capsule_start_m", "capsule_end_m"],
    )
    return SymbolicKinematics(function, kinematics.fingertip_names, tuple(columns), np.array(radii))


_TIPS: dict[int, Compiled] = {}
_TIP_CALLS = ThreadCalls()  # per thread: the tips of n postures' BufferedCall


def fingertips_m(kinematics: HandKinematics, motors_deg: np.ndarray) -> np.ndarray:
    """The fingertips (n, n_tips, 3) at postures (n, n_motors), metres: the symbolic forward
    kinematics as compiled C (planner/compiled.py), equal to Pinocchio's to 1e-16 m and
    a tenth of its time for a plan's 11 postures (one Python call, not one per posture)."""
    motors = np.atleast_2d(np.asarray(motors_deg, dtype=np.float64))
    n = motors.shape[0]
    with _KINEMATICS_LOCK:
        handle = _TIPS.get(id(kinematics))
    if handle is None:
        function = symbolic_kinematics(kinematics).function
        q = casadi.SX.sym("motors_deg", kinematics.n_motors)
        built = compiled_later(sx_function("fingertips", [q], [casadi.vec(function(q)[0])]))
        with _KINEMATICS_LOCK:
            handle = _TIPS.setdefault(id(kinematics), built)
            weakref.finalize(kinematics, _TIPS.pop, id(kinematics), None)
    single = handle.current
    (tips,) = _TIP_CALLS.get((id(kinematics), n), single, lambda: single.map(n))(motors.T)  # (3 n_tips, n): a posture's tips per column
    return tips.T.reshape(n, -1, 3)


_KINEMATICS: dict[int, SymbolicKinematics] = {}
_KINEMATICS_LOCK = threading.Lock()


def symbolic_kinematics(kinematics: HandKinematics) -> SymbolicKinematics:
    """The hand's symbolic forward kinematics, built once per HandKinematics."""
    key = id(kinematics)
    with _KINEMATICS_LOCK:
        built = _KINEMATICS.get(key)
        if built is None:
            built = _build_kinematics(kinematics)
            _KINEMATICS[key] = built
            weakref.finalize(kinematics, _KINEMATICS.pop, key, None)
        return built

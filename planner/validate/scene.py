"""The simulation scene: robots/<hand>/scene.xml plus the held object, built with MjSpec.

One compiled MjModel per object (shape, size, material) is cached by the Validator; each run
gets its own copy with the perturbed mass and friction, and its own MjData.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from planner.errors import InvalidRequest
from planner.hands import FingerRoles
from planner.kinematics import Coupling
from planner.types import Material, ObjectConfig

OBJECT_BODY = "object"
FREEZE_WELD = "freeze"
DEFAULT_MATERIAL = "wood"  # a client's custom object may leave the material empty
PALM = "palm"  # the part label of the body the fingers branch from, whatever its name
# MuJoCo's contact sensor: data bits (found, force) and reduce mode (maxforce: the strongest contact).
CONTACT_FOUND, CONTACT_FORCE, CONTACT_MAXFORCE = 1, 2, 2


@dataclass(frozen=True, eq=False)
class SceneModel:
    """A compiled scene for one object, and the indices the protocol needs."""

    model: mujoco.MjModel  # shared: copy before changing (see perturbed_model)
    object_body: int
    object_geom: int
    object_qpos: int  # address of the free joint's 7 qpos (position, quaternion w x y z)
    object_dof: int  # address of its 6 dofs
    freeze_eq: int
    hand_qpos: np.ndarray  # qpos address of each coupling joint, coupling row order
    hand_ctrl: np.ndarray  # actuator index of each coupling joint (actuators are named as joints)
    ctrl_low_rad: np.ndarray  # ctrlrange of those actuators
    ctrl_high_rad: np.ndarray
    geom_part: tuple[str, ...]  # per geom: finger name, "palm", "object" or "" (visual/other)
    material: Material
    fingers: FingerRoles  # the hand's (hand.toml [fingers]); geom_part names these fingers
    # sensordata address of each finger's contact sensor (fingers.names order): [found, normal
    # force, two tangential], the strongest contact of the finger's links with the object
    contact_sensor_adr: np.ndarray


def object_geom_pose(obj: ObjectConfig) -> tuple[int, np.ndarray, np.ndarray]:
    """MuJoCo geom type, size (MuJoCo conventions, m) and quat (w x y z) in the grasp frame.

    The body frame is the grasp frame (x = opposition axis), as planner.kinematics.placement's
    object_shape; MuJoCo cylinders, like coal's, run along their local z.
    """
    g = np.asarray(obj.geometry_mm, dtype=np.float64) * 1e-3
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    if obj.shape == "ball":
        return mujoco.mjtGeom.mjGEOM_SPHERE, np.array([g[0] / 2, 0, 0]), identity
    if obj.shape == "cylinder":
        size = np.array([g[0] / 2, g[1] / 2, 0])
        if obj.opposition_along_axis:  # axis along x: a quarter turn about y
            return mujoco.mjtGeom.mjGEOM_CYLINDER, size, np.array([np.sqrt(0.5), 0, np.sqrt(0.5), 0])
        return mujoco.mjtGeom.mjGEOM_CYLINDER, size, identity
    if obj.shape == "box":
        return mujoco.mjtGeom.mjGEOM_BOX, g[:3] / 2, identity
    raise InvalidRequest("object.shape", f"unknown shape {obj.shape!r}; valid: ball, cylinder, box")


def material_of(obj: ObjectConfig, materials: dict[str, Material]) -> Material:
    name = obj.material or DEFAULT_MATERIAL
    if name not in materials:
        raise InvalidRequest("object.material", f"unknown material {name!r}; valid: {', '.join(materials)}")
    return materials[name]


def _finger_chains(model: mujoco.MjModel, fingers: FingerRoles) -> tuple[dict[str, list[int]], int]:
    """Per finger its bodies from the top-level body down to its tip's, and how many of those
    (from the top) all fingers share."""
    chains = {}
    for finger in fingers.names:
        body, chain = model.site(fingers.tip_site(finger)).bodyid[0], []
        while body != 0:
            chain.append(int(body))
            body = model.body_parentid[body]
        chains[finger] = chain[::-1]
    depth = 0
    while all(len(c) > depth + 1 for c in chains.values()) and len({c[depth] for c in chains.values()}) == 1:
        depth += 1
    return chains, depth


def _body_parts(model: mujoco.MjModel, fingers: FingerRoles) -> list[str]:
    """Per body: the finger whose tip site lies on or below it, "palm" for the body the fingers'
    chains branch from, else "". Pinocchio's rule (planner/kinematics/model.py names a chain by
    its fingertip), so the validator and the planner agree without relying on body names."""
    chains, depth = _finger_chains(model, fingers)
    # The chains share the bodies from the top down to the palm, the last shared one (any above
    # it, say a forearm, stay unlabelled).
    palm = next(iter(chains.values()))[depth - 1] if depth else -1
    parts = [""] * model.nbody
    for finger, chain in chains.items():
        for body in chain[depth:]:
            parts[body] = finger
    if palm >= 0:
        parts[palm] = PALM
    return parts


def build_scene(
    scene_xml: str, obj: ObjectConfig, material: Material, coupling: Coupling, fingers: FingerRoles
) -> SceneModel:
    spec = mujoco.MjSpec.from_file(scene_xml)
    geom_type, size, quat = object_geom_pose(obj)
    body = spec.worldbody.add_body(name=OBJECT_BODY)
    # A free body at identity, posed through qpos (simulation_notes.md: Pinocchio misreads a
    # free body's quat, and one convention keeps every consumer right).
    body.add_freejoint(name=OBJECT_BODY)
    geom = body.add_geom(
        name=OBJECT_BODY,
        type=geom_type,
        size=size,
        quat=quat,
        density=material.density_kg_m3,
        friction=[material.friction, material.torsional_friction_m, material.rolling_friction_m],
        # priority 1: MuJoCo combines friction by max(), this makes the material's value win.
        priority=1,
        condim=4,
        rgba=[0.2, 0.5, 0.9, 1.0],
    )
    geom.solref = [0.005, 1.0]
    geom.solimp = [0.95, 0.99, 0.001, 0.5, 2.0]
    # Freezes the object while the fingers approach it; the protocol switches it off through
    # eq_active (a rollout control) before the close ends (ValidationSettings.close_frozen_fraction),
    # so the approach cannot knock the object away and the last of the close can settle it.
    weld = spec.add_equality(name=FREEZE_WELD, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY)
    weld.name1 = OBJECT_BODY
    weld.solref = [0.004, 1.0]
    # One contact sensor per finger (its chain's subtree against the object): rollout returns
    # sensordata every step, so the held rule reads every finger's force with no Python per step.
    chains, depth = _finger_chains(spec.compile(), fingers)
    for finger in fingers.names:
        sensor = spec.add_sensor(name=f"contact_{finger}", type=mujoco.mjtSensor.mjSENS_CONTACT)
        sensor.objtype, sensor.objname = mujoco.mjtObj.mjOBJ_XBODY, spec.bodies[chains[finger][depth]].name
        sensor.reftype, sensor.refname = mujoco.mjtObj.mjOBJ_GEOM, OBJECT_BODY
        sensor.intprm[:3] = [CONTACT_FOUND | CONTACT_FORCE, CONTACT_MAXFORCE, 1]
    model = spec.compile()
    object_body = model.body(OBJECT_BODY).id
    joint = model.joint(OBJECT_BODY)
    hand_qpos = np.array([model.joint(n).qposadr[0] for n in coupling.joint_names])
    hand_ctrl = np.array([model.actuator(n).id for n in coupling.joint_names])
    body_parts = _body_parts(model, fingers)
    parts = []
    for g in range(model.ngeom):
        if g == model.geom(OBJECT_BODY).id:
            parts.append(OBJECT_BODY)
        elif model.geom_contype[g] or model.geom_conaffinity[g]:
            parts.append(body_parts[model.geom_bodyid[g]])
        else:
            parts.append("")
    return SceneModel(
        model=model,
        object_body=object_body,
        object_geom=model.geom(OBJECT_BODY).id,
        object_qpos=int(joint.qposadr[0]),
        object_dof=int(joint.dofadr[0]),
        freeze_eq=model.equality(FREEZE_WELD).id,
        hand_qpos=hand_qpos,
        hand_ctrl=hand_ctrl,
        ctrl_low_rad=model.actuator_ctrlrange[hand_ctrl, 0].copy(),
        ctrl_high_rad=model.actuator_ctrlrange[hand_ctrl, 1].copy(),
        geom_part=tuple(parts),
        material=material,
        fingers=fingers,
        contact_sensor_adr=np.array([model.sensor(f"contact_{f}").adr[0] for f in fingers.names]),
    )


def perturbed_model(
    scene: SceneModel, mass_factor: float, friction_factor: float, pose: np.ndarray, gain_factors: np.ndarray | None = None
) -> mujoco.MjModel:
    """A private copy of the scene's model with the object's mass and friction scaled, each
    actuator's position gain scaled by ``gain_factors`` (nu,), and the freeze weld holding the
    object at ``pose`` (7: position m, quaternion w x y z, in the palm frame)."""
    model = copy.copy(scene.model)
    b, g = scene.object_body, scene.object_geom
    model.body_mass[b] *= mass_factor
    model.body_inertia[b] *= mass_factor
    # The constants derived from the masses (the free body's mass matrix dof_M0, the inverse
    # weights that scale contact softness) are computed at compile time: without this the object
    # kept its compiled inertia while its weight scaled, so it fell at mass_factor x g.
    mujoco.mj_setConst(model, mujoco.MjData(model))
    model.geom_friction[g, 0] *= friction_factor
    if gain_factors is not None:
        # A position actuator's force is kp (ctrl - q): gainprm[0] = kp, biasprm[1] = -kp.
        model.actuator_gainprm[:, 0] *= gain_factors
        model.actuator_biasprm[:, 1] *= gain_factors
    # Weld data: anchor (3), relative pose of body2 (the world) in body1 (the object): pos (3),
    # quat (4), torque scale. The world seen from the object at `pose` is the inverse pose.
    position, quat = pose[:3], pose[3:]
    inverse_quat = np.empty(4)
    mujoco.mju_negQuat(inverse_quat, quat)
    inverse_pos = np.empty(3)
    mujoco.mju_rotVecQuat(inverse_pos, -position, inverse_quat)
    model.eq_data[scene.freeze_eq, 0:3] = 0.0
    model.eq_data[scene.freeze_eq, 3:6] = inverse_pos
    model.eq_data[scene.freeze_eq, 6:10] = inverse_quat
    model.eq_data[scene.freeze_eq, 10] = 1.0
    return model


def damped_model(scene: SceneModel, model: mujoco.MjModel, linear_n_s_per_m: float, angular_nm_s_per_rad: float) -> mujoco.MjModel:
    """A copy of ``model`` with viscous damping on the object's free joint (for settling)."""
    damped = copy.copy(model)
    dof = scene.object_dof
    damped.dof_damping[dof : dof + 3] = linear_n_s_per_m
    damped.dof_damping[dof + 3 : dof + 6] = angular_nm_s_per_rad
    return damped


def joint_ctrl_rad(scene: SceneModel, coupling: Coupling, motors_deg: np.ndarray) -> np.ndarray:
    """Actuator targets (radians, coupling row order) for motor postures (..., n_motors), clamped
    to the ctrlrange MuJoCo would clamp to anyway (inputs may pass the limits by the tolerance)."""
    joints_rad = np.deg2rad(coupling.joints_deg(motors_deg))
    return np.clip(joints_rad, scene.ctrl_low_rad, scene.ctrl_high_rad)

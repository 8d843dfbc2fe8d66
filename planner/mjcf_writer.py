"""What the robots' build scripts (robots/<hand>/build_hand.py) share when they write hand.xml.

The number format, rotations (scipy's), the dynamics record and the <default> tree every hand.xml has:
one class for the hand (joint damping and armature, position actuators, sites), the collision
classes (group 3, a contype bit per finger, the palm meeting objects only), the visual class and
one class per joint holding its range and its actuator's ctrlrange together.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

OBJECT_BIT = 0  # bit of MuJoCo's default contype/conaffinity = 1: objects and the world


# The solver and contact settings every hand shares: the prototype's measurements on the iCub
# (../shared/reference/simulation_notes.md; robots/icub/README.md, "Sources of the numbers"),
# kept for the Shadow (robots/shadow/README.md, "Dynamics").
TIMESTEP_S = 0.002
ARMATURE_KGM2 = 1e-4
CONDIM = 4
SOLREF = (0.005, 1.0)
SOLIMP = (0.95, 0.99, 0.001)
IMPRATIO = 30  # the soft friction's creep


@dataclass(frozen=True)
class Dynamics:
    """Joint, actuator and solver settings of a hand (each robot's README gives their reasons);
    the solver and contact settings default to the ones every hand shares."""

    kp_nm_per_rad: float
    damping_nms_per_rad: float
    force_limit_nm: float
    armature_kgm2: float = ARMATURE_KGM2
    timestep_s: float = TIMESTEP_S
    condim: int = CONDIM
    solref: tuple[float, float] = SOLREF
    solimp: tuple[float, float, float] = SOLIMP
    impratio: float = IMPRATIO


def add_option(root: ET.Element, dynamics: Dynamics) -> ET.Element:
    """The <option> element: the timestep, the implicit-fast integrator, elliptic friction cones."""
    return sub(root, "option", timestep=fmt(dynamics.timestep_s), integrator="implicitfast", cone="elliptic", impratio=fmt(dynamics.impratio))


@dataclass(frozen=True)
class HandDefaults:
    """The per-hand parts of the <default> tree (attributes in the order they are written)."""

    hand_class: str  # e.g. "icub_hand"
    joint: Mapping[str, str]  # joint attributes before damping and armature (type, axis)
    site_radius_m: float
    collision_shape: Mapping[str, str]  # collision geom attributes before group (type, size)
    collision_rgba: str
    palm_shape: Mapping[str, str]  # palm geom attributes before contype (type)
    visual_shape: Mapping[str, str]  # visual geom attributes before group (type, size)
    finger_bits: Sequence[tuple[str, int]]  # (finger, its contype bit), in the order written
    joint_ranges_rad: Sequence[tuple[str, float, float]]  # (joint, low, high), in the order written


def fmt(x: float) -> str:
    """Nine significant digits: sub-nanometre, sub-nanoradian, and stable across platforms."""
    s = f"{x:.9g}"
    return "0" if s in ("-0", "0") else s


def fmt_vec(values: npt.ArrayLike) -> str:
    return " ".join(fmt(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())


def quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), MuJoCo's order, of a rotation matrix (scipy's Rotation; not
    MuJoCo's own, so that only planner/validate imports mujoco)."""
    q = Rotation.from_matrix(np.asarray(rotation, dtype=np.float64)).as_quat(scalar_first=True)
    # One sign convention (w >= 0) so the file does not flip between equivalent quaternions.
    q = q if q[0] >= 0 else -q
    return q / np.linalg.norm(q)


def quat_to_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), normalised first."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True).as_matrix()


def axis_angle_matrix(axis: npt.ArrayLike, angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about ``axis`` (normalised first)."""
    unit = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    return Rotation.from_rotvec(unit * angle_rad).as_matrix()


def sub(parent: ET.Element, tag: str, **attributes: str) -> ET.Element:
    return ET.SubElement(parent, tag, attributes)


def collision_masks(bit: int, all_bits: Sequence[int]) -> tuple[int, int]:
    """contype/conaffinity of one finger's geoms.

    MuJoCo collides two geoms when (contype1 & conaffinity2) or (contype2 & conaffinity1).
    A finger's contype is its own bit; its conaffinity holds the object bit and every other
    finger's bit. So a finger touches objects (contype 1, MuJoCo's default) and other fingers,
    but never itself (neighbouring links overlap at their shared joint by construction) and not
    the palm, whose geometry encloses the finger bases.
    """
    others = sum(1 << b for b in all_bits if b != bit)
    return 1 << bit, (1 << OBJECT_BIT) | others


def add_defaults(root: ET.Element, spec: HandDefaults, dynamics: Dynamics) -> None:
    default = sub(root, "default")
    hand = sub(default, "default", **{"class": spec.hand_class})
    sub(hand, "joint", **spec.joint, damping=fmt(dynamics.damping_nms_per_rad), armature=fmt(dynamics.armature_kgm2))
    sub(hand, "position", kp=fmt(dynamics.kp_nm_per_rad), forcerange=fmt_vec([-dynamics.force_limit_nm, dynamics.force_limit_nm]))
    sub(hand, "site", type="sphere", size=fmt(spec.site_radius_m), group="4", rgba="1 0.3 0.3 1")
    # Group 3 holds collision geometry (hidden in the viewer by default, Menagerie's convention;
    # Pinocchio's MJCF parser also reads group > 2 as collision-only).
    collision = sub(hand, "default", **{"class": "collision"})
    sub(
        collision, "geom", **spec.collision_shape, group="3", condim=str(dynamics.condim),
        solref=fmt_vec(dynamics.solref), solimp=fmt_vec(dynamics.solimp), rgba=spec.collision_rgba,
    )
    # The palm only meets objects: it encloses the finger bases, so palm-finger contacts would be
    # permanent and meaningless.
    palm = sub(collision, "default", **{"class": "collision_palm"})
    sub(palm, "geom", **spec.palm_shape, contype="0", conaffinity=str(1 << OBJECT_BIT))
    bits = [b for _, b in spec.finger_bits]
    for finger, bit in spec.finger_bits:
        contype, conaffinity = collision_masks(bit, bits)
        cls = sub(collision, "default", **{"class": f"collision_{finger}"})
        sub(cls, "geom", contype=str(contype), conaffinity=str(conaffinity))
    # Visual copies of the same shapes, massless and contact-free, in group 2 (shown).
    visual = sub(hand, "default", **{"class": "visual"})
    sub(visual, "geom", **spec.visual_shape, group="2", contype="0", conaffinity="0", density="0", rgba="0.85 0.85 0.82 1")
    # One class per joint sets the joint range and its actuator's ctrlrange together, as MuJoCo
    # Menagerie does, so the two cannot disagree.
    for joint, low_rad, high_rad in spec.joint_ranges_rad:
        span = fmt_vec([low_rad, high_rad])
        cls = sub(hand, "default", **{"class": joint})
        sub(cls, "joint", range=span)
        sub(cls, "position", ctrlrange=span)

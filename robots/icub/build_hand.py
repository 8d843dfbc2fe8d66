"""Write hand.xml, the MJCF description of the classic iCub right hand, from its DH tables.

Run from anywhere: ``python robots/icub/build_hand.py [--out PATH]``. This script is the source
of truth for hand.xml; edit it, never the XML. Motor limits and the motor -> joint coupling are
read from hand.toml beside it, so the joint ranges follow the planner's own metadata.

Sources (see README.md):
- DH table and base transforms H0: ../../../shared/reference/icub_hand.md, which restates the
  right hand of iKin (the iCub software's forward-kinematics library, BSD-3), hand version "b"
  for the thumb.
- Simulation settings (capsule radius, actuator gains, solver options, contact parameters): the
  feasibility prototype's measurements in ../../../shared/reference/simulation_notes.md.
"""

from __future__ import annotations

import argparse
import math
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.mjcf_writer import Dynamics, HandDefaults, add_defaults, add_option, fmt, fmt_vec, quat_wxyz, sub


@dataclass(frozen=True)
class DHLink:
    """One standard-DH link: H = Rz(theta + offset) Tz(d) Tx(a) Rx(alpha)."""

    a_m: float
    d_m: float
    alpha_rad: float
    offset_rad: float
    joint: str | None  # chain joint driving theta; None for a link held at theta = 0


@dataclass(frozen=True)
class Finger:
    name: str
    base_rows: tuple[tuple[float, float, float, float], ...]  # H0 as published: 3 rows of 4
    links: tuple[DHLink, ...]
    collision_bit: int  # this finger's contype bit (planner.mjcf_writer.collision_masks)


@dataclass(frozen=True)
class Geometry:
    """Stand-in shapes: the DH chain gives no link shapes (icub_hand.md, "Geometry")."""

    capsule_radius_m: float
    palm_centre_m: tuple[float, float, float]
    palm_half_size_m: tuple[float, float, float]
    site_radius_m: float


HALF_PI = math.pi / 2
DEG = math.pi / 180

# icub_hand.md, "Chains (right hand), standard Denavit-Hartenberg" and "Base transforms H0".
# Lengths in metres, angles in radians. The H0 rotations are rounded in the source and are
# re-orthonormalised in base_transform().
FINGERS = (
    Finger(
        name="thumb",
        base_rows=(
            (0.478469, 0.063689, -0.875792, -0.024029759),
            (-0.878095, 0.039246, -0.476873, -0.01193433),
            (0.004, 0.997198, 0.074703, -0.00168926),
        ),
        links=(
            DHLink(0.0, 0.0, -HALF_PI, 0.0, "thumb_0"),
            DHLink(0.0210, 0.0056, 0.0, 0.0, None),  # dummy link, held at 0
            DHLink(0.0260, 0.0, 0.0, 0.0, "thumb_1"),
            DHLink(0.0220, 0.0, 0.0, 0.0, "thumb_2"),
            DHLink(0.0168, 0.0, -HALF_PI, 0.0, "thumb_3"),
        ),
        collision_bit=1,
    ),
    Finger(
        name="index",
        base_rows=(
            (0.898138, 0.439714, 0.0, 0.00245549),
            (-0.43804, 0.89472, 0.087156, -0.025320433),
            (0.038324, -0.078278, 0.996195, -0.010973325),
        ),
        links=(
            DHLink(0.0148, 0.0, HALF_PI, 0.0, "index_0"),
            DHLink(0.0259, 0.0, 0.0, 0.0, "index_1"),
            DHLink(0.0220, 0.0, 0.0, 0.0, "index_2"),
            DHLink(0.0168, 0.0, -HALF_PI, 0.0, "index_3"),
        ),
        collision_bit=2,
    ),
    Finger(
        name="middle",
        base_rows=(
            (1.0, 0.0, 0.0, 0.0178),
            (0.0, 0.0, -1.0, -0.00830233),
            (0.0, 1.0, 0.0, -0.0118),
        ),
        links=(
            DHLink(0.0285, 0.0, 0.0, 0.0, "middle_0"),
            DHLink(0.0240, 0.0, 0.0, 0.0, "middle_1"),
            DHLink(0.0168, 0.0, -HALF_PI, 0.0, "middle_2"),
        ),
        collision_bit=3,
    ),
    Finger(
        name="ring",
        base_rows=(
            (0.9998, 0.0192, 0.0, 0.001569230),
            (0.0191, -0.9960, 0.0872, 0.007158757),
            (0.0017, -0.0871, -0.9962, -0.011458935),
        ),
        links=(
            DHLink(0.0148, 0.0, -HALF_PI, -20 * DEG, "ring_0"),
            DHLink(0.0259, 0.0, 0.0, 0.0, "ring_1"),
            DHLink(0.0220, 0.0, 0.0, 0.0, "ring_2"),
            DHLink(0.0168, 0.0, -HALF_PI, 0.0, "ring_3"),
        ),
        collision_bit=4,
    ),
    Finger(
        name="little",
        base_rows=(
            (0.9998, 0.0192, 0.0, -0.00042147),
            (0.0191, -0.9960, 0.0872, 0.0232755),
            (0.0017, -0.0871, -0.9962, -0.00956329),
        ),
        links=(
            DHLink(0.0148, 0.0, -HALF_PI, -20 * DEG, "little_0"),
            DHLink(0.0219, 0.0, 0.0, 0.0, "little_1"),
            DHLink(0.0190, 0.0, 0.0, 0.0, "little_2"),
            DHLink(0.0168, 0.0, -HALF_PI, 0.0, "little_3"),
        ),
        collision_bit=5,
    ),
)

# Capsule radius 6.5 mm (simulation_notes.md; icub_hand.md suggests 6-8 mm). The palm box is
# 60 x 60 x 20 mm (icub_hand.md): its distal face at x = +12 mm lies just proximal of the
# flexion axes of index/ring/little (x = 14-17 mm) so a curling proximal phalanx leaves it;
# across y it spans the finger bases (index y = -25 mm to little y = +23 mm, plus the capsule
# radius); in z it is centred on the finger axes (z = -10 to -12 mm), so its palmar face is at
# z = -1 mm, on the side the fingers flex towards (+z).
GEOMETRY = Geometry(
    capsule_radius_m=0.0065,
    palm_centre_m=(-0.018, -0.001, -0.011),
    palm_half_size_m=(0.030, 0.030, 0.010),
    site_radius_m=0.002,
)

# The solver and contact settings are mjcf_writer's shared ones (README.md, "Sources of the numbers").
DYNAMICS = Dynamics(kp_nm_per_rad=1.0, damping_nms_per_rad=0.02, force_limit_nm=0.25)

def rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def base_transform(finger: Finger) -> tuple[np.ndarray, np.ndarray]:
    """H0 as (rotation, translation_m), the rotation made exactly orthonormal.

    The published rotations are rounded to 4-6 digits (the ring/little blocks are off by 8e-5).
    The nearest rotation in the Frobenius norm is U V^T of the SVD R = U S V^T; this moves the
    fingertips by under 0.003 mm, far inside the 0.1 mm the reference asks for.
    """
    rows = np.array(finger.base_rows, dtype=np.float64)
    u, _, vt = np.linalg.svd(rows[:, :3])
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:  # a reflection would mean a wrong table, not rounding
        raise ValueError(f"H0 of {finger.name} is not a rotation")
    return rotation, rows[:, 3]


def joint_ranges_deg(hand_toml: dict) -> dict[str, tuple[float, float]]:
    """Each chain joint's range: the image of the motor box under its affine coupling.

    A joint is offset + sum_k c_k m_k with m_k in [min_k, max_k], so its extremes take each
    motor at whichever limit the sign of c_k favours.
    """
    lower = np.array([float(m["min_deg"]) for m in hand_toml["motors"]])
    upper = np.array([float(m["max_deg"]) for m in hand_toml["motors"]])
    ranges = {}
    for joint in hand_toml["joints"]:
        c = np.array(joint["coeffs"], dtype=np.float64)
        if c.shape != lower.shape:
            raise ValueError(f"joints.{joint['name']}.coeffs: expected {lower.size} entries, got {c.size}")
        low = float(joint["offset_deg"]) + float(np.sum(np.minimum(c * lower, c * upper)))
        high = float(joint["offset_deg"]) + float(np.sum(np.maximum(c * lower, c * upper)))
        ranges[joint["name"]] = (low, high)
    return ranges


def hand_defaults(fingers: Sequence[Finger], ranges_deg: dict[str, tuple[float, float]], geometry: Geometry) -> HandDefaults:
    radius = fmt(geometry.capsule_radius_m)
    return HandDefaults(
        hand_class="icub_hand",
        joint={"type": "hinge", "axis": "0 0 1"},
        site_radius_m=geometry.site_radius_m,
        collision_shape={"type": "capsule", "size": radius},
        collision_rgba="0.8 0.6 0.4 0.5",
        palm_shape={"type": "box"},
        visual_shape={"type": "capsule", "size": radius},
        finger_bits=[(f.name, f.collision_bit) for f in fingers],
        joint_ranges_rad=[
            (link.joint, ranges_deg[link.joint][0] * math.pi / 180, ranges_deg[link.joint][1] * math.pi / 180)
            for finger in fingers
            for link in finger.links
            if link.joint is not None
        ],
    )


def add_link_shape(body: ET.Element, finger: Finger, tip_m: np.ndarray) -> None:
    """A capsule from this body's origin (the joint) to the next DH origin, if they differ."""
    if np.linalg.norm(tip_m) < 1e-9:
        return
    fromto = fmt_vec(np.concatenate([np.zeros(3), tip_m]))
    sub(body, "geom", **{"class": f"collision_{finger.name}", "fromto": fromto})
    sub(body, "geom", **{"class": "visual", "fromto": fromto})


def add_finger(palm: ET.Element, finger: Finger) -> None:
    """Nest one body per DH link.

    Body k's frame is DH frame k-1 turned by Rz(offset_k): its hinge about local z then adds
    theta_k, so joint value 0 is DH theta 0 with the offset already applied. The next body sits
    at Tz(d_k) Tx(a_k) = (a_k, 0, d_k), turned by Rx(alpha_k) Rz(offset_{k+1}). A link held at
    theta = 0 (the thumb's dummy) is a body without a joint, which MuJoCo welds to its parent.
    """
    rotation, translation_m = base_transform(finger)
    rotation = rotation @ rot_z(finger.links[0].offset_rad)
    parent = palm
    for k, link in enumerate(finger.links):
        body = sub(
            parent,
            "body",
            name=f"{finger.name}_link{k + 1}",
            pos=fmt_vec(translation_m),
            quat=fmt_vec(quat_wxyz(rotation)),
        )
        if link.joint is not None:
            sub(body, "joint", name=link.joint, **{"class": link.joint})
        tip_m = np.array([link.a_m, 0.0, link.d_m])
        add_link_shape(body, finger, tip_m)
        translation_m = tip_m
        rotation = rot_x(link.alpha_rad)
        if k + 1 < len(finger.links):
            rotation = rotation @ rot_z(finger.links[k + 1].offset_rad)
        parent = body
    # The fingertip is the origin of the last DH frame, oriented as that frame.
    sub(parent, "site", name=f"{finger.name}_tip", pos=fmt_vec(translation_m), quat=fmt_vec(quat_wxyz(rotation)))


def build_mjcf(
    fingers: Sequence[Finger], geometry: Geometry, dynamics: Dynamics, hand_toml: dict
) -> str:
    root = ET.Element("mujoco", model="icub_right_hand")
    root.append(ET.Comment(" Generated by build_hand.py from the iKin DH tables; do not edit. See README.md. "))
    # Radians everywhere (MJCF's default is degrees); orientations only as quat, never
    # eulerseq, which Pinocchio's MJCF parser misreads (simulation_notes.md).
    sub(root, "compiler", angle="radian", autolimits="true")
    add_option(root, dynamics)
    add_defaults(root, hand_defaults(fingers, joint_ranges_deg(hand_toml), geometry), dynamics)

    worldbody = sub(root, "worldbody")
    # The palm is the only top-level body (Pinocchio parses only the first) and carries no
    # joint: its frame is the iKin hand frame, the frame of every reference fingertip.
    palm = sub(worldbody, "body", name="palm", childclass="icub_hand")
    sub(
        palm,
        "geom",
        name="palm",
        pos=fmt_vec(geometry.palm_centre_m),
        size=fmt_vec(geometry.palm_half_size_m),
        **{"class": "collision_palm"},
    )
    sub(
        palm,
        "geom",
        type="box",
        pos=fmt_vec(geometry.palm_centre_m),
        size=fmt_vec(geometry.palm_half_size_m),
        **{"class": "visual"},
    )
    for finger in fingers:
        add_finger(palm, finger)

    # One position actuator per chain joint, named after it; callers map motors to joints
    # through the coupling in hand.toml (see README.md, "Actuators").
    actuator = sub(root, "actuator")
    for finger in fingers:
        for link in finger.links:
            if link.joint is not None:
                sub(actuator, "position", name=link.joint, joint=link.joint, **{"class": link.joint})

    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def main(argv: Sequence[str] | None = None) -> None:
    here = Path(__file__).resolve().parent
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=here / "hand.xml", help="where to write the MJCF")
    parser.add_argument("--toml", type=Path, default=here / "hand.toml", help="motor limits and coupling")
    args = parser.parse_args(argv)
    with open(args.toml, "rb") as f:
        hand_toml = tomllib.load(f)
    text = build_mjcf(FINGERS, GEOMETRY, DYNAMICS, hand_toml)
    args.out.write_text(text, encoding="utf-8", newline="\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

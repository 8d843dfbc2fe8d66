"""Write hand.xml, the MJCF description of the Shadow Dexterous Hand, from OpenAI's model.

Run from anywhere: ``python robots/shadow/build_hand.py [--out PATH]``. This script is the
source of truth for hand.xml (and for LICENSE.md beside it); edit it, never the XML.

Source: OpenAI's Shadow hand (``envs/assets/hand/robot.xml``) as shipped by gymnasium-robotics
1.4.2, located without importing the package (importing it prints warnings and imports
gymnasium). OpenAI's model is based on ShadowRobot's sr_common description and on Vikash
Kumar's Apache-2.0 code; its notice (``envs/assets/LICENSE.md``, the "ShadowHand" section) is
copied to LICENSE.md beside the output, as the model requires. What is kept, dropped and changed
is listed in README.md ("Derivation, step by step"); in short:

- kept: the bodies from the palm down (positions, orientations), the joint axes and ranges,
  the inertials, the collision capsules and boxes of class robot0:DC_Hand (sizes as published),
  the fingertip sites S_*tip;
- dropped: the forearm, the wrist and its joints WRJ1/WRJ0 (the palm is the fixed top-level
  body), the mesh visuals, touch sites, tendons, contact pairs, sensors, OpenAI's size/visual
  blocks and its tendon-coupled actuators;
- changed: the palm frame is turned into the planner's (x along the fingers, +z palmar), joints
  take Shadow's own numbering (OpenAI's FFJ0 is Shadow's FFJ1, ...), the little finger's
  metacarpal joint (OpenAI LFJ4 = Shadow LFJ5, not in the recorded data) is fixed at 0 and its
  body merged into the palm, one position actuator per joint, per-finger collision bits.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import importlib.util
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.mjcf_writer import Dynamics, HandDefaults, add_defaults, add_option, axis_angle_matrix, fmt, fmt_vec, quat_to_matrix, quat_wxyz, sub

PACKAGE = "gymnasium_robotics"
DISTRIBUTION = "gymnasium-robotics"
PACKAGE_VERSION = "1.4.2"
PREFIX = "robot0:"


# kp and the force limit are the iCub's (1 N m/rad, 0.25 N m) doubled: the Shadow's phalanges
# are about 3x heavier and 1.5x longer (OpenAI's inertials: 10-16 g, a finger 44 g, the thumb
# 60 g; the iCub's phalanges 3-5 g), and the real hand's joints give roughly 0.3-0.5 N m, so
# 0.5 N m is its upper end; kp / force limit stays the iCub's 4 /rad (the servo saturates 14 deg
# short of its target, as on the iCub). Damping near critical at kp 2: 2 sqrt(kp (I + armature))
# is 0.030 (J1) to 0.050 (THJ4) N m s/rad with the link inertias of MuJoCo's mass matrix at the
# open hand (J3 1.5e-4 kg m^2: 0.044). Armature and every solver and contact setting are the
# iCub's (simulation_notes.md, the prototype's measurements). README.md, "Dynamics".
DYNAMICS = Dynamics(kp_nm_per_rad=2.0, damping_nms_per_rad=0.04, force_limit_nm=0.5)

SITE_RADIUS_M = 0.002

# OpenAI's two-letter finger prefix -> (our finger name, its collision bit). The finger name is
# the fingertip site's prefix (<finger>_tip), the planner's name of the finger. "first" is
# Shadow's name of the index finger (FF = first finger).
FINGERS = {
    "th": ("thumb", 1),
    "ff": ("first", 2),
    "mf": ("middle", 3),
    "rf": ("ring", 4),
    "lf": ("little", 5),
}
FINGER_ORDER = ("ff", "mf", "rf", "lf", "th")  # the order of the palm's children in robot.xml

# OpenAI numbers the joints of a finger from 0 (distal) up; Shadow numbers them from 1. The
# little finger's metacarpal joint (OpenAI LFJ4, Shadow LFJ5) is not in the recorded data: its
# body is merged into the palm (the joint held at 0).
FIXED_JOINT = "LFJ4"
FIXED_BODY = "lfmetacarpal"
WRIST_JOINTS = ("WRJ1", "WRJ0")  # the palm is fixed: the wrist (in robot0:palm and above) is dropped
DROPPED_JOINTS = (FIXED_JOINT, *WRIST_JOINTS)

# The palm frame of the planner (planner/validate/settings.py): x along the fingers, +z the
# palmar normal (the side the fingers flex towards), y = z x x. In OpenAI's palm frame the
# fingers point along +z and flex (FFJ2 positive about +x) towards -y. Rows: the new axes in old
# coordinates, so new = PALM_ROTATION @ old: x' = z, y' = -x, z' = -y.
PALM_ROTATION = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def package_dir() -> Path:
    """gymnasium_robotics' folder, found without importing it."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit(f"{DISTRIBUTION} {PACKAGE_VERSION} is not installed (pip install {DISTRIBUTION}=={PACKAGE_VERSION})")
    version = importlib.metadata.version(DISTRIBUTION)
    if version != PACKAGE_VERSION:
        raise SystemExit(f"{DISTRIBUTION} {version} installed; this script reads {PACKAGE_VERSION}'s model")
    return Path(spec.submodule_search_locations[0])


def vec(text: str | None, default: Sequence[float]) -> np.ndarray:
    return np.array([float(v) for v in text.split()] if text else default, dtype=np.float64)


def orientation(element: ET.Element) -> np.ndarray:
    """The rotation an element's orientation attributes give (OpenAI's file uses radians).

    Only quat and axisangle occur below OpenAI's palm; anything else is refused rather than
    guessed (euler's sequence would come from a compiler block this script does not read).
    """
    attrs = [a for a in ("quat", "axisangle", "euler", "xyaxes", "zaxis") if a in element.attrib]
    if not attrs:
        return np.eye(3)
    if attrs == ["quat"]:
        return quat_to_matrix(vec(element.get("quat"), ()))
    if attrs == ["axisangle"]:
        x, y, z, angle = vec(element.get("axisangle"), ())
        return axis_angle_matrix([x, y, z], angle)
    raise ValueError(f"{element.tag} {element.get('name')}: orientation {attrs} not handled")


def strip(name: str) -> str:
    if not name.startswith(PREFIX):
        raise ValueError(f"{name!r}: expected OpenAI's {PREFIX!r} prefix")
    return name[len(PREFIX) :]


def shadow_joint_name(openai_name: str) -> str:
    """OpenAI's robot0:FFJ0 -> Shadow's FFJ1 (OpenAI numbers each finger's joints one below)."""
    name = strip(openai_name)
    return f"{name[:3]}{int(name[3:]) + 1}"


@dataclass
class Source:
    """OpenAI's hand as parsed: its palm body (with everything below it) and the file's sha256."""

    palm: ET.Element
    sha256: str

    def joints(self) -> list[ET.Element]:
        return [j for j in self.palm.iter("joint") if strip(j.get("name")) not in DROPPED_JOINTS]


def read_source(folder: Path) -> Source:
    path = folder / "envs" / "assets" / "hand" / "robot.xml"
    data = path.read_bytes()
    root = ET.fromstring(data)
    palms = [b for b in root.iter("body") if b.get("name") == PREFIX + "palm"]
    if len(palms) != 1:
        raise ValueError(f"{path}: expected one body robot0:palm, found {len(palms)}")
    return Source(palms[0], hashlib.sha256(data).hexdigest())


def hand_defaults(joints: Sequence[ET.Element]) -> HandDefaults:
    """The <default> tree's Shadow parts: shapes are set per geom (capsules and boxes), the joint
    axes per joint; the ranges are OpenAI's, as published (radians)."""
    ranges = []
    for joint in joints:
        low, high = vec(joint.get("range"), ())
        ranges.append((shadow_joint_name(joint.get("name")), float(low), float(high)))
    return HandDefaults(
        hand_class="shadow_hand",
        joint={"type": "hinge"},
        site_radius_m=SITE_RADIUS_M,
        collision_shape={},
        collision_rgba="0.4 0.5 0.6 0.5",
        palm_shape={},
        visual_shape={},
        finger_bits=[FINGERS[prefix] for prefix in ("th", *FINGER_ORDER[:-1])],
        joint_ranges_rad=ranges,
    )


def add_geom(body: ET.Element, geom: ET.Element, cls: str, name: str | None, rotation: np.ndarray, offset: np.ndarray) -> None:
    """One collision geom and its visual copy, placed by (rotation, offset) into ``body``'s frame.

    A capsule becomes a ``fromto`` segment (its axis is the geom's local z, half-length size[1]);
    a box keeps pos, its orientation as an explicit quat, and its half-sizes as published.
    """
    kind = geom.get("type")
    size = vec(geom.get("size"), ())
    pos = offset + rotation @ vec(geom.get("pos"), (0, 0, 0))
    frame = rotation @ orientation(geom)
    if kind == "capsule":
        axis = frame[:, 2] * size[1]
        shape = {"type": "capsule", "size": fmt(size[0]), "fromto": fmt_vec(np.concatenate([pos - axis, pos + axis]))}
    elif kind == "box":
        shape = {"type": "box", "pos": fmt_vec(pos), "quat": fmt_vec(quat_wxyz(frame)), "size": fmt_vec(size)}
    else:
        raise ValueError(f"geom {geom.get('name')}: type {kind!r} not handled")
    named = {"name": name} if name else {}
    sub(body, "geom", **named, **{"class": cls}, **shape)
    sub(body, "geom", **{"class": "visual"}, **shape)


def add_inertial(body: ET.Element, inertial: ET.Element, rotation: np.ndarray, offset: np.ndarray) -> None:
    """OpenAI's inertial; written as published unless it must be moved into another frame."""
    if np.allclose(rotation, np.eye(3)) and not offset.any():
        sub(body, "inertial", **dict(inertial.attrib))
        return
    attributes = dict(inertial.attrib)
    attributes["pos"] = fmt_vec(offset + rotation @ vec(inertial.get("pos"), (0, 0, 0)))
    attributes["quat"] = fmt_vec(quat_wxyz(rotation @ orientation(inertial)))
    sub(body, "inertial", **attributes)


def is_collision(geom: ET.Element) -> bool:
    return geom.get("class") == PREFIX + "DC_Hand"


def copy_contents(
    source: ET.Element, target: ET.Element, finger: str, rotation: np.ndarray, offset: np.ndarray
) -> list[tuple[ET.Element, np.ndarray, np.ndarray]]:
    """Copy a body's joint, collision geoms and fingertip site into ``target``; return its child
    bodies with the (rotation, offset) that places their frames in ``target``'s.

    Only the kept elements are copied: mesh visuals (class robot0:D_Vizual), OpenAI's 1 mm
    placeholder boxes (V_thbase, V_thhub), touch sites (class robot0:D_Touch) are dropped.
    """
    for inertial in source.findall("inertial"):
        add_inertial(target, inertial, rotation, offset)
    for joint in source.findall("joint"):
        if strip(joint.get("name")) in DROPPED_JOINTS:
            continue
        if vec(joint.get("pos"), (0, 0, 0)).any() or joint.get("type", "hinge") != "hinge":
            raise ValueError(f"joint {joint.get('name')}: only hinges at the body origin are handled")
        name = shadow_joint_name(joint.get("name"))
        sub(target, "joint", name=name, **{"class": name}, axis=fmt_vec(rotation @ vec(joint.get("axis"), ())))
    for geom in source.findall("geom"):
        if is_collision(geom):
            cls = "collision_palm" if finger == "palm" else f"collision_{finger}"
            add_geom(target, geom, cls, strip(geom.get("name")), rotation, offset)
    for site in source.findall("site"):
        name = strip(site.get("name"))
        if name.startswith("S_") and name.endswith("tip"):
            pos = offset + rotation @ vec(site.get("pos"), (0, 0, 0))
            sub(target, "site", name=f"{FINGERS[name[2:4]][0]}_tip", pos=fmt_vec(pos), quat=fmt_vec(quat_wxyz(rotation)))
    return [(child, rotation, offset) for child in source.findall("body")]


def add_body(parent: ET.Element, source: ET.Element, finger: str, rotation: np.ndarray, offset: np.ndarray) -> None:
    """A body of OpenAI's finger, its frame placed by (rotation, offset) in ``parent``'s frame.

    Only the palm's children are moved (by the palm rotation); deeper frames are relative and
    are written as published, with explicit pos and quat.
    """
    name = strip(source.get("name"))
    if name == FIXED_BODY:
        # The little finger's metacarpal with LFJ5 held at 0: a rigid part of the palm. Its
        # collision box joins the palm's; its knuckle hangs from the palm directly. (Pinocchio
        # would merge a joint-less body into the palm while MuJoCo keeps it as a body of the
        # little finger's chain; merging here keeps the planner and the validator in agreement.)
        frame = rotation @ orientation(source)
        here = offset + rotation @ vec(source.get("pos"), (0, 0, 0))
        for geom in source.findall("geom"):
            if is_collision(geom):
                add_geom(parent, geom, "collision_palm", strip(geom.get("name")), frame, here)
        for child in source.findall("body"):
            add_body(parent, child, finger, frame, here)
        return
    pos = offset + rotation @ vec(source.get("pos"), (0, 0, 0))
    frame = rotation @ orientation(source)
    body = sub(parent, "body", name=name, pos=fmt_vec(pos), quat=fmt_vec(quat_wxyz(frame)))
    for child, child_rotation, child_offset in copy_contents(source, body, finger, np.eye(3), np.zeros(3)):
        add_body(body, child, finger, child_rotation, child_offset)


def build_mjcf(source: Source, dynamics: Dynamics) -> str:
    root = ET.Element("mujoco", model="shadow_right_hand")
    root.append(
        ET.Comment(
            f" Generated by build_hand.py from OpenAI's Shadow hand ({DISTRIBUTION} {PACKAGE_VERSION}, "
            f"envs/assets/hand/robot.xml, sha256 {source.sha256}); do not edit. "
            "See README.md; LICENSE.md must be kept together with this file. "
        )
    )
    # Radians everywhere (MJCF's default is degrees); orientations only as quat, never euler
    # or eulerseq, which Pinocchio's MJCF parser can misread (simulation_notes.md).
    sub(root, "compiler", angle="radian", autolimits="true")
    add_option(root, dynamics)  # as the iCub's (README.md, Dynamics)
    joints = source.joints()
    add_defaults(root, hand_defaults(joints), dynamics)

    worldbody = sub(root, "worldbody")
    # The palm is the only top-level body (Pinocchio parses only the first), fixed (no wrist
    # joints) at the world origin: its frame, turned into the planner's, is the palm frame.
    palm = sub(worldbody, "body", name="palm", childclass="shadow_hand")
    children = copy_contents(source.palm, palm, "palm", PALM_ROTATION, np.zeros(3))
    prefixes = [strip(child.get("name"))[:2] for child, _, _ in children]
    if prefixes != list(FINGER_ORDER):
        raise ValueError(f"robot0:palm's children: expected fingers {FINGER_ORDER}, got {prefixes}")
    for child, rotation, offset in children:
        add_body(palm, child, FINGERS[strip(child.get("name"))[:2]][0], rotation, offset)

    # One position actuator per joint, named after it (planner/validate/scene.py finds the
    # actuator of each coupling joint by name); the motor -> joint map of hand.toml is applied
    # by the caller. OpenAI's tendon-coupled actuators of J1/J2 are not used: the data record
    # the two joints separately.
    actuator = sub(root, "actuator")
    for joint in palm.iter("joint"):
        name = joint.get("name")
        sub(actuator, "position", name=name, joint=name, **{"class": name})

    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def license_text(folder: Path) -> str:
    """The ShadowHand section of the package's LICENSE.md (to its end), as the package has it,
    under a header naming where it comes from, followed by the package's own (MIT) license."""
    text = (folder / "envs" / "assets" / "LICENSE.md").read_text(encoding="utf-8")
    start = text.index("# ShadowHand")
    dist = importlib.metadata.distribution(DISTRIBUTION)
    mit = next(f for f in dist.files if f.name == "LICENSE" and "licenses" in f.parts)
    mit_text = Path(dist.locate_file(mit)).read_text(encoding="utf-8")
    header = (
        "<!-- Copied by build_hand.py from gymnasium-robotics 1.4.2: the ShadowHand section of\n"
        "     gymnasium_robotics/envs/assets/LICENSE.md (verbatim, to the end of that file), then the\n"
        "     package's own license (dist-info licenses/LICENSE, verbatim). hand.xml beside this file\n"
        "     is derived from that package's envs/assets/hand/robot.xml and must be kept with it. -->\n\n"
    )
    return header + text[start:].rstrip("\n") + "\n\n# gymnasium-robotics (Farama Foundation)\n\n" + mit_text.rstrip("\n") + "\n"


def main(argv: Sequence[str] | None = None) -> None:
    here = Path(__file__).resolve().parent
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=here / "hand.xml", help="where to write the MJCF (LICENSE.md goes beside it)")
    args = parser.parse_args(argv)
    folder = package_dir()
    text = build_mjcf(read_source(folder), DYNAMICS)
    args.out.write_text(text, encoding="utf-8", newline="\n")
    license_path = args.out.parent / "LICENSE.md"
    license_path.write_text(license_text(folder), encoding="utf-8", newline="\n")
    print(f"wrote {args.out} and {license_path}")


if __name__ == "__main__":
    main()

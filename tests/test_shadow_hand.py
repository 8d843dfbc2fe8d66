"""robots/shadow: hand.xml (from OpenAI's model) in MuJoCo and Pinocchio, its metadata against the
recorded Shadow data (column order and signs), its generator, and the validator's scene."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from planner.hands import load_hand
from planner.kinematics import Coupling
from planner.types import ValidationSpec

from tests.conftest import REPO_ROOT, TOLERANCE_M
from tests.geometry_checks import assert_pinocchio_places_the_collision_geoms_as_mujoco

SHADOW_DIR = REPO_ROOT / "robots" / "shadow"
MOTORS = [f"{f}J{k}" for f in ("FF", "MF", "RF", "LF") for k in (1, 2, 3, 4)] + [f"THJ{k}" for k in (1, 2, 3, 4, 5)]
TIPS = ["thumb_tip", "first_tip", "middle_tip", "ring_tip", "little_tip"]
FLIPPED = {"FFJ4", "MFJ4", "THJ1", "THJ2"}  # hand.toml's coeffs -1 (README, "Column order ... verified")
PINCHES = (2, 7)  # palmar pinch, tip pinch (objects.toml grasp_types)


@pytest.fixture(scope="module")
def shadow_toml() -> dict:
    with open(SHADOW_DIR / "hand.toml", "rb") as f:
        return tomllib.load(f)


@pytest.fixture(scope="module")
def hand():
    return load_hand("shadow")


@pytest.fixture(scope="module")
def coupling(shadow_toml: dict) -> Coupling:
    return Coupling.from_toml(shadow_toml)


@pytest.fixture(scope="module")
def mj_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(SHADOW_DIR / "hand.xml"))


@pytest.fixture(scope="module")
def shadow_data() -> tuple[np.ndarray, np.ndarray]:
    """The recorded grasps (438, 21) in degrees and their labels (438, 2): configuration, grasp type."""
    from planner.data import resolve_data_dir

    data_dir = resolve_data_dir("shadow")
    return np.load(data_dir / "grasps.npy"), np.load(data_dir / "labels.npy").astype(int)


@pytest.fixture(scope="module")
def widths_mm(hand, shadow_data) -> np.ndarray:
    """Each recorded grasp's object opposition width (objects.toml), mm."""
    _, labels = shadow_data
    return np.array([hand.configurations[c].opposition_width_mm for c in labels[:, 0]])


@pytest.fixture(scope="module")
def limits_deg(shadow_toml: dict) -> tuple[np.ndarray, np.ndarray]:
    lower = np.array([m["min_deg"] for m in shadow_toml["motors"]], dtype=float)
    upper = np.array([m["max_deg"] for m in shadow_toml["motors"]], dtype=float)
    return lower, upper


class MujocoHand:
    """hand.xml in MuJoCo with hand.toml's coupling applied by joint name, no planner code:
    the joint angle is coeffs @ motors (+ offset), optionally with some motors' signs flipped."""

    def __init__(self, model: mujoco.MjModel, toml: dict) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.rows = np.array([j["coeffs"] for j in toml["joints"]], dtype=float)
        self.offsets_deg = np.array([j.get("offset_deg", 0.0) for j in toml["joints"]], dtype=float)
        self.qpos = [model.joint(j["name"]).qposadr[0] for j in toml["joints"]]
        self.sites = [model.site(name).id for name in TIPS]
        self.geoms = {
            f: [model.geom(f"C_{f}{link}").id for link in ("proximal", "middle", "distal")]
            for f in ("th", "ff", "mf", "rf", "lf")
        }

    def pose(self, motors_deg: np.ndarray, flip: tuple[str, ...] = ()) -> None:
        motors = np.array(motors_deg, dtype=float)
        for name in flip:
            motors[MOTORS.index(name)] *= -1.0
        self.data.qpos[:] = 0.0
        self.data.qpos[self.qpos] = np.deg2rad(self.offsets_deg + self.rows @ motors)
        mujoco.mj_kinematics(self.model, self.data)

    def tips_m(self, motors_deg: np.ndarray, flip: tuple[str, ...] = ()) -> np.ndarray:
        """(n, 5, 3) fingertip sites in the palm frame (the world: the palm is fixed at the origin)."""
        out = np.empty((len(motors_deg), len(TIPS), 3))
        for n, motors in enumerate(motors_deg):
            self.pose(motors, flip)
            out[n] = self.data.site_xpos[self.sites]
        return out

    def finger_distances_mm(self, motors_deg: np.ndarray, pairs, flip: tuple[str, ...] = ()) -> np.ndarray:
        """(n, len(pairs)) least signed distance between the collision capsules of two fingers, mm."""
        fromto = np.zeros(6)
        out = np.empty((len(motors_deg), len(pairs)))
        for n, motors in enumerate(motors_deg):
            self.pose(motors, flip)
            for k, (a, b) in enumerate(pairs):
                out[n, k] = min(
                    mujoco.mj_geomDistance(self.model, self.data, ga, gb, 0.05, fromto)
                    for ga in self.geoms[a]
                    for gb in self.geoms[b]
                )
        return out * 1000.0


@pytest.fixture(scope="module")
def mj_hand(mj_model, shadow_toml) -> MujocoHand:
    return MujocoHand(mj_model, shadow_toml)


# --- the folder and its metadata -------------------------------------------------------------


def test_robot_folder_has_its_files():
    for name in ("README.md", "LICENSE.md", "hand.toml", "hand.xml", "scene.xml", "objects.toml", "materials.toml", "build_hand.py"):
        assert (SHADOW_DIR / name).is_file(), name


def test_hand_toml_lists_the_21_recorded_joints_in_data_column_order(shadow_toml: dict, hand, shadow_data):
    grasps, _ = shadow_data
    assert shadow_toml["name"] == "shadow" and shadow_toml["mjcf"] == "hand.xml"
    assert [m["name"] for m in shadow_toml["motors"]] == MOTORS
    assert hand.n_motors == grasps.shape[1] == 21
    assert [j["name"] for j in shadow_toml["joints"]] == MOTORS
    assert all(len(j["coeffs"]) == 21 for j in shadow_toml["joints"])
    # an identity map but for the sign flips the data call for
    for row, joint in enumerate(shadow_toml["joints"]):
        expected = np.zeros(21)
        expected[row] = -1.0 if joint["name"] in FLIPPED else 1.0
        assert joint["coeffs"] == list(expected) and joint["offset_deg"] == 0.0, joint["name"]


def test_hand_toml_names_the_fingers_and_the_motor_roles(hand):
    assert hand.fingers.names == ("thumb", "first", "middle", "ring", "little")
    assert hand.fingers.thumb == "thumb" and hand.fingers.opposing_default == ("first",)
    assert hand.fingers.tip_site("first") == "first_tip"
    assert set(hand.fingers.collision_pairs) >= {("thumb", f) for f in ("first", "middle", "ring", "little")}
    roles = {m.name: m.role for m in hand.motors}
    for finger in ("FF", "MF", "RF", "LF"):
        assert [roles[f"{finger}J{k}"] for k in (1, 2, 3, 4)] == ["flexion"] * 3 + ["abduction"]
    assert [roles[f"THJ{k}"] for k in (1, 2, 3, 4, 5)] == ["flexion", "flexion", "opposition", "opposition", "opposition"]
    # the pre-shape keeps the four abductions and the thumb's THJ3..THJ5 as commanded
    assert hand.preshape_kept_motors == (3, 7, 11, 15, 18, 19, 20)


def test_the_pre_shape_opens_the_thumb_away_from_the_first_finger(hand, shadow_data):
    grasps, labels = shadow_data
    pinches = grasps[np.isin(labels[:, 1], PINCHES)]
    kin = hand.kinematics
    held = kin.fingertip_positions_m(pinches)
    opened = kin.fingertip_positions_m(np.array([hand.preshape_deg(p) for p in pinches]))
    gap_held_mm = np.linalg.norm(held[:, 0] - held[:, 1], axis=1) * 1000
    gap_open_mm = np.linalg.norm(opened[:, 0] - opened[:, 1], axis=1) * 1000
    print(f"thumb-first gap over {len(pinches)} pinches: held median {np.median(gap_held_mm):.1f} mm, "
          f"pre-shape median {np.median(gap_open_mm):.1f} mm, least opening {np.min(gap_open_mm - gap_held_mm):.1f} mm")
    assert np.all(gap_open_mm - gap_held_mm > 40.0)


def test_objects_and_materials_are_the_icub_data_sets(hand):
    icub = load_hand("icub")
    assert hand.configurations == icub.configurations
    assert hand.grasp_types == icub.grasp_types
    assert (hand.shapes, hand.size_label_range, hand.default_size_offset) == (
        icub.shapes, icub.size_label_range, icub.default_size_offset
    )
    with open(SHADOW_DIR / "materials.toml", "rb") as f, open(REPO_ROOT / "robots" / "icub" / "materials.toml", "rb") as g:
        assert tomllib.load(f) == tomllib.load(g)


def test_limit_tolerance_just_covers_the_recorded_data(shadow_toml: dict, shadow_data, limits_deg):
    grasps, _ = shadow_data
    lower, upper = limits_deg
    excess_deg = np.maximum(lower - grasps, grasps - upper).max()
    assert excess_deg == pytest.approx(9.265, abs=1e-3)  # THJ4, row 83 (hand.toml comment)
    assert excess_deg < shadow_toml["limit_tolerance_deg"] <= excess_deg + 1.0


# --- hand.xml ------------------------------------------------------------------------------


def test_every_coupling_joint_is_a_hinge_with_an_actuator_of_its_name(mj_model: mujoco.MjModel, coupling: Coupling):
    names = {mj_model.joint(i).name for i in range(mj_model.njnt)}
    assert names == set(coupling.joint_names) == set(MOTORS)
    assert all(mj_model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE for i in range(mj_model.njnt))
    actuators = {mj_model.actuator(i).name: mj_model.actuator(i) for i in range(mj_model.nu)}
    assert set(actuators) == names
    for name, actuator in actuators.items():
        assert mj_model.joint(actuator.trnid[0]).name == name  # drives the joint of its name
    assert mj_model.ntendon == 0 and mj_model.nmesh == 0 and mj_model.npair == 0


def test_hand_xml_keeps_clear_of_the_pinocchio_parser_pitfalls():
    root = ET.parse(SHADOW_DIR / "hand.xml").getroot()
    top_level = root.find("worldbody").findall("body")
    assert [b.get("name") for b in top_level] == ["palm"]  # Pinocchio reads only the first
    palm = top_level[0]
    assert palm.find("joint") is None and palm.find("freejoint") is None
    assert palm.get("pos") is None and palm.get("quat") is None  # at the origin, identity
    assert not any(a in el.attrib for el in root.iter() for a in ("euler", "eulerseq", "axisangle", "xyaxes", "zaxis"))
    assert not any(":" in el.get("name", "") for el in root.iter())
    assert all(b.get("quat") and b.get("pos") for b in palm.iter("body") if b is not palm)


def test_joint_ranges_are_the_motor_limits_through_the_coupling(mj_model: mujoco.MjModel, coupling: Coupling, limits_deg):
    lower, upper = limits_deg
    for row, name in enumerate(coupling.joint_names):
        c = coupling.matrix[row]
        expected_deg = coupling.offset_deg[row] + np.array(
            [np.minimum(c * lower, c * upper).sum(), np.maximum(c * lower, c * upper).sum()]
        )
        # hand.toml rounds OpenAI's radians to 1e-4 deg
        np.testing.assert_allclose(np.degrees(mj_model.joint(name).range), expected_deg, atol=1e-4, err_msg=name)
        np.testing.assert_allclose(np.degrees(mj_model.actuator(name).ctrlrange), expected_deg, atol=1e-4, err_msg=name)
    assert mj_model.joint("THJ1").range == pytest.approx([-1.571, 0.0])  # OpenAI's THJ0, as published


def test_the_palm_frame_is_the_planners_and_flexion_moves_the_tips_towards_plus_z(mj_hand: MujocoHand):
    tips = mj_hand.tips_m(np.zeros((1, 21)))[0]
    thumb, first, middle, ring, little = tips
    assert all(t[0] > 0.18 for t in (first, middle, ring, little))  # fingers along +x
    assert first[1] < middle[1] < ring[1] < little[1] and first[1] < 0 < little[1]  # right hand: index at -y
    assert thumb[1] < first[1]  # the thumb beside the first finger
    for finger, tip in (("FF", 1), ("MF", 2), ("RF", 3), ("LF", 4)):
        for joint in (1, 2, 3):
            motors = np.zeros(21)
            motors[MOTORS.index(f"{finger}J{joint}")] = 20.0
            moved = mj_hand.tips_m(motors[None])[0, tip] - tips[tip]
            assert moved[2] > 0.002 and moved[2] > abs(moved[1]), (finger, joint, moved)
    motors = np.zeros(21)
    motors[MOTORS.index("THJ4")] = 20.0  # the thumb swings over the palm, to +z
    assert (mj_hand.tips_m(motors[None])[0, 0] - thumb)[2] > 0.01


def test_pinocchio_and_mujoco_fingertips_agree_over_every_recorded_grasp(hand, mj_hand: MujocoHand, shadow_data):
    grasps, _ = shadow_data
    pinocchio_m = hand.kinematics.fingertip_positions_m(grasps)
    assert hand.kinematics.fingertip_frames == tuple(TIPS)
    mujoco_m = mj_hand.tips_m(grasps)
    worst_m = float(np.abs(pinocchio_m - mujoco_m).max())
    print(f"Pinocchio vs MuJoCo over {len(grasps)} grasps x 5 tips: max {worst_m * 1000:.2e} mm")
    assert worst_m < TOLERANCE_M


def test_pinocchio_reads_the_same_collision_geoms_as_mujoco(mj_model: mujoco.MjModel):
    path = str(SHADOW_DIR / "hand.xml")
    model = pin.buildModelFromMJCF(path)
    geometry = pin.buildGeomFromMJCF(model, path, pin.GeometryType.COLLISION)
    collision = [g for g in range(mj_model.ngeom) if mj_model.geom_group[g] == 3]
    # 3 palm boxes (two of the palm, the little finger's metacarpal) + 3 capsules per finger
    assert geometry.ngeoms == len(collision) == 18
    types = [mj_model.geom_type[g] for g in collision]
    assert types.count(mujoco.mjtGeom.mjGEOM_BOX) == 3 and types.count(mujoco.mjtGeom.mjGEOM_CAPSULE) == 15
    assert all(mj_model.geom_contype[g] == 0 for g in collision if mj_model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX)

    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.empty(model.nq)
        for name in model.names[1:]:
            low, high = mj_model.joint(name).range
            q[model.joints[model.getJointId(name)].idx_q] = rng.uniform(low, high)
        assert_pinocchio_places_the_collision_geoms_as_mujoco(mj_model, model, geometry, collision, q)


def test_collision_geoms_keep_openai_sizes(mj_model: mujoco.MjModel):
    # (radius, half-length) of robot0:DC_Hand's capsules as published in robot.xml
    expected = {"proximal": (0.01, 0.0225), "middle": (0.00805, 0.0125), "distal": (0.00705, 0.012)}
    for finger in ("ff", "mf", "rf", "lf"):
        for link, size in expected.items():
            assert tuple(mj_model.geom(f"C_{finger}{link}").size[:2]) == pytest.approx(size)
    for link, size in {"proximal": (0.013, 0.019), "middle": (0.011, 0.016), "distal": (0.00918, 0.013)}.items():
        assert tuple(mj_model.geom(f"C_th{link}").size[:2]) == pytest.approx(size)
    assert tuple(mj_model.geom("C_palm0").size) == pytest.approx((0.032, 0.0111, 0.049))


def test_build_script_reproduces_hand_xml_and_its_license_byte_for_byte(tmp_path: Path):
    out = tmp_path / "hand.xml"
    subprocess.run(
        [sys.executable, str(SHADOW_DIR / "build_hand.py"), "--out", str(out)],
        check=True,
        capture_output=True,
    )
    assert out.read_bytes() == (SHADOW_DIR / "hand.xml").read_bytes()
    assert (tmp_path / "LICENSE.md").read_bytes() == (SHADOW_DIR / "LICENSE.md").read_bytes()


# --- the column order and signs of the data (README.md, "Column order of the data, verified") -


def test_the_first_column_of_each_finger_is_its_distal_joint(shadow_data):
    """OpenAI's model couples J1 (distal) to J2 (middle) by a tendon, |0.00705 J1 - 0.00805 J2| <=
    0.001 (rad m). The data satisfy it with column 4f as J1 for the first, ring and little
    fingers (92-100 % of the grasps), far less with the two columns swapped (12-21 %)."""
    grasps, _ = shadow_data
    rad = np.deg2rad(grasps)
    for f, finger in ((0, "FF"), (2, "RF"), (3, "LF")):
        j1, j2 = rad[:, 4 * f], rad[:, 4 * f + 1]
        as_mapped = np.mean(np.abs(0.00705 * j1 - 0.00805 * j2) <= 0.001)
        swapped = np.mean(np.abs(0.00705 * j2 - 0.00805 * j1) <= 0.001)
        assert as_mapped > 0.9 and swapped < 0.25, (finger, as_mapped, swapped)


def _pinch_fit(mj_hand: MujocoHand, grasps, labels, widths_mm, flip=(), columns=None):
    """Over the recorded pinches: the thumb-first tip distance minus the object's width (mm), as
    (median, interquartile range, correlation of the distance with the width)."""
    rows = np.isin(labels[:, 1], PINCHES)
    motors = grasps[rows] if columns is None else grasps[rows][:, columns]
    tips = mj_hand.tips_m(motors, flip) * 1000
    distance = np.linalg.norm(tips[:, 0] - tips[:, 1], axis=1)
    excess = distance - widths_mm[rows]
    q25, q50, q75 = np.percentile(excess, [25, 50, 75])
    return q50, q75 - q25, float(np.corrcoef(distance, widths_mm[rows])[0, 1])


def test_the_thumb_signs_bring_the_thumb_tip_onto_the_object_in_recorded_pinches(mj_hand, shadow_data, widths_mm):
    """With THJ1 and THJ2 flipped (hand.toml), the thumb-first tip distance of the 163 recorded
    pinches is the object's width plus about the two pads (site to surface: 9.2 + 7.1 mm), tightly;
    flipping any one thumb joint's sign, or swapping the THJ1/THJ2 columns, fits worse."""
    grasps, labels = shadow_data
    median, spread, corr = _pinch_fit(mj_hand, grasps, labels, widths_mm)
    print(f"chosen: distance - width median {median:.1f} mm, IQR {spread:.1f} mm, correlation {corr:.3f}")
    assert 5.0 < median < 17.0 and spread < 7.5 and corr > 0.96
    for joint in ("THJ1", "THJ2", "THJ3", "THJ5"):
        m2, s2, c2 = _pinch_fit(mj_hand, grasps, labels, widths_mm, flip=(joint,))
        print(f"{joint} flipped: median {m2:.1f} mm, IQR {s2:.1f} mm, correlation {c2:.3f}")
        assert s2 > spread + 2.0 and c2 < corr - 0.02, joint
    swapped = list(range(21))
    swapped[16], swapped[17] = 17, 16
    m3, s3, c3 = _pinch_fit(mj_hand, grasps, labels, widths_mm, columns=swapped)
    assert s3 > spread + 2.0 and c3 < corr - 0.02


def test_the_thumb_sign_of_thj1_makes_pinch_tips_meet(mj_hand, shadow_data):
    """The plain version: thumb-first median distance over the pinches below 60 mm with the chosen
    signs, above 70 mm with THJ1 (or THJ2) as the data give it (OpenAI's sign)."""
    grasps, labels = shadow_data
    pinches = grasps[np.isin(labels[:, 1], PINCHES)]

    def median_mm(flip):
        tips = mj_hand.tips_m(pinches, flip)
        return float(np.median(np.linalg.norm(tips[:, 0] - tips[:, 1], axis=1)) * 1000)

    assert median_mm(()) < 60.0
    assert median_mm(("THJ1",)) > 70.0 and median_mm(("THJ2",)) > 65.0


def test_the_abduction_signs_keep_neighbouring_fingers_apart(mj_hand, shadow_data):
    """Flipping FFJ4, RFJ4 or LFJ4 drives that finger into its neighbour in many recorded grasps."""
    grasps, _ = shadow_data
    pairs = [("ff", "mf"), ("mf", "rf"), ("rf", "lf")]
    chosen = (mj_hand.finger_distances_mm(grasps, pairs) < 0).mean(axis=0)
    print("fraction of grasps with neighbours overlapping (FF-MF, MF-RF, RF-LF):", chosen.round(3))
    assert chosen[0] < 0.1 and chosen[1] == 0.0 and chosen[2] == 0.0
    ff = (mj_hand.finger_distances_mm(grasps, pairs[:1], flip=("FFJ4",)) < 0).mean()
    rf = (mj_hand.finger_distances_mm(grasps, pairs[1:2], flip=("RFJ4",)) < 0).mean()
    lf = (mj_hand.finger_distances_mm(grasps, pairs[2:], flip=("LFJ4",)) < 0).mean()
    print(f"flipped: FFJ4 {ff:.3f}, RFJ4 {rf:.3f}, LFJ4 {lf:.3f}")
    assert ff > 0.25 and rf > 0.05 and lf > 0.5


# --- simulation ------------------------------------------------------------------------------


def test_hand_holds_a_recorded_posture_for_one_second_without_warnings(coupling: Coupling, shadow_data, limits_deg):
    grasps, labels = shadow_data
    lower, upper = limits_deg
    model = mujoco.MjModel.from_xml_path(str(SHADOW_DIR / "scene.xml"))  # palm down: gravity +z
    assert tuple(model.opt.gravity) == (0.0, 0.0, 9.81)
    data = mujoco.MjData(model)
    motors_deg = np.clip(grasps[0], lower, upper)
    for name, angle_deg in zip(coupling.joint_names, coupling.joints_deg(motors_deg)):
        data.qpos[model.joint(name).qposadr[0]] = math.radians(angle_deg)
        data.ctrl[model.actuator(name).id] = math.radians(angle_deg)
    target = data.qpos.copy()
    mujoco.mj_forward(model, data)
    for _ in range(round(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert [int(w.number) for w in data.warning] == [0] * len(data.warning)
    assert np.all(np.isfinite(data.qpos))
    error_deg = np.degrees(np.abs(data.qpos - target)).max()
    print(f"tracking error after 1 s under gravity: {error_deg:.2f} deg")
    assert error_deg < 1.0


def test_the_validator_builds_every_object_scene_and_a_recorded_pinch_holds(hand, shadow_data):
    from planner.validate import Validator

    grasps, labels = shadow_data
    validator = Validator(hand)
    for obj in hand.configurations.values():
        scene = validator.scene(obj)
        parts = set(scene.geom_part)
        assert {"palm", "object", *hand.fingers.names} <= parts, obj.name
    # a recorded palmar pinch (type 2) of the medium ball (configuration 2)
    row = int(np.flatnonzero((labels[:, 1] == 2) & (labels[:, 0] == 2))[0])
    report = validator.validate(ValidationSpec.of(hand.configurations[2], grasps[row][None, :], 2, 0, validator.settings.step_s))
    assert report.held_runs == 2, report

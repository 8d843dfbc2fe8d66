"""robots/icub: hand.xml against the iKin reference in MuJoCo, its metadata, and its generator."""

from __future__ import annotations

import copy
import math
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from planner.hands import fingers_from_toml, load_hand, motors_from_toml
from planner.kinematics import Coupling

from tests.conftest import ICUB_DIR, TOLERANCE_M
from tests.geometry_checks import assert_pinocchio_places_the_collision_geoms_as_mujoco


@pytest.fixture(scope="module")
def coupling(icub_toml: dict) -> Coupling:
    return Coupling.from_toml(icub_toml)


@pytest.fixture(scope="module")
def mj_model(icub_toml: dict) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(ICUB_DIR / icub_toml["mjcf"]))


@pytest.fixture(scope="module")
def limits_deg(icub_toml: dict) -> tuple[np.ndarray, np.ndarray]:
    lower = np.array([m["min_deg"] for m in icub_toml["motors"]], dtype=float)
    upper = np.array([m["max_deg"] for m in icub_toml["motors"]], dtype=float)
    return lower, upper


def set_posture(model: mujoco.MjModel, data: mujoco.MjData, coupling: Coupling, motors_deg: np.ndarray) -> None:
    """qpos and the per-joint actuator targets from motors, by joint name (never by order)."""
    for name, angle_deg in zip(coupling.joint_names, coupling.joints_deg(motors_deg)):
        data.qpos[model.joint(name).qposadr[0]] = math.radians(angle_deg)
        data.ctrl[model.actuator(name).id] = math.radians(angle_deg)


def test_robot_folder_has_its_readme_and_metadata():
    for name in ("README.md", "hand.toml", "hand.xml", "build_hand.py"):
        assert (ICUB_DIR / name).is_file(), name


def test_hand_toml_lists_the_motors_in_data_set_order(icub_toml: dict, fk_reference: dict):
    assert [m["name"] for m in icub_toml["motors"]] == fk_reference["motor_order"]
    assert icub_toml["name"] == "icub" and icub_toml["mjcf"] == "hand.xml"
    assert all(len(j["coeffs"]) == 9 for j in icub_toml["joints"])
    assert icub_toml["fingertips"]["frames"] == ["thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip"]


def test_limit_tolerance_just_covers_the_recorded_data(icub_toml: dict, recorded_grasps_deg: np.ndarray, limits_deg):
    lower, upper = limits_deg
    excess_deg = np.maximum(lower - recorded_grasps_deg, recorded_grasps_deg - upper).max()
    assert excess_deg < icub_toml["limit_tolerance_deg"] <= excess_deg + 1.0


def test_hand_toml_names_the_finger_and_motor_roles():
    hand = load_hand("icub")
    assert hand.fingers.names == ("thumb", "index", "middle", "ring", "little")
    assert hand.fingers.thumb == "thumb" and hand.fingers.opposing_default == ("index",)
    assert hand.fingers.collision_pairs == tuple(("thumb", f) for f in ("index", "middle", "ring", "little"))
    assert hand.fingers.tip_site("index") == "index_tip"
    assert [m.role for m in hand.motors] == ["abduction", "opposition"] + ["flexion"] * 7
    # the validator's pre-shape keeps hand_finger (abduction) and thumb_oppose as commanded
    assert hand.preshape_kept_motors == (0, 1)


def _with(icub_toml: dict, edit) -> dict:
    changed = copy.deepcopy(icub_toml)
    edit(changed)
    return changed


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda t: t["motors"][3].update(role="curl"), "motors[3].role"),
        (lambda t: t["motors"][0].pop("role"), "motors[0].role"),
        (lambda t: t["fingers"].update(thumb="pollex"), "fingers.thumb"),
        (lambda t: t["fingers"].update(opposing_default=["index", "toe"]), "fingers.opposing_default[1]"),
        (lambda t: t["fingers"].update(opposing_default=["thumb"]), "fingers.opposing_default"),
        (lambda t: t["fingers"].update(opposing_default=[]), "fingers.opposing_default"),
        (lambda t: t["fingers"]["collision_pairs"].__setitem__(2, ["thumb", "thumb"]), "fingers.collision_pairs[2]"),
        (lambda t: t["fingers"]["collision_pairs"].__setitem__(1, ["thumb", "toe"]), "fingers.collision_pairs[1][1]"),
        (lambda t: t["fingers"].pop("collision_pairs"), "fingers.collision_pairs"),
        (lambda t: t.pop("fingers"), "[fingers]"),
    ],
)
def test_a_bad_role_entry_is_a_value_error_naming_its_key(icub_toml: dict, edit, key: str):
    bad = _with(icub_toml, edit)
    with pytest.raises(ValueError, match=re.escape(f"hand.toml {key}")):
        motors_from_toml(bad)
        fingers_from_toml(bad)


def test_load_hand_rejects_an_unknown_motor_role(tmp_path: Path):
    folder = tmp_path / "icub"
    folder.mkdir()
    shutil.copy(ICUB_DIR / "objects.toml", folder / "objects.toml")
    text = (ICUB_DIR / "hand.toml").read_text()
    (folder / "hand.toml").write_text(text.replace('role = "opposition"', 'role = "rotation"', 1))
    with pytest.raises(ValueError, match=r"motors\[1\]\.role \(thumb_oppose\): unknown role 'rotation'; valid: flexion"):
        load_hand("icub", tmp_path)


def test_hand_xml_has_the_19_hinges_named_in_hand_toml(mj_model: mujoco.MjModel, coupling: Coupling):
    names = {mj_model.joint(i).name for i in range(mj_model.njnt)}
    assert names == set(coupling.joint_names)
    assert all(mj_model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE for i in range(mj_model.njnt))
    assert {mj_model.actuator(i).name for i in range(mj_model.nu)} == names


def test_hand_xml_keeps_clear_of_the_pinocchio_parser_pitfalls():
    root = ET.parse(ICUB_DIR / "hand.xml").getroot()
    top_level = root.find("worldbody").findall("body")
    assert [b.get("name") for b in top_level] == ["palm"]  # Pinocchio reads only the first
    assert top_level[0].find("joint") is None and top_level[0].find("freejoint") is None
    assert not any("eulerseq" in el.attrib or "euler" in el.attrib for el in root.iter())


def test_joint_ranges_are_the_motor_limits_through_the_coupling(
    mj_model: mujoco.MjModel, coupling: Coupling, limits_deg
):
    lower, upper = limits_deg
    for row, name in enumerate(coupling.joint_names):
        c = coupling.matrix[row]
        expected_deg = coupling.offset_deg[row] + np.array(
            [np.minimum(c * lower, c * upper).sum(), np.maximum(c * lower, c * upper).sum()]
        )
        np.testing.assert_allclose(np.degrees(mj_model.joint(name).range), expected_deg, atol=1e-6)
        np.testing.assert_allclose(np.degrees(mj_model.actuator(name).ctrlrange), expected_deg, atol=1e-6)
    assert np.degrees(mj_model.joint("ring_1").range[1]) == pytest.approx(250 / 3)
    assert np.degrees(mj_model.joint("index_0").range) == pytest.approx([0.0, 20.0])


def test_mujoco_fingertip_sites_match_the_ikin_reference(
    mj_model: mujoco.MjModel, coupling: Coupling, fk_reference: dict, icub_toml: dict
):
    data = mujoco.MjData(mj_model)
    frames = icub_toml["fingertips"]["frames"]
    worst_m = 0.0
    for case in fk_reference["cases"]:
        set_posture(mj_model, data, coupling, np.array(case["motors_deg"]))
        mujoco.mj_kinematics(mj_model, data)
        for frame in frames:
            expected = np.array(case["fingertips_m"][frame.removesuffix("_tip")])
            worst_m = max(worst_m, float(np.abs(data.site(frame).xpos - expected).max()))
    print(f"MuJoCo max fingertip error over {len(fk_reference['cases'])} cases x 5 tips: {worst_m * 1000:.4f} mm")
    assert worst_m < TOLERANCE_M


def test_pinocchio_reads_the_same_collision_capsules_as_mujoco(mj_model: mujoco.MjModel):
    path = str(ICUB_DIR / "hand.xml")
    model = pin.buildModelFromMJCF(path)
    geometry = pin.buildGeomFromMJCF(model, path, pin.GeometryType.COLLISION)
    collision = [g for g in range(mj_model.ngeom) if mj_model.geom_group[g] == 3]
    assert geometry.ngeoms == len(collision) == 20  # palm box + 19 capsules

    rng = np.random.default_rng(3)
    q = rng.uniform(0.0, 1.2, size=model.nq)
    assert_pinocchio_places_the_collision_geoms_as_mujoco(mj_model, model, geometry, collision, q)


def test_hand_holds_a_recorded_posture_for_one_second_without_warnings(
    mj_model: mujoco.MjModel, coupling: Coupling, fk_reference: dict, limits_deg
):
    lower, upper = limits_deg
    # Dataset row 0, clamped into the motor limits the actuators' ctrlrange enforces anyway.
    motors_deg = np.clip(np.array(fk_reference["cases"][0]["motors_deg"]), lower, upper)
    data = mujoco.MjData(mj_model)
    set_posture(mj_model, data, coupling, motors_deg)
    target = data.qpos.copy()
    mujoco.mj_forward(mj_model, data)
    for _ in range(round(1.0 / mj_model.opt.timestep)):
        mujoco.mj_step(mj_model, data)
    assert [int(w.number) for w in data.warning] == [0] * len(data.warning)
    assert np.all(np.isfinite(data.qpos))
    # kp 1 N m/rad against the fingers' own weight: a fraction of a degree (prototype: 0.3 deg).
    assert np.degrees(np.abs(data.qpos - target)).max() < 1.0


def test_build_script_reproduces_hand_xml_byte_for_byte(tmp_path: Path):
    out = tmp_path / "hand.xml"
    subprocess.run(
        [sys.executable, str(ICUB_DIR / "build_hand.py"), "--out", str(out)],
        check=True,
        capture_output=True,
    )
    assert out.read_bytes() == (ICUB_DIR / "hand.xml").read_bytes()

"""Where the object starts: between the thumb and the opposing finger(s) where the closing hand
first spans its width, turned and offset as the grasp, not the shape, says.

The recorded postures close 10-56 mm tighter than their objects (the position servo squeezes),
so the object cannot sit where the commanded fingertips meet: the thumb would hit it long
before and push it sideways (the prototype's midpoint-of-the-commanded-tips rule). Instead:

1. At the held posture, the fingers whose last two links come within OPPOSING_TOLERANCE_MM of
   the nearest one to the thumb tip oppose it (one for pinches, two for tripods).
2. Along the closing path (motors interpolated from the pre-shape to the held posture, as the
   protocol closes), the posture where the gap between the thumb's pad and the opposing link(s)
   (centre distance minus two capsule radii) equals the object's width along the opposition
   axis (a coarse scan, then bisection).
3. The object's centre starts midway between them there, its x axis along the opposition axis.
4. Its turn about that axis (for shapes that are not round about it: boxes, cylinders held
   across) and its offset from the axis are searched: the candidate that least overlaps the palm
   and the fingers that do not oppose (MuJoCo's mj_geomDistance) while the thumb and an opposing
   finger still reach it at the held posture. Which way a box's or a side-held cylinder's other
   sides lie is therefore the grasp's choice, not a convention of objects.toml.
"""

from __future__ import annotations

import mujoco
import numpy as np

from planner.validate.scene import PALM, SceneModel

OPPOSING_TOLERANCE_MM = 10.0
CLOSING_SAMPLES = 41  # along the closing path; 2.5 % of the travel apart
SHIFTS_MM = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
N_SHIFT_DIRECTIONS = 8
SHIFT_PENALTY_PER_MM = 0.05  # prefers the smaller shift when two candidates overlap alike
N_TURNS = 12  # turns about the opposition axis tried, 15 degrees apart over a half turn
REACH_PENALTY = 10.0  # per mm the thumb or the nearest opposing finger falls short of the object, held


def _closest_on_segment(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = float(np.clip((point - a) @ ab / max(ab @ ab, 1e-18), 0.0, 1.0))
    return a + t * ab


def _capsule_ends(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> tuple[np.ndarray, np.ndarray]:
    axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
    return data.geom_xpos[g] - axis, data.geom_xpos[g] + axis


def _frame(x: np.ndarray) -> np.ndarray:
    """A rotation whose first column is x; y is perpendicular to x and the palm normal (z), as in
    planner.kinematics.placement.grasp_frame, so the pre-check's shape pose agrees."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    y = np.cross(x, helper)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def _quat(rotation: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rotation.ravel())
    return quat


def _thumb_and_closest(scene: SceneModel, data: mujoco.MjData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The thumb tip and, per other finger, its last two links' point closest to it (metres)."""
    model = scene.model
    thumb = data.site_xpos[model.site(scene.fingers.tip_site(scene.fingers.thumb)).id].copy()
    closest = {}
    for finger in scene.fingers.others:
        geoms = [g for g, part in enumerate(scene.geom_part) if part == finger]
        points = [_closest_on_segment(thumb, *_capsule_ends(model, data, g)) for g in geoms[-2:]]
        closest[finger] = min(points, key=lambda p: float(np.linalg.norm(p - thumb)))
    return thumb, closest


def opposing_fingers(scene: SceneModel, data: mujoco.MjData) -> tuple[str, ...]:
    """The fingers that oppose the thumb in the posture of ``data`` (kinematics computed)."""
    thumb, closest = _thumb_and_closest(scene, data)
    distance_mm = {f: float(np.linalg.norm(p - thumb)) * 1e3 for f, p in closest.items()}
    nearest = min(distance_mm.values())
    return tuple(f for f in scene.fingers.others if distance_mm[f] <= nearest + OPPOSING_TOLERANCE_MM)


def _thumb_and_opposer(scene: SceneModel, data: mujoco.MjData, opposing: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    thumb, closest = _thumb_and_closest(scene, data)
    return thumb, np.mean([closest[f] for f in opposing], axis=0)


def span_posture_qpos(
    scene: SceneModel, data: mujoco.MjData, open_qpos_rad: np.ndarray, hand_qpos_rad: np.ndarray,
    opposing: tuple[str, ...], width_m: float,
) -> np.ndarray:
    """The posture on the straight closing path where the thumb-opposer pad gap equals width_m
    (the last one that still spans it, to SPAN_TOLERANCE_M by bisection after a coarse scan)."""
    pad_m = 2.0 * float(scene.model.geom_size[scene.geom_part.index(scene.fingers.thumb), 0])

    def excess_m(fraction: float) -> float:
        data.qpos[scene.hand_qpos] = open_qpos_rad + fraction * (hand_qpos_rad - open_qpos_rad)
        mujoco.mj_kinematics(scene.model, data)
        thumb, other = _thumb_and_opposer(scene, data, opposing)
        return float(np.linalg.norm(other - thumb)) - pad_m - width_m

    fractions = np.linspace(0.0, 1.0, CLOSING_SAMPLES)
    if excess_m(0.0) < 0.0:
        return open_qpos_rad  # even the open pre-shape is narrower than the object
    spanning = 0.0
    for fraction in fractions[1:]:
        if excess_m(float(fraction)) < 0.0:
            low, high = spanning, float(fraction)
            for _ in range(30):
                middle = 0.5 * (low + high)
                if excess_m(middle) >= 0.0:
                    low = middle
                else:
                    high = middle
                if high - low < 1e-4:
                    break
            spanning = low
            break
        spanning = float(fraction)
    return open_qpos_rad + spanning * (hand_qpos_rad - open_qpos_rad)


def _overlap_mm(scene: SceneModel, data: mujoco.MjData, parts: set[str]) -> float:
    """Summed penetration depth of the object into the geoms of ``parts``, mm."""
    total = 0.0
    for g, part in enumerate(scene.geom_part):
        if part in parts:
            distance = mujoco.mj_geomDistance(scene.model, data, scene.object_geom, g, 0.05, None)
            total += max(0.0, -distance) * 1e3
    return total


def _distance_mm(scene: SceneModel, data: mujoco.MjData, part: str) -> float:
    """Signed distance from the object to the nearest geom of ``part``, mm (capped at 50 mm)."""
    return min(
        mujoco.mj_geomDistance(scene.model, data, scene.object_geom, g, 0.05, None) * 1e3
        for g, p in enumerate(scene.geom_part)
        if p == part
    )


def _about_x(rotation: np.ndarray, angle: float) -> np.ndarray:
    """``rotation`` turned by ``angle`` about its own first axis (the opposition axis)."""
    c, s = np.cos(angle), np.sin(angle)
    return rotation @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def place_object(
    scene: SceneModel, hand_qpos_rad: np.ndarray, open_qpos_rad: np.ndarray, width_m: float, symmetric_about_x: bool = False
) -> np.ndarray:
    """The object's starting pose (7: position m, quaternion w x y z) for the held posture.

    hand_qpos_rad / open_qpos_rad: the held posture's and the open pre-shape's joint angles in
    coupling row order (radians); width_m: the object's extent along the opposition axis;
    symmetric_about_x: the shape looks the same turned about the opposition axis (a ball, a
    cylinder held along its axis), so its turn is not searched.

    The pose is chosen by the grasp, not by a convention of the shape: its turn about the
    opposition axis and its offset from it are those that keep the palm and the fingers that do
    not oppose out of the object, while the thumb and an opposing finger still reach it at the
    held posture (a placement they cannot reach is no grasp at all).
    """
    model = scene.model
    data = mujoco.MjData(model)
    data.qpos[scene.hand_qpos] = hand_qpos_rad
    mujoco.mj_kinematics(model, data)
    opposing = opposing_fingers(scene, data)
    held = mujoco.MjData(model)
    held.qpos[scene.hand_qpos] = hand_qpos_rad
    data.qpos[scene.hand_qpos] = span_posture_qpos(scene, data, open_qpos_rad, hand_qpos_rad, opposing, width_m)
    mujoco.mj_kinematics(model, data)
    thumb, other = _thumb_and_opposer(scene, data, opposing)
    gap = other - thumb
    x = gap / max(float(np.linalg.norm(gap)), 1e-9)
    frame = _frame(x)
    centre = 0.5 * (thumb + other)
    bystanders = {PALM, *(f for f in scene.fingers.others if f not in opposing)}

    def cost(candidate: np.ndarray, quat: np.ndarray) -> float:
        for posture in (data, held):
            posture.qpos[scene.object_qpos : scene.object_qpos + 3] = candidate
            posture.qpos[scene.object_qpos + 3 : scene.object_qpos + 7] = quat
            mujoco.mj_kinematics(model, posture)
        # The thumb and the opposing fingers are meant to squeeze the object (recorded postures
        # close tighter than it), so only the bystanders' overlap counts at the span posture.
        reach_mm = max(0.0, _distance_mm(scene, held, scene.fingers.thumb)) + max(
            0.0, min(_distance_mm(scene, held, f) for f in opposing)
        )
        return _overlap_mm(scene, data, bystanders) + REACH_PENALTY * reach_mm

    turns = (0.0,) if symmetric_about_x else tuple(np.arange(N_TURNS) * np.pi / N_TURNS)
    scored = [(cost(centre, _quat(_about_x(frame, a))), k, a) for k, a in enumerate(turns)]
    rotation = _about_x(frame, min(scored)[2])
    quat = _quat(rotation)
    best, best_cost = centre, np.inf
    angles = np.arange(N_SHIFT_DIRECTIONS) * 2 * np.pi / N_SHIFT_DIRECTIONS
    for shift_mm in SHIFTS_MM:
        for angle in angles if shift_mm else angles[:1]:
            direction = rotation[:, 1] * np.cos(angle) + rotation[:, 2] * np.sin(angle)
            candidate = centre + direction * shift_mm * 1e-3
            candidate_cost = cost(candidate, quat) + SHIFT_PENALTY_PER_MM * shift_mm
            if candidate_cost < best_cost - 1e-9:
                best, best_cost = candidate, candidate_cost
    return np.concatenate([best, quat])

"""PlanFile <-> JSON, for users without ROS: the JointTrajectory's fields and the recording's
topics under the same names (conventions.py), radians and seconds, the scene model in base64."""

from __future__ import annotations

import base64
import json
import math

import numpy as np

from planner.export import conventions as c
from planner.export.types import FileError, PlanFile, RunRecording, TrajectoryData, Verdict


def _points(array: np.ndarray) -> list:
    """(n, n_fingers, 3) -> nested lists; JSON has no NaN, so a finger without contact is null."""
    return [[None if np.isnan(p).any() else p.tolist() for p in row] for row in array]


def _points_back(values: list, n_fingers: int) -> np.ndarray:
    nan = [math.nan] * 3
    return np.array([[nan if p is None else p for p in row] for row in values], dtype=np.float64).reshape(-1, n_fingers, 3)


def plan_json(plan: PlanFile) -> str:
    t = plan.trajectory
    doc: dict = {
        "format": c.FORMAT,
        "hand": plan.hand,
        "held_rad": None if plan.held_rad is None else [float(v) for v in plan.held_rad],
        "info": dict(plan.info),
        "joint_trajectory": {
            "joint_names": list(t.joint_names),
            "points": [{"positions": [float(v) for v in row], "time_from_start_s": float(s)} for row, s in zip(t.positions_rad, t.times_s)],
        },
    }
    r = plan.recording
    if r is not None:
        v = r.verdict
        doc["recording"] = {
            "run": r.run, "sample_s": r.sample_s, "object_joint": r.object_joint, "scene_mjcf": r.scene_mjcf,
            "verdict": {"held": v.held, "failed_rule": v.failed_rule, "failing_step": v.failing_step,
                        "failure_time_s": v.failure_time_s, "reason": v.reason, "held_runs": v.held_runs, "runs": v.runs},
            "time_s": r.times_s.tolist(),
            "commanded": {"name": list(r.commanded_names), "position": r.commanded_rad.tolist()},
            "simulated": {"name": list(r.joint_names), "position": r.joint_rad.tolist(), "velocity": r.joint_velocity_rad_s.tolist()},
            "object_pose": {"frame_id": c.PALM_FRAME, "position": r.object_position_m.tolist(), "orientation_wxyz": r.object_quat_wxyz.tolist()},
            "contacts": {"frame_id": c.PALM_FRAME, "fingers": list(r.fingers), "normal_force_n": r.normal_force_n.tolist(),
                         "point": _points(r.contact_point_m), "normal": r.contact_normal.tolist()},
            "scene_mjb_base64": base64.b64encode(r.scene_mjb).decode(),
        }
    return json.dumps(doc, indent=1)


def read_json(text: str, source: str = "file") -> PlanFile:
    """The PlanFile a JSON plan file holds; FileError names the part that is wrong."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as error:
        raise FileError(source, f"neither MCAP nor JSON ({error})") from None
    if not isinstance(doc, dict):
        raise FileError(source, "a JSON plan file is an object with a joint_trajectory")
    jt = doc.get("joint_trajectory")
    if not isinstance(jt, dict):
        raise FileError(f"{source}: joint_trajectory", "missing: expected {\"joint_names\": [...], \"points\": [...]}")
    names = jt.get("joint_names")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FileError(f"{source}: joint_trajectory.joint_names", "expected a list of joint names")
    points = jt.get("points")
    if not isinstance(points, list) or not points:
        raise FileError(f"{source}: joint_trajectory.points", "expected a non-empty list of points")
    rows, times = [], []
    for i, p in enumerate(points):
        where = f"{source}: joint_trajectory.points[{i}]"
        if not isinstance(p, dict):
            raise FileError(where, "expected {\"positions\": [...], \"time_from_start_s\": ...}")
        positions, time_s = p.get("positions"), p.get("time_from_start_s", 0.0)
        if not isinstance(positions, list) or len(positions) != len(names) or not all(isinstance(v, (int, float)) for v in positions):
            raise FileError(f"{where}.positions", f"expected {len(names)} numbers (radians), one per joint_names entry")
        if not isinstance(time_s, (int, float)):
            raise FileError(f"{where}.time_from_start_s", "expected a number of seconds")
        rows.append([float(v) for v in positions])
        times.append(float(time_s))
    held = doc.get("held_rad")
    recording = _recording(doc["recording"], source) if doc.get("recording") else None
    return PlanFile(
        hand=str(doc.get("hand", "")),
        trajectory=TrajectoryData(tuple(names), np.array(rows).reshape(len(rows), len(names)), np.array(times)),
        held_rad=None if held is None else np.array(held, dtype=np.float64),
        info={str(k): str(v) for k, v in (doc.get("info") or {}).items()},
        recording=recording,
    )


def _recording(r: dict, source: str) -> RunRecording:
    try:
        v = r["verdict"]
        nf = len(r["contacts"]["fingers"])
        return RunRecording(
            run=int(r["run"]),
            times_s=np.array(r["time_s"], dtype=np.float64),
            commanded_names=tuple(r["commanded"]["name"]),
            commanded_rad=np.array(r["commanded"]["position"], dtype=np.float64),
            joint_names=tuple(r["simulated"]["name"]),
            joint_rad=np.array(r["simulated"]["position"], dtype=np.float64),
            joint_velocity_rad_s=np.array(r["simulated"]["velocity"], dtype=np.float64),
            object_position_m=np.array(r["object_pose"]["position"], dtype=np.float64),
            object_quat_wxyz=np.array(r["object_pose"]["orientation_wxyz"], dtype=np.float64),
            fingers=tuple(r["contacts"]["fingers"]),
            normal_force_n=np.array(r["contacts"]["normal_force_n"], dtype=np.float64),
            contact_point_m=_points_back(r["contacts"]["point"], nf),
            contact_normal=np.array(r["contacts"]["normal"], dtype=np.float64).reshape(-1, nf, 3),
            verdict=Verdict(bool(v["held"]), str(v["failed_rule"]), int(v["failing_step"]), float(v["failure_time_s"]),
                            str(v["reason"]), int(v["held_runs"]), int(v["runs"])),
            object_joint=str(r["object_joint"]),
            scene_mjb=base64.b64decode(r["scene_mjb_base64"]),
            scene_mjcf=str(r.get("scene_mjcf", "")),
            sample_s=float(r.get("sample_s", 0.02)),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise FileError(f"{source}: recording", f"malformed ({type(error).__name__}: {error})") from None

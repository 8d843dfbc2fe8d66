"""PlanFile <-> MCAP (ROS 2 messages through mcap-ros2-support; the conventions are conventions.py)."""

from __future__ import annotations

import io
import json
from typing import BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

from planner.export import conventions as c
from planner.export.ros2_msgs import ros2_type, schema_text
from planner.export.types import FileError, PlanFile, RunRecording, TrajectoryData, Verdict

MAGIC = b"\x89MCAP0\r\n"  # how a reader tells MCAP from JSON


def _header(time_s: float, frame_id: str = "") -> dict:
    return {"stamp": c.stamp(time_s), "frame_id": frame_id}


def write_mcap(plan: PlanFile, out: BinaryIO) -> None:
    """Write ``plan`` (and its recording, when it has one) to ``out`` as MCAP."""
    writer = Writer(out)
    schemas = {topic: writer.register_msgdef(ros2_type(t), schema_text(t)) for topic, t in c.TYPES.items()}

    def put(topic: str, time_s: float, message: dict) -> None:
        writer.write_message(topic, schemas[topic], message, log_time=c.ns(time_s), publish_time=c.ns(time_s))

    metadata = {"format": c.FORMAT, "hand": plan.hand}
    if plan.held_rad is not None:
        metadata["held_rad"] = json.dumps([float(v) for v in plan.held_rad])
    metadata.update({f"info_{k}": str(v) for k, v in plan.info.items()})
    writer.add_metadata(c.METADATA_PLAN, metadata)
    t = plan.trajectory
    put(c.TOPIC_PLAN, 0.0, {
        "header": _header(0.0),
        "joint_names": list(t.joint_names),
        "points": [
            {"positions": [float(v) for v in row], "velocities": [], "accelerations": [], "effort": [], "time_from_start": c.stamp(float(time_s))}
            for row, time_s in zip(t.positions_rad, t.times_s)
        ],
    })
    if plan.recording is not None:
        _write_recording(writer, put, plan.recording)
    writer.finish()


def _write_recording(writer: Writer, put, r: RunRecording) -> None:
    writer.add_metadata(c.METADATA_RECORDING, {
        "run": str(r.run), "sample_s": repr(r.sample_s), "object_joint": r.object_joint,
        "scene_mjcf": r.scene_mjcf, "scene_attachment": c.SCENE_ATTACHMENT,
    })
    writer.add_attachment(0, 0, c.SCENE_ATTACHMENT, c.SCENE_MEDIA_TYPE, r.scene_mjb)
    for k, time_s in enumerate(r.times_s):
        time_s = float(time_s)
        put(c.TOPIC_COMMANDED, time_s, {
            "header": _header(time_s), "name": list(r.commanded_names),
            "position": r.commanded_rad[k].tolist(), "velocity": [], "effort": [],
        })
        put(c.TOPIC_SIMULATED, time_s, {
            "header": _header(time_s), "name": list(r.joint_names),
            "position": r.joint_rad[k].tolist(), "velocity": r.joint_velocity_rad_s[k].tolist(), "effort": [],
        })
        p, q = r.object_position_m[k], r.object_quat_wxyz[k]
        put(c.TOPIC_OBJECT_POSE, time_s, {
            "header": _header(time_s, c.PALM_FRAME),
            "pose": {
                "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                "orientation": {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])},
            },
        })
        put(c.TOPIC_CONTACTS, time_s, {
            "header": _header(time_s, c.PALM_FRAME), "fingers": list(r.fingers),
            "normal_force_n": r.normal_force_n[k].tolist(),
            "point": [{"x": float(v[0]), "y": float(v[1]), "z": float(v[2])} for v in r.contact_point_m[k]],
            "normal": [{"x": float(v[0]), "y": float(v[1]), "z": float(v[2])} for v in r.contact_normal[k]],
        })
    v = r.verdict
    at_s = v.failure_time_s if not v.held and v.failure_time_s >= 0 else float(r.times_s[-1])
    put(c.TOPIC_VERDICT, at_s, {
        "header": _header(at_s),
        "status": [{
            "level": 0 if v.held else 2,
            "name": c.VERDICT_NAME,
            "message": "held" if v.held else f"failed ({v.failed_rule}) at waypoint {v.failing_step}, t = {v.failure_time_s:.3f} s: {v.reason}",
            "hardware_id": "",
            "values": [{"key": k, "value": str(val)} for k, val in (
                ("held", v.held), ("failed_rule", v.failed_rule), ("failing_step", v.failing_step),
                ("failure_time_s", repr(v.failure_time_s)), ("reason", v.reason),
                ("held_runs", v.held_runs), ("runs", v.runs), ("run", r.run),
            )],
        }],
    })


def mcap_bytes(plan: PlanFile) -> bytes:
    out = io.BytesIO()
    write_mcap(plan, out)
    return out.getvalue()


def read_mcap(data: bytes, source: str = "file") -> PlanFile:
    """The PlanFile an MCAP file holds: its JointTrajectory (the plan topic, else the only
    JointTrajectory channel) and, when present, the recording. FileError names what is wrong."""
    try:
        return _read(data, source)
    except McapError as error:
        raise FileError(source, f"not a readable MCAP file ({error})") from None


def _read(data: bytes, source: str) -> PlanFile:
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    if summary is None:
        raise FileError(source, "the MCAP file has no summary (was it written to the end?)")
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    plan_meta = metadata.get(c.METADATA_PLAN, {})
    trajectories = [ch.topic for ch in summary.channels.values() if summary.schemas[ch.schema_id].name == "trajectory_msgs/msg/JointTrajectory"]
    if not trajectories:
        raise FileError(source, "holds no trajectory_msgs/msg/JointTrajectory message")
    topic = c.TOPIC_PLAN if c.TOPIC_PLAN in trajectories else trajectories[0]
    if len(trajectories) > 1 and topic != c.TOPIC_PLAN:
        raise FileError(source, f"holds JointTrajectory messages on {len(trajectories)} topics ({', '.join(sorted(trajectories))}); expected one, or {c.TOPIC_PLAN}")
    messages = [m for _, _, _, m in reader.iter_decoded_messages(topics=[topic])]
    if len(messages) != 1:
        raise FileError(f"{source}: {topic}", f"holds {len(messages)} JointTrajectory messages; expected one")
    msg = messages[0]
    names = tuple(msg.joint_names)
    rows, times = [], []
    for i, point in enumerate(msg.points):
        if len(point.positions) != len(names):
            raise FileError(f"{source}: points[{i}].positions", f"has {len(point.positions)} values for {len(names)} joint_names")
        rows.append(list(point.positions))
        times.append(c.seconds(point.time_from_start))
    trajectory = TrajectoryData(names, np.array(rows, dtype=np.float64).reshape(len(rows), len(names)), np.array(times))
    held = plan_meta.get("held_rad")
    info = {k[len("info_"):]: v for k, v in plan_meta.items() if k.startswith("info_")}
    recording = _read_recording(reader, summary, metadata, source) if c.METADATA_RECORDING in metadata else None
    return PlanFile(
        hand=plan_meta.get("hand", ""),
        trajectory=trajectory,
        held_rad=None if held is None else np.array(json.loads(held), dtype=np.float64),
        info=info,
        recording=recording,
    )


def _read_recording(reader, summary, metadata: dict, source: str) -> RunRecording:
    meta = metadata[c.METADATA_RECORDING]
    by_topic: dict[str, list] = {t: [] for t in (c.TOPIC_COMMANDED, c.TOPIC_SIMULATED, c.TOPIC_OBJECT_POSE, c.TOPIC_CONTACTS, c.TOPIC_VERDICT)}
    for _, channel, _, msg in reader.iter_decoded_messages(topics=list(by_topic)):
        by_topic[channel.topic].append(msg)
    commanded, simulated, poses, contacts = (by_topic[t] for t in (c.TOPIC_COMMANDED, c.TOPIC_SIMULATED, c.TOPIC_OBJECT_POSE, c.TOPIC_CONTACTS))
    n = len(commanded)
    if n == 0 or not (len(simulated) == len(poses) == len(contacts) == n) or len(by_topic[c.TOPIC_VERDICT]) != 1:
        raise FileError(source, "the recording is incomplete: " + ", ".join(f"{t} {len(m)} messages" for t, m in by_topic.items()))
    attachments = {a.name: a.data for a in reader.iter_attachments()}
    scene = attachments.get(meta.get("scene_attachment", c.SCENE_ATTACHMENT))
    if scene is None:
        raise FileError(source, f"the recording has no {c.SCENE_ATTACHMENT} attachment (the scene to draw)")
    values = {kv.key: kv.value for kv in by_topic[c.TOPIC_VERDICT][0].status[0].values}

    def xyz(v) -> list[float]:
        return [v.x, v.y, v.z]

    verdict = Verdict(
        held=values["held"] == "True", failed_rule=values["failed_rule"], failing_step=int(values["failing_step"]),
        failure_time_s=float(values["failure_time_s"]), reason=values["reason"],
        held_runs=int(values["held_runs"]), runs=int(values["runs"]),
    )
    return RunRecording(
        run=int(meta["run"]),
        times_s=np.array([c.seconds(m.header.stamp) for m in commanded]),
        commanded_names=tuple(commanded[0].name),
        commanded_rad=np.array([list(m.position) for m in commanded]),
        joint_names=tuple(simulated[0].name),
        joint_rad=np.array([list(m.position) for m in simulated]),
        joint_velocity_rad_s=np.array([list(m.velocity) for m in simulated]),
        object_position_m=np.array([xyz(m.pose.position) for m in poses]),
        object_quat_wxyz=np.array([[m.pose.orientation.w, *xyz(m.pose.orientation)] for m in poses]),
        fingers=tuple(contacts[0].fingers),
        normal_force_n=np.array([list(m.normal_force_n) for m in contacts]),
        contact_point_m=np.array([[xyz(p) for p in m.point] for m in contacts]),
        contact_normal=np.array([[xyz(p) for p in m.normal] for m in contacts]),
        verdict=verdict,
        object_joint=meta["object_joint"],
        scene_mjb=bytes(scene),
        scene_mjcf=meta.get("scene_mjcf", ""),
        sample_s=float(meta.get("sample_s", 0.02)),
    )

"""Plans and validated runs as files: MCAP read back by the mcap libraries themselves (not our
reader), the JSON twin, and the recording as the validator saw the run."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from planner.export import conventions as c
from planner.export.files import read_plan_file, trajectory_deg_for, write_plan_file
from planner.export.json_io import plan_json, read_json
from planner.export.mcap_io import mcap_bytes, read_mcap
from planner.export.types import FileError, PlanFile, TrajectoryData
from planner.planning import plan_regrasp
from planner.planning.recorded import RecordedRequest, record
from planner.types import ConfigurationRef, LibraryGrasp, RegraspRequest
from planner.planning.recorded import validated_spec
from planner.validate.recording import record_run, recorded_run

# A pair whose straight-line plan holds some runs and drops others (seed 0): the recording has a failure to show.
REQUEST = RegraspRequest("icub", LibraryGrasp("tripod"), LibraryGrasp("palmar_pinch"), ConfigurationRef(2), validate=True)


@pytest.fixture(scope="module")
def validated(ctx):
    plan = plan_regrasp(REQUEST, ctx)
    assert not plan.validation.success and plan.validation.held_runs < plan.validation.runs
    recording = record_run(ctx.validator, plan.validation, validated_spec(plan, REQUEST.seed))
    file = PlanFile("icub", TrajectoryData(ctx.hand.motor_names, np.radians(plan.positions_deg), plan.times_s),
                    np.radians(plan.initial_deg), {"object_id": "2"}, recording)
    return plan, file, mcap_bytes(file)


def _decoded(data: bytes, topic: str) -> list:
    """(log_time_ns, message) on ``topic``, decoded by mcap-ros2-support from the file's own schemas."""
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    return [(m.log_time, msg) for _, _, m, msg in reader.iter_decoded_messages(topics=[topic])]


def test_a_plan_round_trips_through_mcap_as_a_ros2_joint_trajectory(ctx, validated):
    plan, _, data = validated
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    schema = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}[c.TOPIC_PLAN]
    assert (schema.name, schema.encoding) == ("trajectory_msgs/msg/JointTrajectory", "ros2msg")
    [(_, msg)] = _decoded(data, c.TOPIC_PLAN)
    assert list(msg.joint_names) == list(ctx.hand.motor_names)
    positions_rad = np.array([list(p.positions) for p in msg.points])
    np.testing.assert_array_equal(positions_rad, np.radians(plan.positions_deg))
    times_s = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    np.testing.assert_allclose(times_s, plan.times_s, rtol=0, atol=1e-9)
    assert times_s[1] == pytest.approx(0.3)  # the default step_s: radians and seconds, not degrees or steps


def test_a_recording_holds_the_object_pose_and_contacts_at_the_failing_time(validated):
    plan, file, data = validated
    report = plan.validation
    run = recorded_run(report)
    failing = report.run_reports[run]
    assert not failing.held and failing.failure_time_s == min(r.failure_time_s for r in report.run_reports if not r.held)
    [(verdict_ns, verdict)] = _decoded(data, c.TOPIC_VERDICT)
    status = verdict.status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == 2 and values["failed_rule"] == failing.failed_rule == report.failed_rule
    assert float(values["failure_time_s"]) == failing.failure_time_s and verdict_ns == c.ns(failing.failure_time_s)
    poses = _decoded(data, c.TOPIC_OBJECT_POSE)
    contacts = _decoded(data, c.TOPIC_CONTACTS)
    assert [t for t, _ in poses] == [t for t, _ in contacts]
    times_ns = np.array([t for t, _ in poses])
    assert times_ns[0] == 0 and np.all(np.diff(times_ns) == c.ns(0.02))  # 50 Hz from the plan's time 0
    at = int(np.searchsorted(times_ns, verdict_ns, side="right")) - 1  # the sample at the failing time
    assert verdict_ns - times_ns[at] < c.ns(0.02)
    pose, contact = poses[at][1], contacts[at][1]
    assert pose.header.frame_id == contact.header.frame_id == c.PALM_FRAME
    assert list(contact.fingers) == ["thumb", "index", "middle", "ring", "little"]
    assert len(contact.normal_force_n) == len(contact.point) == len(contact.normal) == 5
    # The recording is the validator's run: at each waypoint's time the object's drift from the
    # settled start (sample 0) and the fingers touching it are the report's.
    start = poses[0][1].pose.position
    for waypoint in failing.waypoints:
        k = int(np.flatnonzero(times_ns == c.ns(waypoint.time_s))[0])
        p = poses[k][1].pose.position
        drift_mm = np.linalg.norm([p.x - start.x, p.y - start.y, p.z - start.z]) * 1e3
        assert drift_mm == pytest.approx(waypoint.displacement_mm, abs=1e-9)
        touching = {f for f, q in zip(contacts[k][1].fingers, contacts[k][1].point) if np.isfinite(q.x)}
        assert touching == set(waypoint.fingers_in_contact) - {"palm"}
    assert any(f > 0 for f in contact.normal_force_n) or failing.failed_rule == "contact"


def test_our_reader_and_the_json_twin_give_back_what_was_written(validated):
    _, file, data = validated
    for back in (read_mcap(data), read_json(plan_json(file))):
        assert back.hand == "icub" and back.trajectory.joint_names == file.trajectory.joint_names
        np.testing.assert_array_equal(back.trajectory.positions_rad, file.trajectory.positions_rad)
        np.testing.assert_allclose(back.trajectory.times_s, file.trajectory.times_s, atol=1e-9)
        np.testing.assert_array_equal(back.held_rad, file.held_rad)
        a, b = back.recording, file.recording
        assert a.verdict == b.verdict and a.fingers == b.fingers and a.scene_mjb == b.scene_mjb
        for name in ("joint_rad", "object_position_m", "object_quat_wxyz", "normal_force_n", "contact_point_m", "commanded_rad"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_files_are_told_apart_by_content_and_written_by_suffix(tmp_path, validated):
    _, file, _ = validated
    for name in ("plan.mcap", "plan.json"):
        write_plan_file(tmp_path / name, file)
    (tmp_path / "plan.mcap").rename(tmp_path / "mcap_named.json")
    assert read_plan_file(tmp_path / "mcap_named.json").recording is not None
    assert read_plan_file(tmp_path / "plan.json").recording is not None
    with pytest.raises(FileError, match="write .mcap"):
        write_plan_file(tmp_path / "plan.csv", file)


def _file(names: tuple[str, ...], times_s: list[float], hand: str = "icub") -> PlanFile:
    return PlanFile(hand, TrajectoryData(names, np.zeros((len(times_s), len(names))), np.array(times_s)))


@pytest.mark.parametrize("case, match", [
    ("wrong hand", r"hand: the trajectory is for the 'shadow' hand, not 'icub'"),
    ("unknown joint", r"joint_names: unknown to the icub hand: FFJ1"),
    ("missing joint", r"joint_names: missing the icub hand's motors"),
    ("times not increasing", r"points\[2\]\.time_from_start: 0\.300 s after 0\.300 s: times must increase"),
])
def test_a_trajectory_of_the_wrong_hand_or_joints_or_times_is_refused_by_name(ctx, case, match):
    motors = ctx.hand.motor_names
    file = {
        "wrong hand": _file(motors, [0, 0.3], hand="shadow"),
        "unknown joint": _file(motors[:-1] + ("FFJ1",), [0, 0.3]),
        "missing joint": _file(motors[:-1], [0, 0.3]),
        "times not increasing": _file(motors, [0, 0.3, 0.3]),
    }[case]
    with pytest.raises(FileError, match=match):
        trajectory_deg_for(file, "icub", motors, "f.mcap")


def test_joints_in_another_order_are_put_in_motor_order(ctx):
    motors = ctx.hand.motor_names
    file = PlanFile("", TrajectoryData(tuple(reversed(motors)), np.radians([np.arange(9.0)[::-1]]), np.array([0.0])))
    positions_deg, _ = trajectory_deg_for(file, "icub", motors, "f.json")
    np.testing.assert_allclose(positions_deg[0], np.arange(9.0))


def test_a_recording_over_the_cap_is_left_out_with_its_size(ctx):
    recorded = record(RecordedRequest(REQUEST), ctx, max_bytes=10_000)
    assert recorded.recording_mcap == b"" and "over the" in recorded.left_out and "MiB" in recorded.left_out
    assert recorded.result.validation is not None

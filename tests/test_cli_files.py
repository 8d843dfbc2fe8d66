"""Files in and out of the CLI and the server: plan --out, validate --trajectory, and the
recording a validation request can return, through a real server on a real port."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import grpc
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from planner.export import conventions as c
from planner.export.files import read_plan_file
from planner.hands import REPO_ROOT
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb

PLAN = ["plan", "--from", "tripod", "--to", "palmar_pinch", "--object", "2"]


def cli(server_address: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "planner.cli", "--address", server_address, *args],
        capture_output=True, text=True, timeout=timeout, cwd=REPO_ROOT,
    )


def _plan_request(**fields) -> pb.PlanRegraspRequest:
    return pb.PlanRegraspRequest(
        hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
        object=pb.ObjectSpec(configuration_id=2), **fields,
    )


def test_a_validated_plan_returns_its_recording_when_asked(stub):
    without = stub.PlanRegrasp(_plan_request(validate=True), timeout=60)
    assert without.validation.recording_mcap == b""
    response = stub.PlanRegrasp(_plan_request(validate=True, return_recording=True), timeout=60)
    v = response.validation
    assert v.recording_left_out == "" and 0 < len(v.recording_mcap) <= 3 * 1024 * 1024
    assert (v.held_runs, v.failed_rule, v.failure_time_s) == (without.validation.held_runs, without.validation.failed_rule,
                                                              without.validation.failure_time_s)
    reader = make_reader(io.BytesIO(v.recording_mcap), decoder_factories=[DecoderFactory()])
    [(_, _, _, trajectory)] = list(reader.iter_decoded_messages(topics=[c.TOPIC_PLAN]))
    np.testing.assert_allclose([list(p.positions) for p in trajectory.points],
                               np.radians([list(w.positions_deg) for w in response.waypoints]), atol=1e-12)
    [(_, _, _, verdict)] = list(reader.iter_decoded_messages(topics=[c.TOPIC_VERDICT]))
    assert {kv.key: kv.value for kv in verdict.status[0].values}["failed_rule"] == v.failed_rule


def test_validate_trajectory_returns_its_recording_when_asked(stub):
    posture = stub.PlanRegrasp(_plan_request(), timeout=30).waypoints[0].positions_deg  # the tripod, held still
    request = pb.ValidateTrajectoryRequest(
        hand="icub", object=pb.ObjectSpec(configuration_id=2), runs=1,
        waypoints=[pb.Waypoint(positions_deg=list(posture))], return_recording=True,
    )
    report = stub.ValidateTrajectory(request, timeout=60)
    assert report.recording_mcap.startswith(b"\x89MCAP0\r\n")
    reader = make_reader(io.BytesIO(report.recording_mcap), decoder_factories=[DecoderFactory()])
    [(_, _, _, trajectory)] = list(reader.iter_decoded_messages(topics=[c.TOPIC_PLAN]))
    np.testing.assert_allclose(trajectory.points[0].positions, np.radians(posture), atol=1e-12)


def test_return_recording_without_validate_names_the_field(stub):
    with pytest.raises(grpc.RpcError) as info:
        stub.PlanRegrasp(_plan_request(return_recording=True), timeout=30)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert info.value.details().startswith("return_recording:")


def test_plan_out_writes_the_plan_and_validate_trajectory_reads_it_back(server_address, tmp_path):
    out = tmp_path / "plan.mcap"
    result = cli(server_address, *PLAN, "--validate", "--seed", "1", "--step-s", "0.25", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert f"wrote {out}" in result.stdout and "recording" in result.stdout
    file = read_plan_file(out)
    assert file.recording is not None and file.hand == "icub"
    np.testing.assert_allclose(np.diff(file.trajectory.times_s), 0.25)
    held = result.stdout.split("validation: ")[1].split(" runs held")[0]
    # The file validated again, as ValidateTrajectory (from the held grasp the file names, the
    # last waypoint a grasp, the plan's times): the same verdict.
    again = cli(server_address, "validate", "--trajectory", str(out), "--seed", "1", "--out", str(tmp_path / "again.json"))
    assert again.returncode == 0, again.stderr
    assert again.stdout.split("validation: ")[1].split(" runs held")[0] == held
    assert json.loads((tmp_path / "again.json").read_text())["recording"]["verdict"]["runs"] == 3


def test_plan_takes_every_request_field_as_a_flag(server_address, tmp_path):
    out = tmp_path / "plan.json"
    result = cli(server_address, *PLAN, "--planner", "optimised", "--validate", "--repair", "--runs", "1", "--solver", "osqp",
                 "--weight-aperture", "20", "--weight-grip", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    doc = json.loads(out.read_text())
    assert doc["format"] == c.FORMAT and len(doc["joint_trajectory"]["points"]) == 11
    assert doc["recording"]["commanded"]["name"] == doc["joint_trajectory"]["joint_names"]
    decoded = cli(server_address, *PLAN, "--decoded-ends", "--out", str(tmp_path / "decoded.json"))
    assert decoded.returncode == 0, decoded.stderr
    assert json.loads((tmp_path / "decoded.json").read_text())["held_rad"] is None  # decoded ends: waypoint 0 is not the held grasp


def test_plan_takes_the_search_knobs_as_flags(server_address):
    result = cli(server_address, *PLAN, "--planner", "simulated", "--search-space", "synergy", "--search-candidates", "4",
                 "--search-scenes", "1", "--search-rollouts", "4", "--search-timestep-s", "0.004")
    assert result.returncode == 0, result.stderr
    assert "search (synergy): budget, 1 iterations, " in result.stdout
    refused = cli(server_address, *PLAN, "--planner", "simulated", "--search-candidates", "3")
    assert refused.returncode == 1 and "search.candidates: 3 is outside [4, 64]" in refused.stderr


def _bad_files(tmp_path, good: dict) -> dict:
    def variant(name: str, change) -> str:
        doc = json.loads(json.dumps(good))
        change(doc)
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(doc))
        return str(path)

    def unknown(doc):
        doc["joint_trajectory"]["joint_names"][0] = "FFJ1"

    def repeat_time(doc):
        doc["joint_trajectory"]["points"][2]["time_from_start_s"] = doc["joint_trajectory"]["points"][1]["time_from_start_s"]

    (tmp_path / "garbage.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 40)
    return {
        "wrong hand": (variant("shadow", lambda d: d.update(hand="shadow")), "hand: the trajectory is for the 'shadow' hand, not 'icub'"),
        "unknown joint": (variant("unknown", unknown), "joint_names: unknown to the icub hand: FFJ1"),
        "times": (variant("times", repeat_time), "points[2].time_from_start: 0.300 s after 0.300 s: times must increase by at least 0.01 s"),
        "not a file": (str(tmp_path / "missing.json"), "cannot read it"),
        "garbage": (str(tmp_path / "garbage.mcap"), "not a readable MCAP file"),
        "no positions": (variant("short", lambda d: d["joint_trajectory"]["points"][0]["positions"].pop()),
                         "joint_trajectory.points[0].positions: expected 9 numbers"),
    }


def test_bad_trajectory_files_get_a_one_line_error_naming_what_is_wrong(server_address, tmp_path):
    out = tmp_path / "good.json"
    assert cli(server_address, *PLAN, "--out", str(out)).returncode == 0
    for case, (path, expected) in _bad_files(tmp_path, json.loads(out.read_text())).items():
        result = cli(server_address, "validate", "--trajectory", path, timeout=60)
        assert result.returncode == 1, (case, result.stdout, result.stderr)
        assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1, (case, result.stderr)
        assert result.stderr.startswith("error: ") and expected in result.stderr, (case, result.stderr)


def test_an_out_file_of_an_unknown_kind_is_refused_before_planning(server_address, tmp_path):
    result = cli(server_address, *PLAN, "--out", str(tmp_path / "plan.csv"))
    assert result.returncode == 2 and "write .mcap (ROS 2) or .json" in result.stderr

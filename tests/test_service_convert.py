"""Dataclass -> message conversion never drops a field on the way to the wire."""

from __future__ import annotations

import dataclasses

import pytest

from planner.optimise import SolverReport
from planner.service import convert
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.types import PlanMetrics, PrecheckReport, RunReport, ValidationReport, WaypointContact


@pytest.mark.parametrize(
    "value_type, message",
    [
        (PlanMetrics, pb.PlanMetrics),
        (SolverReport, pb.SolverReport),
        (WaypointContact, pb.WaypointContact),
        (RunReport, pb.RunReport),
        (PrecheckReport, pb.PrecheckReport),
        (ValidationReport, pb.ValidationReport),
    ],
)
def test_every_field_of_a_returned_value_has_a_proto_field(value_type, message):
    missing = {f.name for f in dataclasses.fields(value_type)} - set(message.DESCRIPTOR.fields_by_name)
    assert missing == set()


def test_a_field_the_message_lacks_fails_loudly_naming_it():
    @dataclasses.dataclass(frozen=True)
    class Metrics(PlanMetrics):
        smoothness_deg: float = 0.0

    value = Metrics(1.0, 0.5, 0.0, 0.0, 2.0, 0.0, smoothness_deg=3.0)
    with pytest.raises(TypeError, match=r"smoothness_deg.*regrasp\.v1\.PlanMetrics"):
        convert._message(pb.PlanMetrics, value)


def test_a_run_report_keeps_its_margin_by_direction():
    run = RunReport(True, -1, "", (), 1.5, (2.0, 1.5, 3.0, 4.0, 10.0, 2.5), 0.05, 0.9)
    message = convert._run_to_pb(run)
    assert list(message.margin_by_direction_n) == [2.0, 1.5, 3.0, 4.0, 10.0, 2.5]
    assert message.grip_margin_n == 1.5 and message.mass_kg == 0.05

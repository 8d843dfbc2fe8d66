"""Paper 000 Algorithm 1 and the joint-space baseline, through plan_regrasp."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InvalidRequest
from planner.planning import plan_regrasp
from planner.planning.metrics import aperture_deviation_mm, apertures_mm, joint_jumps_deg
from planner.types import ConfigurationRef, JointsGrasp, LibraryGrasp, PlannerKind, RegraspRequest


def request(**overrides) -> RegraspRequest:
    fields = dict(
        hand="icub",
        initial=LibraryGrasp("tripod"),
        target=LibraryGrasp("palmar_pinch"),
        object=ConfigurationRef(2),
    )
    fields.update(overrides)
    return RegraspRequest(**fields)


@pytest.mark.parametrize("steps, expected", [(0, 11), (1, 2), (10, 11), (37, 38)])
def test_plan_has_steps_plus_one_waypoints(ctx, steps, expected):
    plan = plan_regrasp(request(steps=steps), ctx)
    assert plan.positions_deg.shape == (expected, ctx.hand.n_motors)
    assert plan.latent.shape == (expected, 2)


def test_latent_waypoints_are_the_straight_line_between_the_encoded_grasps(ctx):
    plan = plan_regrasp(request(size_offset=0.0), ctx)
    synergy = ctx.synergies["cvae"]
    c = plan.condition.vector(ctx.hand.shapes)
    z0, z1 = synergy.encode(plan.initial_deg, c), synergy.encode(plan.target_deg, c)
    np.testing.assert_allclose(plan.latent[0], z0, atol=1e-12)
    np.testing.assert_allclose(plan.latent[-1], z1, atol=1e-12)
    t = np.linspace(0, 1, 11)[:, None]
    np.testing.assert_allclose(plan.latent, (1 - t) * z0 + t * z1, atol=1e-12)
    np.testing.assert_allclose(plan.positions_deg, synergy.decode(plan.latent, c), atol=1e-12)


def test_endpoints_decode_close_to_the_requested_grasps_without_offset(ctx):
    plan = plan_regrasp(request(size_offset=0.0), ctx)
    # the 2-D synergy reconstructs a recorded grasp to about its training RMSE per motor
    rmse = ctx.synergies["cvae"].info["metrics"]["reconstruction_rmse_deg"]
    assert plan.metrics.initial_error_deg < 4 * rmse * 3  # L2 over 9 motors = 3 x RMS
    assert plan.metrics.target_error_deg < 4 * rmse * 3


def test_size_offset_changes_the_decode_but_not_the_latent_path(ctx):
    original = plan_regrasp(request(size_offset=0.0), ctx)
    firmer = plan_regrasp(request(), ctx)  # unset -> -0.5
    assert firmer.decode_condition.size_label == pytest.approx(original.condition.size_label - 0.5)
    np.testing.assert_allclose(firmer.latent, original.latent)
    assert np.abs(firmer.positions_deg - original.positions_deg).max() > 1.0


def test_size_offset_tightens_the_grip(ctx):
    original = plan_regrasp(request(size_offset=0.0), ctx)
    firmer = plan_regrasp(request(size_offset=-0.5), ctx)
    # lower size label -> smaller thumb-index aperture on average along the path
    assert apertures_mm(ctx.hand, firmer.positions_deg).mean() < apertures_mm(ctx.hand, original.positions_deg).mean()


def test_joint_linear_is_exact_at_both_ends_and_straight(ctx):
    plan = plan_regrasp(request(planner=PlannerKind.JOINT_LINEAR), ctx)
    assert plan.latent is None
    np.testing.assert_allclose(plan.positions_deg[0], plan.initial_deg)
    np.testing.assert_allclose(plan.positions_deg[-1], plan.target_deg)
    jumps = joint_jumps_deg(plan.positions_deg)
    np.testing.assert_allclose(jumps, jumps[0])
    assert plan.metrics.initial_error_deg == 0.0


def test_metrics_recompute_from_the_waypoints(ctx):
    plan = plan_regrasp(request(), ctx)
    jumps = joint_jumps_deg(plan.positions_deg)
    assert plan.metrics.max_joint_jump_deg == pytest.approx(jumps.max())
    assert plan.metrics.mean_joint_jump_deg == pytest.approx(jumps.mean())
    d = apertures_mm(ctx.hand, plan.positions_deg)
    t = np.linspace(0, 1, len(d))
    assert plan.metrics.aperture_deviation_mm == pytest.approx(np.max(np.abs(d - ((1 - t) * d[0] + t * d[-1]))))
    assert aperture_deviation_mm(d) == plan.metrics.aperture_deviation_mm


def test_same_request_gives_the_same_plan(ctx):
    a, b = plan_regrasp(request(), ctx), plan_regrasp(request(), ctx)
    np.testing.assert_array_equal(a.positions_deg, b.positions_deg)


def test_joint_postures_plan_like_library_grasps(ctx):
    entry = ctx.library.lookup(2, "tripod", "x")
    target = ctx.library.lookup(2, "palmar_pinch", "x")
    by_name = plan_regrasp(request(), ctx)
    by_joints = plan_regrasp(request(initial=JointsGrasp(tuple(entry.positions_deg)), target=JointsGrasp(tuple(target.positions_deg))), ctx)
    np.testing.assert_allclose(by_name.positions_deg, by_joints.positions_deg)


def test_library_covers_every_recorded_configuration_and_type(ctx, data_dir):
    from planner.data import load_grasp_data

    data = load_grasp_data(ctx.hand, data_dir)
    recorded = {(int(c), ctx.hand.grasp_types[int(t)]) for c, t in zip(data.configuration_ids, data.grasp_type_ids)}
    library = {(e.configuration_id, e.grasp_type) for e in ctx.library.entries}
    assert library == recorded
    for e in ctx.library.entries:
        np.testing.assert_allclose(e.positions_deg, data.positions_deg[e.data_row], atol=1e-5)


def test_unknown_library_grasp_names_the_field(ctx):
    with pytest.raises(InvalidRequest) as info:
        plan_regrasp(request(target=LibraryGrasp("no_such_grasp")), ctx)
    assert info.value.field == "target.library_grasp"
    assert "tripod" in info.value.message  # lists the valid names

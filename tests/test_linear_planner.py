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
    plan = plan_regrasp(request(size_offset=0.0, decoded_ends=True), ctx)  # Algorithm 1 as published
    synergy = ctx.synergies["cvae"]
    c = plan.condition.vector(ctx.hand.shapes)
    z0, z1 = synergy.encode(plan.initial_deg, c), synergy.encode(plan.target_deg, c)
    np.testing.assert_allclose(plan.latent[0], z0, atol=1e-12)
    np.testing.assert_allclose(plan.latent[-1], z1, atol=1e-12)
    t = np.linspace(0, 1, 11)[:, None]
    np.testing.assert_allclose(plan.latent, (1 - t) * z0 + t * z1, atol=1e-12)
    np.testing.assert_allclose(plan.positions_deg, synergy.decode(plan.latent, c), atol=1e-12)


# the firmness weight at t = i / 10, worked by hand: 0 at the ends, up by 1 / 0.5 per unit of t
FADE_10_STEPS = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 0.8, 0.6, 0.4, 0.2, 0.0])


def test_anchored_plans_start_at_the_held_grasp_and_end_at_the_target(ctx):
    plan = plan_regrasp(request(), ctx)  # size offset -0.5
    np.testing.assert_array_equal(plan.positions_deg[0], plan.initial_deg)
    np.testing.assert_array_equal(plan.positions_deg[-1], plan.target_deg)
    assert plan.metrics.initial_error_deg == 0.0 and plan.metrics.target_error_deg == 0.0
    # the interior: the decoded path at the object's label, the firmer one faded in and out, and
    # the two end residuals blended out along the path (planner/anchor.py), recomputed here
    synergy = ctx.synergies["cvae"]
    c, firm_c = plan.condition.vector(ctx.hand.shapes), plan.decode_condition.vector(ctx.hand.shapes)
    plain, firm = synergy.decode(plan.latent, c), synergy.decode(plan.latent, firm_c)
    t = np.linspace(0.0, 1.0, 11)[:, None]
    residuals = (1 - t) * (plan.initial_deg - plain[0]) + t * (plan.target_deg - plain[-1])
    expected = plain + FADE_10_STEPS[:, None] * (firm - plain) + residuals
    np.testing.assert_allclose(plan.positions_deg, expected, atol=1e-9)


def test_the_paper_plan_starts_away_from_the_held_grasp_and_the_anchored_one_does_not(ctx):
    paper = plan_regrasp(request(decoded_ends=True), ctx)
    anchored = plan_regrasp(request(), ctx)
    assert paper.metrics.initial_error_deg > 10.0  # the unplanned first jump
    assert paper.metrics.start_jump_deg == pytest.approx(paper.metrics.initial_error_deg)
    assert paper.metrics.max_joint_jump_deg >= paper.metrics.start_jump_deg  # the first move counts
    assert anchored.metrics.start_jump_deg == 0.0
    np.testing.assert_allclose(paper.latent, anchored.latent)  # the same synergy path


def test_endpoints_decode_close_to_the_requested_grasps_without_offset(ctx):
    plan = plan_regrasp(request(size_offset=0.0, decoded_ends=True), ctx)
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


def test_metrics_recompute_from_the_waypoints(ctx, icub_toml, mujoco_aperture_deviation_mm):
    plan = plan_regrasp(request(), ctx)
    q = plan.positions_deg
    steps = [np.sqrt(np.sum((q[i + 1] - q[i]) ** 2)) for i in range(len(q) - 1)]
    assert plan.metrics.max_joint_jump_deg == pytest.approx(max(steps), rel=1e-9)
    assert plan.metrics.mean_joint_jump_deg == pytest.approx(sum(steps) / len(steps), rel=1e-9)
    initial = ctx.library.lookup(2, "tripod", "x").positions_deg
    target = ctx.library.lookup(2, "palmar_pinch", "x").positions_deg
    assert plan.metrics.initial_error_deg == pytest.approx(np.sqrt(np.sum((q[0] - initial) ** 2)), rel=1e-9)
    assert plan.metrics.target_error_deg == pytest.approx(np.sqrt(np.sum((q[-1] - target) ** 2)), rel=1e-9)
    lower = np.array([m["min_deg"] for m in icub_toml["motors"]])
    upper = np.array([m["max_deg"] for m in icub_toml["motors"]])
    excess = np.clip(lower - q, 0, None) + np.clip(q - upper, 0, None)  # at most one side is positive
    assert plan.metrics.max_limit_excess_deg == pytest.approx(excess.max(), abs=1e-9)
    # the thumb-index aperture from MuJoCo's fingertip sites, blended with np.interp
    assert plan.metrics.aperture_deviation_mm == pytest.approx(mujoco_aperture_deviation_mm(q), rel=1e-6, abs=1e-6)


@pytest.mark.parametrize(("apertures", "expected_mm"), [
    ([10.0, 20.0, 10.0], 10.0),  # the blend stays at 10 mm; the middle opens 10 mm past it
    ([0.0, 1.0, 2.0, 6.0], 2.0),  # blend 0, 2, 4, 6: the third lags it by 2 mm
    ([30.0, 25.0, 20.0, 15.0], 0.0),  # already the straight blend
])
def test_aperture_deviation_of_hand_worked_apertures(apertures, expected_mm):
    assert aperture_deviation_mm(apertures) == pytest.approx(expected_mm, abs=1e-12)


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

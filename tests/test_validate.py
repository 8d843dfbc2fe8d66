"""The MuJoCo validator with real simulations: it holds what it should and fails where it should."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from planner.data import load_grasp_data
from planner.errors import InvalidRequest
from planner.hands import load_hand
from planner.planning.spec import DEFAULT_RUNS, resolve_validation
from planner.types import ConfigurationRef, ValidateRequest, ValidationSpec
from planner.validate import Validator
from planner.validate.settings import ValidationSettings
from planner.validate.scene import build_scene, material_of

BIG_BALL = 1
MEDIUM_BALL = 2
TRIPOD = 1


@pytest.fixture(scope="module")
def hand():
    return load_hand("icub")


@pytest.fixture(scope="module")
def resized(hand):
    """A validator with the opt-in resizing of the object to the grasp held (the previous default)."""
    return Validator(hand, ValidationSettings(resize_object_to_grip=True))


@pytest.fixture(scope="module")
def validator(hand):
    return Validator(hand, workers=2)


@pytest.fixture(scope="module")
def tripod_on_ball_deg(hand, data_dir) -> np.ndarray:
    data = load_grasp_data(hand, data_dir)
    row = np.flatnonzero((data.configuration_ids == MEDIUM_BALL) & (data.grasp_type_ids == TRIPOD))[0]
    return np.array(data.positions_deg[row])


def _assert_no_warnings(data: mujoco.MjData) -> None:
    assert [int(w.number) for w in data.warning] == [0] * len(data.warning)


def test_scene_xml_compiles_and_steps_one_second_without_warnings(hand):
    model = mujoco.MjModel.from_xml_path(str(hand.folder / "scene.xml"))
    data = mujoco.MjData(model)
    for _ in range(round(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    _assert_no_warnings(data)
    assert model.opt.gravity[2] > 0  # palm down: gravity along the palmar normal


def test_every_data_set_object_builds_a_scene_that_steps_without_warnings(hand, validator):
    materials, coupling = hand.materials, hand.coupling
    for obj in hand.configurations.values():
        scene = build_scene(str(hand.folder / "scene.xml"), obj, material_of(obj, materials), coupling, hand.fingers)
        data = mujoco.MjData(scene.model)
        data.qpos[scene.object_qpos : scene.object_qpos + 3] = [0.05, 0.0, 0.2]  # clear of the hand
        for _ in range(100):
            mujoco.mj_step(scene.model, data)
        _assert_no_warnings(data)


@pytest.mark.parametrize("mass_factor", [0.5, 1.0, 3.0])
def test_a_perturbed_object_falls_at_g_whatever_its_mass(hand, validator, mass_factor):
    # Scaling body_mass alone left the compiled mass matrix: a 3x heavier object fell at 3 g.
    from planner.validate.scene import perturbed_model

    scene = validator.scene(hand.configurations[MEDIUM_BALL])
    pose = np.array([0.05, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0])  # clear of the hand
    model = perturbed_model(scene, mass_factor, 1.0, pose)
    data = mujoco.MjData(model)
    data.qpos[scene.object_qpos : scene.object_qpos + 3] = pose[:3]
    data.eq_active[scene.freeze_eq] = 0  # released
    mujoco.mj_forward(model, data)
    assert model.body_mass[scene.object_body] == pytest.approx(mass_factor * scene.model.body_mass[scene.object_body])
    assert data.qacc[scene.object_dof : scene.object_dof + 3] == pytest.approx(model.opt.gravity, abs=1e-6)


def test_scene_names_each_collision_geom_by_the_finger_whose_tip_it_carries(hand, validator):
    scene = validator.scene(hand.configurations[MEDIUM_BALL])
    model = scene.model
    for g, part in enumerate(scene.geom_part):
        body = model.body(model.geom_bodyid[g]).name
        if g == scene.object_geom:
            assert part == "object"
        elif not (model.geom_contype[g] or model.geom_conaffinity[g]):
            assert part == ""  # visual
        else:  # hand.xml names its bodies <finger>_link<k> and "palm" (README.md, step 3)
            assert part == ("palm" if body == "palm" else body.split("_")[0]), body
    assert set(scene.geom_part) == {"", "object", "palm", *hand.fingers.names}


def test_a_recorded_grasp_holds_its_object(validator, hand, tripod_on_ball_deg):
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg] * 2, 3, 0, validator.settings.step_s))
    assert report.success and report.held_runs == 3 and report.first_failing_step == -1
    assert report.failed_rule == "" and report.failure_time_s == -1.0
    assert report.grip_margin_n > 1.0
    for run in report.run_reports:
        assert all("thumb" in w.fingers_in_contact for w in run.waypoints)
        assert all(w.normal_force_n > 0 for w in run.waypoints)
    settings = validator.settings
    # the ramp adds 10 N / (0.5 s / 2 ms) = 0.04 N a step: a margin is a force the ramp reached
    ramp_step_n = settings.margin_max_force_n * settings.timestep_s / settings.margin_ramp_s
    assert ramp_step_n == pytest.approx(0.04)
    out_of_hand, into_palm = settings.margin_directions.index((0.0, 0.0, 1.0)), settings.margin_directions.index((0.0, 0.0, -1.0))
    for run in report.run_reports:
        margins = np.array(run.margin_by_direction_n)
        assert margins.shape == (len(settings.margin_directions),)
        assert np.all((margins >= ramp_step_n) & (margins <= settings.margin_max_force_n)), margins
        np.testing.assert_allclose(margins / ramp_step_n, np.round(margins / ramp_step_n), atol=1e-6)
        assert run.grip_margin_n == margins.min()
        # gravity pulls along +z, out of the hand: it helps a pull that way and resists a push
        # into the palm, so the held ball gives way to a smaller force out of the hand
        assert margins[out_of_hand] < margins[into_palm], margins
    assert report.grip_margin_n == pytest.approx(np.median([run.grip_margin_n for run in report.run_reports]))


def test_margins_are_reported_in_the_order_of_the_directions(resized, hand, tripod_on_ball_deg):
    # resized: on the named ball this grip saturates the ramp in both directions (10 N), which hides the order
    validator = resized
    # a validator asked for two of the six directions, in the other order, reports the same
    # forces for them as the six-direction one (the same seeded run, each direction its own ramp)
    six = validator.settings.margin_directions
    two = ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0))
    both = Validator(hand, dataclasses.replace(validator.settings, margin_directions=two), workers=2)
    full = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg] * 2, 1, 3, validator.settings.step_s)).run_reports[0]
    pair = both.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg] * 2, 1, 3, both.settings.step_s)).run_reports[0]
    expected = [full.margin_by_direction_n[six.index(d)] for d in two]
    assert expected[0] != expected[1]  # the order is visible
    ramp_step_n = validator.settings.margin_max_force_n * validator.settings.timestep_s / validator.settings.margin_ramp_s
    np.testing.assert_allclose(pair.margin_by_direction_n, expected, atol=ramp_step_n)
    assert pair.grip_margin_n == min(pair.margin_by_direction_n)


def test_an_opening_hand_drops_the_object(validator, hand, tripod_on_ball_deg):
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg, hand.lower_deg], 1, 0, validator.settings.step_s))
    assert not report.success and report.held_runs == 0
    # waypoint 1 (the open hand) is sent at 0.3 s; the grip goes within a few contact samples
    assert report.first_failing_step == 1 and report.failed_rule == "contact"
    assert validator.settings.step_s <= report.failure_time_s <= validator.settings.step_s + 0.2
    assert "grip lost" in report.failure_reason
    assert report.grip_margin_n == 0.0


def test_a_trajectory_that_opens_midway_fails_at_that_waypoint(validator, hand, tripod_on_ball_deg):
    waypoints = [tripod_on_ball_deg] * 5 + [hand.lower_deg] + [tripod_on_ball_deg] * 5
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], waypoints, 1, 0, validator.settings.step_s))
    assert report.first_failing_step == 5
    assert report.failure_time_s >= 5 * validator.settings.step_s
    run = report.run_reports[0]
    assert all("thumb" in w.fingers_in_contact for w in run.waypoints[:5])
    assert [w.time_s for w in run.waypoints[:6]] == pytest.approx([k * validator.settings.step_s for k in range(6)])


def test_stopping_once_every_run_has_failed_changes_no_verdict(validator, hand, tripod_on_ball_deg):
    obj = hand.configurations[MEDIUM_BALL]
    # opens at 0.3 s and stays open: every run fails in the first chunk of 2 s, of about 5.6 s
    opening = [tripod_on_ball_deg, hand.lower_deg] + [hand.lower_deg] * 10
    holding = [tripod_on_ball_deg] * 4
    for waypoints, all_fail in ((opening, True), (holding, False)):
        full = validator.simulate(ValidationSpec.of(obj, np.array(waypoints), 0, 0, validator.settings.step_s), range(3))
        early = validator.simulate(ValidationSpec.of(obj, np.array(waypoints), 0, 0, validator.settings.step_s), range(3), until_all_failed=True)
        if all_fail:
            assert early.states.shape[1] < full.states.shape[1] == full.schedule.nstep
        else:  # a run still holding is simulated to the end
            assert early.states.shape[1] == full.states.shape[1]
        np.testing.assert_array_equal(early.states, full.states[:, : early.states.shape[1]])
        for r in range(3):
            a, b = validator._analyse_run(full, r), validator._analyse_run(early, r)
            assert (a.held, a.failed_rule, a.first_failing_step, a.failure_time_s, a.failure_reason) == (
                b.held, b.failed_rule, b.first_failing_step, b.failure_time_s, b.failure_reason
            )
            assert a.held != all_fail
            # the records of the waypoints simulated are the same
            assert a.waypoints[: len(b.waypoints)] == b.waypoints


def test_plans_from_the_same_grasp_share_its_settle_and_get_what_a_fresh_validator_gives(hand, tripod_on_ball_deg):
    obj = hand.configurations[MEDIUM_BALL]
    shared = Validator(hand, workers=2)
    # the same grasp held and the same last posture (the object is narrowed to what the two
    # ends grip), different paths between
    first = [tripod_on_ball_deg, tripod_on_ball_deg + 3.0, tripod_on_ball_deg]
    second = [tripod_on_ball_deg, hand.lower_deg, tripod_on_ball_deg]
    shared.validate(ValidationSpec.of(obj, first, 2, 4, shared.settings.step_s))
    assert len(shared._settles) == 1
    again = shared.validate(ValidationSpec.of(obj, second, 2, 4, shared.settings.step_s))
    assert len(shared._settles) == 1  # the second plan's settle was the first's
    fresh = Validator(hand, workers=1).validate(ValidationSpec.of(obj, second, 2, 4, ValidationSettings().step_s))
    assert again.run_reports == fresh.run_reports
    assert not again.success  # the open hand midway drops it: the shared settle is not a shared verdict
    shared.validate(ValidationSpec.of(obj, second, 2, 5, shared.settings.step_s))  # other perturbations: another settle
    assert len(shared._settles) == 2


def test_a_lifted_thumb_fails_the_contact_rule(validator, hand, tripod_on_ball_deg):
    # the thumb's opposition and flexion motors to their lower limits: the fingers stay closed,
    # the thumb leaves the ball
    lifted = tripod_on_ball_deg.copy()
    thumb_motors = [k for k, m in enumerate(hand.motors) if m.name.startswith("thumb")]
    lifted[thumb_motors] = hand.lower_deg[thumb_motors]
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg] * 3 + [lifted] * 3, 3, 0, validator.settings.step_s))
    assert report.held_runs == 0
    for run in report.run_reports:
        # the grip goes, or the ball slides out of it first
        assert run.failed_rule in ("contact", "displacement") and run.first_failing_step == 3, run.failure_reason
        assert all("thumb" in w.fingers_in_contact for w in run.waypoints[:3])
        assert all("thumb" not in w.fingers_in_contact for w in run.waypoints[4:])


def test_a_start_jump_the_grip_cannot_follow_fails_at_the_first_waypoint(validator, hand, tripod_on_ball_deg):
    # the hand holds the tripod; the plan's first waypoint is the open hand, sent at time 0
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [hand.lower_deg, tripod_on_ball_deg], 3, 0, validator.settings.step_s, current_deg=tripod_on_ball_deg))
    assert report.held_runs == 0 and report.first_failing_step == 0
    assert 0.0 < report.failure_time_s < validator.settings.step_s


def test_the_fully_opened_hand_drops_the_big_ball_it_once_wedged(validator, hand, data_dir):
    # the lenient rule reported this tripod held 3/3 while the ball slid slowly out of the open hand
    data = load_grasp_data(hand, data_dir)
    tripod = np.array(data.positions_deg[np.flatnonzero((data.configuration_ids == BIG_BALL) & (data.grasp_type_ids == TRIPOD))[0]])
    report = validator.validate(ValidationSpec.of(hand.configurations[BIG_BALL], [hand.lower_deg], 3, 0, validator.settings.step_s, current_deg=tripod))
    assert report.held_runs == 0


def test_a_grip_still_sliding_at_the_end_fails_the_at_rest_rule(hand, tripod_on_ball_deg):
    # Every grip creeps a little under gravity; a bound below the held ball's creep catches it
    # at the end of the hold, and the documented bound lets it pass.
    strict = Validator(hand, dataclasses.replace(Validator(hand).settings, rest_speed_mm_s=1e-4), workers=2)
    report = strict.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg], 1, 0, strict.settings.step_s))
    run = report.run_reports[0]
    assert run.failed_rule == "at_rest" and "still sliding" in run.failure_reason
    settings = strict.settings
    assert run.failure_time_s == pytest.approx(settings.hold_s, abs=2 * settings.timestep_s)


def test_a_grasp_too_weak_for_the_required_disturbance_fails(hand, tripod_on_ball_deg):
    # the ball (about 20-60 g) held by a tripod resists several newtons; ask for 100 x its weight
    heavy = Validator(hand, dataclasses.replace(Validator(hand).settings, disturbance_weight_factor=100.0), workers=2)
    report = heavy.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg], 1, 0, heavy.settings.step_s))
    run = report.run_reports[0]
    assert run.failed_rule == "disturbance" and not run.held
    assert run.required_margin_n == pytest.approx(100.0 * run.mass_kg * 9.81)
    assert min(run.margin_by_direction_n) < run.required_margin_n


def test_a_posture_too_open_for_the_object_fails_before_the_plan_starts(validator, hand, tripod_on_ball_deg):
    too_open = hand.preshape_deg(tripod_on_ball_deg)  # flexions open
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [too_open] * 2, 1, 0, validator.settings.step_s))
    assert not report.success and report.first_failing_step == 0 and report.failed_rule == "settle"


def test_validation_is_deterministic_for_a_seed(validator, hand, tripod_on_ball_deg):
    waypoints = np.linspace(tripod_on_ball_deg, tripod_on_ball_deg + 3.0, 4)
    a = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], waypoints, 2, 7, validator.settings.step_s))
    b = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], waypoints, 2, 7, validator.settings.step_s))
    c = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], waypoints, 2, 8, validator.settings.step_s))
    assert a.run_reports == b.run_reports and a.precheck == b.precheck
    assert [r.mass_kg for r in a.run_reports] != [r.mass_kg for r in c.run_reports]
    assert a.run_reports[0].mass_kg != a.run_reports[1].mass_kg  # each run its own perturbation


def test_the_precheck_reports_distances_along_the_trajectory(validator, hand, tripod_on_ball_deg):
    report = validator.validate(ValidationSpec.of(hand.configurations[MEDIUM_BALL], [tripod_on_ball_deg] * 2, 1, 0, validator.settings.step_s))
    # The recorded tripod closes tighter than the ball: the fingers enter its starting pose.
    assert report.precheck.min_finger_object_distance_mm < 0
    assert np.isfinite(report.precheck.min_finger_finger_distance_mm)


@pytest.mark.parametrize("runs", [-1, 17])
def test_runs_outside_the_documented_range_are_rejected_by_the_request_checks(ctx, tripod_on_ball_deg, runs):
    request = ValidateRequest("icub", ConfigurationRef(MEDIUM_BALL), (tuple(tripod_on_ball_deg),), runs=runs)
    with pytest.raises(InvalidRequest) as error:
        resolve_validation(request, ctx)
    assert error.value.field == "runs"


def test_unset_runs_and_times_are_defaulted_once_by_the_request_checks(ctx, tripod_on_ball_deg):
    request = ValidateRequest("icub", ConfigurationRef(MEDIUM_BALL), (tuple(tripod_on_ball_deg),) * 3)
    simulated = resolve_validation(request, ctx).simulation
    assert simulated.runs == DEFAULT_RUNS
    assert simulated.times_s.tolist() == [0.0, ctx.validation_settings.step_s, 2 * ctx.validation_settings.step_s]
    assert np.array_equal(simulated.current_deg, tripod_on_ball_deg)  # the hand holds waypoint 0


def test_the_validator_optimiser_and_precheck_place_the_object_alike(validator, hand, tripod_on_ball_deg, ctx):
    from planner.kinematics.grasp_placement import place_object
    from planner.optimise.path import object_placer

    obj = hand.configurations[MEDIUM_BALL]
    sim = validator.simulate(ValidationSpec.of(obj, [tripod_on_ball_deg], 0, 0, validator.settings.step_s), [0])
    # the simulated ball is the one the request names, the one OPTIMISED plans around
    simulated = sim.gripped.obj
    assert simulated == obj
    planned = ctx.validator.gripped(obj, tripod_on_ball_deg).obj
    assert planned == simulated
    placement = place_object(hand.kinematics, hand.fingers.thumb, simulated, tripod_on_ball_deg, hand.preshape_deg(tripod_on_ball_deg))
    np.testing.assert_allclose(sim.nominal_pose, placement.position_quat_wxyz, atol=1e-12)
    # the optimiser's object at an end posture is the same pose (its coal shape's)
    shape_pose = object_placer(hand, simulated)(tripod_on_ball_deg)
    np.testing.assert_allclose(shape_pose.homogeneous, placement.shape_pose(simulated).homogeneous, atol=1e-12)


def test_the_ball_sits_between_the_thumb_and_the_opposing_finger_where_the_closing_hand_spans_it(hand, tripod_on_ball_deg):
    # At the span posture the thumb's and the opposer's capsules touch the ball's surface (signed
    # distances from coal, within the validation issue's 2 mm), and nothing else is inside it by
    # more than 2 mm.
    from planner.kinematics.grasp_placement import CONTACT_TOLERANCE_MM, place_object
    from planner.kinematics.placement import object_shape

    obj = hand.configurations[MEDIUM_BALL]
    opened = hand.preshape_deg(tripod_on_ball_deg)
    placement = place_object(hand.kinematics, hand.fingers.thumb, obj, tripod_on_ball_deg, opened)
    span = opened + placement.span_fraction * (tripod_on_ball_deg - opened)
    shape, _ = object_shape(obj)
    distances = hand.kinematics.distances_to_shape_mm(span, shape, placement.shape_pose(obj), parts=("palm", *hand.fingers.names))
    assert 0.0 < placement.span_fraction < 1.0
    assert abs(distances[hand.fingers.thumb]) <= CONTACT_TOLERANCE_MM, distances
    assert min(abs(distances[f]) for f in placement.opposing) <= CONTACT_TOLERANCE_MM, distances
    assert min(distances.values()) >= -CONTACT_TOLERANCE_MM, distances


def test_caches_of_custom_objects_stay_bounded(validator, hand, tripod_on_ball_deg):
    from planner.kinematics.query import MAX_QUERIES, QueryCache
    from planner.kinematics.placement import object_shape
    from planner.types import ObjectConfig
    from planner.validate.validator import MAX_CUSTOM_SCENES

    balls = [
        ObjectConfig(0, "custom", "ball", (40.0 + k,), "wood", 40.0 + k, 0.0, False, geometry_mm=(40.0 + k,))
        for k in range(MAX_CUSTOM_SCENES + 4)
    ]
    for ball in balls:
        validator.scene(ball)
    assert validator.n_custom_scenes == MAX_CUSTOM_SCENES
    assert validator.scene(balls[-1]) is validator.scene(balls[-1])  # the recent ones are kept
    assert validator.scene(hand.configurations[MEDIUM_BALL]) is validator.scene(hand.configurations[MEDIUM_BALL])
    cache = QueryCache()
    for k in range(MAX_QUERIES + 10):
        ball = ObjectConfig(0, "custom", "ball", (30.0 + k,), "wood", 30.0 + k, 0.0, False, geometry_mm=(30.0 + k,))
        cache.get(hand.kinematics, (), ("ball", (30.0 + k,)), lambda ball=ball: object_shape(ball)[0])
    assert len(cache) == MAX_QUERIES


def test_the_off_path_distance_is_to_the_planned_travel_segment():
    from planner.validate.validator import _off_path_mm

    settled = np.array([0.01, 0.0, 0.02])
    travel = np.array([0.02, 0.0, 0.0])  # 20 mm along x
    points = settled + np.array([[0.0, 0.0, 0.0], [0.01, 0.003, 0.0], [0.03, 0.0, 0.0], [-0.004, 0.0, 0.0], [0.01, 0.0, -0.004]])
    np.testing.assert_allclose(_off_path_mm(points, settled, travel), [0.0, 3.0, 10.0, 4.0, 4.0], atol=1e-9)
    # no travel: the distance from the settled pose
    np.testing.assert_allclose(_off_path_mm(points, settled, np.zeros(3)), np.linalg.norm(points - settled, axis=1) * 1e3)


def test_a_regrasp_that_carries_the_object_its_planned_way_is_held_and_failed_under_the_fixed_bound(hand, resized, data_dir):
    """Paper-protocol pair 14 of draw 0 (small ball; the joint-space line): held in every run with
    the bound around the planned travel, failed by displacement in every run with the fixed bound
    around the settled start (the target grasp holds the ball elsewhere in the hand). The ball
    resized to the grasps, as the case was chosen (on the named ball one run in three drifts 10 mm off)."""
    validator = resized
    from planner.bench.pairs import paper_pairs

    pair = paper_pairs(hand, load_grasp_data(hand, data_dir), 5, 0)[14]
    obj = hand.configurations[pair.configuration_id]
    line = np.linspace(pair.initial_deg, pair.target_deg, 11)
    follows = validator.validate(ValidationSpec.of(obj, line, 3, 0, validator.settings.step_s, current_deg=np.asarray(pair.initial_deg)))
    assert follows.held_runs == 3, [r.failure_reason for r in follows.run_reports]
    fixed = Validator(hand, dataclasses.replace(validator.settings, displacement_follows_plan=False))
    runs = fixed.validate(ValidationSpec.of(obj, line, 3, 0, fixed.settings.step_s, current_deg=np.asarray(pair.initial_deg))).run_reports
    assert [r.failed_rule for r in runs] == ["displacement"] * 3, [r.failure_reason for r in runs]


def test_grasps_whose_fingers_enclose_more_than_the_object_drop_it(hand, validator, data_dir):
    """The verdict sees the size: recorded grasps of the big cylinder across its side (64 mm)
    whose unobstructed thumb-opposer gap is wider than the small cylinder (27 mm) plus the pads'
    give on each side cannot squeeze it, and drop it; on their own cylinder they hold."""
    from planner.bench.validate import PAD_GIVE_MM
    from planner.kinematics.grasp_placement import held_gap_mm

    data = load_grasp_data(hand, data_dir)
    big, small = hand.configurations[5], hand.configurations[9]
    rows = [
        int(r) for r in np.flatnonzero(data.configuration_ids == big.id)
        if held_gap_mm(hand.kinematics, hand.fingers.thumb, data.positions_deg[r]) > small.opposition_width_mm + 2 * PAD_GIVE_MM
    ][:3]
    assert len(rows) == 3

    def held_on(obj) -> int:
        return sum(
            validator.validate(ValidationSpec.of(obj, data.positions_deg[r][None], 2, r, validator.settings.step_s,
                                                 current_deg=data.positions_deg[r])).held_runs
            for r in rows
        )

    assert held_on(small) == 0
    assert held_on(big) >= 4  # of 6: the same grasps hold the object they were recorded on


# -- the opt-in resizing of the object to the grasp held (planner/validate/gripped.py) ----------


def test_the_gripped_object_is_narrowed_to_the_held_gap_and_keeps_its_mass(hand):
    from planner.validate.gripped import gripped_object

    ball = hand.configurations[1]  # 86 mm
    narrowed = gripped_object(ball, held_gap_mm=60.2, squeeze_mm=5.0, min_fraction=0.6)  # rounded to 0.5 mm
    assert narrowed.width_mm == 70.0 and narrowed.obj.geometry_mm == pytest.approx((70.0,))
    assert narrowed.obj.opposition_width_mm == 70.0 and narrowed.mass_factor == pytest.approx((86.0 / 70.0) ** 3)
    # never below the fraction, never wider than the object
    assert gripped_object(ball, -30.0, 5.0, 0.6).width_mm == pytest.approx(0.6 * 86.0, abs=0.5)
    assert gripped_object(ball, 90.0, 5.0, 0.6).obj is ball
    # nor below what the simulation can hold (a small client object)
    assert gripped_object(ball, -30.0, 5.0, 0.6, min_width_mm=60.0).width_mm == 60.0
    top = hand.configurations[4]  # big cylinder held along its 76 mm axis
    along = gripped_object(top, 50.0, 5.0, 0.6)
    assert along.obj.geometry_mm == pytest.approx((64.0, 60.0)) and along.mass_factor == pytest.approx(76.0 / 60.0)
    side = gripped_object(hand.configurations[5], 40.0, 5.0, 0.6)  # across its 64 mm diameter
    assert side.obj.geometry_mm == pytest.approx((50.0, 76.0)) and side.mass_factor == pytest.approx((64.0 / 50.0) ** 2)


def test_the_gripped_object_is_widened_by_the_held_gap_alone(hand):
    from planner.validate.gripped import gripped_object

    ball = hand.configurations[1]  # 86 mm
    # the held fingers enclose 80 mm: 5 mm inside each side makes it 90 mm, its mass its own
    widened = gripped_object(ball, 80.0, 5.0, 0.6, max_fraction=1.5)
    assert widened.width_mm == 90.0 and widened.obj.geometry_mm == pytest.approx((90.0,))
    assert widened.mass_factor == pytest.approx((86.0 / 90.0) ** 3)
    assert gripped_object(ball, 200.0, 5.0, 0.6, max_fraction=1.5).width_mm == pytest.approx(1.5 * 86.0, abs=0.5)
    assert gripped_object(ball, 80.0, 5.0, 0.6).obj is ball  # max_fraction 1: never wider
    # a last posture that opens the hand narrows nothing and widens nothing
    assert gripped_object(ball, 50.0, 5.0, 0.6, max_fraction=1.5, last_gap_mm=150.0).obj is ball
    assert gripped_object(ball, 80.0, 5.0, 0.6, max_fraction=1.5, last_gap_mm=150.0).width_mm == 90.0
    # the wider gap of the two ends narrows it, as before
    assert gripped_object(ball, 40.0, 5.0, 0.6, max_fraction=1.5, last_gap_mm=60.0).width_mm == 70.0


@pytest.mark.parametrize("index", [267, 214])  # tripod on the 14 mm side of the small box, palmar pinch of the small cylinder
def test_recorded_grasps_that_barely_reach_their_object_hold_it_widened(hand, resized, data_dir, index):
    from planner.data import training_subset

    train = training_subset(hand, load_grasp_data(hand, data_dir))
    posture, obj = train.positions_deg[index], hand.configurations[int(train.configuration_ids[index])]
    widened = resized.validate(ValidationSpec.of(obj, posture[None], 3, 0, resized.settings.step_s, current_deg=posture))
    narrowed_only = Validator(hand, dataclasses.replace(resized.settings, resize_max_width_fraction=1.0))
    nominal = narrowed_only.validate(ValidationSpec.of(obj, posture[None], 3, 0, resized.settings.step_s, current_deg=posture))
    assert widened.held_runs == 3, widened.failure_reason
    assert nominal.held_runs == 0 and {r.failed_rule for r in nominal.run_reports} == {"settle"}, nominal.failure_reason
    assert widened.simulated_width_mm > obj.opposition_width_mm == nominal.simulated_width_mm
    np.testing.assert_allclose([r.mass_kg for r in widened.run_reports], [r.mass_kg for r in nominal.run_reports], rtol=1e-12)


@pytest.mark.parametrize("index", [15, 91])  # big ball lateral tripod, big cylinder top tip pinch
def test_recorded_grasps_that_drop_their_nominal_object_hold_it_resized(hand, validator, resized, data_dir, index):
    from planner.data import training_subset

    train = training_subset(hand, load_grasp_data(hand, data_dir))
    posture, obj = train.positions_deg[index], hand.configurations[int(train.configuration_ids[index])]
    gripped = resized.validate(ValidationSpec.of(obj, posture[None], 3, 0, resized.settings.step_s, current_deg=posture))
    # the default: the object as named
    nominal = validator.validate(ValidationSpec.of(obj, posture[None], 3, 0, validator.settings.step_s, current_deg=posture))
    assert gripped.held_runs == 3, gripped.failure_reason
    assert nominal.held_runs == 0 and {r.failed_rule for r in nominal.run_reports} == {"settle"}, nominal.failure_reason
    assert gripped.simulated_width_mm < 0.8 * obj.opposition_width_mm
    assert nominal.simulated_width_mm == obj.opposition_width_mm
    # the narrowed object weighs what the object does, run by run
    np.testing.assert_allclose([r.mass_kg for r in gripped.run_reports], [r.mass_kg for r in nominal.run_reports], rtol=1e-12)


def test_the_resized_object_fits_the_wider_of_the_plans_two_ends(hand, resized, data_dir):
    # a regrasp from a tight grasp to a looser one: the object must still reach the looser
    # fingers at the end, so the wider gap narrows it, whichever end it is; only the held
    # grasp widens it (this loose grasp's fingers stop short of the nominal ball)
    from planner.data import training_subset
    from planner.kinematics.grasp_placement import held_gap_mm

    train = training_subset(hand, load_grasp_data(hand, data_dir))
    obj = hand.configurations[MEDIUM_BALL]
    postures = train.positions_deg[train.configuration_ids == MEDIUM_BALL]
    gaps = [held_gap_mm(hand.kinematics, hand.fingers.thumb, p) for p in postures]
    tight, loose = postures[int(np.argmin(gaps))], postures[int(np.argmax(gaps))]
    alone = resized.gripped(obj, tight).width_mm
    both = resized.gripped(obj, tight, loose).width_mm
    assert alone < both == obj.opposition_width_mm
    assert resized.gripped(obj, loose, tight).width_mm == resized.gripped(obj, loose).width_mm > both
    line = np.linspace(tight, loose, 5)
    assert resized.validate(ValidationSpec.of(obj, line, 1, 0, resized.settings.step_s, current_deg=tight, last_grips=True)).simulated_width_mm == both
    # a trajectory whose last waypoint is no grasp of the object (an opening hand) is simulated
    # with the object as the grasp held now grips it
    assert resized.validate(ValidationSpec.of(obj, line, 1, 0, resized.settings.step_s, current_deg=tight)).simulated_width_mm == alone


def test_the_object_is_frozen_while_the_fingers_approach_and_free_before_the_close_ends(hand, validator, tripod_on_ball_deg):
    """The weld holds the object for the first close_frozen_fraction of the close and never after."""
    obj = hand.configurations[MEDIUM_BALL]
    sim = validator.simulate(ValidationSpec.of(obj, tripod_on_ball_deg[None], 0, 0, validator.settings.step_s, current_deg=tripod_on_ball_deg), [0])
    plan, lay, scene, settings = sim.schedule, sim.layout, sim.scene, validator.settings
    n_close = round(settings.close_s / settings.timestep_s)
    assert plan.release_step == round(settings.close_frozen_fraction * n_close) < n_close
    weld = plan.control[:, lay.eq_active + scene.freeze_eq]
    assert np.all(weld[: plan.release_step] == 1.0) and np.all(weld[plan.release_step :] == 0.0)


def test_a_lateral_grasp_the_frozen_close_drops_holds_when_let_go_before_the_close_ends(hand, resized, data_dir):
    """Small box on its 29 mm side, lateral (training grasp 312): frozen until the hand has closed
    and its hold is over (the previous protocol), the preloaded object slides out while it settles
    in every run; let go three quarters of the way through the close, it holds in every run. The
    box resized to the grasp, as the case was chosen (the named box holds either way)."""
    validator = resized
    from planner.data import training_subset

    train = training_subset(hand, load_grasp_data(hand, data_dir))
    posture, obj = train.positions_deg[312], hand.configurations[int(train.configuration_ids[312])]
    settings = validator.settings
    frozen_throughout = 1.0 + settings.closed_hold_s / settings.close_s  # the previous protocol (settings.py)
    frozen = Validator(hand, dataclasses.replace(settings, close_frozen_fraction=frozen_throughout)).validate(ValidationSpec.of(obj, posture[None], 3, 312, ValidationSettings().step_s, current_deg=posture))
    released = validator.validate(ValidationSpec.of(obj, posture[None], 3, 312, validator.settings.step_s, current_deg=posture))
    assert frozen.held_runs == 0 and {r.failed_rule for r in frozen.run_reports} == {"settle"}, frozen.failure_reason
    assert released.held_runs == 3, released.failure_reason

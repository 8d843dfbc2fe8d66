"""planner.kinematics against the iKin reference, finite differences and coal's geometry."""

from __future__ import annotations


import coal
import numpy as np
import pinocchio as pin
import pytest

from planner.kinematics import Coupling, HandKinematics

from tests.conftest import ICUB_DIR, TOLERANCE_M


@pytest.fixture(scope="module")
def coupling(icub_toml: dict) -> Coupling:
    return Coupling.from_toml(icub_toml)


@pytest.fixture(scope="module")
def kinematics(icub_toml: dict, coupling: Coupling) -> HandKinematics:
    return HandKinematics(ICUB_DIR / icub_toml["mjcf"], coupling, icub_toml["fingertips"]["frames"])


@pytest.fixture(scope="module")
def lower_deg(icub_toml: dict) -> np.ndarray:
    return np.array([m["min_deg"] for m in icub_toml["motors"]], dtype=float)


@pytest.fixture(scope="module")
def upper_deg(icub_toml: dict) -> np.ndarray:
    return np.array([m["max_deg"] for m in icub_toml["motors"]], dtype=float)


@pytest.fixture(scope="module")
def postures_deg(lower_deg: np.ndarray, upper_deg: np.ndarray) -> np.ndarray:
    """A few postures spread over the motor box, away from the limits."""
    rng = np.random.default_rng(7)
    return lower_deg + rng.uniform(0.1, 0.9, size=(4, lower_deg.size)) * (upper_deg - lower_deg)


def reference_arrays(fk_reference: dict, tip_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    motors = np.array([case["motors_deg"] for case in fk_reference["cases"]])
    tips = np.array([[case["fingertips_m"][t] for t in tip_names] for case in fk_reference["cases"]])
    return motors, tips


def test_coupling_has_a_row_per_joint_and_a_column_per_motor(coupling: Coupling, fk_reference: dict):
    assert coupling.matrix.shape == (19, 9)
    assert coupling.motor_names == tuple(fk_reference["motor_order"])
    assert coupling.joint_names[:4] == ("thumb_0", "thumb_1", "thumb_2", "thumb_3")


def test_coupling_spreads_the_fingers_as_icub_hand_md_says(coupling: Coupling):
    motors = np.zeros(9)
    motors[0], motors[3], motors[8] = 30.0, 40.0, 90.0
    joints = dict(zip(coupling.joint_names, coupling.joints_deg(motors)))
    assert joints["index_0"] == pytest.approx((60 - 30) / 3)
    assert joints["little_0"] == pytest.approx((60 - 30) / 3)
    assert joints["thumb_2"] == joints["thumb_3"] == pytest.approx(20.0)
    assert joints["ring_1"] == joints["little_3"] == pytest.approx(30.0)


def test_coupling_maps_a_batch_like_single_postures(coupling: Coupling, postures_deg: np.ndarray):
    batch = coupling.joints_deg(postures_deg)
    assert batch.shape == (len(postures_deg), 19)
    np.testing.assert_allclose(batch[2], coupling.joints_deg(postures_deg[2]))


def test_coupling_rejects_a_joint_with_the_wrong_number_of_coefficients(icub_toml: dict):
    broken = dict(icub_toml, joints=[dict(icub_toml["joints"][0], coeffs=[1, 0])] + icub_toml["joints"][1:])
    with pytest.raises(ValueError, match="coeffs"):
        Coupling.from_toml(broken)


def test_coupling_arrays_cannot_be_changed_in_place(coupling: Coupling):
    with pytest.raises(ValueError):
        coupling.matrix[0, 0] = 5.0


def test_configuration_places_joints_by_name(kinematics: HandKinematics, coupling: Coupling, postures_deg: np.ndarray):
    model = kinematics.model
    q = kinematics.configuration(postures_deg[0])
    joints_rad = np.deg2rad(coupling.joints_deg(postures_deg[0]))
    for name, expected in zip(coupling.joint_names, joints_rad):
        assert q[model.joints[model.getJointId(name)].idx_q] == pytest.approx(expected)


def test_pinocchio_fingertips_match_the_ikin_reference(kinematics: HandKinematics, fk_reference: dict):
    motors, expected_m = reference_arrays(fk_reference, kinematics.fingertip_names)
    positions_m = kinematics.fingertip_positions_m(motors)
    error_m = np.abs(positions_m - expected_m).max()
    print(f"Pinocchio max fingertip error over {len(motors)} cases x 5 tips: {error_m * 1000:.4f} mm")
    assert error_m < TOLERANCE_M


def test_single_posture_equals_its_row_of_the_batch(kinematics: HandKinematics, postures_deg: np.ndarray):
    batch = kinematics.fingertip_positions_m(postures_deg)
    np.testing.assert_allclose(kinematics.fingertip_positions_m(postures_deg[1]), batch[1])


def test_fingertip_jacobians_match_central_differences(kinematics: HandKinematics, postures_deg: np.ndarray):
    step_deg = 1e-3
    for motors in postures_deg:
        jacobians = kinematics.fingertip_jacobians_m_per_deg(motors)
        numeric = np.empty_like(jacobians)
        for k in range(kinematics.n_motors):
            delta = np.zeros(kinematics.n_motors)
            delta[k] = step_deg
            plus = kinematics.fingertip_positions_m(motors + delta)
            minus = kinematics.fingertip_positions_m(motors - delta)
            numeric[:, :, k] = (plus - minus) / (2 * step_deg)
        np.testing.assert_allclose(jacobians, numeric, rtol=1e-4, atol=1e-10)


def test_batch_jacobians_stack_single_ones(kinematics: HandKinematics, postures_deg: np.ndarray):
    batch = kinematics.fingertip_jacobians_m_per_deg(postures_deg[:2])
    assert batch.shape == (2, 5, 3, 9)
    np.testing.assert_allclose(batch[1], kinematics.fingertip_jacobians_m_per_deg(postures_deg[1]))


FINGERTIP_PAIRS = [("thumb", "index"), ("thumb", "middle"), ("index", "little"), ("ring", "thumb")]


def test_fingertip_distance_equals_mujoco_site_distances(
    kinematics: HandKinematics, postures_deg: np.ndarray, icub_toml: dict, mujoco_fingertips_m
):
    # MuJoCo places the same hand.xml's sites with its own kinematics and the coupling applied
    # from hand.toml in the fixture: agreement is to rounding, not to a model tolerance.
    order = [frame.removesuffix("_tip") for frame in icub_toml["fingertips"]["frames"]]
    for motors, tips_m in zip(postures_deg, mujoco_fingertips_m(postures_deg)):
        for a, b in FINGERTIP_PAIRS:
            expected_mm = np.sqrt(np.sum((tips_m[order.index(a)] - tips_m[order.index(b)]) ** 2)) * 1000
            assert kinematics.fingertip_distance_mm(motors, a, b) == pytest.approx(expected_mm, abs=1e-6), (a, b)


def test_fingertip_distance_matches_the_ikin_reference(kinematics: HandKinematics, fk_reference: dict):
    for case in fk_reference["cases"][:10]:
        tips_m = case["fingertips_m"]
        for a, b in FINGERTIP_PAIRS:
            expected_mm = np.sqrt(np.sum((np.array(tips_m[a]) - np.array(tips_m[b])) ** 2)) * 1000
            # each tip is within the reference's 0.1 mm bar, so their distance within twice that
            assert kinematics.fingertip_distance_mm(case["motors_deg"], a, b) == pytest.approx(
                expected_mm, abs=2 * TOLERANCE_M * 1000
            ), (a, b)


@pytest.mark.parametrize(("tip_a", "tip_b"), [("thumb", "index"), ("thumb", "middle"), ("index", "little")])
def test_fingertip_distance_gradient_matches_central_differences(
    kinematics: HandKinematics, postures_deg: np.ndarray, tip_a: str, tip_b: str
):
    step_deg = 1e-3
    motors = postures_deg[3]
    gradient = kinematics.fingertip_distance_gradient_mm_per_deg(motors, tip_a, tip_b)
    numeric = np.empty(kinematics.n_motors)
    for k in range(kinematics.n_motors):
        delta = np.zeros(kinematics.n_motors)
        delta[k] = step_deg
        plus = kinematics.fingertip_distance_mm(motors + delta, tip_a, tip_b)
        minus = kinematics.fingertip_distance_mm(motors - delta, tip_a, tip_b)
        numeric[k] = (plus - minus) / (2 * step_deg)
    np.testing.assert_allclose(gradient, numeric, rtol=1e-4, atol=1e-8)


def test_unknown_fingertip_names_list_the_valid_ones(kinematics: HandKinematics, postures_deg: np.ndarray):
    with pytest.raises(ValueError, match="thumb, index, middle, ring, little"):
        kinematics.fingertip_distance_mm(postures_deg[0], "thumb", "pinky")


def test_motor_vectors_of_the_wrong_length_are_refused(kinematics: HandKinematics):
    with pytest.raises(ValueError, match="motors_deg"):
        kinematics.fingertip_positions_m(np.zeros(8))


def test_fingers_of_the_open_hand_do_not_touch(kinematics: HandKinematics, lower_deg: np.ndarray):
    distances_mm = kinematics.geometry_distances_mm(lower_deg)
    assert len(distances_mm) == 10  # every pair of the five fingers
    assert min(distances_mm.values()) > 0.0
    assert kinematics.min_geometry_distance_mm(lower_deg) == pytest.approx(min(distances_mm.values()))


def test_a_thumb_pressed_into_the_index_reads_as_penetration(kinematics: HandKinematics, fk_reference: dict):
    # Recorded grasp rows close tighter than the object: some push the thumb capsule through the
    # index; the distance must come out negative (coal's signed distance), not clipped at 0.
    motors, _ = reference_arrays(fk_reference, kinematics.fingertip_names)
    distances = [kinematics.min_geometry_distance_mm(m, [("thumb", "index"), ("thumb", "middle")]) for m in motors]
    assert min(distances) < 0.0


def test_a_sphere_at_a_fingertip_overlaps_by_both_radii(kinematics: HandKinematics, lower_deg: np.ndarray):
    radius_m = 0.005
    tips_m = kinematics.fingertip_positions_m(lower_deg)
    middle = kinematics.fingertip_names.index("middle")
    distances_mm = kinematics.distances_to_shape_mm(lower_deg, coal.Sphere(radius_m), tips_m[middle])
    # The tip site is the centre of the last capsule's end cap.
    capsule_radius_mm = 6.5
    assert distances_mm["middle"] == pytest.approx(-(capsule_radius_mm + radius_m * 1000), abs=1e-6)
    assert kinematics.min_distance_to_shape_mm(lower_deg, coal.Sphere(radius_m), tips_m[middle]) <= 0.0


def test_a_sphere_50_mm_beyond_a_fingertip_is_clear_of_the_hand(kinematics: HandKinematics, lower_deg: np.ndarray):
    radius_m = 0.005
    tips_m = kinematics.fingertip_positions_m(lower_deg)
    middle = kinematics.fingertip_names.index("middle")
    # Straight ahead of the open middle finger (it points along the palm's +x).
    centre_m = tips_m[middle] + np.array([0.050, 0.0, 0.0])
    placement = pin.SE3(np.eye(3), centre_m)
    assert kinematics.min_distance_to_shape_mm(lower_deg, coal.Sphere(radius_m), placement) == pytest.approx(
        50.0 - 6.5 - 5.0, abs=1e-6
    )


def test_shapes_accept_a_homogeneous_placement_and_other_primitives(kinematics: HandKinematics, lower_deg: np.ndarray):
    placement = np.eye(4)
    placement[:3, 3] = [0.0, 0.0, 0.060]  # 60 mm above the palm, above all open fingers
    box_mm = kinematics.min_distance_to_shape_mm(lower_deg, coal.Box(0.02, 0.02, 0.02), placement)
    cylinder_mm = kinematics.min_distance_to_shape_mm(lower_deg, coal.Cylinder(0.01, 0.02), placement)
    assert 0.0 < box_mm < cylinder_mm


def test_placements_are_cached_on_their_exact_inputs(ctx):
    from planner.kinematics import grasp_placement

    hand = ctx.hand
    obj = hand.configurations[2]
    held = np.asarray(ctx.library.lookup(2, "tripod", "x").positions_deg)
    args = (hand.kinematics, hand.fingers.thumb, obj)
    first = grasp_placement.place_object(*args, held, hand.preshape_deg(held))
    assert grasp_placement.place_object(*args, held.copy(), hand.preshape_deg(held)) is first
    # what the cache returns is what a fresh search finds
    fresh = grasp_placement.search_placement(*args, held, hand.preshape_deg(held))
    assert np.array_equal(fresh.pose.homogeneous, first.pose.homogeneous) and fresh.opposing == first.opposing
    closer = held + 2.0
    assert grasp_placement.place_object(*args, closer, hand.preshape_deg(closer)) is not first
    assert len(grasp_placement._placements) <= grasp_placement.MAX_PLACEMENTS


def _contact_mm(hand, obj, held: np.ndarray, placement) -> tuple[float, float, float]:
    """At the placement's place on the closing path: the thumb's and the nearest other finger's
    signed distances to the object, and the deepest of every part (coal, mm)."""
    from planner.kinematics.placement import object_shape, shape_key
    from planner.kinematics.query import PALM_PART

    kinematics, thumb = hand.kinematics, hand.fingers.thumb
    shape, in_body = object_shape(obj)
    query = kinematics.distance_query((), shape_key(obj), lambda: shape, object_parts=(PALM_PART, *kinematics.fingertip_names))
    opened = hand.preshape_deg(held)
    posture = opened + placement.span_fraction * (held - opened)
    d = query.evaluate(posture[None], [placement.pose * in_body], scratch=query.scratch(), tips=(), tip_jacobians=False).distances_mm[0]
    labels = np.array([label[0] for label in query.pair_labels])
    others = [f for f in kinematics.fingertip_names if f != thumb]
    return float(d[labels == thumb].min()), min(float(d[labels == f].min()) for f in others), float(d.min())


@pytest.mark.parametrize("resized, at_least", [(False, 324), (True, 327)])
def test_the_placement_puts_thumb_and_an_opposer_on_the_surface_of_most_training_grasps(ctx, data_dir, resized, at_least):
    """The validation issue's contact test: thumb and an opposing finger within 2 mm of the surface,
    nothing deeper than 2 mm, at the place on the closing path where the object is put, for the
    object as the validator simulates it: the named one, 326 of 330 (313 before a guess on the
    open end of the closing path kept its place there: the cylinders held along their length, 59 and
    76 mm, are longer than the opened hand spans, and the refinement started on that bound
    stopped with them inside the fingers), or with the opt-in resizing
    (planner/validate/gripped.py) 329 of 330 (330 with the thumb's tip instead of its pad, whose
    placement held 29 fewer of the 990 static-hold runs). A little below both: another CPU's
    floats may tip a marginal grasp."""
    from planner.data import load_grasp_data, training_subset
    from planner.kinematics.grasp_placement import CONTACT_TOLERANCE_MM, place_object
    from planner.validate.gripped import object_as_gripped
    from planner.validate.settings import ValidationSettings

    hand = ctx.hand
    settings = ValidationSettings(resize_object_to_grip=resized)
    train = training_subset(hand, load_grasp_data(hand, data_dir))
    met = 0
    for held, cid in zip(train.positions_deg, train.configuration_ids):
        obj = object_as_gripped(hand, settings, hand.configurations[int(cid)], held, held).obj
        placement = place_object(hand.kinematics, hand.fingers.thumb, obj, held, hand.preshape_deg(held))
        assert 0.0 <= placement.span_fraction <= 1.0
        thumb_mm, opposer_mm, deepest_mm = _contact_mm(hand, obj, held, placement)
        met += max(abs(thumb_mm), abs(opposer_mm)) <= CONTACT_TOLERANCE_MM and deepest_mm >= -CONTACT_TOLERANCE_MM
    assert met >= at_least, f"{met} of {len(train.positions_deg)} training grasps placed in contact"


@pytest.mark.parametrize("configuration_id, grasp_type", [(16, "tripod"), (7, "lateral"), (2, "tripod")])
def test_the_placement_refinements_pose_gradients_match_central_differences(ctx, configuration_id, grasp_type):
    """The refinement's analytic d(distance)/d(object twist) against central differences of the
    same distances, on a box and a ball (the compiled formulas' derivatives) and a side-lying
    cylinder (coal's normals and nearest points, in the object's body frame), for every pair
    clear of the object (coal's GJK distances are smooth there)."""
    import pinocchio as pin

    from planner.kinematics import grasp_placement

    hand = ctx.hand
    kinematics, thumb = hand.kinematics, hand.fingers.thumb
    obj = hand.configurations[configuration_id]
    held = np.asarray(ctx.library.lookup(configuration_id, grasp_type, "x").positions_deg)
    opened = hand.preshape_deg(held)
    placement = grasp_placement.place_object(kinematics, thumb, obj, held, opened)
    contacts = grasp_placement._contacts(kinematics, obj)
    assert isinstance(contacts, grasp_placement._CoalContacts) == (obj.shape == "cylinder")
    if isinstance(contacts, grasp_placement._CoalContacts):
        for request in contacts._scratch[1].distanceRequests:  # run to convergence: at 1e-6 GJK's normals are off by up to 8% (cylinders)
            request.gjk_tolerance = request.epa_tolerance = 1e-12
    labels = [label[0] for label in contacts.pair_labels]
    contact = grasp_placement._ContactResiduals(contacts, labels, thumb, placement.opposing, held, opened)
    # halfway along the closing path: most pairs clear of the object, some within millimetres of it
    pose, fraction = placement.pose, 0.5 * placement.span_fraction
    distances = contact.distances_mm(pose, fraction)
    analytic = contact._pose_gradients(pose, fraction)
    clear = distances > 0.5
    assert clear.sum() >= 10
    h = 1e-5  # 10 um and 1e-5 rad
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        plus = contact.distances_mm(pose * pin.exp6(pin.Motion(step)), fraction)
        minus = contact.distances_mm(pose * pin.exp6(pin.Motion(-step)), fraction)
        numeric = (plus - minus) / (2 * h)
        np.testing.assert_allclose(analytic[clear, k], numeric[clear], rtol=1e-3, atol=0.5, err_msg=f"twist coordinate {k}")


def test_fingertips_from_many_threads_equal_those_from_one(icub_toml):
    # each thread keeps its own Pinocchio data for the tips (HandKinematics._tip_scratch)
    from concurrent.futures import ThreadPoolExecutor

    from planner.hands import load_hand

    kinematics = load_hand("icub").kinematics
    rng = np.random.default_rng(3)
    hand = load_hand("icub")
    postures = rng.uniform(hand.lower_deg, hand.upper_deg, (64, hand.n_motors))
    alone = [kinematics.fingertip_positions_m(q) for q in postures]
    with ThreadPoolExecutor(4) as pool:
        threaded = list(pool.map(kinematics.fingertip_positions_m, postures))
    for a, b in zip(alone, threaded):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("configuration_id", [2, 5, 17])  # a ball, a cylinder, a box
def test_a_lent_scratch_gives_a_new_ones_distances_to_the_bit(ctx, configuration_id: int):
    # coal's GJK starts each pair from its last result (Pinocchio caches the guesses), so a
    # scratch used elsewhere must be set back whole, a tolerance changed on it included
    from planner.optimise.config import OptimiserSettings
    from planner.optimise.path import kinematic_terms, object_placer

    hand = ctx.hand
    obj = hand.configurations[configuration_id]
    terms = kinematic_terms(hand, OptimiserSettings(), obj)
    held = np.asarray(ctx.library.lookup(configuration_id, "tripod", "x").positions_deg)
    pose = object_placer(hand, obj)(held)
    rng = np.random.default_rng(configuration_id)
    elsewhere = held + rng.uniform(-15.0, 15.0, (20, hand.n_motors))
    postures = held + rng.uniform(-2.0, 2.0, (6, hand.n_motors))
    new = terms.evaluate(postures, [pose] * len(postures), scratch=terms.scratch(), tip_jacobians=False).distances_mm
    with terms.borrowed_scratch() as used:
        for request in used[1].distanceRequests:
            request.gjk_tolerance = 1e-3
        stale = terms.evaluate(postures, [pose] * len(postures), scratch=used, tip_jacobians=False).distances_mm
        terms.evaluate(elsewhere, [pose] * len(elsewhere), scratch=used, tip_jacobians=False)
    if obj.shape != "ball":  # a capsule's distance to a ball is a formula in coal, to the others GJK's
        assert not np.array_equal(stale, new)  # the changed tolerance shows: the check can fail
    with terms.borrowed_scratch() as lent, terms.borrowed_scratch() as second:
        assert lent is used and second is not used  # given back, and one scratch to each borrower at a time
        again = terms.evaluate(postures, [pose] * len(postures), scratch=lent, tip_jacobians=False).distances_mm
    np.testing.assert_array_equal(again, new)

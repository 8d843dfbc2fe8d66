"""The object placement's compiled geometry (planner/kinematics/compiled_placement.py): the same
numbers as coal's, the same placements as the coal path, the same without a compiler."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from planner import compiled
from planner.kinematics import compiled_placement, grasp_placement
from planner.kinematics.placement import object_shape
from planner.kinematics.query import PALM_PART

# a ball and a box of each hand's configurations (planner/hands: ids 0-2 balls, 10-19 boxes)
SHAPES = {"ball": 1, "box": 16}


@pytest.fixture(scope="module", params=["icub", "shadow"])
def any_ctx(request):
    return request.getfixturevalue("ctx" if request.param == "icub" else "shadow_ctx")


def _recorded_postures(ctx, n: int, seed: int = 0) -> np.ndarray:
    """Library grasps moved by up to 3 deg: postures no placement was tuned on."""
    hand = ctx.hand
    grasps = [ctx.library.lookup(c, t, "x").positions_deg for c in hand.training_configuration_ids for t in ctx.library.grasp_types_for(c)]
    rng = np.random.default_rng(seed)
    chosen = np.asarray(grasps)[rng.permutation(len(grasps))[:n]]
    return np.clip(chosen + rng.uniform(-3.0, 3.0, chosen.shape), hand.lower_deg, hand.upper_deg)


def _coal_distances(ctx, obj, posture: np.ndarray, pose: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    in_body = object_shape(obj)[1]
    query = grasp_placement._placement_query(ctx.hand.kinematics, obj)
    scratch = query.scratch()
    for request in scratch[1].distanceRequests:  # coal run to convergence, against the exact formulas
        request.gjk_tolerance = request.epa_tolerance = 1e-12
    d = query.evaluate(posture[None], [pose * in_body], scratch=scratch, tips=(), tip_jacobians=False).distances_mm[0]
    return d, np.array([label[0] == PALM_PART for label in query.pair_labels])


def test_the_thumbs_pad_against_the_fingers_is_coals_capsule_distance(any_ctx):
    """Distances and the points on the two axes where they come nearest, the thumb's last capsule
    against each other finger's nearer last two, equal coal's at 41 postures in one call."""
    import coal

    ctx = any_ctx
    kinematics, thumb = ctx.hand.kinematics, ctx.hand.fingers.thumb
    postures = _recorded_postures(ctx, 41)
    names, distances, on_thumb, on_finger = compiled_placement.facing(kinematics, thumb, postures)
    assert thumb not in names and len(names) == len(kinematics.fingertip_names) - 1
    data, geometry_data = kinematics.model.createData(), pin.GeometryData(kinematics.collision_model)
    capsules: dict[str, list[int]] = {}
    for g, (part, geom) in enumerate(zip(kinematics.geometry_parts, kinematics.collision_model.geometryObjects)):
        if isinstance(geom.geometry, coal.Capsule):
            capsules.setdefault(part, []).append(g)

    def posed(g: int):
        pose = geometry_data.oMg[g]
        return kinematics.collision_model.geometryObjects[g].geometry, coal.Transform3s(pose.rotation, pose.translation)

    for n, posture in enumerate(postures):
        pin.forwardKinematics(kinematics.model, data, kinematics.configuration(posture))
        pin.updateGeometryPlacements(kinematics.model, data, kinematics.collision_model, geometry_data)
        pad = posed(capsules[thumb][-1])
        for f, finger in enumerate(names):
            best = None
            for g in capsules[finger][-2:]:
                other = posed(g)
                result = coal.DistanceResult()
                d = coal.distance(pad[0], pad[1], other[0], other[1], coal.DistanceRequest(), result)
                normal = np.asarray(result.normal)
                found = (d, np.asarray(result.getNearestPoint1()) - pad[0].radius * normal,
                         np.asarray(result.getNearestPoint2()) + other[0].radius * normal)
                best = found if best is None or found[0] < best[0] else best
            assert distances[n, f] == pytest.approx(best[0], abs=1e-12)
            np.testing.assert_allclose(on_thumb[n, f], best[1], atol=1e-12)
            np.testing.assert_allclose(on_finger[n, f], best[2], atol=1e-12)


@pytest.mark.parametrize("kind", SHAPES)
def test_the_compiled_contacts_are_coals_signed_distances(any_ctx, kind):
    """Every capsule against a ball or a box (at poses about the hand, overlaps included) equal to
    coal's to 1e-6 mm; the palm's boxes equal where they overlap (all the placement reads of
    them) and positive exactly where coal's are; the batch equals one pose at a time."""
    ctx = any_ctx
    obj = ctx.hand.configurations[SHAPES[kind]]
    assert obj.shape == kind
    contacts = grasp_placement._contacts(ctx.hand.kinematics, obj)
    assert isinstance(contacts, grasp_placement._CompiledContacts)
    rng = np.random.default_rng(1)
    overlaps = palm_overlaps = 0
    for posture in _recorded_postures(ctx, 12):
        poses = [pin.SE3(pin.exp3(rng.normal(size=3)), np.array([0.0, 0.0, 0.03]) + rng.normal(0.0, 0.03, 3)) for _ in range(12)]
        batch = contacts.candidates_mm(posture[None], poses)[:, 0]
        for pose, ours in zip(poses, batch):
            theirs, palm = _coal_distances(ctx, obj, posture, pose)
            np.testing.assert_allclose(contacts.distances_mm(posture, pose), ours, atol=1e-9)
            np.testing.assert_allclose(ours[~palm], theirs[~palm], atol=1e-6)
            assert np.array_equal(ours[palm] > 0, theirs[palm] > 0)
            inside = palm & (theirs < 0)
            np.testing.assert_allclose(ours[inside], theirs[inside], atol=1e-6)
            overlaps += int(np.sum(theirs[~palm] < 0))
            palm_overlaps += int(inside.sum())
    assert overlaps >= 20 and palm_overlaps >= 3, (overlaps, palm_overlaps)  # the overlapping branches were exercised


@pytest.mark.parametrize("kind", SHAPES)
def test_a_compiled_placement_is_the_coal_placement(any_ctx, kind):
    """The whole placement (span, turn, shift, refinement) with the compiled contacts against the
    same search on coal's: balls the same to 1e-6 mm; boxes too but where the refinement, a
    nonconvex least squares stopped after 40 evaluations, turns coal's GJK tolerance (up to
    7e-4 mm) into another stop (3 of 30 fresh iCub postures, by up to 2.5 mm)."""
    ctx = any_ctx
    hand = ctx.hand
    obj = hand.configurations[SHAPES[kind]]
    same = 0
    postures = _recorded_postures(ctx, 12, seed=2)
    for held in postures:
        args = (hand.kinematics, hand.fingers.thumb, obj, held, hand.preshape_deg(held))
        ours = grasp_placement.search_placement(*args)
        coal_path = grasp_placement.search_placement(*args, contacts=grasp_placement._CoalContacts(hand.kinematics, obj))
        assert ours.opposing == coal_path.opposing
        moved_mm = np.linalg.norm(ours.pose.translation - coal_path.pose.translation) * 1e3
        moved_span = abs(ours.span_fraction - coal_path.span_fraction)
        same += moved_mm <= 1e-6 and moved_span <= 1e-9 if kind == "ball" else moved_mm <= 1e-3 and moved_span <= 1e-6
    assert same == len(postures) if kind == "ball" else same >= len(postures) - 2


def test_without_a_compiler_the_placement_is_the_same(ctx, monkeypatch, tmp_path):
    """CasADi's virtual machine where no compiler exists: the same placements to the float."""
    hand = ctx.hand
    jobs = [(hand.configurations[c], held) for c in SHAPES.values() for held in _recorded_postures(ctx, 4, seed=3)]

    def placements():
        return [grasp_placement.search_placement(hand.kinematics, hand.fingers.thumb, obj, held, hand.preshape_deg(held)) for obj, held in jobs]

    with_compiler = placements()
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    monkeypatch.setenv(compiled.COMPILER_ENV, "none")
    compiled.reset()
    compiled_placement.clear_cache()
    try:
        assert compiled.backend().name == "vm"
        for ours, theirs in zip(placements(), with_compiler):
            np.testing.assert_allclose(ours.pose.homogeneous, theirs.pose.homogeneous, atol=1e-12)
            assert ours.span_fraction == pytest.approx(theirs.span_fraction, abs=1e-12)
    finally:
        monkeypatch.undo()
        compiled.reset()
        compiled_placement.clear_cache()


def test_the_placements_coal_path_is_evaluates_distances_to_the_bit(any_ctx):
    """A cylinder's placement reads coal through DistanceQuery.object_distances_mm, which skips
    evaluate's tips and derivatives: along the same sequence of postures and poses (coal's GJK
    warm-starts from each pair's previous result) the same distances to the bit, and the pose
    gradients of some pairs the rows of all of them."""
    ctx = any_ctx
    hand = ctx.hand
    obj = next(o for o in hand.configurations.values() if o.shape == "cylinder")
    contacts = grasp_placement._CoalContacts(hand.kinematics, obj)
    query, in_body = contacts._query, object_shape(obj)[1]
    by_evaluate = query.scratch()
    rng = np.random.default_rng(3)
    overlaps = 0
    for posture in _recorded_postures(ctx, 6, seed=4):
        postures = np.vstack([hand.preshape_deg(posture), posture])
        for _ in range(4):
            pose = pin.SE3(pin.exp3(rng.normal(size=3)), np.array([0.0, 0.0, 0.03]) + rng.normal(0.0, 0.02, 3))
            ours = contacts.candidates_mm(postures, [pose])[0]
            theirs = query.evaluate(postures, [pose * in_body] * 2, scratch=by_evaluate, tips=(), tip_jacobians=False).distances_mm
            assert np.array_equal(ours, theirs)
            one = query.evaluate(posture[None], [pose * in_body], scratch=by_evaluate, tips=(), tip_jacobians=False).distances_mm[0]
            assert np.array_equal(contacts.distances_mm(posture, pose), one)
            overlaps += int(np.sum(theirs < 0))
            every = contacts.pose_gradients(posture, pose)  # of the distances just computed
            rows = np.flatnonzero(rng.random(query.n_pairs) < 0.3)
            some = contacts.pose_gradients(posture, pose, rows)
            assert np.array_equal(some[rows], every[rows])
            assert not np.any(np.delete(some, rows, axis=0))
    assert overlaps >= 10, overlaps  # penetrations (coal's EPA) among them


def test_the_start_overlap_is_coals_deepest_penetration_at_the_pre_shape(ctx, data_dir):
    """grasp_placement.start_overlap_mm (bench.validate's grasps that start inside the hand):
    the deepest of evaluate's signed distances at the pre-shape with the object placed for the
    held grasp, 0 where all are clear; among the recorded training grasps some start clear and
    some over 0.5 mm inside (51 of 330 in this release)."""
    from planner.data import load_grasp_data, training_subset

    hand = ctx.hand
    train = training_subset(hand, load_grasp_data(hand, data_dir))
    overlaps = []
    for i in range(0, len(train), 4):
        held = train.positions_deg[i]
        obj = hand.configurations[int(train.configuration_ids[i])]
        opened = hand.preshape_deg(held)
        placement = grasp_placement.place_object(hand.kinematics, hand.fingers.thumb, obj, held, opened)
        query = grasp_placement._placement_query(hand.kinematics, obj)
        d = query.evaluate(opened[None], [placement.shape_pose(obj)], scratch=query.scratch(), tips=(), tip_jacobians=False).distances_mm[0]
        overlap = grasp_placement.start_overlap_mm(hand.kinematics, hand.fingers.thumb, obj, held, opened)
        assert overlap == max(0.0, -float(d.min()))
        overlaps.append(overlap)
    overlaps = np.array(overlaps)
    assert np.sum(overlaps == 0.0) >= 20 and np.sum(overlaps > 0.5) >= 3, np.sort(overlaps)[-10:]


def test_a_guess_on_the_open_end_of_the_closing_path_is_refined_in_its_pose_alone(ctx, data_dir):
    """Where the open hand's pads are already nearer than the object is wide, the placement stays
    at the pre-shape (span fraction exactly 0) and its pose alone is refined: every such iCub
    training grasp ends with the thumb and an opposer on the surface and the object clear of the
    open hand within the contact tolerance. The refinement that also moved the place on the path
    started on its bound and stopped there with cylinders held along their length 8-22 mm inside
    the open fingers, where the validator's simulation begins."""
    from planner.data import load_grasp_data, training_subset

    hand = ctx.hand
    kinematics, thumb = hand.kinematics, hand.fingers.thumb
    train = training_subset(hand, load_grasp_data(hand, data_dir))
    at_open_end = []
    for held, cid in zip(train.positions_deg, train.configuration_ids):
        obj = hand.configurations[int(cid)]
        opened = hand.preshape_deg(held)
        placement = grasp_placement.place_object(kinematics, thumb, obj, held, opened)
        if placement.span_fraction == 0.0:
            contacts = grasp_placement._contacts(kinematics, obj)
            labels = [label[0] for label in contacts.pair_labels]
            residuals = grasp_placement._ContactResiduals(contacts, labels, thumb, placement.opposing, held, opened)
            overlap_mm = grasp_placement.start_overlap_mm(kinematics, thumb, obj, held, opened)
            at_open_end.append((obj.name, residuals.found(placement), overlap_mm))
    assert len(at_open_end) >= 40, len(at_open_end)
    assert {name for name, _, _ in at_open_end} >= {"big cylinder, top", "small cylinder, top", "big ball"}
    assert all(found for _, found, _ in at_open_end), [a for a in at_open_end if not a[1]]
    assert max(overlap for _, _, overlap in at_open_end) <= grasp_placement.CONTACT_TOLERANCE_MM


def _quadratic(target: np.ndarray):
    """Residuals x - target and their Jacobian (a bowl whose least point is ``target``), and the
    points they were evaluated at."""
    seen: list[np.ndarray] = []

    def residuals(x: np.ndarray) -> np.ndarray:
        seen.append(np.array(x))
        return np.concatenate([x - target, 0.1 * (x - target) ** 2])

    def jacobian(x: np.ndarray) -> np.ndarray:
        return np.vstack([np.eye(x.size), np.diag(0.2 * (x - target))])

    return residuals, jacobian, seen


def test_the_refinement_keeps_levenberg_marquardts_solution_only_within_the_bounds():
    """grasp_placement._refinement_solution: where Levenberg-Marquardt's solution keeps to the
    bounds it is the answer, to the bit; where it leaves them the bounded trust region's, which
    keeps to them; a pinned place (levenberg_marquardt=False) goes to the trust region at once."""
    from scipy.optimize import least_squares

    lower, upper, x0 = np.array([0.0, -1.0]), np.array([1.0, 1.0]), np.array([0.5, 0.0])
    inside = np.array([0.7, -0.3])
    residuals, jacobian, seen = _quadratic(inside)
    found = grasp_placement._refinement_solution(residuals, jacobian, x0, lower, upper, levenberg_marquardt=True)
    evaluated = [x.copy() for x in seen]
    seen.clear()
    tolerance = grasp_placement.REFINE_RELATIVE_TOLERANCE
    alone = least_squares(residuals, x0, jac=jacobian, method="lm", ftol=tolerance, xtol=tolerance,
                          max_nfev=grasp_placement.REFINE_MAX_EVALUATIONS)
    assert np.array_equal(found.x, alone.x)
    assert len(evaluated) == len(seen) and all(np.array_equal(a, b) for a, b in zip(evaluated, seen))
    np.testing.assert_allclose(found.x, inside, atol=1e-6)

    outside = np.array([1.4, -0.3])  # the place on the closing path past its held end
    residuals, jacobian, _ = _quadratic(outside)
    found = grasp_placement._refinement_solution(residuals, jacobian, x0, lower, upper, levenberg_marquardt=True)
    assert np.all(found.x >= lower) and np.all(found.x <= upper)
    np.testing.assert_allclose(found.x, [1.0, -0.3], atol=1e-4)

    residuals, jacobian, seen = _quadratic(inside)
    found = grasp_placement._refinement_solution(residuals, jacobian, x0, lower, upper, levenberg_marquardt=False)
    evaluated = [x.copy() for x in seen]
    seen.clear()
    bounded = least_squares(residuals, x0, jac=jacobian, bounds=(lower, upper), ftol=tolerance, xtol=tolerance,
                            max_nfev=grasp_placement.REFINE_MAX_EVALUATIONS)
    assert np.array_equal(found.x, bounded.x)
    # the trust region's evaluations and no others (none of Levenberg-Marquardt's before them)
    assert len(evaluated) == len(seen) and all(np.array_equal(a, b) for a, b in zip(evaluated, seen))

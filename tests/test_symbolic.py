"""The symbolic reference (planner/optimise/symbolic/) against Pinocchio, coal and problem.py."""

from __future__ import annotations

import dataclasses

import casadi
import numpy as np
import pinocchio as pin
import pytest

from planner.bench.pairs import paper_pairs
from planner.data import load_grasp_data
from planner.kinematics import FINGER_FINGER, distances
from planner.kinematics.placement import grasp_frame, object_shape
from planner.optimise import OptimiserSettings, OptimiserWeights
from planner.optimise import symbolic as S
from planner.optimise.decoder import decoder_functions
from planner.optimise.path import kinematic_terms, object_placer
from planner.optimise.problem import build_problem
from planner.optimise.symbolic.residuals import BOUNDED_KINDS
from planner.kinematics.distances import object_kind as distances_kind
from planner.types import Condition

STEPS = 10
FK_TOLERANCE_M = 1e-9
# coal's capsule-capsule and capsule-sphere distances are closed forms too: they agree to rounding
ANALYTIC_TOLERANCE_MM = 1e-8
# coal's GJK/EPA stop at gjk_tolerance = epa_tolerance = 1e-6 by default; tightened to 1e-12
# they agree with the exact segment-box formula to rounding, at the default to well under a micron
COAL_DEFAULT_TOLERANCE_MM = 2e-3


@pytest.fixture(scope="module")
def setup(ctx, data_dir):
    hand = ctx.hand
    data = load_grasp_data(hand, data_dir)
    return dict(
        hand=hand,
        synergy=ctx.synergies["cvae"],
        functions=decoder_functions(ctx.synergies["cvae"]),
        settings=OptimiserSettings().for_hand(hand),
        data=data,
        pairs={pair.configuration_id: pair for pair in paper_pairs(hand, data, 1, 0)},
    )


def _problem(
    setup, configuration_id: int, anchored: bool = True, weights: OptimiserWeights = OptimiserWeights(), with_object: bool = True
):
    hand, synergy, functions, settings = setup["hand"], setup["synergy"], setup["functions"], setup["settings"]
    pair = setup["pairs"][configuration_id]
    obj = hand.configurations[configuration_id]
    c = Condition(obj.size_label, obj.shape)
    enc, dec = c.vector(hand.shapes), c.shifted(hand.default_size_offset).vector(hand.shapes)
    terms = kinematic_terms(hand, settings, obj if with_object else None)
    problem = build_problem(
        terms, functions, obj if with_object else None,
        synergy.encode(pair.initial_deg, enc), synergy.encode(pair.target_deg, enc), dec, STEPS, weights, settings,
        hand.lower_deg, hand.upper_deg, pair.initial_type, pair.target_type,
        anchor_deg=(pair.initial_deg, pair.target_deg) if anchored else None,
        plain_condition=enc if anchored else None,
        object_placer=object_placer(hand, obj) if with_object else None,
    )
    return problem, terms


def _postures(setup) -> np.ndarray:
    """The recorded grasps (tight, often overlapping) and random postures within the limits."""
    hand = setup["hand"]
    random = np.random.default_rng(0).uniform(hand.lower_deg, hand.upper_deg, size=(200, hand.n_motors))
    return np.vstack([np.asarray(setup["data"].positions_deg), random])


def _object_poses(setup, terms, obj, postures: np.ndarray) -> list[pin.SE3]:
    """The object in each posture's grasp frame, jittered so that both signs of distance occur."""
    rng = np.random.default_rng(1)
    tips = setup["hand"].kinematics.fingertip_positions_m(postures)
    _, in_frame = object_shape(obj)
    jitter = [pin.SE3(pin.utils.rpyToMatrix(*rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.01) for _ in postures]
    return [grasp_frame(t, terms.tip_names, ("index",), "thumb") * in_frame * j for t, j in zip(tips, jitter)]


def _symbolic_distances(terms, postures: np.ndarray, poses: list[pin.SE3]) -> np.ndarray:
    function = S.distance_function(terms).map(len(postures))
    pose_columns = np.stack([S.pose_vector(p) for p in poses], axis=1)
    dimensions = np.tile(S.object_dimensions_m(terms)[:, None], (1, len(postures)))
    return np.asarray(function(postures.T, pose_columns, dimensions)).T


def test_forward_kinematics_equals_pinocchio_on_the_recorded_grasps(setup):
    kinematics = setup["hand"].kinematics
    symbolic = S.symbolic_kinematics(kinematics)
    postures = np.asarray(setup["data"].positions_deg)
    n = len(postures)
    tips, starts, ends = (np.asarray(x).reshape(3, n, -1).transpose(1, 2, 0) for x in symbolic.function.map(n)(postures.T))
    np.testing.assert_allclose(tips, kinematics.fingertip_positions_m(postures), rtol=0, atol=FK_TOLERANCE_M)
    model, geometry = kinematics.model, kinematics.collision_model
    data, geometry_data = model.createData(), pin.GeometryData(geometry)
    for k, q in enumerate(postures):
        pin.updateGeometryPlacements(model, data, geometry, geometry_data, kinematics.configuration(q))
        for column, g in enumerate(symbolic.capsule_geometries):
            pose = geometry_data.oMg[g]
            half = geometry.geometryObjects[g].geometry.halfLength * pose.rotation[:, 2]
            np.testing.assert_allclose(starts[k, column], pose.translation - half, rtol=0, atol=FK_TOLERANCE_M)
            np.testing.assert_allclose(ends[k, column], pose.translation + half, rtol=0, atol=FK_TOLERANCE_M)
    assert len(symbolic.capsule_geometries) == sum(part != "palm" for part in kinematics.geometry_parts)


@pytest.mark.parametrize("configuration_id", [1, 17, 4])  # big ball, small box (short side), cylinder
def test_analytic_distances_equal_coals_signed_distances_also_overlapping(setup, configuration_id):
    obj = setup["hand"].configurations[configuration_id]
    terms = kinematic_terms(setup["hand"], setup["settings"], obj)
    postures = _postures(setup)
    poses = _object_poses(setup, terms, obj, postures)
    symbolic = _symbolic_distances(terms, postures, poses)
    scratch = terms.scratch()
    tolerance = np.full(terms.n_pairs, ANALYTIC_TOLERANCE_MM)
    if obj.shape == "box":  # GJK/EPA to convergence, so that the comparison is of the formulas
        for request in scratch[1].distanceRequests:
            request.gjk_tolerance = request.epa_tolerance = 1e-12
            request.gjk_max_iterations = request.epa_max_iterations = 1000
        default = terms.evaluate(postures, poses, tips=()).distances_mm
        assert np.max(np.abs(symbolic - default)) < COAL_DEFAULT_TOLERANCE_MM
    if obj.shape == "cylinder":  # coal's default (tightened, its EPA misses by up to 45 mm): the formula's own test is below
        tolerance[terms.pair_kinds != FINGER_FINGER] = COAL_DEFAULT_TOLERANCE_MM
    coal_mm = terms.evaluate(postures, poses, scratch=scratch, tips=()).distances_mm
    finger = terms.pair_kinds == FINGER_FINGER
    for kind in (finger, ~finger):
        assert np.sum(coal_mm[:, kind] < 0) > 100 and np.sum(coal_mm[:, kind] > 0) > 100  # both signs tested
        assert np.all(np.abs(symbolic[:, kind] - coal_mm[:, kind]) <= tolerance[kind])


def _best_gap_m(x0: np.ndarray, x1: np.ndarray, radius: float, half: float) -> float:
    """max over unit n of the gap min_S n.x - h_C(n) between segment x0-x1 and the cylinder (its
    frame), by brute force: 4000 directions, then Nelder-Mead from the best six."""
    from scipy.optimize import minimize

    def gap(n: np.ndarray) -> float:
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        support = half * np.abs(n[..., 2]) + radius * np.hypot(n[..., 0], n[..., 1])
        return np.minimum(n @ x0, n @ x1) - support

    directions = np.random.default_rng(1).normal(size=(4000, 3))
    starts = directions[np.argsort(-gap(directions))[:6]]
    options = dict(xatol=1e-13, fatol=1e-16, maxiter=5000)
    return max(-minimize(lambda n: -gap(n), start, method="Nelder-Mead", options=options).fun for start in starts)


def test_cylinder_distance_is_the_best_gap_over_every_direction_and_its_gradient_the_differences():
    """The segment-cylinder formula (the candidate directions, the rim's search) against a search
    over the whole sphere, apart and overlapping, a third of the segments aimed at the rim, where
    the search is needed; its gradient (the found rim directions held fixed) against central
    differences."""
    p0, p1 = casadi.SX.sym("p0", 3), casadi.SX.sym("p1", 3)
    radius, half = casadi.SX.sym("radius"), casadi.SX.sym("half")
    rim = casadi.SX.sym("rim", distances.RIM_DIRECTIONS)
    eye, zero = casadi.DM.eye(3), casadi.DM.zeros(3)
    held = distances.segment_cylinder_signed_distance_m(p0, p1, eye, zero, radius, half, rim)
    gradient = casadi.substitute(casadi.gradient(held, casadi.vertcat(p0, p1)), rim, distances.cylinder_rim_directions(p0, p1, eye, zero, radius, half))
    searched = distances.segment_cylinder_signed_distance_m(p0, p1, eye, zero, radius, half)
    function = casadi.Function("f", [p0, p1, radius, half], [searched, gradient])
    rng = np.random.default_rng(0)
    signs, misses, slopes = [], [], []
    for k in range(150):
        r, h = rng.uniform(0.01, 0.04), rng.uniform(0.01, 0.06)
        x0 = rng.normal(size=3) * 0.04
        if k % 3 == 0:
            angle = rng.uniform(0, 2 * np.pi)
            x0 = np.array([r * np.cos(angle), r * np.sin(angle), h * rng.choice([-1.0, 1.0])]) + rng.normal(size=3) * 0.005
        x1 = x0 + rng.normal(size=3) * 0.02
        value, slope = (np.asarray(v).ravel() for v in function(x0, x1, r, h))
        signs.append(value[0] > 0)
        misses.append(abs(value[0] - _best_gap_m(x0, x1, r, h)))
        step, x = 1e-7, np.concatenate([x0, x1])
        central = [(float(function(*np.split(x + e, 2), r, h)[0]) - float(function(*np.split(x - e, 2), r, h)[0])) / (2 * step)
                   for e in np.eye(6) * step]
        slopes.append(np.max(np.abs(np.array(central) - slope)))
    assert 30 < sum(signs) < 120  # both apart and overlapping
    assert max(misses) < 1e-12  # m
    assert np.percentile(slopes, 99) < 1e-6 and max(slopes) < 1e-5  # a kink between two candidates within a step


def test_every_object_shape_has_a_formula(setup):
    kinds = {obj.shape: S.object_kind(kinematic_terms(setup["hand"], setup["settings"], obj))
             for obj in setup["hand"].configurations.values()}
    assert set(kinds.values()) == {S.SHAPE_BALL, S.SHAPE_CYLINDER, S.SHAPE_BOX}
    assert set(kinds.values()) <= set(S.ANALYTIC_SHAPES)
    with pytest.raises(NotImplementedError):
        zero = casadi.DM.zeros(3)
        S.capsule_object_distance_m("cone", zero, zero, 0.01, casadi.DM.eye(3), zero, casadi.DM.ones(3))


@pytest.mark.parametrize(
    "configuration_id, anchored, grip, with_object, tolerance",
    [
        (1, True, 0.0, True, 1e-9),  # ball, anchored (fade)
        (3, False, 0.0, True, 1e-9),  # ball, the decoded ends (no fade)
        (3, True, 1.0, True, 1e-9),  # ball with the grip term on (active at the line: not on balls 0-2)
        (17, True, 0.0, False, 1e-9),  # no object: finger-finger pairs only
        (16, True, 1.0, True, 1e-6),  # box (grip on): coal's default GJK/EPA tolerance
        (4, True, 0.0, True, 1e-9),  # cylinder: the same formula, compiled and inlined
    ],
)
def test_the_objective_at_the_straight_line_equals_problem_pys(setup, configuration_id, anchored, grip, with_object, tolerance):
    weights = dataclasses.replace(OptimiserWeights(), grip=grip)
    problem, terms = _problem(setup, configuration_id, anchored, weights, with_object)
    costs, distances = S.symbolic_costs(problem, setup["functions"], terms, problem.z_line)
    line = problem.line.costs
    assert costs["total"] == pytest.approx(line["total"], rel=tolerance)
    for term in line:
        assert costs[term] == pytest.approx(line[term], rel=tolerance, abs=1e-9 * line["total"]), term
    assert line["collision"] > 0  # the hinges are tested, not only zeros
    if grip:
        assert line["grip"] > 0
    line_mm = problem.line.distances_mm
    finite = np.isfinite(line_mm)
    # The SQP's stage leaves out the box and cylinder pairs that no row reads, their lower bounds
    # (above 0) standing in (residuals.py); every other distance is the NLP's
    bounded = finite & (line_mm < distances - COAL_DEFAULT_TOLERANCE_MM)
    if np.any(bounded):
        assert distances_kind(terms) in BOUNDED_KINDS and np.all(line_mm[bounded] > 0.0)
        assert not np.any(bounded[:, terms.pair_kinds == FINGER_FINGER])
    np.testing.assert_allclose(distances[finite & ~bounded], line_mm[finite & ~bounded], rtol=0, atol=COAL_DEFAULT_TOLERANCE_MM)


def test_the_objectives_gradient_is_finite_and_matches_central_differences(setup):
    problem, terms = _problem(setup, 17)  # box: the branchiest formula
    nlp = S.symbolic_nlp(problem, setup["functions"], terms)
    p = S.nlp_parameters(nlp, problem, terms)
    f = casadi.Function("f", [nlp.nlp["x"], nlp.nlp["p"]], [nlp.nlp["f"]])
    gradient = casadi.Function("df", [nlp.nlp["x"], nlp.nlp["p"]], [casadi.gradient(nlp.nlp["f"], nlp.nlp["x"])])
    rng = np.random.default_rng(2)
    x = np.concatenate([problem.z_line.ravel() + 0.05 * rng.normal(size=problem.n_variables), [1.0]])
    g = np.asarray(gradient(x, p)).ravel()
    assert np.all(np.isfinite(g))
    h = 1e-6
    for _ in range(3):
        direction = rng.normal(size=x.size)
        numeric = (float(f(x + h * direction, p)) - float(f(x - h * direction, p))) / (2 * h)
        assert g @ direction == pytest.approx(numeric, rel=1e-4, abs=1e-8)


@pytest.mark.parametrize("configuration_id, anchored", [(1, True), (17, True), (4, True), (3, False)])
def test_the_structured_hessian_equals_casadis_own(setup, configuration_id, anchored):
    """IPOPT is handed _hessian_function's matrix; CasADi's Hessian of the same graph is the reference."""
    problem, terms = _problem(setup, configuration_id, anchored)
    nlp = S.symbolic_nlp(problem, setup["functions"], terms)
    p = S.nlp_parameters(nlp, problem, terms)
    own = casadi.nlpsol("own", "ipopt", nlp.nlp, S.SolverChoice(structured_hessian=False).options()).get_function("nlp_hess_l")
    rng = np.random.default_rng(3)
    x = np.concatenate([problem.z_line.ravel() + 0.1 * rng.normal(size=problem.n_variables), [0.5]])
    lam_f, lam_g = 1.7, rng.normal(size=nlp.n_g)
    expected = np.asarray(casadi.densify(own(x, p, lam_f, lam_g)))
    structured = np.asarray(casadi.densify(nlp.hessian(x, p, lam_f, lam_g)))
    np.testing.assert_allclose(structured, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    m, d = problem.n_interior, problem.latent_dim  # block tridiagonal: linear in the steps
    assert nlp.hessian.sparsity_out(0).nnz() == m * d * (d + 1) // 2 + (m - 1) * d * d


def test_the_nlp_is_built_once_per_structure_and_shared_by_requests(setup):
    a, terms_a = _problem(setup, 1)
    b, terms_b = _problem(setup, 2)  # another ball, another size: only p differs
    nlp = S.symbolic_nlp(a, setup["functions"], terms_a)
    assert S.symbolic_nlp(b, setup["functions"], terms_b) is nlp
    assert not np.array_equal(S.nlp_parameters(nlp, a, terms_a), S.nlp_parameters(nlp, b, terms_b))
    assert S.solver(nlp)[0] is S.solver(nlp)[0]


def test_an_ipopt_solve_converges_and_is_not_worse_than_the_line(setup):
    problem, terms = _problem(setup, 3)
    result = S.solve_symbolic(problem, setup["functions"], terms)
    assert result.success, result.status
    assert result.best.costs["total"] < problem.line.costs["total"]
    # IPOPT's own objective is the Pinocchio/coal one at its solution (up to the slack's tolerance)
    assert result.symbolic_total == pytest.approx(result.best.costs["total"], rel=1e-5)
    assert result.latent.shape == (STEPS - 1, problem.latent_dim)

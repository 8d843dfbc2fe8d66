"""The OPTIMISED planner through its pure API, and the pieces it is built from."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg

from planner.errors import InvalidRequest
from planner.optimise import OptimiserSettings, OptimiserWeights, optimise_path
from planner.optimise.decoder import decoder_functions
from planner.optimise.path import kinematic_terms, object_placer
from planner.optimise.problem import QpPattern, build_problem, build_qp, evaluate, least_squares
from planner.kinematics import FINGER_OBJECT
from planner.planning.linear import synergy_line
from planner.planning.metrics import plan_metrics
from planner.types import Condition

STEPS = 10
# (configuration id, initial grasp type, target grasp type): library grasps on four objects.
PAIRS = [(1, 0, 1), (3, 0, 2), (8, 1, 0), (11, 0, 1), (5, 1, 2), (12, 2, 0)]


def _request(ctx, configuration_id: int, a: int, b: int) -> dict:
    hand = ctx.hand
    obj = hand.configurations[configuration_id]
    types = ctx.library.grasp_types_for(configuration_id)
    a, b = types[a % len(types)], types[b % len(types)]
    condition = Condition(obj.size_label, obj.shape)
    return dict(
        hand=hand,
        synergy=ctx.synergies["cvae"],
        obj=obj,
        initial_deg=ctx.library.lookup(configuration_id, a, "initial").positions_deg,
        target_deg=ctx.library.lookup(configuration_id, b, "target").positions_deg,
        encode_condition=condition.vector(hand.shapes),
        decode_condition=condition.shifted(hand.default_size_offset).vector(hand.shapes),
        steps=STEPS,
        initial_grasp_type=a,
        target_grasp_type=b,
    )


@pytest.fixture(scope="module")
def requests(ctx) -> list[dict]:
    return [_request(ctx, *p) for p in PAIRS]


@pytest.fixture(scope="module")
def results(requests):
    return [optimise_path(**r) for r in requests]


def _problem(request: dict, weights: OptimiserWeights = OptimiserWeights()):
    hand, synergy = request["hand"], request["synergy"]
    settings = OptimiserSettings().for_hand(hand)
    functions = decoder_functions(synergy)
    terms = kinematic_terms(hand, settings, request["obj"])
    problem = build_problem(
        terms, functions, request["obj"],
        synergy.encode(request["initial_deg"], request["encode_condition"]),
        synergy.encode(request["target_deg"], request["encode_condition"]),
        request["decode_condition"], request["steps"], weights, settings,
        hand.lower_deg, hand.upper_deg, request["initial_grasp_type"], request["target_grasp_type"],
        anchor_deg=(request["initial_deg"], request["target_deg"]), plain_condition=request["encode_condition"],
        object_placer=object_placer(hand, request["obj"]),
    )
    return problem, functions, terms


def test_optimised_path_has_steps_plus_one_waypoints_and_keeps_the_encoded_ends(requests, results):
    for request, result in zip(requests, results):
        synergy = request["synergy"]
        z0 = synergy.encode(request["initial_deg"], request["encode_condition"])
        z1 = synergy.encode(request["target_deg"], request["encode_condition"])
        assert result.latent.shape == (STEPS + 1, synergy.latent_dim)
        assert result.positions_deg.shape == (STEPS + 1, request["hand"].n_motors)
        np.testing.assert_allclose(result.latent[0], z0, atol=1e-12)
        np.testing.assert_allclose(result.latent[-1], z1, atol=1e-12)
        # anchored: the requested ends exactly; between them the optimised latents decoded with the
        # firmness faded in and out and the ends' residuals blended out (worked here, not by the code)
        np.testing.assert_array_equal(result.positions_deg[0], request["initial_deg"])
        np.testing.assert_array_equal(result.positions_deg[-1], request["target_deg"])
        plain = synergy.decode(result.latent, request["encode_condition"])
        firm = synergy.decode(result.latent, request["decode_condition"])
        t = np.linspace(0.0, 1.0, STEPS + 1)[:, None]
        fade = 1.0 - np.abs(2.0 * t - 1.0)  # a triangle: 0 at the ends, 1 at the middle
        residuals = (1 - t) * (request["initial_deg"] - plain[0]) + t * (request["target_deg"] - plain[-1])
        np.testing.assert_allclose(result.positions_deg, plain + fade * (firm - plain) + residuals, atol=1e-9)


def test_the_objective_is_never_above_the_straight_lines_and_cost_before_is_the_lines(requests, results):
    for request, result in zip(requests, results):
        problem, functions, terms = _problem(request)
        line = evaluate(problem, functions, terms, problem.z_line)
        report = result.report
        # coal's GJK (capsule vs box or cylinder) is iterative to ~1e-6 m and warm-starts from the
        # previous query, so a re-evaluation in another order agrees to ~1e-7 only
        assert report.cost_before["total"] == pytest.approx(line.costs["total"], rel=1e-5)
        assert report.cost_after["total"] <= report.cost_before["total"]
        again = evaluate(problem, functions, terms, result.latent[1:-1])
        assert again.costs["total"] == pytest.approx(report.cost_after["total"], rel=1e-5)
        assert sum(v for k, v in report.cost_after.items() if k != "total") == pytest.approx(report.cost_after["total"])
    # and on these pairs the optimiser does improve
    assert all(r.report.cost_after["total"] < 0.95 * r.report.cost_before["total"] for r in results)
    assert all(not r.report.fell_back_to_linear for r in results)


def test_the_returned_plan_stays_within_the_motor_limits_as_far_as_the_line_does(requests, results):
    for request, result in zip(requests, results):
        hand = request["hand"]
        _, line = synergy_line(request["synergy"], request["initial_deg"], request["target_deg"], request["encode_condition"], request["decode_condition"], STEPS)
        lower = np.minimum(hand.lower_deg, line.min(axis=0)) - OptimiserSettings().limit_tolerance_deg
        upper = np.maximum(hand.upper_deg, line.max(axis=0)) + OptimiserSettings().limit_tolerance_deg
        assert np.all(result.positions_deg >= lower - 1e-9) and np.all(result.positions_deg <= upper + 1e-9)


def _residual_function(problem, functions, terms):
    return lambda z: least_squares(problem, evaluate(problem, functions, terms, z)).residuals


def test_least_squares_jacobian_matches_central_differences(requests):
    # Without the collision term: its hinge switches pairs on and off, which differences cannot follow.
    problem, functions, terms = _problem(requests[0], OptimiserWeights(collision=0.0))
    z = problem.z_line + 0.05 * np.sin(np.arange(problem.z_line.size)).reshape(problem.z_line.shape)
    it = evaluate(problem, functions, terms, z)
    ls = least_squares(problem, it)
    residuals = _residual_function(problem, functions, terms)
    h = 1e-6
    flat = z.ravel()
    for j in range(flat.size):
        e = np.zeros_like(flat)
        e[j] = h
        fd = (residuals(flat + e) - residuals(flat - e)) / (2 * h)
        np.testing.assert_allclose(ls.jacobian[:, [j]].toarray().ravel(), fd, rtol=1e-5, atol=1e-5 * max(1.0, np.abs(fd).max()))


def test_grip_residuals_and_their_jacobian_match_the_distances_and_central_differences(requests):
    # a tight band (-1 mm: each holding finger must stay 1 mm closer than the blend of its ends)
    # activates the term on most waypoints
    request = requests[0]
    hand, synergy = request["hand"], request["synergy"]
    settings = dataclasses.replace(OptimiserSettings().for_hand(hand), grip_band_mm=-1.0)
    functions = decoder_functions(synergy)
    terms = kinematic_terms(hand, settings, request["obj"])
    weights = OptimiserWeights(collision=0.0, grip=4.0)
    problem = build_problem(
        terms, functions, request["obj"], synergy.encode(request["initial_deg"], request["encode_condition"]),
        synergy.encode(request["target_deg"], request["encode_condition"]), request["decode_condition"], STEPS, weights,
        settings, hand.lower_deg, hand.upper_deg, request["initial_grasp_type"], request["target_grasp_type"],
        anchor_deg=(request["initial_deg"], request["target_deg"]), plain_condition=request["encode_condition"],
        object_placer=object_placer(hand, request["obj"]),
    )
    z = problem.z_line + 0.05 * np.cos(np.arange(problem.z_line.size)).reshape(problem.z_line.shape)
    it = evaluate(problem, functions, terms, z)
    grip = it.residuals.values[it.residuals.segments["grip"]].reshape(problem.n_interior, problem.n_grip)
    assert np.count_nonzero(grip) > 0 and it.costs["grip"] > 0
    # each residual is 2 x (the finger's nearest pair's distance - its limit), recomputed from the distances
    holding = (settings.thumb, *settings.opposing_for(request["initial_grasp_type"]))
    for g, finger in enumerate(dict.fromkeys(holding)):
        columns = [p for p, (label, kind) in enumerate(zip(terms.pair_labels, terms.pair_kinds)) if kind == FINGER_OBJECT and label[0] == finger]
        nearest = it.distances_mm[:, columns].min(axis=1)
        np.testing.assert_allclose(grip[:, g], 2.0 * np.maximum(0.0, nearest - problem.grip_limits_mm[:, g]), atol=1e-9)
    ls = least_squares(problem, it)
    residuals = _residual_function(problem, functions, terms)
    h = 1e-6
    flat = z.ravel()
    rows = it.residuals.segments["grip"]
    for j in range(flat.size):
        e = np.zeros_like(flat)
        e[j] = h
        fd = (residuals(flat + e) - residuals(flat - e))[rows] / (2 * h)
        np.testing.assert_allclose(ls.jacobian[rows][:, [j]].toarray().ravel(), fd, rtol=1e-4, atol=1e-4 * max(1.0, np.abs(fd).max()))


def test_qp_matrices_are_the_finite_difference_linearisation_of_the_problem(requests):
    problem, functions, terms = _problem(requests[1], OptimiserWeights(collision=0.0))
    z = problem.z_line.copy()
    it = evaluate(problem, functions, terms, z)
    ls = least_squares(problem, it)
    radius = 0.2
    qp = build_qp(problem, it, ls, radius)
    P, A = qp.P.toarray(), qp.A.toarray()
    n, h = problem.n_variables, 1e-6
    residuals = _residual_function(problem, functions, terms)

    def squared_jumps(flat):
        return np.sum(evaluate(problem, functions, terms, flat).jumps_deg ** 2, axis=1)

    def interior(flat):
        return evaluate(problem, functions, terms, flat).positions_deg[1:-1].ravel()

    flat = z.ravel()
    J_fd = np.zeros((ls.residuals.size, n))
    g_fd = np.zeros((problem.steps, n))
    q_fd = np.zeros((problem.n_interior * problem.n_motors, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        J_fd[:, j] = (residuals(flat + e) - residuals(flat - e)) / (2 * h)
        g_fd[:, j] = (squared_jumps(flat + e) - squared_jumps(flat - e)) / (2 * h)
        q_fd[:, j] = (interior(flat + e) - interior(flat - e)) / (2 * h)
    scale = problem.cost_scale
    r = residuals(flat)
    # cost: ||r + J dz||² / scale  ->  P = 2 J'J / scale, q = 2 J'r / scale; slack cost w_max S sigma
    np.testing.assert_allclose(P[:n, :n], 2 * J_fd.T @ J_fd / scale, rtol=1e-4, atol=1e-6 * np.abs(P).max())
    np.testing.assert_allclose(qp.q[:n], 2 * J_fd.T @ r / scale, rtol=1e-4, atol=1e-6 * np.abs(qp.q).max())
    assert qp.q[n] == pytest.approx(problem.weights.max_jump * problem.slack_scale_deg2 / scale)
    # rows: trust box (n) and slack >= 0, motor limits, then the squared-jump rows
    np.testing.assert_array_equal(A[:n, :n], np.eye(n))
    np.testing.assert_array_equal(qp.l[:n], -radius)
    np.testing.assert_array_equal(qp.u[:n], radius)
    limits = slice(n + 1, n + 1 + q_fd.shape[0])
    np.testing.assert_allclose(A[limits, :n], q_fd, rtol=1e-5, atol=1e-6)
    q_now = interior(flat)
    np.testing.assert_allclose(qp.l[limits], np.minimum(np.tile(problem.lower_deg, problem.n_interior) - q_now, 0))
    np.testing.assert_allclose(qp.u[limits], np.maximum(np.tile(problem.upper_deg, problem.n_interior) - q_now, 0))
    jumps = slice(limits.stop, limits.stop + problem.steps)
    np.testing.assert_allclose(A[jumps, :n], g_fd, rtol=1e-5, atol=1e-5 * np.abs(g_fd).max())
    np.testing.assert_allclose(A[jumps, n], -problem.slack_scale_deg2)
    np.testing.assert_allclose(qp.u[jumps], -squared_jumps(flat))
    # the block form's products are J's: J step and the jumps' change, against the assembled J
    step = 0.01 * np.cos(np.arange(n))
    change, jump_change = ls.times(step)
    np.testing.assert_allclose(change, ls.jacobian @ step, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jump_change.ravel(), jump_jacobian_from_postures(q_fd, problem) @ step, rtol=1e-6, atol=1e-8)


def jump_jacobian_from_postures(q_fd: np.ndarray, problem) -> np.ndarray:
    """d vec(jumps) / dZ from d vec(interior postures) / dZ: jump k = q_{k+1} - q_k, the ends fixed."""
    m, n_motors = problem.n_interior, problem.n_motors
    blocks = q_fd.reshape(m, n_motors, -1)
    zero = np.zeros((1, n_motors, q_fd.shape[1]))
    return np.diff(np.concatenate([zero, blocks, zero]), axis=0).reshape(-1, q_fd.shape[1])


def test_a_motor_past_its_bound_is_asked_back_inside_by_what_the_trust_region_allows(requests):
    """An iterate a hair past a motor bound (as a trial within limit_tolerance_deg leaves it) must
    be steered back: asked only not to go further, every step after it was rejected by the
    decoder's curvature and the SQP stopped with its cost still falling."""
    import osqp

    problem, functions, terms = _problem(requests[1], OptimiserWeights(collision=0.0))
    it = evaluate(problem, functions, terms, problem.z_line.copy())
    waypoint, motor, past_deg = 3, int(np.argmax(np.abs(it.dq_dz[3]).sum(axis=1))), 0.05
    lower = problem.lower_deg.copy()
    lower[motor] = it.positions_deg[1 + waypoint, motor] + past_deg
    problem = dataclasses.replace(problem, lower_deg=lower)
    ls = least_squares(problem, it)
    n, row = problem.n_variables, problem.n_variables + 1 + waypoint * problem.n_motors + motor
    for radius in (0.2, 1e-4):
        qp = build_qp(problem, it, ls, radius)
        reach = radius * np.abs(it.dq_dz[waypoint, motor]).sum()
        assert qp.l[row] == pytest.approx(min(past_deg, 0.5 * reach))  # > 0: move up, feasibly
        plain = build_qp(problem, it, ls, radius, recover_limits=False)
        assert plain.l[row] == 0.0  # the fallback only forbids going further out
        solver = osqp.OSQP()
        solver.setup(qp.P, qp.q, qp.A, qp.l, qp.u, verbose=False, eps_abs=1e-6, eps_rel=1e-6, polishing=True, max_iter=100000)
        result = solver.solve(raise_error=False)
        assert result.info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        step = result.x[:n].reshape(problem.n_interior, problem.latent_dim)
        assert it.dq_dz[waypoint, motor] @ step[waypoint] >= 0.9 * qp.l[row]


def test_a_motor_asked_back_against_a_nearly_parallel_one_at_its_bound_does_not_fail_the_solve(ctx, requests):
    """Two motors of one waypoint whose dq/dz rows are nearly parallel, one 0.05 deg past its lower
    bound (asked back up), the other 0.001 deg under its upper (it may barely rise): the demand
    conflicts with the other row, and the QP is infeasible or ill-conditioned (OSQP runs out of
    iterations). The solve must carry on (without the demand, in a smaller trust region), not fail."""
    from planner.optimise.sqp import solve_sqp

    problem, functions, terms = _problem(requests[1], OptimiserWeights(collision=0.0))
    it = evaluate(problem, functions, terms, problem.z_line.copy())
    waypoint = 3
    rows = it.dq_dz[waypoint] / np.linalg.norm(it.dq_dz[waypoint], axis=1, keepdims=True)
    cosines = rows @ rows.T
    np.fill_diagonal(cosines, -2.0)
    up, down = np.unravel_index(np.argmax(cosines), cosines.shape)
    assert cosines[up, down] > 0.999
    lower, upper = problem.lower_deg.copy(), problem.upper_deg.copy()
    lower[up] = it.positions_deg[1 + waypoint, up] + 0.05
    upper[down] = it.positions_deg[1 + waypoint, down] + 0.001
    problem = dataclasses.replace(problem, lower_deg=lower, upper_deg=upper)
    result = solve_sqp(problem, functions, terms, OptimiserSettings().for_hand(ctx.hand))
    assert result.status != "failed", result.message
    assert result.best.costs["total"] <= problem.line.costs["total"]


@pytest.mark.parametrize("steps", [2, 3, 10, 40])
def test_the_qp_lies_on_the_fixed_osqp_pattern_whose_size_grows_linearly_with_the_steps(requests, steps):
    problem, functions, terms = _problem(dict(requests[1], steps=steps))
    z = problem.z_line + 0.05 * np.sin(np.arange(problem.z_line.size)).reshape(problem.z_line.shape)
    it = evaluate(problem, functions, terms, z)
    ls = least_squares(problem, it)
    pattern = QpPattern(problem)
    # some zero multipliers: their curvature products store fewer entries than the pattern has
    multipliers = np.where(np.arange(problem.steps) % 2 == 0, 3.0, 0.0)
    qp = build_qp(problem, it, ls, 0.2, multipliers, pattern)
    m, d, n_motors, n = problem.n_interior, problem.latent_dim, problem.n_motors, problem.n_variables
    # the values written from the blocks are the products of the assembled matrices
    J = ls.jacobian.toarray()
    jump_jacobian = jump_jacobian_from_postures(scipy.linalg.block_diag(*it.dq_dz), problem)  # d vec(Q) / dZ is block-diagonal
    y = np.repeat(np.maximum(multipliers, 0.0), n_motors)
    hessian = 2.0 * (J.T @ J + jump_jacobian.T @ (y[:, None] * jump_jacobian)) / problem.cost_scale
    np.testing.assert_allclose(qp.P.toarray()[:n, :n], hessian, rtol=1e-10, atol=1e-12 * np.abs(hessian).max())
    np.testing.assert_allclose(qp.q[:n], 2.0 * J.T @ ls.residuals / problem.cost_scale, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(np.triu(qp.P.toarray()), pattern.with_values(pattern.P, qp.Px).toarray())
    # P: the upper triangle of a block-tridiagonal matrix in the latent blocks
    assert pattern.P.nnz == m * d * (d + 1) // 2 + (m - 1) * d * d
    # A: the box (with the slack's), the limits through dq/dz, each jump on its two waypoints and the slack
    assert pattern.A.nnz == (n + 1) + m * n_motors * d + 2 * m * d + problem.steps
    assert ls.jacobian.nnz <= 2 * d * ls.residuals.size


def test_batched_decoder_equals_the_numeric_and_symbolic_decoders_and_its_jacobian_the_differences(ctx):
    synergy = ctx.synergies["cvae"]
    functions = decoder_functions(synergy)
    rng = np.random.default_rng(3)
    z = rng.normal(scale=0.6, size=(7, synergy.latent_dim))
    c = np.array([0.5, 0.0, 1.0, 0.0])
    batch = functions.batch(z, c)
    np.testing.assert_allclose(batch.positions_deg, synergy.decode(z, c), atol=1e-10)
    for k in range(len(z)):
        np.testing.assert_allclose(np.asarray(synergy.casadi_decoder(z[k], c)).ravel(), batch.positions_deg[k], atol=1e-10)
        _, jac = functions.decode_with_jacobian(z[k], c)
        np.testing.assert_allclose(np.asarray(jac), batch.jacobians_deg_per_latent[k], atol=1e-10)
    h = 1e-6
    for j in range(synergy.latent_dim):
        e = np.zeros(synergy.latent_dim)
        e[j] = h
        fd = (synergy.decode(z + e, c) - synergy.decode(z - e, c)) / (2 * h)
        np.testing.assert_allclose(batch.jacobians_deg_per_latent[:, :, j], fd, rtol=1e-6, atol=1e-6)
    assert decoder_functions(synergy) is functions  # built once per synergy


def test_faded_decode_is_the_blend_of_the_two_conditions_and_of_their_jacobians(ctx):
    # an anchored plan decodes each iterate at the object's label and at the firmer one in one call
    functions = decoder_functions(ctx.synergies["cvae"])
    rng = np.random.default_rng(5)
    z = rng.normal(scale=0.6, size=(9, functions.latent_dim))
    firm_c, plain_c = np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.5, 1.0, 0.0, 0.0])
    fade = rng.uniform(size=9)
    firm, plain = functions.batch(z, firm_c), functions.batch(z, plain_c)
    faded = functions.batch(z, firm_c, plain_c, fade)
    np.testing.assert_allclose(faded.positions_deg, plain.positions_deg + fade[:, None] * (firm.positions_deg - plain.positions_deg), atol=1e-10)
    expected = plain.jacobians_deg_per_latent + fade[:, None, None] * (firm.jacobians_deg_per_latent - plain.jacobians_deg_per_latent)
    np.testing.assert_allclose(faded.jacobians_deg_per_latent, expected, atol=1e-10)
    assert not np.allclose(firm.positions_deg, plain.positions_deg)  # the two labels decode apart


@pytest.mark.parametrize("name", ["cvae", "vae", "ae", "pca"])
def test_numpy_batch_of_an_mlp_synergy_equals_its_casadi_graph(ctx, name):
    # the SQP decodes MLP synergies in numpy (forward mode); IPOPT's NLP and other synergies use
    # the MX graph: both must give the same postures and latent Jacobians, faded or not
    functions = decoder_functions(ctx.synergies[name])
    rng = np.random.default_rng(11)
    m = 9
    z = rng.normal(scale=0.8, size=(m, functions.latent_dim))
    firm_c, plain_c, fade = np.array([0.0, 0.0, 1.0, 0.0]), np.array([0.5, 0.0, 1.0, 0.0]), rng.uniform(size=m)
    for args, graph_args in (((firm_c,), (z.T, firm_c)), ((firm_c, plain_c, fade), (z.T, firm_c, plain_c, fade.reshape(1, m)))):
        batch = functions.batch(z, *args)
        (stacked,) = functions.mapped(m, len(args) > 1).call(list(graph_args))
        blocks = np.asarray(stacked).reshape(1 + functions.latent_dim, functions.n_motors, m)
        np.testing.assert_allclose(batch.positions_deg, blocks[0].T, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch.jacobians_deg_per_latent, np.moveaxis(blocks[1:], 0, -1).transpose(1, 0, 2), rtol=0, atol=1e-10)
    assert np.any(batch.jacobians_deg_per_latent != 0)


def test_aperture_and_distance_gradients_match_central_differences(ctx, requests):
    problem, functions, terms = _problem(requests[0])
    kin = ctx.hand.kinematics
    q = problem.q_first_deg * 0.7 + problem.q_last_deg * 0.3
    placement = problem.object_placements[2]
    # in a batch, between two other postures: the derivatives are formed after the batch's loop
    # from what each posture left, so one posture's values must not leak into another's
    batch = np.stack([problem.q_first_deg, q, problem.q_last_deg])
    everything = terms.evaluate(
        batch, [problem.all_object_placements[0], placement, problem.all_object_placements[-1]],
        gradient_below_mm=np.full((3, terms.n_pairs), np.inf),
    )
    values = terms.evaluate(q[None], [placement], gradient_below_mm=np.full((1, terms.n_pairs), np.inf))
    np.testing.assert_array_equal(everything.distance_gradients_mm_per_deg[1], values.distance_gradients_mm_per_deg[0])
    np.testing.assert_array_equal(everything.tip_jacobians_m_per_deg[1], values.tip_jacobians_m_per_deg[0])
    # the aperture residual's gradient is HandKinematics' fingertip distance gradient
    fingers = (ctx.hand.fingers.thumb, ctx.hand.fingers.opposing_default[0])
    thumb, index = (terms.tip_names.index(f) for f in fingers)
    diff = values.tips_m[0, index] - values.tips_m[0, thumb]
    grad_ap = 1000 * diff / np.linalg.norm(diff) @ (values.tip_jacobians_m_per_deg[0, index] - values.tip_jacobians_m_per_deg[0, thumb])
    np.testing.assert_allclose(grad_ap, kin.fingertip_distance_gradient_mm_per_deg(q, *fingers), rtol=1e-9, atol=1e-12)
    h = 1e-4
    fd_ap = np.array([(kin.fingertip_distance_mm(q + h * e, *fingers) - kin.fingertip_distance_mm(q - h * e, *fingers)) / (2 * h) for e in np.eye(len(q))])
    np.testing.assert_allclose(grad_ap, fd_ap, rtol=1e-5, atol=1e-6)
    # signed distances (finger-finger and finger-object) against central differences
    fd = np.zeros((terms.n_pairs, len(q)))
    for j, e in enumerate(np.eye(len(q))):
        up = terms.evaluate((q + h * e)[None], [placement]).distances_mm[0]
        down = terms.evaluate((q - h * e)[None], [placement]).distances_mm[0]
        fd[:, j] = (up - down) / (2 * h)
    checked = 0
    for p in range(terms.n_pairs):
        if np.abs(fd[p]).max() > 50:  # a witness point jumping between features: no derivative
            continue
        np.testing.assert_allclose(values.distance_gradients_mm_per_deg[0, p], fd[p], atol=2e-3, err_msg=str(terms.pair_labels[p]))
        checked += 1
    assert checked >= 0.9 * terms.n_pairs


def test_finger_ball_distances_equal_the_capsule_sphere_formula(ctx, requests):
    """Independent of coal: a capsule (segment p0-p1, radius r) is |c - closest(c)| - r - R from a ball."""
    import coal

    request = next(r for r in requests if r["obj"].shape == "ball")
    problem, _, terms = _problem(request)
    kin = ctx.hand.kinematics
    q = problem.q_first_deg
    placement = problem.all_object_placements[0]
    values = terms.evaluate(q[None], [placement]).distances_mm[0]
    radius_m = request["obj"].geometry_mm[0] / 2e3
    centre = placement.translation
    data = kin.model.createData()
    geometry_data = pin.GeometryData(kin.collision_model)
    pin.updateGeometryPlacements(kin.model, data, kin.collision_model, geometry_data, kin.configuration(q))
    checked = 0
    for p, ((finger, _), kind) in enumerate(zip(terms.pair_labels, terms.pair_kinds)):
        if kind != FINGER_OBJECT:
            continue
        g = terms.pairs[p][0]
        capsule = kin.collision_model.geometryObjects[g].geometry
        assert isinstance(capsule, coal.Capsule)
        pose = geometry_data.oMg[g]
        axis = pose.rotation[:, 2] * capsule.halfLength
        p0, p1 = pose.translation - axis, pose.translation + axis
        t = np.clip(np.dot(centre - p0, p1 - p0) / np.dot(p1 - p0, p1 - p0), 0.0, 1.0)
        expected_mm = (np.linalg.norm(centre - (p0 + t * (p1 - p0))) - capsule.radius - radius_m) * 1e3
        assert values[p] == pytest.approx(expected_mm, abs=1e-6), finger
        checked += 1
    assert checked == sum(1 for part in kin.geometry_parts if part != "palm")


def test_osqp_and_ipopt_reach_comparable_costs(requests):
    """The problem is not convex: either solver may stop in another local minimum (the SQP above
    IPOPT by more than 1% on about one pair in seven, python -m planner.bench.symbolic). On these
    six pairs the SQP ends 0.78-1.08x IPOPT's cost; it must stay within 15% above it, the SQP
    must improve on the straight line, and IPOPT too or return it."""
    ratios = []
    for request in requests:
        sqp = optimise_path(**request)
        ipopt = optimise_path(**request, settings=OptimiserSettings(solver="ipopt"))
        assert ipopt.report.converged, ipopt.report.message
        # IPOPT may converge to a point no better than the line (box 12's pair since the compiled
        # placement moved its object by a refinement's other stop): the line is returned then
        if ipopt.report.fell_back_to_linear:
            assert ipopt.report.cost_after["total"] == ipopt.report.cost_before["total"]
        else:
            assert ipopt.report.cost_after["total"] < ipopt.report.cost_before["total"]
        assert sqp.report.cost_after["total"] < sqp.report.cost_before["total"]
        ratios.append(sqp.report.cost_after["total"] / ipopt.report.cost_after["total"])
    assert max(ratios) <= 1.15, ratios
    assert sum(r <= 1.01 for r in ratios) >= 3, ratios


def test_the_same_request_gives_the_same_plan(requests, results):
    again = optimise_path(**requests[3])
    np.testing.assert_array_equal(again.positions_deg, results[3].positions_deg)
    np.testing.assert_array_equal(again.latent, results[3].latent)
    assert again.report.cost_after == results[3].report.cost_after
    assert again.report.iterations == results[3].report.iterations


@pytest.mark.parametrize("name", ["joint_jump", "max_jump", "aperture", "prior", "collision"])
@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf])
def test_negative_or_non_finite_weights_name_the_field(requests, name, value):
    weights = OptimiserWeights(**{name: value})
    with pytest.raises(InvalidRequest) as error:
        weights.validated("optimiser.weights")
    assert error.value.field == f"optimiser.weights.{name}"
    with pytest.raises(InvalidRequest) as error:
        optimise_path(**requests[0], weights=weights)
    assert error.value.field == f"weights.{name}"


def test_an_unknown_method_is_refused_with_the_valid_ones(requests):
    with pytest.raises(InvalidRequest, match="osqp, ipopt"):
        optimise_path(**requests[0], settings=OptimiserSettings(solver="newton"))


def test_a_stop_before_the_first_iteration_returns_the_straight_line_as_cancelled(requests):
    request = requests[0]
    result = optimise_path(**request, should_stop=lambda: True)
    _, line = synergy_line(request["synergy"], request["initial_deg"], request["target_deg"], request["encode_condition"], request["decode_condition"], STEPS)
    assert result.report.status == "cancelled"
    assert result.report.fell_back_to_linear
    np.testing.assert_allclose(result.positions_deg, line, atol=1e-9)


def test_a_stop_after_some_iterations_keeps_the_best_iterate(requests):
    calls = []

    def stop_after_two() -> bool:
        calls.append(1)
        return len(calls) > 2

    result = optimise_path(**requests[1], should_stop=stop_after_two)
    assert result.report.status == "cancelled"
    assert result.report.iterations == 2
    assert result.report.cost_after["total"] <= result.report.cost_before["total"]


def test_optimised_beats_linear_on_jumps_and_aperture_on_a_fixed_pair_set(requests, results):
    linear, optimised = [], []
    for request, result in zip(requests, results):
        _, line = synergy_line(request["synergy"], request["initial_deg"], request["target_deg"], request["encode_condition"], request["decode_condition"], STEPS)
        linear.append(plan_metrics(request["hand"], line, request["initial_deg"], request["target_deg"]))
        optimised.append(plan_metrics(request["hand"], result.positions_deg, request["initial_deg"], request["target_deg"]))

    def median(values, field):
        return float(np.median([getattr(v, field) for v in values]))

    # anchored plans share the ends' residuals and the firmness fade with the line; the optimiser
    # moves the latents only, so its gain on the largest step is modest (README: measured ratios)
    assert median(optimised, "max_joint_jump_deg") < median(linear, "max_joint_jump_deg")
    assert median(optimised, "aperture_deviation_mm") <= median(linear, "aperture_deviation_mm")
    for o, l in zip(optimised, linear):
        # a weighted objective trades one for the other, but never loses on both
        assert o.max_joint_jump_deg <= l.max_joint_jump_deg + 1e-9 or o.aperture_deviation_mm < l.aperture_deviation_mm


def test_the_report_gives_the_minimum_distances_along_the_returned_plan(requests, results):
    for request, result in zip(requests, results):
        problem, functions, terms = _problem(request)
        d = terms.evaluate(result.positions_deg, problem.all_object_placements).distances_mm
        assert result.report.min_finger_object_distance_mm == pytest.approx(d[:, terms.pair_kinds == FINGER_OBJECT].min(), abs=1e-2)
        assert result.report.min_finger_finger_distance_mm == pytest.approx(d[:, terms.pair_kinds != FINGER_OBJECT].min(), abs=1e-2)


def test_one_step_has_nothing_to_optimise(requests):
    request = dict(requests[0], steps=1)
    result = optimise_path(**request)
    assert result.positions_deg.shape[0] == 2
    assert result.report.cost_after == result.report.cost_before


def test_ipopt_stops_when_asked_and_the_cached_solver_serves_the_next_request(requests):
    calls = []

    def stop_after_three() -> bool:
        calls.append(1)
        return len(calls) > 3

    stopped = optimise_path(**requests[2], settings=OptimiserSettings(solver="ipopt"), should_stop=stop_after_three)
    assert stopped.report.status == "cancelled" and stopped.report.iterations <= 4
    # the stop belonged to that request only: the same (cached) IPOPT runs the next one to the end
    again = optimise_path(**requests[2], settings=OptimiserSettings(solver="ipopt"))
    assert again.report.status == "converged" and again.report.iterations > stopped.report.iterations


def test_steps_that_no_longer_lower_the_cost_end_the_solve(ctx, data_dir):
    """Paper pair 45 of draw 0 crept: 190 steps of 2.3e-4 latent units cut short by a trust region
    that never grew back, each lowering a cost of about 45,700 by under 0.01, until the cap."""
    from planner.bench.optimise import conditions
    from planner.bench.pairs import paper_pairs
    from planner.data import load_grasp_data

    hand = ctx.hand
    pair = paper_pairs(hand, load_grasp_data(hand, data_dir), 5, 0)[45]
    enc, dec = conditions(hand, pair)
    report = optimise_path(
        hand, ctx.synergies["cvae"], hand.configurations[pair.configuration_id], pair.initial_deg, pair.target_deg,
        enc, dec, STEPS, settings=OptimiserSettings(max_iterations=200),
        initial_grasp_type=pair.initial_type, target_grasp_type=pair.target_type,
    ).report
    assert report.status == "converged" and report.iterations < 100, (report.status, report.iterations, report.message)
    assert report.cost_after["total"] < report.cost_before["total"]

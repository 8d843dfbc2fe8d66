"""SQP / Gauss-Newton with a box trust region; each step one QP solved by OSQP.

OSQP is set up once per request on a fixed sparsity pattern (problem.QpPattern: the upper
triangle of P block-tridiagonal in the latent blocks, the block pattern of A) and each
iteration only updates q, l, u and the values Px, Ax, so the factorisation's symbolic part is
reused and the solve is warm-started from the previous step. Both patterns have O(N) entries.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp

from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import (
    Iterate,
    LeastSquares,
    PathProblem,
    QpMatrices,
    QpPattern,
    build_qp,
    evaluate,
    least_squares,
    limit_excess_deg,
    model_cost,
    qp_pattern,
)
from planner.kinematics import DistanceQuery

USABLE = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
OSQP_ALGEBRA = "builtin"
CREEPING_STEPS = 3  # negligible steps in a row that end a solve as converged


@dataclass(frozen=True)
class SqpResult:
    best: Iterate
    start: Iterate
    status: str
    iterations: int
    accepted_steps: int
    converged: bool
    message: str = ""
    qp_s: float = 0.0  # OSQP's update and solve calls, summed (the bench's per-iteration breakdown)


def _osqp(pattern: QpPattern, qp: QpMatrices, settings: OptimiserSettings) -> osqp.OSQP:
    """OSQP set up once on the QP's sparsity pattern; each iteration then only updates its values.

    Its builtin algebra named: the default tries to import the CUDA and MKL ones first, and a
    failed import is not cached (0.28 ms of a 0.56 ms setup, every request); and the plans are
    then the builtin's wherever another algebra happens to be installed."""
    solver = osqp.OSQP(algebra=OSQP_ALGEBRA)
    solver.setup(
        pattern.with_values(pattern.P, qp.Px), qp.q, pattern.with_values(pattern.A, qp.Ax), qp.l, qp.u,
        verbose=False, eps_abs=settings.osqp_eps, eps_rel=settings.osqp_eps,
        polishing=True, warm_starting=True, max_iter=10000,
    )
    return solver


def _solve_qp(
    solver: osqp.OSQP,
    problem: PathProblem,
    current: Iterate,
    ls: LeastSquares,
    radius: float,
    multipliers: np.ndarray | None,
    pattern: QpPattern,
    qp: QpMatrices,
    time_left_s: Callable[[], float | None] | None,
):
    """OSQP's result on ``qp`` (already in the solver), within the caller's deadline; where it
    fails while ``qp`` asks a motor past its bound back inside, the QP without that demand.
    Returns (result, the QP solved, whether it failed past a bound)."""
    left_s = time_left_s() if time_left_s is not None else None
    if left_s is not None:
        # One QP of a long plan can take a second (thousands of ADMM iterations): OSQP stops
        # at the deadline itself (0 would mean no limit to it).
        solver.update_settings(time_limit=max(left_s, 1e-3))
    result = solver.solve(raise_error=False)
    # a QP that failed where build_qp asked a motor past its bound back inside
    failed_past_a_bound = result.info.status_val not in USABLE and limit_excess_deg(problem, current.positions_deg) > 0.0
    if failed_past_a_bound:
        # The demand to bring a motor back inside its bound conflicts with another motor's
        # row (their dq/dz nearly parallel): OSQP finds the QP infeasible or runs out of
        # iterations on it. Ask none: only forbid going further out, as before the demands.
        qp = build_qp(problem, current, ls, radius, multipliers, pattern, recover_limits=False, same_point=qp)
        solver.update(l=qp.l, u=qp.u)
        solver.warm_start(x=np.zeros(qp.q.size), y=np.zeros(qp.l.size))  # not the failed solve's iterates
        result = solver.solve(raise_error=False)
    return result, qp, failed_past_a_bound


def solve_sqp(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None = None,
    time_left_s: Callable[[], float | None] | None = None,
) -> SqpResult:
    """From the straight line, accept steps that decrease the true objective (so the result is
    never worse than the line) and adapt the trust radius by the ratio of actual to predicted
    decrease."""
    current = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line)
    start = current
    if problem.n_variables == 0 or settings.max_iterations == 0:
        return SqpResult(current, start, "converged" if problem.n_variables == 0 else "max_iterations", 0, 0, problem.n_variables == 0)
    pattern = qp_pattern(problem)
    radius = settings.trust_radius
    multipliers = None
    if problem.uses_slack:  # the largest jump is the active one on the line
        multipliers = np.zeros(problem.steps)
        multipliers[int(np.argmax(np.sum(current.jumps_deg**2, axis=1)))] = problem.weights.max_jump
    ls = least_squares(problem, current)
    qp = build_qp(problem, current, ls, radius, multipliers, pattern)
    solver = _osqp(pattern, qp, settings)
    n = problem.n_variables
    status, converged, message = "max_iterations", False, ""
    accepted = 0
    creeping = 0
    iteration = 0
    qp_s = 0.0
    for iteration in range(1, settings.max_iterations + 1):
        if should_stop is not None and should_stop():
            status, message = "cancelled", f"stopped by the caller before iteration {iteration}"
            iteration -= 1
            break
        qp_started = time.perf_counter()
        if iteration > 1:
            # every value, even at the last QP's point (after a rejected step): updating the
            # bounds alone there moved plans by up to 2e-12 of their cost (OSQP after a matrix
            # update with the same values is not OSQP before it), for 20 us a rejection
            solver.update(q=qp.q, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
        result, qp, failed_past_a_bound = _solve_qp(solver, problem, current, ls, radius, multipliers, pattern, qp, time_left_s)
        qp_s += time.perf_counter() - qp_started
        if result.info.status_val == osqp.SolverStatus.OSQP_MAX_ITER_REACHED and failed_past_a_bound:
            # An ill-conditioned QP (limit rows nearly parallel in a small box) rather than a bad
            # model: a smaller trust region, as after a rejected step, from a clean warm start.
            # (Only there: elsewhere, a long plan's QP that runs out of iterations still fails.)
            radius *= 0.25
            if radius < settings.min_trust_radius:
                status, converged = "converged", True
                message = f"OSQP reached its iteration limit down to the smallest trust region (iteration {iteration})"
                break
            qp = build_qp(problem, current, ls, radius, multipliers, pattern, same_point=qp)
            solver.warm_start(x=np.zeros(qp.q.size), y=np.zeros(qp.l.size))
            continue
        if result.info.status_val not in USABLE:
            status, message = "failed", f"OSQP {result.info.status} at iteration {iteration}"
            break
        step = np.asarray(result.x[:n])
        predicted = current.costs["total"] - model_cost(problem, current, ls, step)
        tiny = settings.relative_tolerance * max(current.costs["total"], 1e-12)
        at_boundary = np.abs(step).max() >= 0.99 * radius
        # A small predicted decrease means convergence only when the trust region did not cut
        # the step short (stopping on a shrunken radius left 20% on the table on some pairs).
        if predicted <= tiny and not at_boundary:
            status, converged = "converged", True
            break
        trial = evaluate(problem, functions, terms, current.latent.ravel() + step)
        actual = current.costs["total"] - trial.costs["total"]
        rho = actual / predicted if predicted > 0 else -np.inf
        feasible = limit_excess_deg(problem, trial.positions_deg) <= settings.limit_tolerance_deg
        if feasible and rho > 0.1 and actual > 0:
            current = trial
            accepted += 1
            if problem.uses_slack:
                multipliers = problem.cost_scale * np.asarray(result.y[-problem.steps :])
            grows = rho > 0.75 and at_boundary
            if grows:
                radius = min(2.0 * radius, settings.max_trust_radius)
            elif rho < 0.25:
                radius *= 0.5
            # Creeping: steps cut short by a trust region that does not grow back (the model is
            # poor at a kink of the max-jump or a hinge), each decreasing the cost by a negligible
            # amount; one pair took 190 such steps, 1e-7 of its cost each.
            creeping = creeping + 1 if predicted <= tiny and actual <= tiny and not grows else 0
            if creeping >= CREEPING_STEPS:
                status, converged = "converged", True
                message = f"{CREEPING_STEPS} steps in a row each decreased the cost by under relative_tolerance"
                break
            ls = least_squares(problem, current)
            qp = build_qp(problem, current, ls, radius, multipliers, pattern)
        else:
            radius = 0.25 * float(np.abs(step).max())
            if radius < settings.min_trust_radius:
                status, converged = "converged", True
                message = "no decreasing step inside the smallest trust region"
                break
            # rejected: the same point, a smaller trust region
            qp = build_qp(problem, current, ls, radius, multipliers, pattern, same_point=qp)
    return SqpResult(current, start, status, iteration, accepted, converged, message, qp_s)

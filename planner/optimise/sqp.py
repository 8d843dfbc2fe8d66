"""SQP / Gauss-Newton with a box trust region; each step one QP solved by OSQP.

OSQP is set up once per request on a fixed sparsity pattern (dense P upper triangle, the block
pattern of A) and each iteration only updates q, l, u and the values Px, Ax, so the
factorisation's symbolic part is reused and the solve is warm-started from the previous step.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import (
    Iterate,
    PathProblem,
    QpMatrices,
    build_qp,
    evaluate,
    least_squares,
    limit_excess_deg,
    model_cost,
)
from planner.kinematics import DistanceQuery

USABLE = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)


class QpPattern:
    """The fixed CSC pattern of P (upper triangle) and A, and dense -> CSC value extraction."""

    def __init__(self, problem: PathProblem) -> None:
        n, d, m, n_motors = problem.n_variables, problem.latent_dim, problem.n_interior, problem.n_motors
        slack = problem.uses_slack
        nx = n + (1 if slack else 0)
        p_mask = np.triu(np.ones((nx, nx), dtype=bool))
        box = np.eye(nx, dtype=bool)
        limits = np.zeros((m * n_motors, nx), dtype=bool)
        for k in range(m):
            limits[k * n_motors : (k + 1) * n_motors, k * d : (k + 1) * d] = True
        blocks = [box, limits]
        if slack:
            jumps = np.zeros((problem.steps, nx), dtype=bool)
            for i in range(problem.steps):  # jump i joins waypoints i and i + 1 (interior k = i - 1, i)
                for k in (i - 1, i):
                    if 0 <= k < m:
                        jumps[i, k * d : (k + 1) * d] = True
                jumps[i, n] = True
            blocks.append(jumps)
        a_mask = np.vstack(blocks)
        self.P = sp.csc_matrix(p_mask.astype(np.float64))
        self.A = sp.csc_matrix(a_mask.astype(np.float64))
        self._p_index = _csc_positions(self.P)
        self._a_index = _csc_positions(self.A)

    def values(self, qp: QpMatrices) -> tuple[np.ndarray, np.ndarray]:
        """(Px, Ax): the dense matrices read at the pattern's entries, in CSC order."""
        return qp.P[self._p_index], qp.A[self._a_index]


    @staticmethod
    def with_values(matrix: sp.csc_matrix, values: np.ndarray) -> sp.csc_matrix:
        out = matrix.copy()
        out.data = np.asarray(values, dtype=np.float64).copy()
        return out


def _csc_positions(matrix: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
    matrix.sort_indices()
    cols = np.repeat(np.arange(matrix.shape[1]), np.diff(matrix.indptr))
    return matrix.indices.copy(), cols


@dataclass(frozen=True)
class SqpResult:
    best: Iterate
    start: Iterate
    status: str
    iterations: int
    accepted_steps: int
    converged: bool
    message: str = ""


def solve_sqp(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None = None,
    scratch=None,
) -> SqpResult:
    """From the straight line, accept steps that decrease the true objective (so the result is
    never worse than the line) and adapt the trust radius by the ratio of actual to predicted
    decrease."""
    scratch = terms.scratch() if scratch is None else scratch
    current = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line, scratch)
    start = current
    if problem.n_variables == 0 or settings.max_iterations == 0:
        return SqpResult(current, start, "converged" if problem.n_variables == 0 else "max_iterations", 0, 0, problem.n_variables == 0)
    pattern = QpPattern(problem)
    radius = settings.trust_radius
    multipliers = None
    if problem.uses_slack:  # the largest jump is the active one on the line
        multipliers = np.zeros(problem.steps)
        multipliers[int(np.argmax(np.sum(current.jumps_deg**2, axis=1)))] = problem.weights.max_jump
    ls = least_squares(problem, current)
    qp = build_qp(problem, current, ls, radius, multipliers)
    solver = osqp.OSQP()
    px, ax = pattern.values(qp)
    solver.setup(
        pattern.with_values(pattern.P, px), qp.q, pattern.with_values(pattern.A, ax), qp.l, qp.u,
        verbose=False, eps_abs=settings.osqp_eps, eps_rel=settings.osqp_eps,
        polishing=True, warm_starting=True, max_iter=10000,
    )
    n = problem.n_variables
    status, converged, message = "max_iterations", False, ""
    accepted = 0
    iteration = 0
    for iteration in range(1, settings.max_iterations + 1):
        if should_stop is not None and should_stop():
            status, message = "cancelled", f"stopped by the caller before iteration {iteration}"
            iteration -= 1
            break
        if iteration > 1:
            px, ax = pattern.values(qp)
            solver.update(q=qp.q, l=qp.l, u=qp.u, Px=px, Ax=ax)
        result = solver.solve(raise_error=False)
        if result.info.status_val not in USABLE:
            status, message = "failed", f"OSQP {result.info.status} at iteration {iteration}"
            break
        step = np.asarray(result.x[:n])
        predicted = current.costs["total"] - model_cost(problem, current, ls, step)
        tiny = settings.relative_tolerance * max(current.costs["total"], 1e-12)
        at_boundary = np.max(np.abs(step)) >= 0.99 * radius
        # A small predicted decrease means convergence only when the trust region did not cut
        # the step short (stopping on a shrunken radius left 20% on the table on some pairs).
        if predicted <= tiny and not at_boundary:
            status, converged = "converged", True
            break
        trial = evaluate(problem, functions, terms, current.latent.ravel() + step, scratch)
        actual = current.costs["total"] - trial.costs["total"]
        rho = actual / predicted if predicted > 0 else -np.inf
        feasible = limit_excess_deg(problem, trial.positions_deg) <= settings.limit_tolerance_deg
        if feasible and rho > 0.1 and actual > 0:
            current = trial
            accepted += 1
            if problem.uses_slack:
                multipliers = problem.cost_scale * np.asarray(result.y[-problem.steps :])
            if rho > 0.75 and at_boundary:
                radius = min(2.0 * radius, settings.max_trust_radius)
            elif rho < 0.25:
                radius *= 0.5
            ls = least_squares(problem, current)
        else:
            radius = 0.25 * float(np.max(np.abs(step)))
            if radius < settings.min_trust_radius:
                status, converged = "converged", True
                message = "no decreasing step inside the smallest trust region"
                break
        qp = build_qp(problem, current, ls, radius, multipliers)
    return SqpResult(current, start, status, iteration, accepted, converged, message)

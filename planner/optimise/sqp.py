"""SQP / Gauss-Newton with a box trust region; each step one QP solved by OSQP.

OSQP is set up once per request on a fixed sparsity pattern (QpPattern: the upper triangle of
P block-tridiagonal in the latent blocks, the block pattern of A) and each iteration only
updates q, l, u and the values Px, Ax, so the factorisation's symbolic part is reused and the
solve is warm-started from the previous step. Both patterns have O(N) entries.
"""

from __future__ import annotations

import time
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
    """The fixed CSC pattern of P (upper triangle) and A, and sparse -> pattern value extraction.

    The pattern is the problem's structure, not any one QP's stored entries: scipy's products
    drop exact zeros (a curvature multiplier of 0, an inactive hinge), and OSQP's update needs
    Px/Ax in the setup pattern's CSC order every time.
    """

    def __init__(self, problem: PathProblem) -> None:
        n, d, m, n_motors, steps = problem.n_variables, problem.latent_dim, problem.n_interior, problem.n_motors, problem.steps
        slack = problem.uses_slack
        nx = n + (1 if slack else 0)
        column = np.arange(n)
        # P: J'J couples each latent block with itself and its neighbours (a jump row touches two
        # consecutive waypoints, every other row one: problem.py); upper triangle, the slack's
        # column empty (its cost is linear).
        first = np.maximum(column // d - 1, 0) * d
        counts = np.concatenate([column - first + 1, np.zeros(nx - n, dtype=np.int64)])
        indptr = np.concatenate([[0], np.cumsum(counts)])
        rows = np.arange(indptr[-1]) - np.repeat(indptr[:-1] - np.concatenate([first, np.zeros(nx - n, dtype=np.int64)]), counts)
        self.P = _pattern(rows, indptr, (nx, nx))
        # A, column by column in row order: the box, the block's motor limits, then (with the
        # slack) the two jumps that move its waypoint; the slack's column: its box row and every jump.
        block = column // d
        parts = [column[:, None], nx + block[:, None] * n_motors + np.arange(n_motors)]
        first_jump = nx + m * n_motors
        if slack:
            parts.append(first_jump + block[:, None] + np.arange(2))
        per_column = np.hstack(parts)
        rows = per_column.ravel()
        counts = np.full(n, per_column.shape[1])
        if slack:
            rows = np.concatenate([rows, [n], first_jump + np.arange(steps)])
            counts = np.concatenate([counts, [steps + 1]])
        self.A = _pattern(rows, np.concatenate([[0], np.cumsum(counts)]), (first_jump + (steps if slack else 0), nx))
        self._p_keys = _csc_keys(self.P)
        self._a_keys = _csc_keys(self.A)

    def values(self, qp: QpMatrices) -> tuple[np.ndarray, np.ndarray]:
        """(Px, Ax): the QP's matrices read at the pattern's entries, in CSC order."""
        return _read_onto(self._p_keys, qp.P, upper=True), _read_onto(self._a_keys, qp.A)

    @staticmethod
    def with_values(matrix: sp.csc_matrix, values: np.ndarray) -> sp.csc_matrix:
        out = matrix.copy()
        out.data = np.asarray(values, dtype=np.float64).copy()
        return out


def _pattern(rows: np.ndarray, indptr: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
    """A CSC pattern (ones) from its row indices, sorted within each column, and column pointers."""
    pattern = sp.csc_matrix((np.ones(rows.size), rows.astype(np.int32), indptr.astype(np.int32)), shape=shape)
    assert pattern.has_sorted_indices
    return pattern


def _csc_keys(matrix: sp.csc_matrix) -> np.ndarray:
    """col * n_rows + row for each entry in CSC order: increasing, since the indices are sorted."""
    cols = np.repeat(np.arange(matrix.shape[1], dtype=np.int64), np.diff(matrix.indptr))
    return cols * matrix.shape[0] + matrix.indices


def _read_onto(keys: np.ndarray, matrix: sp.spmatrix, upper: bool = False) -> np.ndarray:
    """matrix's values at the pattern with CSC keys ``keys`` (0 where it stores nothing).

    upper: read the upper triangle only (OSQP's P). A nonzero outside the pattern is a bug in
    the pattern, and raises rather than being silently dropped.
    """
    if isinstance(matrix, (sp.csr_matrix, sp.csc_matrix)):  # their arrays, without a COO copy
        major = np.repeat(np.arange(len(matrix.indptr) - 1), np.diff(matrix.indptr))
        row, col = (major, matrix.indices) if matrix.format == "csr" else (matrix.indices, major)
        data = matrix.data
    else:
        coo = sp.coo_matrix(matrix)
        row, col, data = coo.row, coo.col, coo.data
    if upper:
        kept = row <= col
        row, col, data = row[kept], col[kept], data[kept]
    found = col.astype(np.int64) * matrix.shape[0] + row
    position = np.minimum(np.searchsorted(keys, found), keys.size - 1)
    inside = keys[position] == found
    if not np.all(inside | (data == 0.0)):
        raise ValueError("a QP entry lies outside the fixed sparsity pattern")
    return np.bincount(position[inside], weights=data[inside], minlength=keys.size)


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


def solve_sqp(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None = None,
    scratch=None,
    time_left_s: Callable[[], float | None] | None = None,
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
    qp_s = 0.0
    for iteration in range(1, settings.max_iterations + 1):
        if should_stop is not None and should_stop():
            status, message = "cancelled", f"stopped by the caller before iteration {iteration}"
            iteration -= 1
            break
        qp_started = time.perf_counter()
        if iteration > 1:
            px, ax = pattern.values(qp)
            solver.update(q=qp.q, l=qp.l, u=qp.u, Px=px, Ax=ax)
        left_s = time_left_s() if time_left_s is not None else None
        if left_s is not None:
            # One QP of a long plan can take a second (thousands of ADMM iterations): OSQP stops
            # at the deadline itself (0 would mean no limit to it).
            solver.update_settings(time_limit=max(left_s, 1e-3))
        result = solver.solve(raise_error=False)
        qp_s += time.perf_counter() - qp_started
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
    return SqpResult(current, start, status, iteration, accepted, converged, message, qp_s)

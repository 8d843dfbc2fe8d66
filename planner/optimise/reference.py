"""The same NLP through CasADi's nlpsol("ipopt"): the reference the SQP is benchmarked against.

The terms are defined once, in planner/optimise/problem.py (residuals_at): both solvers consume
them. Here one casadi.Callback hands IPOPT those residuals and the joint jumps as functions of
the interior postures and latents, with their Jacobians (Pinocchio/coal derivatives numerically:
there is no pinocchio.casadi in the PyPI wheel, see planner/kinematics/query.py), and CasADi
composes them with its symbolic decoder. The NLP is written on those outputs: ||r||² + w_max s
with s >= every squared jump, and the motor limits on the decoded postures. A term added to
residuals_at reaches IPOPT with no edit here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi
import numpy as np

from planner.kinematics import DistanceQuery
from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import Iterate, PathProblem, evaluate, limit_excess_deg, residuals_at


class _PathJacobian(casadi.Callback):
    """d outputs / d x of _PathFunctions, from the same Iterate (dense)."""

    def __init__(self, name: str, owner: "_PathFunctions", opts: dict) -> None:
        casadi.Callback.__init__(self)
        self._owner = owner
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2  # the input and the nominal output

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self._owner.n_in, 1) if i == 0 else casadi.Sparsity.dense(self._owner.n_out, 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self._owner.n_out, self._owner.n_in)

    def eval(self, arg):
        _, jacobian = self._owner.compute(np.asarray(arg[0]).ravel())
        return [casadi.DM(jacobian)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        # The outputs' second derivatives are taken as zero (see _PathFunctions); CasADi still
        # differentiates the decoder and the sums of squares exactly, so IPOPT runs with an
        # exact-Hessian Newton step (L-BFGS did not converge in 300 iterations on the benchmark pairs).
        n_in, n_out = self._owner.n_in, self._owner.n_out
        inputs = [casadi.MX.sym("x", n_in), casadi.MX.sym("nominal", n_out), casadi.MX.sym("jacobian_nominal", n_out, n_in)]
        outputs = [casadi.MX(casadi.Sparsity(n_out * n_in, n_in)), casadi.MX(casadi.Sparsity(n_out * n_in, n_out))]
        return casadi.Function(name, inputs, outputs, inames, onames)


class _PathFunctions(casadi.Callback):
    """problem.residuals_at for CasADi: x = (vec(Q), vec(Z)) -> (r, vec(jumps)).

    Q the interior postures, Z the interior latents (both waypoint-major); r the weighted
    least-squares residuals (every term but the max jump), jumps the N joint jumps (deg) whose
    squares bound the max-jump slack. CasADi composes this with its symbolic decoder Q(Z), so the
    decoder's curvature is exact; the residuals' own second derivatives are taken as zero (exact
    for the jumps and the prior, which are linear in Q and Z; Gauss-Newton for the Pinocchio/coal terms).
    """

    def __init__(self, name: str, problem: PathProblem, terms: DistanceQuery, scratch) -> None:
        casadi.Callback.__init__(self)
        self._problem, self._terms, self._scratch = problem, terms, scratch
        self.n_postures = problem.n_interior * problem.n_motors
        self.n_in = self.n_postures + problem.n_variables
        start = residuals_at(problem, terms, problem.line.positions_deg[1:-1], problem.z_line, scratch) if problem.line is not None else None
        self.n_res = start.values.size if start is not None else 0
        self.n_jumps = problem.steps * problem.n_motors
        self.n_out = self.n_res + self.n_jumps
        self._cache_key: bytes | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        self._jacobian: _PathJacobian | None = None
        self.evaluations = 0
        self.construct(name, {})

    def compute(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(outputs (n_out,), Jacobian (n_out, n_in)), cached for the last point asked about."""
        key = x.tobytes()
        if key != self._cache_key:
            res = residuals_at(self._problem, self._terms, x[: self.n_postures], x[self.n_postures :], self._scratch)
            outputs = np.concatenate([res.values, res.jumps_deg.ravel()])
            # dense: IPOPT is for small problems only, and the callback's sparsity is declared dense
            jacobian = np.block([
                [res.by_posture.toarray(), res.by_latent.toarray()],
                [res.jumps_by_posture.toarray(), np.zeros((self.n_jumps, self.n_in - self.n_postures))],
            ])
            self._cache_key, self._cache = key, (outputs, jacobian)
            self.evaluations += 1
        return self._cache

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self.n_in, 1)

    def get_sparsity_out(self, i: int) -> casadi.Sparsity:
        return casadi.Sparsity.dense(self.n_out, 1)

    def eval(self, arg):
        outputs, _ = self.compute(np.asarray(arg[0]).ravel())
        return [casadi.DM(outputs)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _PathJacobian(name, self, opts)  # kept alive: CasADi holds a raw reference
        return self._jacobian


class _StopCallback(casadi.Callback):
    """IPOPT's iteration callback: returning 1 asks IPOPT to stop (should_stop)."""

    def __init__(self, name: str, nx: int, ng: int, should_stop: Callable[[], bool]) -> None:
        casadi.Callback.__init__(self)
        self._nx, self._ng, self._should_stop = nx, ng, should_stop
        self.stopped = False
        self.construct(name, {})

    def get_n_in(self) -> int:
        return casadi.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return casadi.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> casadi.Sparsity:
        name = casadi.nlpsol_out(i)
        if name in ("f",):
            return casadi.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return casadi.Sparsity.dense(self._nx, 1)
        if name in ("g", "lam_g"):
            return casadi.Sparsity.dense(self._ng, 1)
        return casadi.Sparsity(0, 0)

    def eval(self, arg):
        if self._should_stop():
            self.stopped = True
            return [1]
        return [0]


@dataclass(frozen=True)
class IpoptResult:
    best: Iterate  # the IPOPT solution evaluated by the same numeric objective as the SQP
    start: Iterate
    status: str  # IPOPT's return status
    success: bool
    iterations: int
    cancelled: bool
    callback_evaluations: int
    ipopt_ms: float  # the nlpsol call alone, without building it


def solve_ipopt(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None = None,
    scratch=None,
) -> IpoptResult:
    scratch = terms.scratch() if scratch is None else scratch
    start = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line, scratch)
    m, n_motors, w = problem.n_interior, problem.n_motors, problem.weights
    if m == 0:
        return IpoptResult(start, start, "Solve_Succeeded", True, 0, False, 0, 0.0)
    # The NLP is the SQP's: f = ||r(Q(Z), Z)||² + w_max s, s >= ||jump_i||², lower <= Q(Z) <= upper,
    # r and the jumps from problem.residuals_at (one definition of the terms), Q(Z) the decoder.
    n, d = problem.n_variables, problem.latent_dim
    path = _PathFunctions("path", problem, terms, scratch)
    Z = casadi.MX.sym("Z", n)
    s = casadi.MX.sym("s")
    latents = casadi.reshape(Z, d, m)
    postures = functions.decode.map(m)(latents, casadi.DM(problem.decode_condition))  # (n_motors, m)
    if problem.plain_condition is not None:  # the firmness fade of anchored plans (problem.interior_postures)
        plain = functions.decode.map(m)(latents, casadi.DM(problem.plain_condition))
        postures = plain + (postures - plain) * casadi.repmat(casadi.DM(problem.fade).T, n_motors, 1)
    if problem.offsets_deg is not None:
        postures = postures + casadi.DM(problem.offsets_deg.T)
    interior = casadi.vec(postures)
    outputs = path(casadi.vertcat(interior, Z))
    residuals = outputs[: path.n_res]
    jumps = casadi.reshape(outputs[path.n_res :], n_motors, problem.steps)  # column i = jump i
    objective = casadi.sumsqr(residuals)
    x = Z
    constraints = [interior]
    lbg = [np.tile(problem.lower_deg, m)]
    ubg = [np.tile(problem.upper_deg, m)]
    x0 = problem.z_line.ravel()
    g0 = np.sum(start.jumps_deg**2, axis=1)
    if problem.uses_slack:
        x = casadi.vertcat(x, s)
        objective = objective + w.max_jump * s
        constraints.append(casadi.sum1(jumps**2).T - s)
        lbg.append(np.full(problem.steps, -np.inf))
        ubg.append(np.zeros(problem.steps))
        x0 = np.concatenate([x0, [g0.max()]])
    g = casadi.vertcat(*constraints)
    options = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.hessian_approximation": "exact",
        "ipopt.tol": settings.ipopt_tolerance,
        "ipopt.max_iter": settings.ipopt_max_iterations,
    }
    stop = None
    if should_stop is not None:
        stop = _StopCallback("should_stop", int(x.shape[0]), int(g.shape[0]), should_stop)
        options["iteration_callback"] = stop
    solver = casadi.nlpsol("latent_waypoints", "ipopt", {"x": x, "f": objective, "g": g}, options)
    lbx = np.full(int(x.shape[0]), -np.inf)
    if problem.uses_slack:
        lbx[-1] = 0.0
    started = time.perf_counter()
    solution = solver(x0=x0, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg), lbx=lbx)
    solve_ms = (time.perf_counter() - started) * 1e3
    stats = solver.stats()
    z = np.asarray(solution["x"]).ravel()[:n]  # waypoint-major, as the SQP flattens Z
    best = evaluate(problem, functions, terms, z, scratch)
    feasible = limit_excess_deg(problem, best.positions_deg) <= settings.limit_tolerance_deg
    return IpoptResult(
        best=best,
        start=start,
        status=str(stats["return_status"]),
        success=bool(stats["success"]) and feasible,
        iterations=int(stats.get("iter_count", 0)),
        cancelled=bool(stop is not None and stop.stopped),
        callback_evaluations=path.evaluations,
        ipopt_ms=solve_ms,
    )

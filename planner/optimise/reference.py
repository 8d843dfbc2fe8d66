"""The same NLP through CasADi's nlpsol("ipopt"): the reference the SQP is benchmarked against.

The decoder, the jumps, the slack, the prior and the motor bounds are symbolic (exact
derivatives from CasADi); the Pinocchio/coal residuals enter through a casadi.Callback that
evaluates them numerically and supplies their Jacobian w.r.t. the postures (there is no
pinocchio.casadi in the PyPI wheel, see terms.py). CasADi composes that Jacobian with the
symbolic decoder's. Without second derivatives of the callback IPOPT runs with a limited-memory
(L-BFGS) Hessian.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi
import numpy as np

from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import Iterate, PathProblem, evaluate, kinematic_residuals, limit_excess_deg
from planner.optimise.terms import KinematicTerms


class _KinematicJacobian(casadi.Callback):
    """d residuals / d (stacked interior postures): block diagonal, one block per waypoint."""

    def __init__(self, name: str, owner: "_KinematicResiduals", opts: dict) -> None:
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
        # Second derivatives of the Pinocchio/coal residuals are taken as zero: a Gauss-Newton
        # Hessian for those terms (their residuals are small near the optimum), while CasADi
        # still differentiates the decoder, jumps, prior and constraints exactly. This lets
        # IPOPT run with an exact-Hessian Newton step instead of L-BFGS, which did not converge
        # in 300 iterations on the benchmark pairs.
        n_in, n_out = self._owner.n_in, self._owner.n_out
        inputs = [casadi.MX.sym("x", n_in), casadi.MX.sym("nominal", n_out), casadi.MX.sym("jacobian_nominal", n_out, n_in)]
        outputs = [casadi.MX(casadi.Sparsity(n_out * n_in, n_in)), casadi.MX(casadi.Sparsity(n_out * n_in, n_out))]
        return casadi.Function(name, inputs, outputs, inames, onames)


class _KinematicResiduals(casadi.Callback):
    """The weighted aperture and penetration residuals of the interior postures, (m x n_res)."""

    def __init__(self, name: str, problem: PathProblem, terms: KinematicTerms, opts: dict | None = None) -> None:
        casadi.Callback.__init__(self)
        self._problem = problem
        self._terms = terms
        self._scratch = terms.scratch()
        self.m = problem.n_interior
        self.n_motors = problem.n_motors
        self.n_res = len(problem.aperture_tips) + problem.thresholds_mm.shape[1]
        self.n_in = self.m * self.n_motors
        self.n_out = self.m * self.n_res
        self._cache_key: bytes | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        self._jacobian: _KinematicJacobian | None = None
        self.evaluations = 0
        self.construct(name, opts or {})

    def compute(self, stacked_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(residuals (n_out,), Jacobian (n_out, n_in)), cached for the last point asked about."""
        key = stacked_deg.tobytes()
        if key != self._cache_key:
            positions = stacked_deg.reshape(self.m, self.n_motors)  # casadi vec() is waypoint-major
            residuals, jac, _ = kinematic_residuals(self._problem, self._terms, positions, self._scratch)
            full = np.zeros((self.n_out, self.n_in))
            for k in range(self.m):
                full[k * self.n_res : (k + 1) * self.n_res, k * self.n_motors : (k + 1) * self.n_motors] = jac[k]
            self._cache_key, self._cache = key, (residuals.ravel(), full)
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
        residuals, _ = self.compute(np.asarray(arg[0]).ravel())
        return [casadi.DM(residuals)]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _KinematicJacobian(name, self, opts)  # kept alive: CasADi holds a raw reference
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
    terms: KinematicTerms,
    settings: OptimiserSettings,
    should_stop: Callable[[], bool] | None = None,
    scratch=None,
) -> IpoptResult:
    scratch = terms.scratch() if scratch is None else scratch
    start = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line, scratch)
    m, d, n_motors, w = problem.n_interior, problem.latent_dim, problem.n_motors, problem.weights
    if m == 0:
        return IpoptResult(start, start, "Solve_Succeeded", True, 0, False, 0, 0.0)
    Z = casadi.MX.sym("Z", d, m)
    s = casadi.MX.sym("s")
    interior = functions.decode.map(m)(Z, casadi.DM(problem.decode_condition))  # (n_motors, m)
    positions = casadi.horzcat(casadi.DM(problem.q_first_deg), interior, casadi.DM(problem.q_last_deg))
    jumps = positions[:, 1:] - positions[:, :-1]
    squared = casadi.sum1(jumps**2)  # (1, N)
    residuals = _KinematicResiduals("kinematic_residuals", problem, terms)
    kinematic = residuals(casadi.vec(interior))
    centre = np.zeros(d) if problem.prior_centre is None else problem.prior_centre
    scale = np.ones(d) if problem.prior_scale is None else problem.prior_scale
    prior = (Z - casadi.repmat(casadi.DM(centre), 1, m)) / casadi.repmat(casadi.DM(scale), 1, m)
    objective = w.joint_jump * casadi.sum2(squared) + w.prior * casadi.sumsqr(prior) + casadi.sumsqr(kinematic)
    x = casadi.vec(Z)
    constraints = [casadi.vec(interior)]
    lbg = [np.tile(problem.lower_deg, m)]
    ubg = [np.tile(problem.upper_deg, m)]
    x0 = problem.z_line.ravel()
    g0 = np.sum(start.jumps_deg**2, axis=1)
    if problem.uses_slack:
        x = casadi.vertcat(x, s)
        objective = objective + w.max_jump * s
        constraints.append(squared.T - s)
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
    z = np.asarray(solution["x"]).ravel()[: m * d]
    # casadi vec(Z) of a (d, m) matrix is column-major: z_1 first, as the SQP flattens.
    best = evaluate(problem, functions, terms, z.reshape(m, d), scratch)
    feasible = limit_excess_deg(problem, best.positions_deg) <= settings.limit_tolerance_deg
    return IpoptResult(
        best=best,
        start=start,
        status=str(stats["return_status"]),
        success=bool(stats["success"]) and feasible,
        iterations=int(stats.get("iter_count", 0)),
        cancelled=bool(stop is not None and stop.stopped),
        callback_evaluations=residuals.evaluations,
        ipopt_ms=solve_ms,
    )

"""Solving the symbolic NLP: the nlpsol choice (IPOPT or sqpmethod), built once per NLP, and the solve."""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi
import numpy as np

from planner.kinematics import DistanceQuery
from planner.optimise.config import OptimiserSettings
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import Iterate, PathProblem, evaluate, limit_excess_deg
from planner.optimise.symbolic.nlp import SymbolicNlp, _x, nlp_parameters, symbolic_nlp

NLPSOL_PLUGINS = ("ipopt", "sqpmethod")  # casadi.nlpsol plugins SolverChoice names


class _StopCallback(casadi.Callback):
    """IPOPT's iteration callback, built once with its cached solver: returning 1 asks IPOPT to
    stop. ``should_stop`` is the current request's (set under the NLP's lock for each solve)."""

    def __init__(self, name: str, nx: int, ng: int) -> None:
        casadi.Callback.__init__(self)
        self._nx, self._ng = nx, ng
        self.should_stop = None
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
        if name == "f":
            return casadi.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return casadi.Sparsity.dense(self._nx, 1)
        if name in ("g", "lam_g"):
            return casadi.Sparsity.dense(self._ng, 1)
        return casadi.Sparsity(0, 0)

    def eval(self, arg):
        if self.should_stop is not None and self.should_stop():
            self.stopped = True
            return [1]
        return [0]


@dataclass(frozen=True)
class SolverChoice:
    """Which nlpsol: IPOPT (exact Hessian), or sqpmethod with a QP plugin and a Hessian.

    sqpmethod has no trust region: with the exact Hessian (indefinite away from a minimum: the
    decoder's curvature, the hinges) its QPs must be convexified, and "regularize" (a diagonal
    shift) is the only strategy that did not diverge on the benchmark pairs ("eigen-clip" and
    "eigen-reflect" stop or run away in the flat slack direction); the shift makes its steps
    short, hence the iteration cap. "limited-memory" (BFGS) needs no convexification.
    """

    plugin: str = "ipopt"  # NLPSOL_PLUGINS
    qpsol: str = "qpoases"  # sqpmethod only: "qpoases" or "osqp" (casadi.has_conic)
    hessian: str = "exact"  # sqpmethod only: "exact" or "limited-memory"
    max_iterations: int = 300
    tolerance: float = 1e-6
    structured_hessian: bool = True  # IPOPT only: _hessian_function instead of CasADi's (the same matrix, fewer sweeps)

    @property
    def name(self) -> str:
        if self.plugin == "ipopt":
            return "ipopt"
        return f"sqpmethod/{self.qpsol}/{'bfgs' if self.hessian == 'limited-memory' else 'exact'}"

    def options(self) -> dict:
        if self.plugin == "ipopt":
            return {
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "print_time": False,
                "ipopt.hessian_approximation": "exact",
                "ipopt.tol": self.tolerance,
                "ipopt.max_iter": self.max_iterations,
            }
        if self.plugin != "sqpmethod":
            raise ValueError(f"unknown plugin {self.plugin!r}; valid: {', '.join(NLPSOL_PLUGINS)}")
        if not casadi.has_conic(self.qpsol):
            raise ValueError(f"this casadi has no QP plugin {self.qpsol!r}")
        qp_options: dict = {"error_on_fail": False}
        if self.qpsol == "osqp":
            qp_options["osqp"] = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000}
        elif self.qpsol == "qpoases":
            qp_options.update(printLevel="none", sparse=False)
        options = {
            "qpsol": self.qpsol,
            "qpsol_options": qp_options,
            "hessian_approximation": self.hessian,
            "max_iter": self.max_iterations,
            "tol_pr": self.tolerance,
            "tol_du": self.tolerance,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "print_time": False,
            "error_on_fail": False,
        }
        if self.hessian == "exact":
            options["convexify_strategy"] = "regularize"
        return options


def solver(nlp: SymbolicNlp, choice: SolverChoice = SolverChoice()) -> tuple[casadi.Function, float, "_StopCallback | None"]:
    """The cached nlpsol of ``nlp`` for ``choice``, the milliseconds its build took, and (IPOPT)
    its iteration callback."""
    with nlp.lock:
        found = nlp.solvers.get(choice)
        if found is None:
            started = time.perf_counter()
            options = choice.options()
            stop = None
            if choice.plugin == "ipopt":
                if choice.structured_hessian:
                    options["hess_lag"] = nlp.hessian
                stop = _StopCallback(f"stop_{id(nlp)}", nlp.n_x, int(nlp.nlp["g"].shape[0]))
                options["iteration_callback"] = stop
            built = casadi.nlpsol(f"symbolic_{choice.plugin}", choice.plugin, nlp.nlp, options)
            found = (built, (time.perf_counter() - started) * 1e3, stop)
            nlp.solvers[choice] = found
        return found


@dataclass(frozen=True)
class SymbolicResult:
    latent: np.ndarray  # (m, latent_dim) the solver's interior latents
    best: Iterate  # those latents evaluated by problem.evaluate, as the SQP's
    start: Iterate
    method: str  # SolverChoice.name
    status: str  # the solver's return status
    success: bool  # the solver succeeded and the result is within the limits
    iterations: int
    solve_ms: float  # the nlpsol call alone
    build_ms: float  # this structure's graph + nlpsol build: paid by the first request only (cached after)
    symbolic_total: float  # the symbolic objective's total at the result (problem.py's units)
    cancelled: bool = False  # should_stop stopped IPOPT


def _stats(nlpsol: casadi.Function) -> dict:
    try:
        return dict(nlpsol.stats())
    except RuntimeError as error:  # sqpmethod leaves its status unset when a convexification fails
        return {"return_status": f"no stats ({error.args[0].splitlines()[-1]})", "success": False}


def solve_symbolic(
    problem: PathProblem,
    functions: DecoderFunctions,
    terms: DistanceQuery,
    choice: SolverChoice = SolverChoice(),
    settings: OptimiserSettings = OptimiserSettings(),
    should_stop=None,
) -> SymbolicResult:
    """Optimise the interior latents from the straight line with the cached symbolic NLP.

    settings: only limit_tolerance_deg (success needs the result within the limits).
    should_stop: polled by IPOPT once per iteration (sqpmethod: not polled); True stops it.
    """
    start = problem.line if problem.line is not None else evaluate(problem, functions, terms, problem.z_line)
    if problem.n_interior == 0:
        return SymbolicResult(problem.z_line, start, start, choice.name, "Solve_Succeeded", True, 0, 0.0, 0.0, start.costs["total"])
    nlp = symbolic_nlp(problem, functions, terms)
    nlpsol, solver_ms, stop = solver(nlp, choice)
    p = nlp_parameters(nlp, problem, terms)
    m = problem.n_interior
    x0 = _x(problem, problem.z_line)
    x0[-1] = float(np.max(np.sum(start.jumps_deg**2, axis=1))) / problem.slack_scale_deg2
    lbx = np.full(nlp.n_x, -np.inf)
    lbx[-1] = 0.0
    lbg = np.concatenate([np.tile(problem.lower_deg, m), np.full(problem.steps, -np.inf)])
    ubg = np.concatenate([np.tile(problem.upper_deg, m), np.zeros(problem.steps)])
    with nlp.lock:  # one solver memory, one callback scratch and one stop callback per NLP
        if stop is not None:
            stop.should_stop, stop.stopped = should_stop, False
        started = time.perf_counter()
        try:
            solution = nlpsol(x0=x0, p=p, lbx=lbx, lbg=lbg, ubg=ubg)
        finally:
            cancelled = stop is not None and stop.stopped
            if stop is not None:
                stop.should_stop = None
        solve_ms = (time.perf_counter() - started) * 1e3
        stats = _stats(nlpsol)
    x = np.asarray(solution["x"]).ravel()
    latent = x[:-1].reshape(m, problem.latent_dim)
    best = evaluate(problem, functions, terms, latent)
    feasible = limit_excess_deg(problem, best.positions_deg) <= settings.limit_tolerance_deg
    return SymbolicResult(
        latent=latent,
        best=best,
        start=start,
        method=choice.name,
        status=str(stats.get("return_status", "")),
        success=bool(stats.get("success", False)) and feasible,
        iterations=int(stats.get("iter_count", 0)),
        solve_ms=solve_ms,
        build_ms=nlp.build_ms + solver_ms,
        symbolic_total=float(problem.cost_scale * float(solution["f"])),
        cancelled=cancelled,
    )

"""The latent-waypoint NLP as a CasADi graph: its structure, parameter layout, costs, the exact
structured Hessian, and the cache of built NLPs."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import casadi
import numpy as np

from planner.cache import LruCache
from planner.kinematics import DistanceQuery, HandKinematics
from planner.optimise.decoder import DecoderFunctions
from planner.optimise.problem import TERMS, PathProblem
from planner.kinematics.distances import N_DIMENSIONS, SHAPE_NONE, object_kind
from planner.optimise.symbolic.evaluation import problem_stage_layout, stage_parameters, term_weights
from planner.kinematics.symbolic import SymbolicKinematics, symbolic_kinematics
from planner.optimise.symbolic.residuals import (
    PARAMETERS,
    StageLayout,
    finger_distances_mm,
    object_distances_mm,
    parameter_symbols,
    residual_rows,
    stage_layout,
)


@dataclass(frozen=True)
class NlpStructure:
    """What an nlpsol is built for: everything about a request that is not a number in p."""

    steps: int
    latent_dim: int
    condition_dim: int
    n_motors: int
    stage: StageLayout  # the tips, pairs and object kind of the kinematic rows (residuals.py)
    fade: bool  # anchored with a plain condition: q = plain + fade (firm - plain) + offsets

    @property
    def n_interior(self) -> int:
        return self.steps - 1

    @property
    def kind(self) -> str:
        return self.stage.kind


def nlp_structure(problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery) -> NlpStructure:
    return NlpStructure(
        steps=problem.steps,
        latent_dim=problem.latent_dim,
        condition_dim=functions.condition_dim,
        n_motors=problem.n_motors,
        stage=problem_stage_layout(problem, terms),
        fade=problem.plain_condition is not None,
    )


class _Layout:
    """Named blocks of one flat parameter vector."""

    def __init__(self) -> None:
        self.blocks: dict[str, tuple[int, tuple[int, int]]] = {}
        self.size = 0

    def add(self, name: str, rows: int, columns: int = 1) -> None:
        self.blocks[name] = (self.size, (rows, columns))
        self.size += rows * columns

    def symbols(self, p: casadi.MX) -> dict[str, casadi.MX]:
        return {name: casadi.reshape(p[o : o + r * c], r, c) for name, (o, (r, c)) in self.blocks.items()}

    def pack(self, values: dict[str, np.ndarray]) -> np.ndarray:
        p = np.zeros(self.size)
        for name, (o, (r, c)) in self.blocks.items():
            value = np.asarray(values[name], dtype=np.float64)
            p[o : o + r * c] = np.reshape(value, (r, c)).ravel(order="F")  # column-major, as casadi.reshape
        return p


def _layout(s: NlpStructure) -> _Layout:
    m, n_tips = s.n_interior, s.stage.n_tips
    layout = _Layout()
    layout.add("q_first_deg", s.n_motors)
    layout.add("q_last_deg", s.n_motors)
    layout.add("firm_condition", s.condition_dim)
    layout.add("plain_condition", s.condition_dim)
    layout.add("fade", 1, m)
    layout.add("offsets_deg", s.n_motors, m)
    layout.add("aperture_targets_mm", n_tips, m)  # one row per fingertip (the thumb's unused)
    layout.add("aperture_mask", n_tips)
    layout.add("thresholds_mm", s.stage.n_pairs, m)
    layout.add("object_poses", 12, m)
    layout.add("object_dimensions_m", N_DIMENSIONS)
    layout.add("grip_limits_mm", n_tips, m)
    layout.add("grip_mask", n_tips)
    layout.add("weights", len(TERMS))  # TERMS order: joint_jump, max_jump, aperture, prior, collision, grip
    layout.add("root_weights", len(TERMS))  # their square roots (residuals.PARAMETERS)
    layout.add("prior_centre", s.latent_dim)
    layout.add("prior_scale", s.latent_dim)
    layout.add("cost_scale", 1)
    layout.add("slack_scale_deg2", 1)
    return layout


def _postures(s: NlpStructure, functions: DecoderFunctions, latents: casadi.MX, v: dict[str, casadi.MX]) -> casadi.MX:
    """The interior postures (n_motors, m): problem.interior_postures on the symbols."""
    if s.fade:
        q = functions.faded_graph(latents, v["firm_condition"], v["plain_condition"], v["fade"])
    else:
        q = functions.decode_graph(latents, v["firm_condition"])
    return q + v["offsets_deg"]


def distance_function(terms: DistanceQuery) -> casadi.Function:
    """(motors_deg, object pose (12: rotation column-major, translation), dimensions (3)) -> distances_mm
    (n_pairs,) in the query's pair order: terms.evaluate's distances, for analytic object kinds."""
    kin = symbolic_kinematics(terms.kinematics)
    layout = stage_layout(terms, object_kind(terms), 0)
    motors = casadi.SX.sym("motors_deg", terms.n_motors)
    pose, dimensions = casadi.SX.sym("pose", 12), casadi.SX.sym("dimensions_m", N_DIMENSIONS)
    _, starts, ends = kin.function(motors)
    distances = finger_distances_mm(layout, kin, starts, ends)
    if layout.kind != SHAPE_NONE:
        distances += object_distances_mm(layout, kin, starts, ends, pose, dimensions)
    return casadi.Function("pair_distances", [motors, pose, dimensions], [casadi.vertcat(*distances)],
                           ["motors_deg", "pose", "dimensions_m"], ["distances_mm"])


def _stage_function(s: NlpStructure, kin: SymbolicKinematics) -> casadi.Function:
    """One interior waypoint's weighted kinematic costs (aperture, collision, grip) from its
    posture: the squares of residuals.py's rows, the distances inlined as SX expressions (so that
    IPOPT's derivatives are exact and sparse).

    Inputs: q, residuals.PARAMETERS.
    """
    layout = s.stage
    q = casadi.SX.sym("q_deg", s.n_motors)
    parameters = parameter_symbols(layout, casadi.SX.sym)
    pose, dimensions = parameters[PARAMETERS.index("pose")], parameters[PARAMETERS.index("dimensions_m")]
    tips, starts, ends = kin.function(q)
    distances = finger_distances_mm(layout, kin, starts, ends)
    if layout.kind != SHAPE_NONE:
        distances += object_distances_mm(layout, kin, starts, ends, pose, dimensions)
    distances = casadi.vertcat(*distances)
    rows = residual_rows(layout, tips, distances, *parameters)
    blocks = layout.blocks()
    costs = casadi.vertcat(*[casadi.sumsqr(rows[blocks[t].tolist()]) for t in ("aperture", "collision", "grip")])
    return casadi.Function("stage", [q, *parameters], [costs, distances])


def _stage_curvature_function(s: NlpStructure, stage: casadi.Function) -> casadi.Function:
    """(q, stage parameters, V) -> (grad_q c, (hess_q c) V), c the stage's summed costs.

    V (n_motors, latent_dim) is the waypoint's dq/dz: IPOPT's Hessian needs the stage's
    curvature only along the latent directions, latent_dim forward sweeps instead of the
    n_motors a 9 x 9 Hessian would take.
    """
    q = casadi.SX.sym("q_deg", s.n_motors)
    parameters = [casadi.SX.sym(stage.name_in(i), stage.sparsity_in(i)) for i in range(1, stage.n_in())]
    directions = casadi.SX.sym("V", s.n_motors, s.latent_dim)
    gradient = casadi.gradient(casadi.sum1(stage(q, *parameters)[0]), q)
    return casadi.Function("stage_curvature", [q, *parameters, directions], [gradient, casadi.jtimes(gradient, q, directions)])


def _upper_triangle(n: int, entries: list[tuple[int, int, casadi.MX]]) -> casadi.MX:
    """The upper triangle of an n x n matrix from (row, column, value) entries, no duplicates."""
    rows = np.array([r for r, _, _ in entries], dtype=np.int64)
    columns = np.array([c for _, c, _ in entries], dtype=np.int64)
    order = np.lexsort((rows, columns))  # column-major, as CasADi stores nonzeros
    sparsity = casadi.Sparsity.triplet(n, n, rows[order].tolist(), columns[order].tolist())
    values = casadi.vertcat(*[entries[k][2] for k in order])
    return casadi.MX(sparsity, values)


@dataclass(frozen=True, eq=False)
class SymbolicNlp:
    """The CasADi NLP of one NlpStructure; solvers are built from it on demand and cached."""

    structure: NlpStructure
    layout: _Layout
    nlp: dict  # {"x", "p", "f", "g"} (MX)
    costs: casadi.Function  # (x, p) -> (TERMS costs (6,), distances_mm (n_pairs, m))
    hessian: casadi.Function  # (x, p, lam_f, lam_g) -> the Lagrangian's Hessian, upper triangle (IPOPT's hess_lag)
    build_ms: float  # building the graph (not the solvers)
    solvers: dict  # SolverChoice -> (nlpsol, build ms)
    lock: threading.Lock

    @property
    def n_x(self) -> int:
        return int(self.nlp["x"].shape[0])

    @property
    def n_g(self) -> int:
        return int(self.nlp["g"].shape[0])


def _hessian_function(
    s: NlpStructure, functions: DecoderFunctions, layout: _Layout, x: casadi.MX, p: casadi.MX, v: dict,
    postures: casadi.MX, jumps: casadi.MX, stage: casadi.Function, stage_inputs: list,
) -> casadi.Function:
    """The exact Hessian of L = lam_f f + lam_g' g in x, assembled from its structure.

    CasADi's own Hessian of the whole graph colours the block-tridiagonal pattern with ~3
    latent blocks per colour and pushes every colour through every waypoint's stage (6 forward
    sweeps of each for a 2-d latent); this one needs latent_dim per waypoint. With q_i = q(z_i),
    c_i the stage costs, B = sum_k mu_k ||jump_k||^2 (mu_k = lam_f w_jump / cost_scale +
    lam_jump_k / slack_scale) and W_i = dL/dq_i (held fixed):

        H_ii     = J_i' (lam_f / cost_scale) hess(c_i) J_i + sum_k W_ik hess(q_ik)
                   + 2 (mu_i + mu_{i+1}) J_i' J_i + 2 lam_f w_prior / cost_scale diag(1 / scale^2)
        H_i,i+1  = -2 mu_{i+1} J_i' J_{i+1}

    J_i = dq_i / dz_i; the slack enters linearly and has no row. Checked against CasADi's in
    tests/test_symbolic.py.
    """
    m, d, n_motors = s.n_interior, s.latent_dim, s.n_motors
    Z = x[: m * d]
    lam_f, lam_g = casadi.MX.sym("lam_f"), casadi.MX.sym("lam_g", m * n_motors + s.steps)
    w = dict(zip(TERMS, casadi.vertsplit(v["weights"])))
    scale_f = lam_f / v["cost_scale"]
    seeds = []
    for a in range(d):
        seed = np.zeros((d, m))
        seed[a] = 1.0
        seeds.append(casadi.DM(seed.ravel(order="F")))
    J = [casadi.jtimes(postures, Z, seed) for seed in seeds]  # J[a][:, i] = dq_i / dz_i[a]
    directions = casadi.horzcat(*J)[:, [a * m + i for i in range(m) for a in range(d)]]  # per waypoint (n_motors, d)
    curvature = _stage_curvature_function(s, stage).map(m)
    stage_gradient, stage_hv = curvature(postures, *stage_inputs, directions)
    mu = scale_f * w["joint_jump"] + lam_g[m * n_motors :].T / v["slack_scale_deg2"]  # (1, steps)
    jump_gradient = 2 * (casadi.repmat(mu[:, :m], n_motors, 1) * jumps[:, :m] - casadi.repmat(mu[:, 1:], n_motors, 1) * jumps[:, 1:])
    W = scale_f * stage_gradient + casadi.reshape(lam_g[: m * n_motors], n_motors, m) + jump_gradient

    # sum_k W_ik hess(q_ik): forward over reverse through the decoder, W an input so that it is not differentiated
    Z_s, W_s, p_s = casadi.MX.sym("Z", m * d), casadi.MX.sym("W", n_motors, m), casadi.MX.sym("p", layout.size)
    q_s = _postures(s, functions, casadi.reshape(Z_s, d, m), layout.symbols(p_s))
    contracted = casadi.gradient(casadi.sum1(casadi.sum2(W_s * q_s)), Z_s)
    curvatures = [casadi.reshape(casadi.jtimes(contracted, Z_s, seed), d, m) for seed in seeds]
    decoder = casadi.Function("decoder_curvature", [Z_s, W_s, p_s], curvatures)
    K = decoder(Z, W, p)  # K[b][a, i] = d^2 (W_i' q_i) / dz_i[a] dz_i[b]

    prior_curvature = 2 * scale_f * w["prior"] / v["prior_scale"] ** 2  # (d,)
    entries = []
    for a in range(d):
        for b in range(a, d):
            block = (scale_f * casadi.sum1(J[a] * stage_hv[:, b::d]) + K[b][a, :]
                     + 2 * (mu[:, :m] + mu[:, 1:]) * casadi.sum1(J[a] * J[b]))
            if a == b:
                block = block + prior_curvature[a]
            entries += [(i * d + a, i * d + b, block[i]) for i in range(m)]
    for a in range(d):
        for b in range(d):
            coupling = -2 * mu[:, 1:m] * casadi.sum1(J[a][:, :-1] * J[b][:, 1:])
            entries += [(i * d + a, (i + 1) * d + b, coupling[i]) for i in range(m - 1)]
    hessian = _upper_triangle(m * d + 1, entries)
    return casadi.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hessian], ["x", "p", "lam_f", "lam_g"], ["hess"])


def _build_nlp(s: NlpStructure, functions: DecoderFunctions, kinematics: HandKinematics) -> SymbolicNlp:
    started = time.perf_counter()
    kin = symbolic_kinematics(kinematics)
    layout = _layout(s)
    m, d = s.n_interior, s.latent_dim
    Z = casadi.MX.sym("Z", m * d)
    sigma = casadi.MX.sym("sigma")
    p = casadi.MX.sym("p", layout.size)
    v = layout.symbols(p)
    w = dict(zip(TERMS, casadi.vertsplit(v["weights"])))
    latents = casadi.reshape(Z, d, m)  # column i = z_{i+1}: Z is waypoint-major

    def each(x):
        return casadi.repmat(x, 1, m)

    postures = _postures(s, functions, latents, v)  # (n_motors, m)
    stage = _stage_function(s, kin)
    stage_inputs = [  # residuals.PARAMETERS
        v["aperture_targets_mm"], each(v["aperture_mask"]), v["thresholds_mm"], v["object_poses"],
        each(v["object_dimensions_m"]), v["grip_limits_mm"], each(v["grip_mask"]), each(v["root_weights"]),
    ]
    stage_costs, distances = stage.map(m)(postures, *stage_inputs)
    path = casadi.horzcat(v["q_first_deg"], postures, v["q_last_deg"])
    jumps = path[:, 1:] - path[:, :-1]  # (n_motors, steps)
    squared_jumps = casadi.sum1(jumps**2).T  # (steps,)
    prior = (latents - each(v["prior_centre"])) / each(v["prior_scale"])
    per_term = casadi.sum2(stage_costs)  # aperture, collision, grip
    term_costs = {
        "joint_jump": w["joint_jump"] * casadi.sum1(squared_jumps),
        "max_jump": w["max_jump"] * casadi.mmax(squared_jumps),
        "aperture": per_term[0],
        "prior": w["prior"] * casadi.sumsqr(prior),
        "collision": per_term[1],
        "grip": per_term[2],
    }
    smooth = sum(term_costs[t] for t in TERMS if t != "max_jump")
    slack_scale = v["slack_scale_deg2"]
    f = (smooth + w["max_jump"] * slack_scale * sigma) / v["cost_scale"]
    g = casadi.vertcat(casadi.vec(postures), squared_jumps / slack_scale - sigma)
    x = casadi.vertcat(Z, sigma)
    costs = casadi.Function(
        "symbolic_costs", [x, p], [casadi.vertcat(*[term_costs[t] for t in TERMS]), distances], ["x", "p"], ["costs", "distances_mm"]
    )
    hessian = _hessian_function(s, functions, layout, x, p, v, postures, jumps, stage, stage_inputs)
    return SymbolicNlp(
        structure=s, layout=layout, nlp={"x": x, "p": p, "f": f, "g": g}, costs=costs, hessian=hessian,
        build_ms=(time.perf_counter() - started) * 1e3, solvers={}, lock=threading.Lock(),
    )


MAX_NLPS = 32  # object kinds x fade x a few step counts per hand and decoder
_NLPS: LruCache[SymbolicNlp] = LruCache(MAX_NLPS)


def symbolic_nlp(problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery) -> SymbolicNlp:
    """The cached NLP for the request's structure (built on first use)."""
    if problem.n_interior == 0:
        raise ValueError("one step: no interior waypoint to optimise")
    s = nlp_structure(problem, functions, terms)
    return _NLPS.get_or_build((id(terms.kinematics), id(functions), s), lambda: _build_nlp(s, functions, terms.kinematics))


def clear_cache() -> None:
    """Forget every built NLP and solver (the benchmark measures build times and memory)."""
    _NLPS.clear()


def nlp_parameters(nlp: SymbolicNlp, problem: PathProblem, terms: DistanceQuery) -> np.ndarray:
    """p for this request: every number of the PathProblem the objective reads."""
    s, m = nlp.structure, problem.n_interior
    stage = stage_parameters(s.stage, problem, terms)
    centre = np.zeros(s.latent_dim) if problem.prior_centre is None else problem.prior_centre
    scale = np.ones(s.latent_dim) if problem.prior_scale is None else problem.prior_scale
    plain = problem.plain_condition if problem.plain_condition is not None else problem.decode_condition
    values = {
        "q_first_deg": problem.q_first_deg,
        "q_last_deg": problem.q_last_deg,
        "firm_condition": problem.decode_condition,
        "plain_condition": plain,
        "fade": (problem.fade if problem.fade is not None else np.ones(m))[None, :],
        "offsets_deg": (problem.offsets_deg if problem.offsets_deg is not None else np.zeros((m, s.n_motors))).T,
        "aperture_targets_mm": stage["targets_mm"],
        "aperture_mask": stage["mask"],
        "thresholds_mm": stage["thresholds_mm"],
        "object_poses": stage["pose"],
        "object_dimensions_m": stage["dimensions_m"],
        "grip_limits_mm": stage["grip_mm"],
        "grip_mask": stage["grip_mask"],
        "weights": term_weights(problem),
        "root_weights": stage["root_weights"],
        "prior_centre": centre,
        "prior_scale": scale,
        "cost_scale": [problem.cost_scale],
        "slack_scale_deg2": [problem.slack_scale_deg2],
    }
    return nlp.layout.pack(values)


def _x(problem: PathProblem, latent: np.ndarray) -> np.ndarray:
    """x = (Z, sigma) with sigma = 0 (symbolic_costs prices the max jump itself; the solvers set it)."""
    latent = np.reshape(np.asarray(latent, dtype=np.float64), (problem.n_interior, problem.latent_dim))
    return np.concatenate([latent.ravel(), [0.0]])


def symbolic_costs(
    problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery, latent: np.ndarray
) -> tuple[dict[str, float], np.ndarray]:
    """The symbolic objective's terms (TERMS and "total") and distances (m, n_pairs) at interior latents (m, latent_dim)."""
    nlp = symbolic_nlp(problem, functions, terms)
    costs, distances = nlp.costs(_x(problem, latent), nlp_parameters(nlp, problem, terms))
    out = {t: float(c) for t, c in zip(TERMS, np.asarray(costs).ravel())}
    out["total"] = float(sum(out.values()))
    return out, np.asarray(distances).T

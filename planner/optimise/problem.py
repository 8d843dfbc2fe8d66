"""The latent-waypoint problem: built once per request, evaluated at iterates, linearised into QPs.

Variables: the interior waypoints Z = (z_1 .. z_{N-1}), flattened waypoint-major (z_1 first);
z_0 and z_N are the encoded grasps and stay fixed. With q_i = decode(z_i, c') the objective is

    f(Z) = w_jump  sum_{i<N} ||q_{i+1} - q_i||²                     (deg²)
         + w_max   max_{i<N} ||q_{i+1} - q_i||²                     (deg², via a slack s)
         + w_ap    sum_{0<i<N} sum_f (D_f(q_i) - D*_{f,i})²          (mm²)
         + w_prior sum_{0<i<N} ||(z_i - c) / s||²                    (c, s: centre and spread of the training encodings)
         + w_coll  sum_{0<i<N} sum_pairs max(0, d*_p - d_p(q_i))²    (mm²)

subject to lower' <= q_i <= upper' for the interior waypoints, lower'/upper' the motor limits
widened to the straight line's own range (the fixed ends are decoded and may sit past a
limit; a bound the straight line itself breaks would leave no feasible start).

D_f is the thumb-to-f fingertip distance (Pinocchio), D*_{f,i} its linear blend between the
decoded ends. The collision thresholds d*_p are explained in ``collision_thresholds_mm``.

All terms but the max are sums of squared residuals r(Z), so Gauss-Newton applies: the QP at an
iterate minimises ||r + J dZ||² + w_max s over (dZ, s) with s >= g_i + grad g_i dZ (g_i the
squared jumps), the limits linearised through dq/dz, and a box trust region on dZ.

Every derivative is kept as the blocks of the problem's own structure, so memory and time per
iteration grow linearly with N: a jump row touches two consecutive interior postures, a
kinematic row one posture, a prior row one latent block, and dq/dz is block-diagonal. Hence
J'J (and the squared jumps' curvature) is block-tridiagonal in the latent blocks, the pattern
QpPattern fixes for OSQP; build_qp writes its values from the blocks (batched products), without
building a sparse matrix per iteration (at 10 steps scipy's constructors cost more than the
arithmetic: 12 of 49 ms a request).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from planner.anchor import end_offsets_deg, firmness_weights, interpolation_times, latent_line
from planner.hands import limit_excess_deg as hand_limit_excess_deg
from planner.kinematics import FINGER_FINGER, FINGER_OBJECT, DistanceQuery
from planner.kinematics.placement import grasp_frame, object_placements_blended, object_shape
from planner.optimise.config import TERMS, OptimiserSettings
from planner.optimise.decoder import DecodedBatch, DecoderFunctions
from planner.optimise.path_problem import Iterate, PathProblem, Residuals
from planner.types import ObjectConfig, OptimiserWeights

# A motor past its bound is asked back by at most this fraction of the most a step inside the
# trust region can move it (build_qp): below 1, so a single such demand is always feasible.
LIMIT_RECOVERY = 0.5


class LeastSquares(NamedTuple):
    """r and J = dr/dZ in block form (Residuals' rows): jump row k is sqrt(w_jump) (dq_k - dq_{k-1})
    on latent blocks k and k-1, waypoint i's kinematic rows are kinematic[i] on block i, its prior
    rows prior_diagonal on block i. Every product the SQP needs is a few batched products of the blocks,
    O(N), with no sparse matrix built per iteration; ``jacobian`` assembles J for inspection."""

    residuals: np.ndarray  # (n_res,) weighted
    dq_dz: np.ndarray  # (m, n_motors, latent_dim)
    kinematic: np.ndarray  # (m, n_kin, latent_dim): d kinematic rows / d z_i
    root_jump: float
    prior_diagonal: np.ndarray  # (latent_dim,)

    @property
    def jacobian(self) -> sp.csr_matrix:
        """J (n_res, n_variables), sparse."""
        m, n_motors, d = self.dq_dz.shape
        steps = m + 1
        grid: list[list[np.ndarray | None]] = [[None] * m for _ in range(steps + 2 * m)]
        for k in range(steps):
            if k < m:
                grid[k][k] = self.root_jump * self.dq_dz[k]
            if k >= 1:
                grid[k][k - 1] = -self.root_jump * self.dq_dz[k - 1]
        for i in range(m):
            grid[steps + i][i] = self.kinematic[i]
            grid[steps + m + i][i] = np.diag(self.prior_diagonal)
        return sp.bmat(grid, format="csr")

    def times(self, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(J step (n_res,), the change of every jump (N, n_motors)) for a step in Z (flat)."""
        m, n_motors, d = self.dq_dz.shape
        n_kin = self.kinematic.shape[1]
        s = np.reshape(step, (m, d))
        dq = (self.dq_dz @ s[:, :, None])[:, :, 0]
        # the jumps' changes between the fixed ends (0), and J step, written into one array
        # each (the SQP asks this once an iteration: concatenations were half its time)
        djumps = np.empty((m + 1, n_motors))
        djumps[0] = dq[0]
        np.subtract(dq[1:], dq[:-1], out=djumps[1:-1])
        np.subtract(0.0, dq[-1], out=djumps[-1])
        out = np.empty(self.residuals.size)
        n_jump, n_rows = (m + 1) * n_motors, m * n_kin
        np.multiply(self.root_jump, djumps, out=out[:n_jump].reshape(m + 1, n_motors))
        np.matmul(self.kinematic, s[:, :, None], out=out[n_jump : n_jump + n_rows].reshape(m, n_kin, 1))
        np.multiply(self.prior_diagonal, s, out=out[n_jump + n_rows :].reshape(m, d))
        return out, djumps

    def gradient(self) -> np.ndarray:
        """J' r (n_variables,)."""
        m, n_motors, d = self.dq_dz.shape
        steps, n_kin = m + 1, self.kinematic.shape[1]
        r = self.residuals
        jumps = r[: steps * n_motors].reshape(steps, n_motors)
        kinematic = r[steps * n_motors : steps * n_motors + m * n_kin].reshape(m, n_kin)
        prior = r[steps * n_motors + m * n_kin :].reshape(m, d)
        g = self.root_jump * (((jumps[:-1] - jumps[1:])[:, None, :]) @ self.dq_dz)[:, 0]
        g += (kinematic[:, None, :] @ self.kinematic)[:, 0] + self.prior_diagonal * prior
        return g.ravel()


class QpPattern:
    """The fixed CSC pattern of the QP's P (upper triangle) and A, and where each entry's value comes from.

    P = 2 (J'J + sum_i y_i A_i'A_i) / cost_scale is block-tridiagonal in the latent blocks (a jump
    row touches two consecutive waypoints, every other row one); the slack's column is empty (its
    cost is linear). A, column by column in row order: the box, the block's motor limits, then
    (with the slack) the two jumps that move its waypoint; the slack's column: its box row and
    every jump. OSQP is set up once on this pattern and updated with Px, Ax in its CSC order, so
    build_qp writes the values in that order directly. Both patterns have O(N) entries.
    """

    def __init__(self, problem: "PathProblem | QpSizes") -> None:
        n, d, m, n_motors, steps = problem.n_variables, problem.latent_dim, problem.n_interior, problem.n_motors, problem.steps
        slack = problem.uses_slack
        nx = n + (1 if slack else 0)
        self.n_x = nx
        column = np.arange(n)
        first = np.maximum(column // d - 1, 0) * d
        counts = np.concatenate([column - first + 1, np.zeros(nx - n, dtype=np.int64)])
        indptr = np.concatenate([[0], np.cumsum(counts)])
        rows = np.arange(indptr[-1]) - np.repeat(indptr[:-1] - np.concatenate([first, np.zeros(nx - n, dtype=np.int64)]), counts)
        self.P = _pattern(rows, indptr, (nx, nx))
        # each upper entry (r, c) in the flat (diagonal blocks (m, d, d), then the blocks right of
        # them (m - 1, d, d)) that _normal_blocks returns
        cols = np.repeat(np.arange(nx), counts)
        block_r, block_c = rows // d, cols // d
        self._p_source = np.where(
            block_r == block_c,
            block_r * d * d + (rows % d) * d + cols % d,
            m * d * d + block_r * d * d + (rows % d) * d + cols % d,
        )
        block = column // d
        parts = [column[:, None], nx + block[:, None] * n_motors + np.arange(n_motors)]
        first_jump = nx + m * n_motors
        if slack:
            parts.append(first_jump + block[:, None] + np.arange(2))
        per_column = np.hstack(parts)
        a_rows = per_column.ravel()
        a_counts = np.full(n, per_column.shape[1])
        if slack:
            a_rows = np.concatenate([a_rows, [n], first_jump + np.arange(steps)])
            a_counts = np.concatenate([a_counts, [steps + 1]])
        self.A = _pattern(a_rows, np.concatenate([[0], np.cumsum(a_counts)]), (first_jump + (steps if slack else 0), nx))
        self.n_rows, self.a_nnz = int(self.A.shape[0]), int(self.A.nnz)  # build_qp's sizes (scipy's properties cost microseconds)

    def p_values(self, diagonal: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Px from the blocks of a symmetric block-tridiagonal matrix (_normal_blocks)."""
        return np.concatenate([diagonal.ravel(), right.ravel()])[self._p_source]

    @staticmethod
    def with_values(matrix: sp.csc_matrix, values: np.ndarray) -> sp.csc_matrix:
        out = matrix.copy()
        out.data = np.asarray(values, dtype=np.float64).copy()
        return out


class QpSizes(NamedTuple):
    """What a QpPattern depends on: a problem's sizes (PathProblem's fields of these names)."""

    n_variables: int
    latent_dim: int
    n_interior: int
    n_motors: int
    steps: int
    uses_slack: bool


def qp_pattern(problem: "PathProblem") -> QpPattern:
    """The QpPattern of the problem's sizes, made once per sizes and shared (read only: with_values
    copies): every request of the same steps, hand and model has the same, and making one cost
    0.3 ms, a fiftieth of a fresh OPTIMISED request."""
    return _qp_pattern(QpSizes(problem.n_variables, problem.latent_dim, problem.n_interior, problem.n_motors, problem.steps, bool(problem.uses_slack)))


@functools.lru_cache(maxsize=64)
def _qp_pattern(sizes: QpSizes) -> QpPattern:
    return QpPattern(sizes)


def _pattern(rows: np.ndarray, indptr: np.ndarray, shape: tuple[int, int]) -> sp.csc_matrix:
    """A CSC pattern (ones) from its row indices, sorted within each column, and column pointers."""
    pattern = sp.csc_matrix((np.ones(rows.size), rows.astype(np.int32), indptr.astype(np.int32)), shape=shape)
    assert pattern.has_sorted_indices
    return pattern


class QpMatrices(NamedTuple):
    """min 1/2 x'Px + q'x  s.t.  l <= Ax <= u;  x = (dZ, s) (s only when the slack is used).

    Px, Ax: the values on ``pattern`` (P's upper triangle), in CSC order, as OSQP takes them.
    """

    pattern: QpPattern
    Px: np.ndarray
    q: np.ndarray
    Ax: np.ndarray
    l: np.ndarray
    u: np.ndarray

    @property
    def P(self) -> sp.csc_matrix:
        """P, both triangles."""
        upper = self.pattern.with_values(self.pattern.P, self.Px)
        return sp.csc_matrix(upper + sp.triu(upper, k=1).T)

    @property
    def A(self) -> sp.csc_matrix:
        return self.pattern.with_values(self.pattern.A, self.Ax)


def collision_thresholds_mm(end_distances_mm: np.ndarray, n_interior: int) -> np.ndarray:
    """d*_p = min(0, d_p at the start, d_p at the end), the same for every interior waypoint.

    The recorded grasps close 10-50 mm tighter than the object (the operator squeezed; the
    kinematic model has rigid capsules), and the decoder under the -0.5 size offset tighter
    still, so both ends already "penetrate" the object, and some finger pairs touch. A term
    penalising all penetration would fight the grasps themselves and pull the fingers open
    mid-regrasp (the object would drop). Penalising only penetration deeper than the deeper of
    the two ends keeps what the grasps do and catches what a regrasp must not do: a finger
    clear of the object (or of another finger) at both ends sweeping through it on the way.
    end_distances_mm: (2, n_pairs), rows the start and the end.
    """
    threshold = np.minimum(0.0, np.min(end_distances_mm, axis=0))
    threshold = np.where(np.isfinite(threshold), threshold, 0.0)
    return np.tile(threshold, (n_interior, 1))


def interior_postures(problem: PathProblem, functions: DecoderFunctions, latent: np.ndarray) -> DecodedBatch:
    """The interior postures (m, n_motors) and d q_i / d z_i (m, n_motors, latent_dim) at latents (m, latent_dim)."""
    if latent.shape[0] == 0:
        return DecodedBatch(np.zeros((0, problem.n_motors)), np.zeros((0, problem.n_motors, problem.latent_dim)))
    decoded = functions.batch(latent, problem.decode_condition, problem.plain_condition, problem.fade)
    q, dq_dz = decoded.positions_deg, decoded.jacobians_deg_per_latent
    if problem.offsets_deg is not None:
        q = q + problem.offsets_deg
    return DecodedBatch(q, dq_dz)


def _end_postures(
    functions: DecoderFunctions,
    z_first: np.ndarray,
    z_last: np.ndarray,
    decode_condition: np.ndarray,
    times: np.ndarray,
    anchor_deg: tuple[np.ndarray, np.ndarray] | None,
    plain_condition: np.ndarray | None,
) -> tuple[np.ndarray, dict]:
    """The plan's two end postures (2, n_motors) and the PathProblem fields of an anchored plan
    (planner/anchor.py: the fade and the end residuals blended out; {} for the decoded ends)."""
    if anchor_deg is None:
        return functions.batch(np.vstack([z_first, z_last]), decode_condition).positions_deg, {}
    plain_c = decode_condition if plain_condition is None else plain_condition
    plain_ends = functions.batch(np.vstack([z_first, z_last]), plain_c).positions_deg
    ends = np.vstack([np.asarray(anchor_deg[0], dtype=np.float64), np.asarray(anchor_deg[1], dtype=np.float64)])
    same = plain_condition is None or np.array_equal(plain_condition, decode_condition)
    return ends, dict(
        plain_condition=None if same else np.asarray(plain_condition, dtype=np.float64),
        fade=firmness_weights(times[1:-1]),
        offsets_deg=end_offsets_deg(plain_ends[0], plain_ends[1], ends[0], ends[1], times[1:-1]),
    )


def _object_placements(
    terms: DistanceQuery,
    obj: ObjectConfig | None,
    ends: np.ndarray,
    end_tips_m: np.ndarray | None,  # None: object_placer places the object
    times: np.ndarray,
    settings: OptimiserSettings,
    opposing: tuple[tuple[str, ...], tuple[str, ...]],
    object_placer: Callable[[np.ndarray], pin.SE3] | None,
) -> tuple[pin.SE3 | None, ...]:
    """The object's coal-shape pose at every waypoint (None everywhere without an object).

    The object sits where each end grasps it (object_placer, else the grasp frame of
    placement.py: midway between the thumb and its opposing fingers) and moves between the two
    on the SE(3) geodesic, one fixed pose per waypoint. Fixed per waypoint, not re-placed from
    each iterate's fingertips: a pose that followed the iterate would move the object out of
    the way of a sweeping finger, and the distance gradient would need the object's motion as well.
    """
    if obj is None or not obj.geometry_mm or terms.object_index < 0:
        return (None,) * len(times)
    if object_placer is not None:
        return tuple(object_placements_blended(object_placer(ends[0]), object_placer(ends[1]), times))
    _, in_frame = object_shape(obj)
    frames = [
        grasp_frame(end_tips_m[0], terms.tip_names, opposing[0], settings.thumb),
        grasp_frame(end_tips_m[1], terms.tip_names, opposing[1], settings.thumb),
    ]
    return tuple(f * in_frame for f in object_placements_blended(frames[0], frames[1], times))


def _grip_limits(
    terms: DistanceQuery, holding: tuple[str, ...], end_distances: np.ndarray, interior_t: np.ndarray, band_mm: float
) -> dict:
    """The grip term's PathProblem fields: per holding finger its finger-object pairs (masks) and
    the distance it may not exceed at each interior waypoint (the blend of its end distances plus the band)."""
    masks = terms.object_pair_masks(holding)
    end_grip = np.stack([np.min(np.where(masks, d[None, :], np.inf), axis=1) for d in end_distances])  # (2, n_grip)
    limits = (1.0 - interior_t) * end_grip[0] + interior_t * end_grip[1] + band_mm
    return dict(grip_masks=masks, grip_limits_mm=limits)


def build_problem(
    terms: DistanceQuery,
    functions: DecoderFunctions,
    obj: ObjectConfig | None,
    z_first: np.ndarray,
    z_last: np.ndarray,
    decode_condition: np.ndarray,
    steps: int,
    weights: OptimiserWeights,
    settings: OptimiserSettings,
    lower_deg: np.ndarray,
    upper_deg: np.ndarray,
    initial_grasp_type: str | None = None,
    target_grasp_type: str | None = None,
    scratch=None,
    anchor_deg: tuple[np.ndarray, np.ndarray] | None = None,
    plain_condition: np.ndarray | None = None,
    object_placer: Callable[[np.ndarray], pin.SE3] | None = None,
) -> PathProblem:
    """The request's fixed data: the fixed ends, aperture targets, object poses, bounds.

    anchor_deg: (initial, target) postures the plan starts and ends at (planner/anchor.py), with
    plain_condition the object's own condition (the firmness fades from it to decode_condition
    and back); None: the decoded ends, as paper 000's Algorithm 1.
    object_placer: the object's coal-shape pose for an end posture (the validator's placement,
    planner/kinematics/grasp_placement.py); None: midway between the end's tips (grasp_frame).
    """
    scratch = terms.scratch() if scratch is None else scratch
    times = interpolation_times(steps)
    z_line = latent_line(z_first, z_last, steps)
    ends, anchoring = _end_postures(functions, z_first, z_last, decode_condition, times, anchor_deg, plain_condition)
    tip_names = terms.tip_names
    opposing_first = settings.opposing_for(initial_grasp_type)
    opposing_last = settings.opposing_for(target_grasp_type)
    aperture_names = tuple(dict.fromkeys(opposing_first + opposing_last))
    unknown = [n for n in aperture_names if n not in tip_names or n == settings.thumb]
    if unknown:
        raise ValueError(f"opposing fingers {unknown}: valid: {', '.join(t for t in tip_names if t != settings.thumb)}")
    thumb = tip_names.index(settings.thumb)
    aperture_tips = tuple(tip_names.index(n) for n in aperture_names)

    # The ends' fingertips and distances (no derivatives): in one pass where the object's
    # placements come from the ends' postures, else the tips first (the placements' frames)
    opposing = (opposing_first, opposing_last)
    if object_placer is not None:
        placements = _object_placements(terms, obj, ends, None, times, settings, opposing, object_placer)
        end_values = terms.evaluate(ends, [placements[0], placements[-1]], scratch=scratch, tip_jacobians=False)
        end_distances = end_values.distances_mm
    else:
        end_values = terms.evaluate(ends, distances=False, scratch=scratch, tip_jacobians=False)
        placements = _object_placements(terms, obj, ends, end_values.tips_m, times, settings, opposing, None)
        end_distances = terms.evaluate(ends, [placements[0], placements[-1]], scratch=scratch, tip_jacobians=False).distances_mm
    end_apertures = np.linalg.norm(
        end_values.tips_m[:, aperture_tips, :] - end_values.tips_m[:, [thumb], :], axis=-1
    ) * 1000.0  # (2, n_aperture)
    interior_t = times[1:-1, None]
    aperture_targets = (1.0 - interior_t) * end_apertures[0] + interior_t * end_apertures[1]
    thresholds = collision_thresholds_mm(end_distances, steps - 1)
    grip: dict = {}
    if terms.object_index >= 0 and placements[0] is not None:
        grip = _grip_limits(terms, (settings.thumb, *aperture_names), end_distances, interior_t, settings.grip_band_mm)

    problem = PathProblem(
        steps=steps,
        latent_dim=functions.latent_dim,
        n_motors=functions.n_motors,
        z_first=np.asarray(z_first, dtype=np.float64),
        z_last=np.asarray(z_last, dtype=np.float64),
        q_first_deg=ends[0],
        q_last_deg=ends[1],
        decode_condition=np.asarray(decode_condition, dtype=np.float64),
        weights=weights,
        lower_deg=np.asarray(lower_deg, dtype=np.float64),
        upper_deg=np.asarray(upper_deg, dtype=np.float64),
        aperture_tips=aperture_tips,
        thumb_tip=thumb,
        aperture_targets_mm=aperture_targets,
        all_object_placements=placements,
        thresholds_mm=thresholds,
        z_line=z_line[1:-1].copy(),
        prior_centre=functions.prior_centre,
        prior_scale=functions.prior_scale,
        **anchoring,
        **grip,
    )
    # the line's costs do not depend on the bounds, which it widens
    start = evaluate(problem, functions, terms, problem.z_line)
    line = start.positions_deg
    line_jumps = np.sum(np.diff(line, axis=0) ** 2, axis=1)
    widened = dataclasses.replace(
        problem,
        lower_deg=np.minimum(lower_deg, line.min(axis=0)),
        upper_deg=np.maximum(upper_deg, line.max(axis=0)),
        cost_scale=max(start.costs["total"], 1e-9),
        slack_scale_deg2=max(float(line_jumps.max()), 1e-9),
        end_distances_mm=end_distances,
        line=start,
    )
    from planner.optimise.symbolic.evaluation import share_prepared  # at the call: see kinematic_residuals

    share_prepared(problem, widened)
    return widened


def kinematic_residuals(
    problem: PathProblem, terms: DistanceQuery, positions_deg: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weighted kinematic residuals at interior postures (m, n_motors), their derivatives
    along ``directions`` (m, n_motors, k) in the postures (the SQP's: dq/dz) and the pair
    distances: symbolic/residuals.py's rows (aperture sqrt(w_ap) (D - D*) per opposing finger,
    penetration sqrt(w_coll) max(0, d* - d) per pair, grip sqrt(w_grip) max(0, d - limit) per
    holding finger), the one definition IPOPT's NLP also squares, evaluated by compiled C
    (symbolic/evaluation.py)."""
    # imported at the call: the symbolic package's __init__ loads its solvers, which import this
    # module (evaluation.py itself needs only path_problem.py: no cycle, test_layering.py)
    from planner.optimise.symbolic.evaluation import kinematic_residuals as evaluated

    return evaluated(problem, terms, positions_deg, directions)


def residuals_at(
    problem: PathProblem, terms: DistanceQuery, decoded: DecodedBatch, latent: np.ndarray, positions_deg: np.ndarray | None = None
) -> Residuals:
    """All least-squares terms at the decoded interior postures Q (m, n_motors, with dq/dz) and latents Z (m, latent_dim).

    Rows: sqrt(w_jump) jumps (N x n_motors), then per interior waypoint the kinematic residuals
    (sqrt(w_ap) (D - D*) per opposing finger, sqrt(w_coll) max(0, d* - d) per pair; see
    kinematic_residuals), then sqrt(w_prior) (z - centre) / scale (m x latent_dim).
    positions_deg: the whole path, the ends and these postures (evaluate's), when at hand.
    """
    m, d, n_motors, w = problem.n_interior, problem.latent_dim, problem.n_motors, problem.weights
    interior = np.reshape(np.asarray(decoded.positions_deg, dtype=np.float64), (m, n_motors))
    latent = np.reshape(np.asarray(latent, dtype=np.float64), (m, d))
    if positions_deg is None:
        positions_deg = np.vstack([problem.q_first_deg, interior, problem.q_last_deg])
    jumps = positions_deg[1:] - positions_deg[:-1]
    kin_res, kin_jac, distances = kinematic_residuals(problem, terms, interior, decoded.jacobians_deg_per_latent)
    n_kin = kin_res.shape[1]
    root_j, root_p = float(np.sqrt(w.joint_jump)), np.sqrt(w.prior)
    scale = np.ones(d) if problem.prior_scale is None else problem.prior_scale
    n_ap = len(problem.aperture_tips)
    rows_jump, rows_prior = problem.steps * n_motors, m * d
    values = np.concatenate([root_j * jumps.ravel(), kin_res.ravel(), root_p * problem.prior_residual(latent).ravel()])
    segments = _segments(rows_jump, m, n_kin, n_ap, problem.thresholds_mm.shape[1], rows_prior)
    return Residuals(values, kin_jac, root_j, root_p / scale, segments, jumps, distances)


@functools.lru_cache(maxsize=64)
def _segments(rows_jump: int, m: int, n_kin: int, n_ap: int, n_pairs: int, rows_prior: int) -> Mapping[str, np.ndarray]:
    """Residuals.segments for a problem's sizes (made once: every evaluation of a request has
    them, and building them cost a tenth of an evaluation's Python). Read-only arrays."""
    rows_kin = m * n_kin
    # The kinematic rows interleave per waypoint: aperture (n_ap), penetration (n_pairs), grip (n_grip).
    kin_rows = np.arange(rows_kin).reshape(m, n_kin) + rows_jump
    segments = {
        "joint_jump": np.arange(rows_jump),
        "aperture": kin_rows[:, :n_ap].ravel(),
        "collision": kin_rows[:, n_ap : n_ap + n_pairs].ravel(),
        "grip": kin_rows[:, n_ap + n_pairs :].ravel(),
        "prior": np.arange(rows_prior) + rows_jump + rows_kin,
    }
    for rows in segments.values():
        rows.setflags(write=False)
    return MappingProxyType(segments)


def evaluate(problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery, interior: np.ndarray) -> Iterate:
    """Decode Z, evaluate the kinematic residuals at the interior postures, and price every term."""
    latent = np.reshape(np.asarray(interior, dtype=np.float64), (problem.n_interior, problem.latent_dim))
    decoded = interior_postures(problem, functions, latent)
    positions = np.vstack([problem.q_first_deg, decoded.positions_deg, problem.q_last_deg])
    residuals = residuals_at(problem, terms, decoded, latent, positions)
    costs = objective_costs(problem, residuals)
    return Iterate(latent, positions, decoded.jacobians_deg_per_latent, residuals.jumps_deg, residuals, residuals.distances_mm, costs)


def objective_costs(problem: PathProblem, residuals: Residuals) -> dict[str, float]:
    """Each term's cost (TERMS) and the total: the sums of squares, and w_max times the largest squared jump."""
    squares = residuals.values * residuals.values
    costs = {name: float(squares[rows].sum()) for name, rows in residuals.segments.items()}
    costs["max_jump"] = float(problem.weights.max_jump * (residuals.jumps_deg**2).sum(axis=1).max())
    costs = {t: costs[t] for t in TERMS}
    costs["total"] = float(sum(costs.values()))
    return costs


def least_squares(problem: PathProblem, it: Iterate) -> LeastSquares:
    """The weighted residuals r and their Jacobian J = dr/dZ in blocks (residuals_at's rows,
    already chained through dq/dz)."""
    res = it.residuals
    return LeastSquares(res.values, it.dq_dz, res.kinematic_by_latent, res.root_jump, res.prior_diagonal)


def _normal_blocks(ls: LeastSquares, multipliers: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """J'J + sum_i y_i A_i'A_i (A_i = d jump_i / dZ) as its diagonal blocks (m, d, d) and the
    blocks right of them (m - 1, d, d). Interior waypoint i ends jump i and starts jump i + 1."""
    # batched matmuls, not einsum: at these sizes einsum's dispatch costs 2-6 times the product
    dq = ls.dq_dz
    dq_t = dq.transpose(0, 2, 1)
    own = dq_t @ dq
    neighbours = dq_t[:-1] @ dq[1:]
    jump_weight = np.full(dq.shape[0] + 1, ls.root_jump**2)
    if multipliers is not None:
        jump_weight = jump_weight + np.maximum(np.asarray(multipliers, dtype=np.float64), 0.0)
    diagonal = (jump_weight[:-1] + jump_weight[1:])[:, None, None] * own
    diagonal += ls.kinematic.transpose(0, 2, 1) @ ls.kinematic + np.diag(ls.prior_diagonal**2)
    return diagonal, -jump_weight[1:-1, None, None] * neighbours


def build_qp(
    problem: PathProblem,
    it: Iterate,
    ls: LeastSquares,
    radius: float,
    multipliers: np.ndarray | None = None,
    pattern: QpPattern | None = None,
    recover_limits: bool = True,
    same_point: QpMatrices | None = None,
) -> QpMatrices:
    """The trust-region QP at ``it``, its values on the fixed pattern (QpPattern).

    Scaled: x = (dZ, s / slack_scale_deg2) and the QP's cost is the model's divided by
    cost_scale, so OSQP's duals are the model's divided by cost_scale too.

    multipliers: the jump constraints' duals (in the model's units) from the previous QP; they add the Gauss-Newton
    curvature of the squared jumps, sum_i y_i 2 A_i'A_i, to P (the Lagrangian's Hessian, without
    which the max-jump slack would see a linear model and bounce between trust-region corners).
    Rows: trust region on dZ (n), [s >= 0 (1)], motor limits (m x n_motors), [jumps (N)].
    recover_limits: False only forbids a motor past its bound to go further (the fallback when
    the demands to come back make the QP infeasible together).
    same_point: the QP built at this same ``it``, ``ls`` and ``multipliers`` (after a rejected
    step, or for the fallback, only the trust region or the limits' demands change): its P, q and
    A are kept, the same arrays, and only l and u are written.
    """
    pattern = qp_pattern(problem) if pattern is None else pattern
    n, n_motors = problem.n_variables, problem.n_motors
    slack = problem.uses_slack
    nx = n + (1 if slack else 0)
    scale, S = problem.cost_scale, problem.slack_scale_deg2
    if same_point is None:
        diagonal, right = _normal_blocks(ls, multipliers if slack else None)
        Px = (2.0 / scale) * pattern.p_values(diagonal, right)
        q = np.zeros(nx)
        q[:n] = 2.0 * ls.gradient()
    # l and u, written in place: the box (nx), the motor limits (m x n_motors), [the jumps (N)]
    n_limits = problem.n_interior * n_motors
    l, u = np.empty(pattern.n_rows), np.empty(pattern.n_rows)
    l[:nx], u[:nx] = -radius, radius
    # A trial point may end up to limit_tolerance_deg past a bound through the linearisation.
    # A motor past its bound is asked back towards it, by at most LIMIT_RECOVERY of what the
    # trust region lets it move (so one demand never makes the QP infeasible): asked only not
    # to go further, an iterate left at the tolerance's edge had every step after it rejected
    # by the decoder's curvature (0.05 deg out, cost still falling along the steps: seed 2,
    # configuration 1 of python -m planner.bench.symbolic stopped at 5459 where IPOPT got 685).
    q_interior = it.positions_deg[1:-1]
    below = problem.lower_deg - q_interior  # > 0: past the lower bound by that much
    above = problem.upper_deg - q_interior  # < 0: past the upper bound
    # how far a motor past its bound is asked back (m, n_motors); 0: only not to go further out
    reach = LIMIT_RECOVERY * radius * np.abs(it.dq_dz).sum(axis=2) if recover_limits else 0.0
    l[nx : nx + n_limits] = np.where(below > 0.0, np.minimum(below, reach), below).ravel()
    u[nx : nx + n_limits] = np.where(above < 0.0, np.maximum(above, -reach), above).ravel()
    if slack:
        l[n], u[n] = 0.0, np.inf
        l[nx + n_limits :] = -np.inf
        u[nx + n_limits :] = -(it.jumps_deg**2).sum(axis=1)
    if same_point is not None:
        return same_point._replace(l=l, u=u)
    # A's columns (QpPattern), written in place: per latent variable its box entry, its
    # waypoint's motor limits (dq/dz), and the gradients of the two squared jumps it moves
    width = 1 + n_motors + (2 if slack else 0)
    Ax = np.empty(pattern.a_nnz)
    columns = Ax[: n * width].reshape(n, width)
    columns[:, 0] = 1.0
    columns[:, 1 : 1 + n_motors] = np.transpose(it.dq_dz, (0, 2, 1)).reshape(n, n_motors)
    if slack:
        jumps = it.jumps_deg
        columns[:, 1 + n_motors] = 2.0 * (jumps[:-1, None, :] @ it.dq_dz).reshape(n)  # jump i ends at waypoint i
        columns[:, 2 + n_motors] = -2.0 * (jumps[1:, None, :] @ it.dq_dz).reshape(n)  # jump i + 1 starts there
        q[n] = problem.weights.max_jump * S
        Ax[n * width] = 1.0
        Ax[n * width + 1 :] = -S
    return QpMatrices(pattern, Px, q / scale, Ax, l, u)


def model_cost(problem: PathProblem, it: Iterate, ls: LeastSquares, step: np.ndarray) -> float:
    """The Gauss-Newton model of f at Z + step: ||r + J step||² + w_max max_i ||jump_i + A_i step||²."""
    predicted, jumps = ls.times(step)
    predicted += ls.residuals
    cost = float(predicted @ predicted)
    if problem.uses_slack:
        jumps += it.jumps_deg
        cost += problem.weights.max_jump * float(np.square(jumps, out=jumps).sum(axis=1).max())
    return cost


def limit_excess_deg(problem: PathProblem, positions_deg: np.ndarray) -> float:
    """How far any interior waypoint is past the effective bounds, degrees (0 inside)."""
    return float(np.max(hand_limit_excess_deg(positions_deg[1:-1], problem.lower_deg, problem.upper_deg), initial=0.0))


def min_distances_mm(
    problem: PathProblem, terms: DistanceQuery, positions_deg: np.ndarray, scratch=None, it: Iterate | None = None
) -> tuple[float, float]:
    """(min finger-object, min finger-finger) signed distance along the whole plan, ends included, mm.

    it: the Iterate of these positions, whose interior distances are reused when it has them.
    The SQP's stage leaves out finger-object pairs clear of the object (their lower bounds, above
    0, stand in: symbolic/residuals.py), so the reused least finger-object distance is exact
    where it is at most 0; above 0 (the hand touches the object nowhere) it is evaluated anew.
    """
    object_pairs = terms.pair_kinds == FINGER_OBJECT
    reused = it is not None and problem.end_distances_mm is not None and bool(np.all(np.isfinite(it.distances_mm)))
    if reused:
        d = np.vstack([problem.end_distances_mm, it.distances_mm])
        reused = not np.any(object_pairs) or float(d[:, object_pairs].min()) <= 0.0
    if not reused:
        d = terms.evaluate(positions_deg, problem.all_object_placements, scratch=scratch, tips=()).distances_mm
    ff = d[:, terms.pair_kinds == FINGER_FINGER]
    fo = d[:, object_pairs]
    return (float(fo.min()) if fo.size else float("inf"), float(ff.min()) if ff.size else float("inf"))

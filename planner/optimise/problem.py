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

Every derivative is a scipy.sparse matrix with the problem's own structure, so memory and time
per iteration grow linearly with N: a jump row touches two consecutive interior postures, a
kinematic row one posture, a prior row one latent block, and dq/dz is block-diagonal. Hence
J'J (and the squared jumps' curvature) is block-tridiagonal in the latent blocks, the pattern
sqp.QpPattern fixes for OSQP.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from planner.anchor import end_offsets_deg, firmness_weights, interpolation_times
from planner.hands import limit_excess_deg as hand_limit_excess_deg
from planner.kinematics import FINGER_FINGER, FINGER_OBJECT, DistanceQuery
from planner.kinematics.placement import grasp_frame, object_placements_blended, object_shape
from planner.optimise.config import OptimiserSettings, OptimiserWeights
from planner.optimise.decoder import DecodedBatch, DecoderFunctions
from planner.types import ObjectConfig

TERMS = ("joint_jump", "max_jump", "aperture", "prior", "collision", "grip")
DENSE_PRODUCT_MAX_VARIABLES = 64  # latent variables up to which build_qp forms J'J densely (32 steps)


@dataclass(frozen=True, eq=False)
class PathProblem:
    """Everything fixed for one request. Shapes: N = steps, m = N - 1 interior waypoints."""

    steps: int
    latent_dim: int
    n_motors: int
    z_first: np.ndarray  # (latent_dim,)
    z_last: np.ndarray
    q_first_deg: np.ndarray  # (n_motors,), decoded under decode_condition
    q_last_deg: np.ndarray
    decode_condition: np.ndarray
    weights: OptimiserWeights
    lower_deg: np.ndarray  # (n_motors,), effective bounds (see module docstring)
    upper_deg: np.ndarray
    aperture_tips: tuple[int, ...]  # indices into the fingertips of the opposing fingers
    thumb_tip: int
    aperture_targets_mm: np.ndarray  # (m, n_aperture)
    all_object_placements: tuple[pin.SE3 | None, ...]  # (N + 1,) object pose in the palm per waypoint
    thresholds_mm: np.ndarray  # (m, n_pairs): penetration below this is penalised
    z_line: np.ndarray  # (m, latent_dim): the straight line's interior waypoints
    # Scales of the QP only (the objective is unchanged): OSQP's ADMM converges in ~10x fewer
    # iterations when the QP's cost is O(1) and the slack is in units of the line's largest
    # squared jump rather than in deg² (measured: 500-900 -> 50-100 iterations).
    cost_scale: float = 1.0  # the straight line's total cost
    slack_scale_deg2: float = 1.0  # the straight line's largest squared jump
    end_distances_mm: np.ndarray | None = None  # (2, n_pairs) at the two ends
    line: "Iterate | None" = None  # the straight line evaluated (the solvers' start)
    prior_centre: np.ndarray | None = None  # (latent_dim,) centre of the training encodings
    prior_scale: np.ndarray | None = None  # (latent_dim,) their spread (1 std)
    # Anchored plans (planner/anchor.py): interior posture i = plain(z_i) + fade_i (firm(z_i) -
    # plain(z_i)) + offsets_i, firm decoded under decode_condition, plain under plain_condition
    # (None: no fade, posture = firm + offsets). Unanchored: offsets 0, no plain condition.
    plain_condition: np.ndarray | None = None
    fade: np.ndarray | None = None  # (m,)
    offsets_deg: np.ndarray | None = None  # (m, n_motors)
    # Grip term: per holding finger g, which pairs are its finger-object pairs, and how far from
    # the object it may be at each interior waypoint (the blend of its end distances + the band).
    grip_masks: np.ndarray | None = None  # (n_grip, n_pairs) bool
    grip_limits_mm: np.ndarray | None = None  # (m, n_grip)

    def prior_residual(self, latent: np.ndarray) -> np.ndarray:
        """(z - centre) / scale for each interior waypoint, shape (m, latent_dim)."""
        centre = 0.0 if self.prior_centre is None else self.prior_centre
        scale = 1.0 if self.prior_scale is None else self.prior_scale
        return (latent - centre) / scale

    @property
    def object_placements(self) -> tuple[pin.SE3 | None, ...]:
        return self.all_object_placements[1:-1]

    @property
    def n_interior(self) -> int:
        return self.steps - 1

    @property
    def n_variables(self) -> int:
        return self.n_interior * self.latent_dim

    @property
    def uses_slack(self) -> bool:
        return self.weights.max_jump > 0

    @property
    def uses_collision(self) -> bool:
        return self.weights.collision > 0

    @property
    def n_grip(self) -> int:
        return 0 if self.grip_masks is None else int(self.grip_masks.shape[0])

    @property
    def uses_grip(self) -> bool:
        return self.weights.grip > 0 and self.n_grip > 0

    def full_latent(self, interior: np.ndarray) -> np.ndarray:
        return np.vstack([self.z_first, np.reshape(interior, (self.n_interior, self.latent_dim)), self.z_last])


class Residuals(NamedTuple):
    """Every least-squares term, weighted, as a function of the interior postures and latents.

    The objective's sum-of-squares part as the SQP evaluates it (Pinocchio/coal), chained through
    the decoder Jacobians (least_squares). symbolic.py writes the same terms as a CasADi graph
    for IPOPT; tests/test_symbolic.py holds the two equal at the straight line.
    Variables: vec(Q) the interior postures waypoint-major (m * n_motors), vec(Z) the interior
    latents waypoint-major (m * latent_dim).
    """

    values: np.ndarray  # (n_res,) weighted residuals; cost of term t = sum(values[segments[t]]²)
    by_posture: sp.csr_matrix  # (n_res, m * n_motors): d values / d vec(Q)
    by_latent: sp.csr_matrix  # (n_res, m * latent_dim): d values / d vec(Z)
    segments: dict[str, np.ndarray]  # the row indices of each term (joint_jump, aperture, collision, prior)
    jumps_deg: np.ndarray  # (N, n_motors), ends included: the max-jump slack's constraints
    jumps_by_posture: sp.csr_matrix  # (N * n_motors, m * n_motors): d vec(jumps) / d vec(Q), constant
    distances_mm: np.ndarray  # (m, n_pairs)


class Iterate(NamedTuple):
    """The problem evaluated at one Z, with every derivative the QP needs."""

    latent: np.ndarray  # (m, latent_dim) interior
    positions_deg: np.ndarray  # (N + 1, n_motors), ends included
    dq_dz: np.ndarray  # (m, n_motors, latent_dim)
    jumps_deg: np.ndarray  # (N, n_motors)
    residuals: Residuals
    distances_mm: np.ndarray  # (m, n_pairs)
    costs: dict[str, float]


class LeastSquares(NamedTuple):
    residuals: np.ndarray  # (n_res,) weighted
    jacobian: sp.csr_matrix  # (n_res, n_variables)
    jump_jacobians: sp.csr_matrix  # (N * n_motors, n_variables): row i * n_motors + j = d jump_i[j] / d Z


class QpMatrices(NamedTuple):
    """min 1/2 x'Px + q'x  s.t.  l <= Ax <= u;  x = (dZ, s) (s only when the slack is used).

    P (symmetric, both triangles) and A are sparse; their stored entries need not match
    ``sqp.QpPattern``'s (products drop exact zeros), which reads them onto its fixed pattern.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csr_matrix
    l: np.ndarray
    u: np.ndarray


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
    firm = functions.batch(latent, problem.decode_condition)
    q, dq_dz = firm.positions_deg, firm.jacobians_deg_per_latent
    if problem.plain_condition is not None:
        plain = functions.batch(latent, problem.plain_condition)
        w = problem.fade[:, None]
        q = plain.positions_deg + w * (q - plain.positions_deg)
        dq_dz = plain.jacobians_deg_per_latent + w[..., None] * (dq_dz - plain.jacobians_deg_per_latent)
    if problem.offsets_deg is not None:
        q = q + problem.offsets_deg
    return DecodedBatch(q, dq_dz)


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
    z_line = (1.0 - times[:, None]) * z_first + times[:, None] * z_last
    anchoring: dict = {}
    if anchor_deg is None:
        ends = functions.batch(np.vstack([z_first, z_last]), decode_condition).positions_deg
    else:
        plain_c = decode_condition if plain_condition is None else plain_condition
        plain_ends = functions.batch(np.vstack([z_first, z_last]), plain_c).positions_deg
        ends = np.vstack([np.asarray(anchor_deg[0], dtype=np.float64), np.asarray(anchor_deg[1], dtype=np.float64)])
        same = plain_condition is None or np.array_equal(plain_condition, decode_condition)
        anchoring = dict(
            plain_condition=None if same else np.asarray(plain_condition, dtype=np.float64),
            fade=firmness_weights(times[1:-1]),
            offsets_deg=end_offsets_deg(plain_ends[0], plain_ends[1], ends[0], ends[1], times[1:-1]),
        )

    tip_names = terms.tip_names
    opposing_first = settings.opposing_for(initial_grasp_type)
    opposing_last = settings.opposing_for(target_grasp_type)
    aperture_names = tuple(dict.fromkeys(opposing_first + opposing_last))
    unknown = [n for n in aperture_names if n not in tip_names or n == settings.thumb]
    if unknown:
        raise ValueError(f"opposing fingers {unknown}: valid: {', '.join(t for t in tip_names if t != settings.thumb)}")
    thumb = tip_names.index(settings.thumb)
    aperture_tips = tuple(tip_names.index(n) for n in aperture_names)

    end_values = terms.evaluate(ends, distances=False, scratch=scratch)
    end_apertures = np.linalg.norm(
        end_values.tips_m[:, aperture_tips, :] - end_values.tips_m[:, [thumb], :], axis=-1
    ) * 1000.0  # (2, n_aperture)
    interior_t = times[1:-1, None]
    aperture_targets = (1.0 - interior_t) * end_apertures[0] + interior_t * end_apertures[1]

    # The object sits in the grasp frame of each end (placement.py: midway between the thumb and
    # its opposing fingers) and moves between the two on the SE(3) geodesic, one fixed pose per
    # waypoint. Fixed per waypoint, not re-placed from each iterate's fingertips: a pose that
    # followed the iterate would move the object out of the way of a sweeping finger, and the
    # distance gradient would need the object's motion as well.
    placements: tuple[pin.SE3 | None, ...] = (None,) * (steps + 1)
    end_placements: list[pin.SE3 | None] = [None, None]
    if obj is not None and obj.geometry_mm and terms.object_index >= 0:
        if object_placer is not None:
            placements = tuple(object_placements_blended(object_placer(ends[0]), object_placer(ends[1]), times))
        else:
            _, in_frame = object_shape(obj)
            frames = [
                grasp_frame(end_values.tips_m[0], tip_names, opposing_first, settings.thumb),
                grasp_frame(end_values.tips_m[1], tip_names, opposing_last, settings.thumb),
            ]
            placements = tuple(f * in_frame for f in object_placements_blended(frames[0], frames[1], times))
        end_placements = [placements[0], placements[-1]]
    end_distances = terms.evaluate(ends, end_placements, scratch=scratch).distances_mm
    thresholds = collision_thresholds_mm(end_distances, steps - 1)
    grip: dict = {}
    if terms.object_index >= 0 and placements[0] is not None:
        holding = (settings.thumb, *aperture_names)
        masks = np.array([
            [kind == FINGER_OBJECT and label[0] == finger for label, kind in zip(terms.pair_labels, terms.pair_kinds)]
            for finger in holding
        ])
        end_grip = np.stack([np.min(np.where(masks, d[None, :], np.inf), axis=1) for d in end_distances])  # (2, n_grip)
        limits = (1.0 - interior_t) * end_grip[0] + interior_t * end_grip[1] + settings.grip_band_mm
        grip = dict(grip_masks=masks, grip_limits_mm=limits)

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
    line = np.vstack([ends[0], interior_postures(problem, functions, z_line[1:-1]).positions_deg, ends[1]])
    problem = dataclasses.replace(
        problem, lower_deg=np.minimum(lower_deg, line.min(axis=0)), upper_deg=np.maximum(upper_deg, line.max(axis=0))
    )
    line_jumps = np.sum(np.diff(line, axis=0) ** 2, axis=1)
    start = evaluate(problem, functions, terms, problem.z_line, scratch)
    return dataclasses.replace(
        problem,
        cost_scale=max(start.costs["total"], 1e-9),
        slack_scale_deg2=max(float(line_jumps.max()), 1e-9),
        end_distances_mm=end_distances,
        line=start,
    )


def kinematic_residuals(
    problem: PathProblem, terms: DistanceQuery, positions_deg: np.ndarray, scratch=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Pinocchio/coal residuals at interior postures (m, n_motors), weighted.

    Returns (residuals (m, n_ap + n_pairs), d residuals / d q_i (m, n_ap + n_pairs, n_motors),
    distances_mm (m, n_pairs)). Aperture residuals sqrt(w_ap) (D - D*), then penetration
    residuals sqrt(w_coll) max(0, d* - d).
    """
    w = problem.weights
    use_collision, use_grip = problem.uses_collision, problem.uses_grip
    gradient_below = None
    if use_collision or use_grip:
        gradient_below = problem.thresholds_mm if use_collision else np.full_like(problem.thresholds_mm, -np.inf)
        if use_grip:  # every holding finger's pairs: the nearest one can change between iterates
            gradient_below = np.where(problem.grip_masks.any(axis=0)[None, :], np.inf, gradient_below)
    values = terms.evaluate(
        positions_deg,
        problem.object_placements,
        gradient_below_mm=gradient_below,
        scratch=scratch,
        distances=use_collision or use_grip,
        tips=(problem.thumb_tip, *problem.aperture_tips),
    )
    thumb = problem.thumb_tip
    tips = list(problem.aperture_tips)
    difference = values.tips_m[:, tips, :] - values.tips_m[:, [thumb], :]  # (m, n_ap, 3)
    length = np.linalg.norm(difference, axis=-1)  # metres
    unit = np.divide(difference, length[..., None], out=np.zeros_like(difference), where=length[..., None] > 0)
    d_difference = values.tip_jacobians_m_per_deg[:, tips] - values.tip_jacobians_m_per_deg[:, [thumb]]
    aperture_grad = 1000.0 * np.einsum("mac,macn->man", unit, d_difference)
    root_ap = np.sqrt(w.aperture)
    aperture_res = root_ap * (1000.0 * length - problem.aperture_targets_mm)

    n_pairs = problem.thresholds_mm.shape[1]
    m = positions_deg.shape[0]
    if use_collision:
        root_c = np.sqrt(w.collision)
        shortfall = problem.thresholds_mm - values.distances_mm
        active = shortfall > 0
        penetration_res = root_c * np.where(active, shortfall, 0.0)
        penetration_grad = -root_c * values.distance_gradients_mm_per_deg * active[..., None]
    else:
        penetration_res = np.zeros((m, n_pairs))
        penetration_grad = np.zeros((m, n_pairs, problem.n_motors))
    grip_res = np.zeros((m, problem.n_grip))
    grip_grad = np.zeros((m, problem.n_grip, problem.n_motors))
    if use_grip:
        # a finger's distance is its nearest capsule's; the gradient is that pair's
        root_g = np.sqrt(w.grip)
        masked = np.where(problem.grip_masks[None, :, :], values.distances_mm[:, None, :], np.inf)  # (m, n_grip, n_pairs)
        nearest = np.argmin(masked, axis=2)  # (m, n_grip)
        distance = np.take_along_axis(masked, nearest[..., None], axis=2)[..., 0]
        excess = distance - problem.grip_limits_mm
        active = excess > 0
        grip_res = root_g * np.where(active, excess, 0.0)
        gradients = np.take_along_axis(values.distance_gradients_mm_per_deg, nearest[..., None], axis=1)  # (m, n_grip, n_motors)
        grip_grad = root_g * gradients * active[..., None]
    residuals = np.concatenate([aperture_res, penetration_res, grip_res], axis=1)
    jacobian = np.concatenate([root_ap * aperture_grad, penetration_grad, grip_grad], axis=1)
    return residuals, jacobian, values.distances_mm


class _Rows(NamedTuple):
    """A CSR matrix's arrays without the matrix: the iterations assemble many small matrices,
    and at the default 10 steps scipy's constructors and stacking cost more than the arithmetic,
    so the pieces are joined as arrays and made a matrix once (_csr)."""

    data: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray


def _csr(rows: _Rows | sp.csr_matrix, n_columns: int) -> sp.csr_matrix:
    return sp.csr_matrix((rows.data, rows.indices, rows.indptr), shape=(len(rows.indptr) - 1, n_columns))


def _row_stack(parts: list[_Rows | sp.csr_matrix]) -> _Rows:
    """CSR rows one block under the other, every stored entry kept."""
    indptr = [np.zeros(1, dtype=np.int32)]
    offset = 0
    for part in parts:
        indptr.append(part.indptr[1:] + offset)
        offset += int(part.indptr[-1])
    return _Rows(
        np.concatenate([part.data for part in parts]),
        np.concatenate([part.indices for part in parts]).astype(np.int32, copy=False),
        np.concatenate(indptr).astype(np.int32, copy=False),
    )


def _empty_rows(count: int) -> _Rows:
    return _Rows(np.zeros(0), np.zeros(0, dtype=np.int32), np.zeros(count + 1, dtype=np.int32))


def _diagonal_rows(values: np.ndarray) -> _Rows:
    n = values.size
    return _Rows(values, np.arange(n, dtype=np.int32), np.arange(n + 1, dtype=np.int32))


def _block_diagonal_rows(blocks: np.ndarray) -> _Rows:
    """(m, r, c) -> the rows of the (m r, m c) block-diagonal, every block entry stored (zeros
    too, so the structure does not depend on the values)."""
    m, r, c = blocks.shape
    indices = np.broadcast_to(np.arange(m, dtype=np.int32)[:, None, None] * c + np.arange(c, dtype=np.int32), (m, r, c))
    return _Rows(blocks.ravel(), indices.ravel(), np.arange(m * r + 1, dtype=np.int32) * c)


def _block_diagonal(blocks: np.ndarray) -> sp.csr_matrix:
    """(m, r, c) -> (m r, m c) block-diagonal (_block_diagonal_rows)."""
    m, _, c = blocks.shape
    return _csr(_block_diagonal_rows(blocks), m * c)


def _jumps_by_posture_rows(steps: int, n_motors: int) -> _Rows:
    """d vec(jumps) / d vec(Q): interior waypoint k (waypoint k + 1) ends jump k and starts jump k + 1."""
    m = steps - 1
    jump = np.repeat(np.arange(steps, dtype=np.int32), n_motors)
    column = jump * n_motors + np.tile(np.arange(n_motors, dtype=np.int32), steps)
    # per row the previous waypoint's column (-1) before the next one's (+1): sorted CSR
    keep = np.stack([jump >= 1, jump < m], axis=1)
    indices = np.stack([column - n_motors, column], axis=1)[keep]
    data = np.broadcast_to(np.array([-1.0, 1.0]), keep.shape)[keep]
    indptr = np.concatenate([[0], np.cumsum(keep.sum(axis=1))]).astype(np.int32)
    return _Rows(data, indices, indptr)


def residuals_at(
    problem: PathProblem, terms: DistanceQuery, interior_deg: np.ndarray, latent: np.ndarray, scratch=None
) -> Residuals:
    """All least-squares terms at interior postures Q (m, n_motors) and latents Z (m, latent_dim).

    Rows: sqrt(w_jump) jumps (N x n_motors), then per interior waypoint the kinematic residuals
    (sqrt(w_ap) (D - D*) per opposing finger, sqrt(w_coll) max(0, d* - d) per pair; see
    kinematic_residuals), then sqrt(w_prior) (z - centre) / scale (m x latent_dim).
    """
    m, d, n_motors, w = problem.n_interior, problem.latent_dim, problem.n_motors, problem.weights
    interior = np.reshape(np.asarray(interior_deg, dtype=np.float64), (m, n_motors))
    latent = np.reshape(np.asarray(latent, dtype=np.float64), (m, d))
    jumps = np.diff(np.vstack([problem.q_first_deg, interior, problem.q_last_deg]), axis=0)
    jump_rows = _jumps_by_posture_rows(problem.steps, n_motors)
    kin_res, kin_jac, distances = kinematic_residuals(problem, terms, interior, scratch)
    n_kin = kin_res.shape[1]
    root_j, root_p = np.sqrt(w.joint_jump), np.sqrt(w.prior)
    scale = np.ones(d) if problem.prior_scale is None else problem.prior_scale
    n_ap = len(problem.aperture_tips)
    rows_jump, rows_kin, rows_prior = problem.steps * n_motors, m * n_kin, m * d
    values = np.concatenate([root_j * jumps.ravel(), kin_res.ravel(), root_p * problem.prior_residual(latent).ravel()])
    weighted_jumps = _Rows(root_j * jump_rows.data, jump_rows.indices, jump_rows.indptr)
    by_posture = _csr(_row_stack([weighted_jumps, _block_diagonal_rows(kin_jac), _empty_rows(rows_prior)]), m * n_motors)
    by_latent = _csr(_row_stack([_empty_rows(rows_jump + rows_kin), _diagonal_rows(root_p * np.tile(1.0 / scale, m))]), m * d)
    # The kinematic rows interleave per waypoint: aperture (n_ap), penetration (n_pairs), grip (n_grip).
    kin_rows = np.arange(rows_kin).reshape(m, n_kin) + rows_jump
    n_pairs = problem.thresholds_mm.shape[1]
    segments = {
        "joint_jump": np.arange(rows_jump),
        "aperture": kin_rows[:, :n_ap].ravel(),
        "collision": kin_rows[:, n_ap : n_ap + n_pairs].ravel(),
        "grip": kin_rows[:, n_ap + n_pairs :].ravel(),
        "prior": np.arange(rows_prior) + rows_jump + rows_kin,
    }
    jumps_by_posture = _csr(jump_rows, m * n_motors)
    return Residuals(values, by_posture, by_latent, segments, jumps, jumps_by_posture, distances)


def evaluate(
    problem: PathProblem, functions: DecoderFunctions, terms: DistanceQuery, interior: np.ndarray, scratch=None
) -> Iterate:
    """Decode Z, run Pinocchio/coal on the interior postures, and price every term."""
    latent = np.reshape(np.asarray(interior, dtype=np.float64), (problem.n_interior, problem.latent_dim))
    decoded = interior_postures(problem, functions, latent)
    positions = np.vstack([problem.q_first_deg, decoded.positions_deg, problem.q_last_deg])
    residuals = residuals_at(problem, terms, decoded.positions_deg, latent, scratch)
    costs = objective_costs(problem, residuals)
    return Iterate(latent, positions, decoded.jacobians_deg_per_latent, residuals.jumps_deg, residuals, residuals.distances_mm, costs)


def objective_costs(problem: PathProblem, residuals: Residuals) -> dict[str, float]:
    """Each term's cost (TERMS) and the total: the sums of squares, and w_max times the largest squared jump."""
    costs = {name: float(np.sum(residuals.values[rows] ** 2)) for name, rows in residuals.segments.items()}
    costs["max_jump"] = float(problem.weights.max_jump * np.max(np.sum(residuals.jumps_deg**2, axis=1)))
    costs = {t: costs[t] for t in TERMS}
    costs["total"] = float(sum(costs.values()))
    return costs


def least_squares(problem: PathProblem, it: Iterate) -> LeastSquares:
    """The weighted residuals r and their Jacobian J = dr/dZ: residuals_at chained through dq/dz."""
    dq_dz = _block_diagonal(it.dq_dz)  # (m n_motors, m latent_dim)
    res = it.residuals
    jacobian = (res.by_posture @ dq_dz + res.by_latent).tocsr()
    jump_jacobians = (res.jumps_by_posture @ dq_dz).tocsr()
    return LeastSquares(res.values, jacobian, jump_jacobians)


def _rows_scaled(matrix: sp.csr_matrix, factors: np.ndarray) -> _Rows:
    """diag(factors) @ matrix, keeping matrix's stored entries."""
    return _Rows(matrix.data * np.repeat(factors, np.diff(matrix.indptr)), matrix.indices, matrix.indptr)


def squared_jump_gradients(it: Iterate, ls: LeastSquares) -> tuple[np.ndarray, sp.csr_matrix]:
    """g_i = ||jump_i||² (N,) and d g_i / d Z (N, n_variables, sparse: two latent blocks per row)."""
    steps, n_motors = it.jumps_deg.shape
    g = np.sum(it.jumps_deg**2, axis=1)
    # row i sums jump i's motors
    per_jump = _Rows(2.0 * it.jumps_deg.ravel(), np.arange(steps * n_motors), np.arange(steps + 1) * n_motors)
    return g, (_csr(per_jump, steps * n_motors) @ ls.jump_jacobians).tocsr()


def build_qp(
    problem: PathProblem, it: Iterate, ls: LeastSquares, radius: float, multipliers: np.ndarray | None = None
) -> QpMatrices:
    """The trust-region QP at ``it`` (sparse; ``QpPattern`` reads it onto OSQP's fixed CSC pattern).

    Scaled: x = (dZ, s / slack_scale_deg2) and the QP's cost is the model's divided by
    cost_scale, so OSQP's duals are the model's divided by cost_scale too.

    multipliers: the jump constraints' duals (in the model's units) from the previous QP; they add the Gauss-Newton
    curvature of the squared jumps, sum_i y_i 2 A_i'A_i, to P (the Lagrangian's Hessian, without
    which the max-jump slack would see a linear model and bounce between trust-region corners).
    Rows: trust region on dZ (n), [s >= 0 (1)], motor limits (m x n_motors), [jumps (N)].
    """
    n, n_motors, steps = problem.n_variables, problem.n_motors, problem.steps
    slack = problem.uses_slack
    nx = n + (1 if slack else 0)
    J, r = ls.jacobian, ls.residuals
    # Below DENSE_PRODUCT_MAX_VARIABLES scipy's per-call overhead is most of a sparse J'J
    # (0.48 against 0.2 ms a QP at 10 steps); above, the dense product grows as N^2 rows x columns.
    dense = n <= DENSE_PRODUCT_MAX_VARIABLES
    if dense:
        J_dense = J.toarray()
        hessian = J_dense.T @ J_dense
    else:
        hessian = J.T @ J
    q = np.zeros(nx)
    q[:n] = 2.0 * (J.T @ r)
    S = problem.slack_scale_deg2
    rows_A, rows_l, rows_u = [], [], []

    lo_box, hi_box = np.full(nx, -radius), np.full(nx, radius)
    if slack:
        lo_box[n], hi_box[n] = 0.0, np.inf
    rows_A.append(_diagonal_rows(np.ones(nx))), rows_l.append(lo_box), rows_u.append(hi_box)

    q_interior = it.positions_deg[1:-1]
    # Never demand a correction a trust region might not allow, only forbid going further out:
    # a trial point may end up to limit_tolerance_deg past a bound through the linearisation.
    rows_A.append(_block_diagonal_rows(it.dq_dz))
    rows_l.append(np.minimum((problem.lower_deg - q_interior).ravel(), 0.0))
    rows_u.append(np.maximum((problem.upper_deg - q_interior).ravel(), 0.0))

    if slack:
        g, grad_g = squared_jump_gradients(it, ls)
        ends = grad_g.indptr[1:]  # the slack's column is the last, so its entry ends each row
        rows_A.append(_Rows(np.insert(grad_g.data, ends, -S), np.insert(grad_g.indices, ends, n), grad_g.indptr + np.arange(steps + 1)))
        rows_l.append(np.full(steps, -np.inf)), rows_u.append(-g)
        q[n] = problem.weights.max_jump * S
        if multipliers is not None:
            y = np.maximum(np.asarray(multipliers, dtype=np.float64), 0.0)
            if dense:
                A_dense = ls.jump_jacobians.toarray()
                hessian = hessian + A_dense.T @ (np.repeat(y, n_motors)[:, None] * A_dense)
            else:
                weighted = _csr(_rows_scaled(ls.jump_jacobians, np.repeat(y, n_motors)), n)
                hessian = hessian + ls.jump_jacobians.T @ weighted
    # 2 (J'J + sum_i y_i A_i'A_i), with the slack's (empty) column and row when there is one
    hessian = sp.csc_matrix(hessian)
    indptr = np.concatenate([hessian.indptr, np.full(nx - n, hessian.indptr[-1])])
    P = sp.csc_matrix((2.0 * hessian.data / problem.cost_scale, hessian.indices, indptr), shape=(nx, nx))
    return QpMatrices(P, q / problem.cost_scale, _csr(_row_stack(rows_A), nx), np.concatenate(rows_l), np.concatenate(rows_u))


def model_cost(problem: PathProblem, it: Iterate, ls: LeastSquares, step: np.ndarray) -> float:
    """The Gauss-Newton model of f at Z + step: ||r + J step||² + w_max max_i ||jump_i + A_i step||²."""
    predicted = ls.residuals + ls.jacobian @ step
    cost = float(predicted @ predicted)
    if problem.uses_slack:
        jumps = it.jumps_deg + (ls.jump_jacobians @ step).reshape(it.jumps_deg.shape)
        cost += problem.weights.max_jump * float(np.max(np.sum(jumps**2, axis=1)))
    return cost


def limit_excess_deg(problem: PathProblem, positions_deg: np.ndarray) -> float:
    """How far any interior waypoint is past the effective bounds, degrees (0 inside)."""
    return float(np.max(hand_limit_excess_deg(positions_deg[1:-1], problem.lower_deg, problem.upper_deg), initial=0.0))


def min_distances_mm(
    problem: PathProblem, terms: DistanceQuery, positions_deg: np.ndarray, scratch=None, it: Iterate | None = None
) -> tuple[float, float]:
    """(min finger-object, min finger-finger) signed distance along the whole plan, ends included, mm.

    it: the Iterate of these positions, whose interior distances are reused when it has them.
    """
    if it is not None and problem.end_distances_mm is not None and np.all(np.isfinite(it.distances_mm)):
        d = np.vstack([problem.end_distances_mm, it.distances_mm])
    else:
        d = terms.evaluate(positions_deg, problem.all_object_placements, scratch=scratch, tips=()).distances_mm
    ff = d[:, terms.pair_kinds == FINGER_FINGER]
    fo = d[:, terms.pair_kinds == FINGER_OBJECT]
    return (float(fo.min()) if fo.size else float("inf"), float(ff.min()) if ff.size else float("inf"))

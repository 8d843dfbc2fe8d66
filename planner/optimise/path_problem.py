"""The optimiser's problem for one request and its evaluated iterates, as data: what
build_problem (problem.py) fixes and the evaluations (problem.py, symbolic/evaluation.py) read
and write. Their own module, so that the compiled evaluation reads them without importing the
module that calls it."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from planner.types import OptimiserWeights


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

    The objective's sum-of-squares part as the SQP evaluates it (symbolic/evaluation.py), chained through
    the decoder Jacobians (least_squares). symbolic/ writes the same terms as a CasADi graph
    for IPOPT; tests/test_symbolic.py holds the two equal at the straight line.
    Rows: sqrt(w_jump) jumps (N x n_motors), then per interior waypoint its kinematic residuals
    (n_kin), then sqrt(w_prior) (z - centre) / scale (m x latent_dim). Their derivatives are
    kept as the blocks they are: a jump row depends on two consecutive postures (by +-sqrt(w_jump)),
    a kinematic row on its waypoint's posture, a prior row on its latent coordinate.
    """

    values: np.ndarray  # (n_res,) weighted residuals; cost of term t = sum(values[segments[t]]²)
    kinematic_by_latent: np.ndarray  # (m, n_kin, latent_dim): d kinematic rows of waypoint i / d z_i (through dq/dz)
    root_jump: float  # sqrt(w_jump): d jump row / d posture is +-root_jump
    prior_diagonal: np.ndarray  # (latent_dim,): d prior row / d z, the same at every waypoint
    segments: Mapping[str, np.ndarray]  # the row indices of each term (joint_jump, aperture, collision, grip, prior), read-only
    jumps_deg: np.ndarray  # (N, n_motors), ends included: the max-jump slack's constraints
    distances_mm: np.ndarray  # (m, n_pairs); inf for the object's pairs where there is none; bounds above 0 for pairs the stage left out


class Iterate(NamedTuple):
    """The problem evaluated at one Z, with every derivative the QP needs."""

    latent: np.ndarray  # (m, latent_dim) interior
    positions_deg: np.ndarray  # (N + 1, n_motors), ends included
    dq_dz: np.ndarray  # (m, n_motors, latent_dim)
    jumps_deg: np.ndarray  # (N, n_motors)
    residuals: Residuals
    distances_mm: np.ndarray  # (m, n_pairs): Residuals.distances_mm
    costs: dict[str, float]

"""The optimiser's inputs and outputs as frozen values: weights, settings, report, path.

Units of the weights: the cost is a sum of squared residuals, each in its own unit, so a weight
is "cost per unit squared" of its term (per deg², mm² or latent unit²). The defaults were chosen
on the paper-protocol benchmark (python -m planner.bench.optimise): with them the jump terms and
the aperture term of a typical straight line are of the same order (about 1e3 each), and the
prior and collision terms act as guards (about 1e1-1e2). Aperture 4 -> 10 took the median
aperture deviation from 0.50x to 0.32x the straight line's at the same max-jump ratio (0.56x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING

import numpy as np

from planner.errors import InvalidRequest

if TYPE_CHECKING:
    from planner.hands import Hand

METHODS = ("osqp", "ipopt")
# The largest weight accepted: 1e5 times the largest default, ample to make one term dominate.
# Beyond it the QP's matrices lose the other terms to rounding, and near 1e308 their entries
# overflow to inf and OSQP's setup fails.
MAX_WEIGHT = 1e6


@dataclass(frozen=True)
class OptimiserWeights:
    """Weights of the latent-waypoint objective; every one in [0, MAX_WEIGHT] (0 switches a term off).

    joint_jump: per deg² of sum_i ||q_{i+1} - q_i||² (all N jumps).
    max_jump:   per deg² of max_i ||q_{i+1} - q_i||², through a slack s >= every squared jump,
                so no single step dominates; 0 drops the slack and its constraints.
    aperture:   per mm² of sum over interior waypoints and opposing fingers of (D - D*)², D the
                thumb-to-fingertip distance, D* its linear blend between the endpoints' values.
    prior:      per latent unit² of sum over interior waypoints of ||z_i||² (the N(0, I) prior's
                negative log density up to a factor 2): keeps waypoints where the CVAE saw data.
    collision:  per mm² of sum of squared penetrations deeper than the endpoints' own (finger-
                object and finger-finger; see collision_thresholds_mm in planner/optimise/problem.py for why "deeper").
    grip:       per mm² of sum over interior waypoints and holding fingers (the thumb and its
                opposing fingers of either grasp) of how far the finger is from the object beyond
                the straight blend of its end distances plus settings.grip_band_mm (0 inside).
                Off (0) by default: measured in report/measurements.md.
    """

    joint_jump: float = 1.0
    max_jump: float = 2.0
    aperture: float = 10.0
    prior: float = 10.0
    collision: float = 2.0
    grip: float = 0.0

    def validated(self, field_prefix: str = "weights") -> "OptimiserWeights":
        """self, or InvalidRequest naming the first weight that is negative, not finite or above MAX_WEIGHT."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InvalidRequest(f"{field_prefix}.{f.name}", f"must be a number, got {type(value).__name__}")
            if not (math.isfinite(value) and 0 <= value <= MAX_WEIGHT):
                raise InvalidRequest(f"{field_prefix}.{f.name}", f"must be in [0, {MAX_WEIGHT:g}], got {value}")
        return self


# Grasp types whose thumb opposes other fingers than the hand's opposing_default (hand.toml
# [fingers]). Empty by default: the default is the hand's default for every type, which
# is also what the plan metrics measure.
DEFAULT_OPPOSING: tuple[tuple[str, tuple[str, ...]], ...] = ()


@dataclass(frozen=True)
class OptimiserSettings:
    """How the problem is solved. Lengths in the latent space are in latent units (the CVAE's
    N(0, I) coordinates); the trust region is a box (infinity norm) on each SQP step.

    thumb, default_opposing and finger_pairs are the hand's (hand.toml [fingers]): left empty
    they are filled by for_hand, which optimise_path calls; set, they override the hand's.
    """

    method: str = "osqp"  # "osqp": SQP / Gauss-Newton with a trust region; "ipopt": the symbolic NLP (symbolic.py) by IPOPT
    # SQP iterations (QPs solved, accepted or rejected steps). At 25, 11-13 of the 60 pairs of
    # draws 1 and 2 stopped there, up to 6% above where 50 ends them (3-4 still stop at 50);
    # an iteration costs about 2.5 ms at 10 steps.
    max_iterations: int = 50
    # initial trust-region half width, latent units. 0.5: on the 72 paper pairs of draws 0-2 the SQP
    # ends worse than IPOPT by > 1% on 9 (12/72 from 0.3: the shorter first steps settle in nearer,
    # higher minima), p50 time alike, p95 about 13% longer (python -m planner.bench.symbolic)
    trust_radius: float = 0.5
    min_trust_radius: float = 1e-4  # below this the SQP stops (converged: no step helps)
    max_trust_radius: float = 1.0
    relative_tolerance: float = 1e-4  # stop when the predicted decrease < this x the cost
    limit_tolerance_deg: float = 0.05  # a trial step may exceed a (linearised) motor limit by this much
    osqp_eps: float = 1e-4  # OSQP eps_abs = eps_rel (with polishing, which makes the active set exact)
    ipopt_tolerance: float = 1e-6
    ipopt_max_iterations: int = 300  # method "ipopt" only
    # (grasp type, opposing fingers) pairs; types not named oppose the thumb with default_opposing.
    opposing: tuple[tuple[str, tuple[str, ...]], ...] = DEFAULT_OPPOSING
    thumb: str = ""  # "": the hand's fingers.thumb
    default_opposing: tuple[str, ...] = ()  # (): the hand's fingers.opposing_default
    # Finger pairs of the finger-finger collision term (and the reported minimum); (): the
    # hand's fingers.collision_pairs.
    finger_pairs: tuple[tuple[str, str], ...] = ()
    # Grip term: a holding finger (the thumb and the fingers opposing it in either grasp) may be
    # at most this much further from the object than the straight blend of its distances at the
    # two ends (mm): fingers that hold at both ends keep squeezing, one that lets go does so gradually.
    grip_band_mm: float = 2.0

    def for_hand(self, hand: "Hand") -> "OptimiserSettings":
        """These settings with the finger roles left empty taken from ``hand``."""
        roles = hand.fingers
        return replace(
            self,
            thumb=self.thumb or roles.thumb,
            default_opposing=tuple(self.default_opposing) or roles.opposing_default,
            finger_pairs=tuple(self.finger_pairs) or roles.collision_pairs,
        )

    def opposing_for(self, grasp_type: str | None) -> tuple[str, ...]:
        for name, fingers in self.opposing:
            if name == grasp_type:
                return tuple(fingers)
        if not self.default_opposing:
            # Empty would silently drop the aperture term and the object's grasp frame.
            raise ValueError("default_opposing is empty: fill the hand's with OptimiserSettings.for_hand(hand)")
        return tuple(self.default_opposing)

    def validated(self, field_prefix: str = "settings") -> "OptimiserSettings":
        if self.method not in METHODS:
            raise InvalidRequest(f"{field_prefix}.method", f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        for name in ("trust_radius", "min_trust_radius", "max_trust_radius", "relative_tolerance", "osqp_eps", "ipopt_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidRequest(f"{field_prefix}.{name}", f"must be finite and > 0, got {value}")
        if not self.min_trust_radius <= self.trust_radius <= self.max_trust_radius:
            raise InvalidRequest(f"{field_prefix}.trust_radius", "need min_trust_radius <= trust_radius <= max_trust_radius")
        if not (math.isfinite(self.limit_tolerance_deg) and self.limit_tolerance_deg >= 0):
            raise InvalidRequest(f"{field_prefix}.limit_tolerance_deg", "must be finite and >= 0")
        for name in ("max_iterations", "ipopt_max_iterations"):
            if getattr(self, name) < 0:
                raise InvalidRequest(f"{field_prefix}.{name}", "must be >= 0")
        return self


@dataclass(frozen=True)
class SolverReport:
    """What the solver did; cost dicts have one entry per term (OptimiserWeights names) and "total"."""

    method: str
    # converged | max_iterations | cancelled | no_improvement | failed. "failed": OSQP returned a
    # status other than solved, or IPOPT did not succeed; the plan is then the straight line
    # unless the SQP had already accepted decreasing steps (fell_back_to_linear tells which).
    status: str
    iterations: int
    converged: bool
    fell_back_to_linear: bool  # True: positions are the straight line (Algorithm 1)
    cost_before: dict[str, float]  # the straight line's
    cost_after: dict[str, float]  # the returned plan's
    solve_ms: float
    min_finger_object_distance_mm: float  # along the returned plan; +inf when the object has no geometry
    min_finger_finger_distance_mm: float  # over settings.finger_pairs along the returned plan
    accepted_steps: int = 0
    message: str = ""


@dataclass(frozen=True)
class OptimisedPath:
    latent: np.ndarray  # (steps + 1, latent_dim); z_0, z_N the encoded ends, fixed
    positions_deg: np.ndarray  # (steps + 1, n_motors), decoded under the decode condition
    report: SolverReport
    extras: dict = field(default_factory=dict)

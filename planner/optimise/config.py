"""The optimiser's settings and its path (the weights and the solver report cross the stages: planner/types.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from planner.errors import InvalidRequest
from planner.types import SOLVERS, SolverReport

if TYPE_CHECKING:
    from planner.hands import Hand

# Grasp types whose thumb opposes other fingers than the hand's opposing_default (hand.toml
# [fingers]). Empty by default: the default is the hand's default for every type, which
# is also what the plan metrics measure.
DEFAULT_OPPOSING: tuple[tuple[str, tuple[str, ...]], ...] = ()

# The objective's terms (planner/optimise/problem.py), in the order costs and weights list them.
TERMS = ("joint_jump", "max_jump", "aperture", "prior", "collision", "grip")


@dataclass(frozen=True)
class OptimiserSettings:
    """How the problem is solved. Lengths in the latent space are in latent units (the CVAE's
    N(0, I) coordinates); the trust region is a box (infinity norm) on each SQP step.

    thumb, default_opposing and finger_pairs are the hand's (hand.toml [fingers]): left empty
    they are filled by for_hand, which optimise_path calls; set, they override the hand's.
    """

    solver: str = "osqp"  # SOLVERS: "osqp", SQP / Gauss-Newton with a trust region; "ipopt", the symbolic NLP (symbolic/) by IPOPT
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
        if self.solver not in SOLVERS:
            raise InvalidRequest(f"{field_prefix}.solver", f"unknown solver {self.solver!r}; valid: {', '.join(SOLVERS)}")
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
class OptimisedPath:
    latent: np.ndarray  # (steps + 1, latent_dim); z_0, z_N the encoded ends, fixed
    positions_deg: np.ndarray  # (steps + 1, n_motors), decoded under the decode condition
    report: SolverReport
    extras: dict = field(default_factory=dict)

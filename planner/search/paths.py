"""What SIMULATED searches: a few numbers that bend a plan between two fixed ends.

Every candidate starts at the grasp held now and ends at the target (anchored, as every plan of
the service), so the search can only change the transition. Offsets are interpolated between
knots by hat functions that are 0 at both ends; the squeeze adds to every flexion motor with the
firmness weight of planner/anchor.py (0 at the ends, 1 in the middle).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.anchor import anchored_positions_deg, firmness_weights, interpolation_times, latent_line
from planner.hands import OPENED_IN_PRESHAPE, Hand
from planner.search.config import (
    JOINT_KNOTS,
    JOINT_SIGMA,
    JOINT_SIGMA_FLOOR_DEG,
    LATENT_SIGMA,
    LATENT_SIGMA_FLOOR,
    SQUEEZE_SIGMA_DEG,
    SYNERGY_KNOTS,
)
from planner.synergy.exported import Synergy


def hat_basis(steps: int, knots: int) -> np.ndarray:
    """(steps + 1, knots): piecewise-linear interpolation weights of ``knots`` evenly spaced
    interior knots at each waypoint's time; every column is 0 at both ends."""
    t = interpolation_times(steps)[:, None]
    at = np.arange(1, knots + 1)[None, :] / (knots + 1)
    basis = np.clip(1.0 - np.abs(t - at) * (knots + 1), 0.0, 1.0)
    basis[[0, -1]] = 0.0  # exactly: (1 - at) (knots + 1) rounds to 1 - 2e-16 at the last knot
    return basis


@dataclass(frozen=True, eq=False)
class KnotPath:
    """theta (dim,) -> the plan's waypoints (steps + 1, n_motors) and latent points (or None)."""

    space: str
    hand: Hand
    initial_deg: np.ndarray
    target_deg: np.ndarray
    steps: int
    sigma0: np.ndarray  # (dim,) the sampling spread at the start
    basis: np.ndarray  # (steps + 1, knots)
    n_offsets: int  # theta[:n_offsets] are knot offsets; theta[n_offsets] is the squeeze (deg)
    # synergy space
    synergy: Synergy | None = None
    encode_condition: np.ndarray | None = None
    decode_condition: np.ndarray | None = None
    line: np.ndarray | None = None  # the straight line, latent (synergy) or motors (joint)

    @property
    def dim(self) -> int:
        return self.sigma0.size

    def squeeze_deg(self, squeeze: float) -> np.ndarray:
        """(steps + 1, n_motors): the squeeze on every flexion motor, faded in and out."""
        mask = np.array([m.role == OPENED_IN_PRESHAPE for m in self.hand.motors], dtype=np.float64)
        return squeeze * firmness_weights(interpolation_times(self.steps))[:, None] * mask[None, :]

    def positions(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The waypoints of ``theta`` within the motor limits, ends exact, and the latent path (synergy space)."""
        width = self.line.shape[1]
        offsets = self.basis @ theta[: self.n_offsets].reshape(-1, width)
        if self.space == "synergy":
            latent = self.line + offsets
            firm = self.synergy.decode(latent, self.decode_condition)
            plain = self.synergy.decode(latent, self.encode_condition) if self.synergy.conditional else firm
            positions = anchored_positions_deg(plain, firm, self.initial_deg, self.target_deg)
        else:
            latent = None
            positions = self.line + offsets
        positions = positions + self.squeeze_deg(float(theta[self.n_offsets]))
        positions = np.clip(positions, self.hand.lower_deg, self.hand.upper_deg)
        # The ends are the requested postures even where those pass a limit by the accepted tolerance.
        positions[0], positions[-1] = self.initial_deg, self.target_deg
        return positions, latent


def synergy_path(
    hand: Hand, synergy: Synergy, initial_deg: np.ndarray, target_deg: np.ndarray,
    encode_condition: np.ndarray, decode_condition: np.ndarray, steps: int,
) -> KnotPath:
    """Latent offsets at SYNERGY_KNOTS knots around Algorithm 1's line (theta = 0 is LINEAR's plan)."""
    z0 = synergy.encode(initial_deg, encode_condition)
    z1 = synergy.encode(target_deg, encode_condition)
    line = latent_line(z0, z1, steps)
    spread = max(LATENT_SIGMA * float(np.linalg.norm(z1 - z0)), LATENT_SIGMA_FLOOR)
    sigma0 = np.concatenate([np.full(SYNERGY_KNOTS * line.shape[1], spread), [SQUEEZE_SIGMA_DEG]])
    return KnotPath(
        "synergy", hand, initial_deg, target_deg, steps, sigma0, hat_basis(steps, SYNERGY_KNOTS), SYNERGY_KNOTS * line.shape[1],
        synergy, encode_condition, decode_condition, line,
    )


def joint_path(hand: Hand, initial_deg: np.ndarray, target_deg: np.ndarray, steps: int) -> KnotPath:
    """Motor offsets at JOINT_KNOTS knots around the joint line (theta = 0 is JOINT_LINEAR's plan)."""
    line = latent_line(initial_deg, target_deg, steps)
    spread = np.maximum(JOINT_SIGMA * np.abs(np.asarray(target_deg) - np.asarray(initial_deg)), JOINT_SIGMA_FLOOR_DEG)
    sigma0 = np.concatenate([np.tile(spread, JOINT_KNOTS), [SQUEEZE_SIGMA_DEG]])
    return KnotPath("joint", hand, initial_deg, target_deg, steps, sigma0, hat_basis(steps, JOINT_KNOTS), JOINT_KNOTS * hand.n_motors, line=line)

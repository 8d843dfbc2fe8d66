"""Straight-line planners: paper 000 Algorithm 1 in the synergy space, and the naive joint-space line."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner.anchor import anchored_positions_deg, latent_line
from planner.synergy.exported import ExportedCVAE


def synergy_line(
    synergy: ExportedCVAE,
    initial_deg: npt.ArrayLike,
    target_deg: npt.ArrayLike,
    encode_condition: npt.ArrayLike,
    decode_condition: npt.ArrayLike,
    steps: int,
    anchored: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1: encode both grasps under the object's condition, interpolate, decode under
    the (size-offset) decoding condition. Returns (latent (N+1, d_z), positions_deg (N+1, n_motors)).

    anchored: the ends are the requested postures and the firmness fades in and out
    (planner/anchor.py); False: the decoded path as paper 000 publishes it."""
    # one encoder call for both grasps and one decoder call for both conditions: each network
    # call costs tens of microseconds of numpy overhead, the arithmetic little
    z0, z1 = synergy.encode(np.vstack([initial_deg, target_deg]), encode_condition)
    latent = latent_line(z0, z1, steps)
    if not anchored:
        return latent, synergy.decode(latent, decode_condition)
    if not synergy.conditional:
        firm = synergy.decode(latent, decode_condition)
        return latent, anchored_positions_deg(firm, firm, initial_deg, target_deg)
    n = len(latent)
    conditions = np.empty((2 * n, synergy.condition_dim))
    conditions[:n], conditions[n:] = decode_condition, encode_condition
    both = synergy.decode(np.concatenate([latent, latent]), conditions)
    return latent, anchored_positions_deg(both[n:], both[:n], initial_deg, target_deg)


def joint_line(initial_deg: npt.ArrayLike, target_deg: npt.ArrayLike, steps: int) -> np.ndarray:
    """The naive baseline: q_i = q_initial (1 - i/N) + q_target i/N, shape (steps + 1, n_motors)."""
    return latent_line(initial_deg, target_deg, steps)

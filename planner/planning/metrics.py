"""Per-plan metrics, computed from the waypoints alone so a client can recompute them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from planner.hands import Hand
from planner.kinematics.symbolic import fingertips_m
from planner.anchor import interpolation_times
from planner.types import PlanMetrics


def joint_jumps_deg(positions_deg: npt.ArrayLike) -> np.ndarray:
    """L2 norm over the motors of consecutive waypoint differences, shape (steps,)."""
    return np.linalg.norm(np.diff(np.asarray(positions_deg), axis=0), axis=1)


def apertures_mm(hand: Hand, positions_deg: npt.ArrayLike, opposing: Sequence[str] | None = None) -> np.ndarray:
    """Fingertip distance D(q_i), shape (steps + 1,): the thumb tip to the mean tip of
    ``opposing`` (None: the hand's fingers.opposing_default; one finger: its tip). The tips by the
    compiled forward kinematics of the hand's Pinocchio model (equal to Pinocchio's to 1e-16 m)."""
    kin = hand.kinematics
    names = kin.fingertip_names
    opposing = hand.fingers.opposing_default if opposing is None else tuple(opposing)
    tips_m = fingertips_m(kin, np.atleast_2d(np.asarray(positions_deg, dtype=np.float64)))  # (n, tips, 3), one call
    other_m = tips_m[:, [names.index(n) for n in opposing]].mean(axis=1)
    return np.linalg.norm(other_m - tips_m[:, names.index(hand.fingers.thumb)], axis=-1) * 1e3


def aperture_deviation_mm(apertures: npt.ArrayLike) -> float:
    """max_i |D(q_i) - ((1 - t_i) D(q_0) + t_i D(q_N))|: how far the aperture strays from the
    straight blend of its end values (an opening hand mid-regrasp drops the object)."""
    d = np.asarray(apertures, dtype=np.float64)
    t = interpolation_times(len(d) - 1)
    return float(np.max(np.abs(d - ((1.0 - t) * d[0] + t * d[-1]))))


def plan_metrics(
    hand: Hand, positions_deg: npt.ArrayLike, initial_deg: npt.ArrayLike, target_deg: npt.ArrayLike
) -> PlanMetrics:
    q = np.asarray(positions_deg, dtype=np.float64)
    jumps = joint_jumps_deg(q)
    # The hand holds the initial grasp: the move from it to waypoint 0 is the first command.
    start_jump = float(np.linalg.norm(q[0] - np.asarray(initial_deg)))
    return PlanMetrics(
        max_joint_jump_deg=max(float(jumps.max()), start_jump),
        mean_joint_jump_deg=float(jumps.mean()),
        initial_error_deg=float(np.linalg.norm(q[0] - np.asarray(initial_deg))),
        target_error_deg=float(np.linalg.norm(q[-1] - np.asarray(target_deg))),
        aperture_deviation_mm=aperture_deviation_mm(apertures_mm(hand, q)),
        max_limit_excess_deg=float(hand.limit_excess_deg(q).max()),
        start_jump_deg=start_jump,
    )

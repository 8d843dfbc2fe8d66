"""Anchored plans: the first waypoint is the posture the hand holds, the last the target, and the
synergy path shapes what lies between; the size offset's firmer grip fades in and out.

Paper 000's Algorithm 1 decodes both ends too, so its waypoint 0 is a median 49 deg (L2 over the
iCub's motors) from the grasp the hand holds and its last one 58 deg from the target: the robot's
first command is an unplanned jump. Anchoring adds to each waypoint the two end residuals
(requested minus decoded, at the object's own label), blended out along the path, so the ends are
exact and the interior keeps the decoded shape.

The size offset (decoding at a smaller size label) tightens the grip; at the ends it would move
the user's own postures, so it applies with weight w(t): 0 at both ends, ramping linearly to 1
over the first and last FIRMNESS_RAMP of the plan, 1 in between (where the grip changes). With
the ramp at half the plan, w is a triangle, full at the middle: the firmness then adds the least
it can to any one step (2 / N of its size), which the max-jump metric and the servos care about;
a ramp of a quarter doubled that and made the anchored line's largest step 1.5-2x larger.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FIRMNESS_RAMP = 0.5  # fraction of the plan over which the firmer grip ramps in, and out at the end


def interpolation_times(steps: int) -> np.ndarray:
    """t_i = i / N for i = 0..N, shape (steps + 1,)."""
    return np.arange(steps + 1, dtype=np.float64) / steps


def latent_line(z_initial: npt.ArrayLike, z_target: npt.ArrayLike, steps: int) -> np.ndarray:
    """z_i = z_initial (1 - i/N) + z_target i/N, shape (steps + 1, latent_dim): Algorithm 1's path,
    which the optimiser starts from."""
    t = interpolation_times(steps)[:, None]
    return (1.0 - t) * np.asarray(z_initial) + t * np.asarray(z_target)


def firmness_weights(times: npt.ArrayLike) -> np.ndarray:
    """w(t) in [0, 1] at the times t in [0, 1]: 0 at both ends, 1 from FIRMNESS_RAMP to 1 - FIRMNESS_RAMP."""
    t = np.asarray(times, dtype=np.float64)
    return np.clip(np.minimum(t, 1.0 - t) / FIRMNESS_RAMP, 0.0, 1.0)


def faded(plain, firm, weight):
    """plain + weight (firm - plain): the firmer grip faded in by ``weight`` (0: plain, 1: firm).

    The one definition of the blend, for the plans (numpy arrays, the weight broadcast along the
    motors) and for the optimiser's decoder graphs (CasADi expressions of equal shapes), so the
    decoded postures the optimiser sees are the ones the plan is made of.
    """
    return plain + weight * (firm - plain)


def end_offsets_deg(
    plain_first_deg: npt.ArrayLike, plain_last_deg: npt.ArrayLike, initial_deg: npt.ArrayLike, target_deg: npt.ArrayLike,
    times: npt.ArrayLike,
) -> np.ndarray:
    """(1 - t) (initial - decoded first) + t (target - decoded last) at each time, (len(times), n_motors)."""
    t = np.asarray(times, dtype=np.float64)[:, None]
    start = np.asarray(initial_deg, dtype=np.float64) - np.asarray(plain_first_deg, dtype=np.float64)
    end = np.asarray(target_deg, dtype=np.float64) - np.asarray(plain_last_deg, dtype=np.float64)
    return (1.0 - t) * start + t * end


def anchored_positions_deg(
    plain_deg: npt.ArrayLike, firm_deg: npt.ArrayLike, initial_deg: npt.ArrayLike, target_deg: npt.ArrayLike
) -> np.ndarray:
    """Waypoints (N + 1, n_motors) from the path decoded at the object's label (plain) and at the
    offset label (firm): plain + w(t) (firm - plain) + the end residuals blended out."""
    plain = np.asarray(plain_deg, dtype=np.float64)
    firm = np.asarray(firm_deg, dtype=np.float64)
    t = interpolation_times(plain.shape[0] - 1)
    positions = faded(plain, firm, firmness_weights(t)[:, None]) + end_offsets_deg(plain[0], plain[-1], initial_deg, target_deg, t)
    # Exact ends, not within rounding: the first command is the posture the hand holds.
    positions[0], positions[-1] = initial_deg, target_deg
    return positions

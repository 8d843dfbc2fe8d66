"""Paper 000's regrasp protocol: for each training configuration, random pairs of its recorded
grasps (fixed seed). One definition for every benchmark and the report."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.data import GraspData
from planner.hands import Hand

PAIRS_PER_CONFIGURATION = 5
PAIR_SEED = 0


@dataclass(frozen=True)
class PaperPair:
    configuration_id: int
    row_initial: int  # row of grasps.npy
    row_target: int
    initial_deg: np.ndarray
    target_deg: np.ndarray
    initial_type: str
    target_type: str


def paper_pairs(
    hand: Hand, data: GraspData, per_configuration: int = PAIRS_PER_CONFIGURATION, seed: int = PAIR_SEED,
    configuration_ids: tuple[int, ...] | None = None,
) -> list[PaperPair]:
    """``configuration_ids``: whose recorded grasps to pair (None: the training configurations,
    paper 000's protocol)."""
    rng = np.random.default_rng(seed)
    pairs = []
    for configuration_id in hand.training_configuration_ids if configuration_ids is None else configuration_ids:
        rows = np.flatnonzero(data.configuration_ids == configuration_id)
        for _ in range(per_configuration):
            a, b = (int(r) for r in rng.choice(rows, size=2, replace=False))
            pairs.append(
                PaperPair(
                    configuration_id, a, b,
                    np.array(data.positions_deg[a]), np.array(data.positions_deg[b]),
                    hand.grasp_types[int(data.grasp_type_ids[a])], hand.grasp_types[int(data.grasp_type_ids[b])],
                )
            )
    return pairs


# The draw the fresh-posture benchmarks take their pairs from: never used to choose a setting.
FRESH_PAIR_SEED = 7


class FreshPostures:
    """Postures no process has seen: the pairs of a held-out draw, each posture moved by up to
    ``perturb_deg`` per motor anew at every call, as a robot's posture
    is never exactly a recorded grasp. ``next()`` gives (configuration id, initial, target)."""

    def __init__(
        self, hand: Hand, data: GraspData, perturb_deg: float = 1.0, seed: int = FRESH_PAIR_SEED, stream: int = 1,
        configuration_ids: tuple[int, ...] | None = None,
    ) -> None:
        """``stream``: which sequence of perturbations (two streams never give a posture twice,
        so neither finds the other's placements cached). ``configuration_ids``: paper_pairs'."""
        self._hand = hand
        self._pairs = paper_pairs(hand, data, seed=seed, configuration_ids=configuration_ids)
        self._rng = np.random.default_rng([seed, stream])
        self._perturb_deg = perturb_deg
        self._k = 0

    def next(self) -> tuple[int, np.ndarray, np.ndarray]:
        pair, initial, target = self._next_moved()
        return pair.configuration_id, initial, target

    def next_to_named(self) -> tuple[int, np.ndarray, str]:
        """The next pair as a robot sends it: its initial posture moved as ``next()`` moves it,
        its target by grasp type (a library grasp, placed once per process): (configuration id,
        initial, target grasp type)."""
        pair, initial, _ = self._next_moved()
        return pair.configuration_id, initial, pair.target_type

    def _next_moved(self) -> tuple[PaperPair, np.ndarray, np.ndarray]:
        """The next pair and its two postures, each moved anew."""
        pair = self._pairs[self._k % len(self._pairs)]
        self._k += 1
        moved = [moved_posture(self._hand, q, self._rng, self._perturb_deg) for q in (pair.initial_deg, pair.target_deg)]
        return pair, moved[0], moved[1]


def moved_posture(hand: Hand, posture_deg: np.ndarray, rng: np.random.Generator, perturb_deg: float) -> np.ndarray:
    """``posture_deg`` with every motor moved by up to ``perturb_deg`` (uniform, from ``rng``),
    within the limits or no further out than the recorded posture (recordings pass the limits by
    up to the hand's limit_tolerance_deg, which requests may too)."""
    moved = posture_deg + rng.uniform(-perturb_deg, perturb_deg, posture_deg.shape)
    return np.clip(moved, np.minimum(hand.lower_deg, posture_deg), np.maximum(hand.upper_deg, posture_deg))


def held_out_configuration_ids(hand: Hand) -> tuple[int, ...]:
    """The configurations no model trained on (objects the recorded placements do not hold)."""
    return tuple(sorted(set(hand.configurations) - set(hand.training_configuration_ids)))

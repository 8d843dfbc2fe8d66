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
    hand: Hand, data: GraspData, per_configuration: int = PAIRS_PER_CONFIGURATION, seed: int = PAIR_SEED
) -> list[PaperPair]:
    rng = np.random.default_rng(seed)
    pairs = []
    for configuration_id in hand.training_configuration_ids:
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

"""The recorded grasp data set: read from a directory given by flag or environment variable.

The data are never copied into the repository; what the service needs at run time (trained
synergy, grasp library) is derived by ``python -m planner.train`` and committed under models/.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.hands import REPO_ROOT, Hand
from planner.types import Condition, frozen_array

DATA_DIR_ENV = "REGRASP_DATA_DIR"


@dataclass(frozen=True)
class GraspData:
    positions_deg: np.ndarray  # shape (n, n_motors)
    configuration_ids: np.ndarray  # shape (n,), int
    grasp_type_ids: np.ndarray  # shape (n,), int
    sha256: str  # of the two files as read, so a trained model names the data it saw

    def __len__(self) -> int:
        return len(self.configuration_ids)

    def subset(self, mask: np.ndarray) -> "GraspData":
        return GraspData(
            frozen_array(self.positions_deg[mask]),
            self.configuration_ids[mask],
            self.grasp_type_ids[mask],
            self.sha256,
        )


def resolve_data_dir(hand_name: str, given: str | os.PathLike | None = None) -> Path:
    """The flag wins, then $REGRASP_DATA_DIR, then ../shared/data/<hand> beside the repo. The flag
    or the variable names either one hand's folder (grasps.npy in it) or the data root that holds
    a folder per hand (<root>/<hand>/grasps.npy), so one setting serves every hand."""
    candidates = [given, os.environ.get(DATA_DIR_ENV), REPO_ROOT.parent / "shared" / "data" / hand_name]
    for candidate in candidates:
        if candidate:
            path = Path(candidate)
            if (path / hand_name / "grasps.npy").is_file():
                return path / hand_name
            if (path / "grasps.npy").is_file():
                return path
            if candidate is not candidates[-1]:
                raise FileNotFoundError(f"no grasps.npy in {path} (from flag or ${DATA_DIR_ENV})")
    raise FileNotFoundError(
        f"recorded data for {hand_name!r} not found: pass --data DIR or set ${DATA_DIR_ENV}"
    )


def load_grasp_data(hand: Hand, data_dir: Path) -> GraspData:
    grasps_bytes = (data_dir / "grasps.npy").read_bytes()
    labels_bytes = (data_dir / "labels.npy").read_bytes()
    positions = np.load(data_dir / "grasps.npy")
    labels = np.load(data_dir / "labels.npy")
    if positions.ndim != 2 or positions.shape[1] != hand.n_motors:
        raise ValueError(f"{data_dir}/grasps.npy has shape {positions.shape}, want (n, {hand.n_motors})")
    if labels.shape != (positions.shape[0], 2):
        raise ValueError(f"{data_dir}/labels.npy has shape {labels.shape}, want ({positions.shape[0]}, 2)")
    digest = hashlib.sha256(grasps_bytes + labels_bytes).hexdigest()
    configuration_ids = labels[:, 0].astype(np.int64)
    grasp_type_ids = labels[:, 1].astype(np.int64)
    configuration_ids.setflags(write=False)
    grasp_type_ids.setflags(write=False)
    return GraspData(frozen_array(positions), configuration_ids, grasp_type_ids, digest)


def training_subset(hand: Hand, data: GraspData) -> GraspData:
    """The grasps paper 000 trains on: configurations marked in_training (330 for the iCub)."""
    return data.subset(np.isin(data.configuration_ids, hand.training_configuration_ids))


def conditions_of(hand: Hand, configuration_ids: np.ndarray) -> np.ndarray:
    """Condition vectors c for each grasp, shape (n, 1 + n_shapes)."""
    rows = [
        Condition(hand.configurations[int(i)].size_label, hand.configurations[int(i)].shape).vector(
            hand.shapes
        )
        for i in configuration_ids
    ]
    return np.array(rows, dtype=np.float64).reshape(len(rows), 1 + len(hand.shapes))

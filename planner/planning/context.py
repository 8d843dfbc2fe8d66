"""Everything loaded once per hand at start-up and shared (read-only) by concurrent requests."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, Hand, load_hand
from planner.library import GraspLibrary
from planner.synergy.exported import Synergy, load_synergy
from planner.errors import ModelNotFound
from planner.validate import Validator


@dataclass(frozen=True)
class HandContext:
    hand: Hand
    synergies: dict[str, Synergy]  # by model name ("cvae", "pca", ...), the CVAE first
    library: GraspLibrary
    models_dir: Path
    validator: Validator


# The order DescribeHand lists them in; "cvae" is required, the others are served when trained.
SYNERGY_NAMES = ("cvae", "vae", "ae", "pca", "gplvm_linear", "gplvm_mlp", "gplvm_rbf")


def load_context(
    hand_name: str,
    robots_dir: Path = DEFAULT_ROBOTS_DIR,
    models_dir: Path = DEFAULT_MODELS_DIR,
    validator_threads: int = 2,
) -> HandContext:
    """``validator_threads``: mujoco.rollout threads per validation (1 inside a server worker
    process, where the processes already use the cores)."""
    hand = load_hand(hand_name, robots_dir)
    synergies = {
        name: load_synergy(models_dir, hand.name, name)
        for name in SYNERGY_NAMES
        if name == "cvae" or (models_dir / hand.name / f"{name}.json").is_file()
    }
    library_path = models_dir / hand.name / "library.json"
    if not library_path.is_file():
        raise ModelNotFound(f"no grasp library {library_path}; run: python -m planner.train --hand {hand.name}")
    # Parse the kinematic model now, not inside the first request.
    _ = hand.kinematics
    validator = Validator(hand, workers=validator_threads)  # compiles every object's scene once
    return HandContext(hand, synergies, GraspLibrary.load(library_path), models_dir, validator)

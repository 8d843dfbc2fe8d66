"""Everything loaded once per hand at start-up and shared (read-only) by concurrent requests."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from planner.errors import InvalidRequest, ModelNotFound, quoted
from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, Hand, load_hand
from planner.kinematics.grasp_placement import use_recorded_placements
from planner.kinematics.recorded_placements import RecordedPlacements
from planner.library import GraspLibrary
from planner.synergy.exported import SYNERGY_NAMES, Synergy, load_synergy
from planner.validate.settings import ValidationSettings

if TYPE_CHECKING:
    from planner.validate import Validator

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class HandContext:
    hand: Hand
    synergies: dict[str, Synergy]  # by model name ("cvae", "pca", ...), the CVAE first
    library: GraspLibrary
    models_dir: Path
    validation_settings: ValidationSettings = ValidationSettings()
    validator_threads: int = 2  # mujoco.rollout threads per validation (see load_context)
    # the recorded training grasps' placements, the object placement's warm start (None: no
    # placements.json in the models)
    recorded_placements: RecordedPlacements | None = None
    _validator: Validator | None = field(default=None, init=False, repr=False)
    _validator_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    @property
    def validator(self) -> Validator:
        """The MuJoCo validator, built (every object's scene compiled) on the first validation.

        A process that never validates, such as the server's fast lane, never imports MuJoCo;
        the lock makes concurrent first validations build one validator, not one each.
        """
        if self._validator is None:
            with self._validator_lock:
                if self._validator is None:
                    from planner.validate import Validator

                    validator = Validator(self.hand, self.validation_settings, workers=self.validator_threads)
                    object.__setattr__(self, "_validator", validator)  # a cache, set once under the lock
        return self._validator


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
    placements_path = models_dir / hand.name / "placements.json"
    recorded = None
    if placements_path.is_file():
        recorded = RecordedPlacements.load(placements_path, hand.name, hand.n_motors, hand.configurations)
    else:
        log.warning("no %s: every object placement is searched from scratch; run: python -m planner.train --hand %s", placements_path, hand.name)
    use_recorded_placements(hand.kinematics, recorded)
    return HandContext(
        hand, synergies, GraspLibrary.load(library_path), models_dir, validator_threads=validator_threads, recorded_placements=recorded
    )


def placements_searched(ctx: HandContext) -> HandContext:
    """``ctx`` without its recorded placements, in this process: every object placement searched
    from scratch (the benches' comparison with the warm start)."""
    use_recorded_placements(ctx.hand.kinematics, None)
    return replace(ctx, recorded_placements=None)


@dataclass(frozen=True, eq=False)
class ServedHands:
    """The hands one server plans for, each with its own context; every request names its hand."""

    contexts: tuple[HandContext, ...]  # in the order given at start-up (server.py --hand ...)

    def __post_init__(self) -> None:
        if not self.contexts:
            raise ValueError("contexts: a server serves at least one hand")
        names = [c.hand.name for c in self.contexts]
        if len(set(names)) != len(names):
            raise ValueError(f"contexts: a hand served twice in {names}")

    @classmethod
    def of(cls, *contexts: HandContext) -> "ServedHands":
        return cls(tuple(contexts))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.hand.name for c in self.contexts)

    def get(self, name: str, field: str = "hand") -> HandContext:
        """The context of hand ``name``; InvalidRequest naming ``field`` and the served hands else."""
        for ctx in self.contexts:
            if ctx.hand.name == name:
                return ctx
        raise InvalidRequest(field, f"unknown hand {quoted(name)}; this server serves: {', '.join(self.names)}")


def load_hands(
    hand_names: tuple[str, ...],
    robots_dir: Path = DEFAULT_ROBOTS_DIR,
    models_dir: Path = DEFAULT_MODELS_DIR,
    validator_threads: int = 2,
) -> ServedHands:
    """Every named hand's context (load_context), duplicates dropped, order kept."""
    unique = tuple(dict.fromkeys(hand_names))
    return ServedHands(tuple(load_context(n, robots_dir, models_dir, validator_threads) for n in unique))

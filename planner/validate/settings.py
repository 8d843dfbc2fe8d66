"""Documented defaults of the validation protocol, and the object materials."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

# Directions (palm frame) along which the grip margin force is ramped. The palm frame is the
# world frame of the scene and gravity pulls along +z there (palm down), so +z is "pulled out
# of the hand", -z "pushed into the palm"; x runs along the fingers, y across the hand.
SIX_DIRECTIONS = ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, -1.0))

MAX_RUNS = 16  # more gives little over the seeded perturbations and costs linear time


@dataclass(frozen=True)
class ValidationSettings:
    """Protocol timings, success rule and perturbations (README.md, "Simulation").

    Phases of one run: the hand closes from a pre-shape (the first waypoint's abduction and
    opposition, every flexion motor open) onto the object frozen in place (close_s, then
    freeze_hold_s more at the first waypoint); the object
    is released and settles (settle_s, the first waypoint's window); each further waypoint is
    commanded for step_s; the last is then held for hold_s more (its window is step_s + hold_s).
    """

    timestep_s: float = 0.002  # as hand.xml; the prototype saw the same verdicts at 0.5-1 ms
    close_s: float = 0.4
    freeze_hold_s: float = 0.1
    # Released from the freeze, the object first settles with viscous damping on its free joint
    # (damped_settle_s), then without (settle_s). The frozen pose is only the kinematic estimate,
    # so the squeezing fingers' contacts are rarely antipodal there; let go at once, the preloaded
    # contacts fling the object away (0.4 m/s seen) before the servos can follow, which a hand
    # closing slowly on a real object never does. The damping lets it slide quasi-statically to
    # where the fingers balance, if there is such a place; the undamped part then checks it stays.
    damped_settle_s: float = 0.3
    settle_damping_n_s_per_m: float = 10.0
    settle_damping_nm_s_per_rad: float = 0.01
    settle_s: float = 0.3
    step_s: float = 0.3  # per waypoint, as the prototype's trajectories
    hold_s: float = 0.5
    # Success: the object never drifts further than this from its settled pose relative to the
    # palm. Regrasps move objects 12-20 mm legitimately (simulation_notes.md), so 10 mm is too
    # strict; 35 mm is about half the palm's width: past it the object is no longer in the hand.
    drift_bound_mm: float = 35.0
    # Grip margin: a force on the object's centre ramped from 0 to margin_max_force_n over
    # margin_ramp_s along each direction; the margin is the force when the object has slipped
    # margin_slip_mm from where the ramp began. A grasp that never slips scores the maximum.
    margin_slip_mm: float = 10.0
    margin_max_force_n: float = 10.0
    margin_ramp_s: float = 0.5
    margin_directions: tuple[tuple[float, float, float], ...] = SIX_DIRECTIONS
    # Seeded perturbations per run: initial position (normal, per axis), initial rotation
    # (normal angle about a random axis), mass and friction (uniform relative factors).
    position_sigma_mm: float = 1.0
    rotation_sigma_deg: float = 3.0
    mass_rel: float = 0.2
    friction_rel: float = 0.2
    # Pre-check: finger-object penetration deeper than this (mm) marks a step.
    precheck_penetration_mm: float = 20.0
    max_runs: int = MAX_RUNS


@dataclass(frozen=True)
class Material:
    density_kg_m3: float
    friction: float
    torsional_friction_m: float
    rolling_friction_m: float


def load_materials(path: Path) -> dict[str, Material]:
    """Materials by name from a hand folder's materials.toml."""
    with open(path, "rb") as f:
        table = tomllib.load(f)
    return {
        name: Material(
            float(v["density_kg_m3"]),
            float(v["friction"]),
            float(v["torsional_friction_m"]),
            float(v["rolling_friction_m"]),
        )
        for name, v in table.items()
    }

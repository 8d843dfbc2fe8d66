"""The object the validator simulates: the one named, or (opt-in, ValidationSettings.resize_object_to_grip)
resized to the grasp held, the previous calibration device kept for comparison.

The text below is why the resizing was made.

The recorded postures are where the real fingers stopped on the object, and they close 10-56 mm
tighter than the object in this rigid model (pads of silicone over tactile sensors, several
objects of foam, fingers whose distal joints give under load: none of it is rigid). Simulated
at its nominal size, the object sits with the held fingers sunk deep into it on one side and
barely touching on the other, and the servos push it out of the hand while it settles: of the
training grasps placed so that the opposing finger is not at least 2 mm inside the object at the
held posture, about one run in four held (report/measurements.md). So the simulation
narrows the object along the opposition axis to what the held fingers enclose plus a squeeze on
each side (the pads' and the object's compression), never below a fraction of it; its mass stays
the object's own. A regrasp must reach the object at its end too, so the wider of the two ends'
gaps counts. The same mismatch runs the other way too: a held grasp whose rigid fingers stop
less than the squeeze inside the object (the small box held across its 14 mm side, grasps that
stopped on the object's edge) touched it on the robot, so the object is widened to the held gap
plus the squeeze, up to a multiple of its width. Only the held grasp widens it: a plan whose last
posture opens the hand must not take a wider object with it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from planner.hands import Hand
from planner.kinematics.grasp_placement import held_gap_mm, opposition_width_mm
from planner.types import ObjectConfig
from planner.validate.settings import ValidationSettings

WIDTH_RESOLUTION_MM = 0.5  # widths are rounded to this, so nearby grasps share a compiled scene


@dataclass(frozen=True)
class GrippedObject:
    obj: ObjectConfig  # the object as simulated (its opposition dimension narrowed or widened)
    nominal_width_mm: float
    width_mm: float
    mass_factor: float  # the nominal volume over the simulated one: the simulated object keeps its mass


def gripped_object(
    obj: ObjectConfig,
    held_gap_mm: float,
    squeeze_mm: float,
    min_fraction: float,
    min_width_mm: float = 0.0,
    max_fraction: float = 1.0,
    last_gap_mm: float | None = None,
) -> GrippedObject:
    """``obj`` at the gap the fingers enclose (planner/kinematics/grasp_placement.held_gap_mm) plus
    ``squeeze_mm`` on each side: narrowed to the wider of the held and the last posture's gaps
    (``last_gap_mm``; None: the held alone), at least ``min_fraction`` of its width; widened to the
    held gap alone, at most ``max_fraction`` of its width; never below ``min_width_mm`` (what the
    simulation can hold)."""
    nominal = opposition_width_mm(obj)
    held_mm = held_gap_mm + 2.0 * squeeze_mm  # what the held grasp alone would squeeze
    if held_mm > nominal:  # the held fingers stop short of squeezing it: widened, by them alone
        wanted = max(nominal, min(held_mm, max_fraction * nominal))
    else:
        enclosed_mm = held_gap_mm if last_gap_mm is None else max(held_gap_mm, last_gap_mm)
        wanted = float(np.clip(enclosed_mm + 2.0 * squeeze_mm, min_fraction * nominal, nominal))
    width = max(min_width_mm, round(wanted / WIDTH_RESOLUTION_MM) * WIDTH_RESOLUTION_MM)
    if abs(width - nominal) < 0.5 * WIDTH_RESOLUTION_MM:
        return GrippedObject(obj, nominal, nominal, 1.0)
    f = width / nominal
    along_axis = obj.shape == "cylinder" and obj.opposition_along_axis
    g = list(obj.geometry_mm)
    g[1 if along_axis else 0] *= f  # the dimension opposition_width_mm reads
    # the volume scales with every extent the narrowed dimension sets: a ball's three, a cylinder's
    # section across (its diameter) two, a length or a box side one
    volume = f**3 if obj.shape == "ball" else f**2 if obj.shape == "cylinder" and not along_axis else f
    narrowed = dataclasses.replace(obj, geometry_mm=tuple(g), opposition_width_mm=width)
    return GrippedObject(narrowed, nominal, width, 1.0 / volume)


def object_as_gripped(
    hand: Hand, settings: ValidationSettings, obj: ObjectConfig, held_deg: np.ndarray, last_deg: np.ndarray | None = None
) -> GrippedObject:
    """The object the validator simulates and the optimiser plans around: ``obj`` itself, or with
    the opt-in resizing as the grasp held now (motors, deg) grips it. ``last_deg``: the plan's last
    posture, whose grasp must reach the object too (the wider of the two gaps narrows it)."""
    if not settings.resize_object_to_grip or not obj.geometry_mm:
        width = opposition_width_mm(obj) if obj.geometry_mm else 0.0
        return GrippedObject(obj, width, width, 1.0)
    gap_mm = held_gap_mm(hand.kinematics, hand.fingers.thumb, held_deg)
    last_gap_mm = None
    if last_deg is not None and settings.resize_by_both_ends:
        last_gap_mm = held_gap_mm(hand.kinematics, hand.fingers.thumb, last_deg)
    return gripped_object(
        obj,
        gap_mm,
        settings.resize_squeeze_mm,
        settings.resize_min_width_fraction,
        settings.min_object_dimension_mm,
        settings.resize_max_width_fraction,
        last_gap_mm,
    )

"""Pinocchio model + coal geometry of a hand: fingertips, Jacobians, distances (pinocchio/coal only here)."""

from planner.kinematics.model import Coupling, HandKinematics

__all__ = ["Coupling", "HandKinematics"]

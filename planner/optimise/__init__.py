"""The OPTIMISED planner: latent waypoints optimised with CasADi (decoder) + Pinocchio/coal
(fingertips, distances) + OSQP (SQP steps); CasADi's IPOPT as the reference solver.

Layout: config (weights, settings, report), decoder (cached CasADi Functions), terms (Pinocchio
and coal evaluated numerically), problem (build, evaluate, linearise into QP matrices: no
solver), sqp (the OSQP loop), reference (IPOPT), path (optimise_path).
"""

from planner.optimise.config import OptimisedPath, OptimiserSettings, OptimiserWeights, SolverReport
from planner.optimise.path import optimise_path

__all__ = ["OptimisedPath", "OptimiserSettings", "OptimiserWeights", "SolverReport", "optimise_path"]

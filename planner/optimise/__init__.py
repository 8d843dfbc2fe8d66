"""The OPTIMISED planner: latent waypoints optimised with CasADi (decoder) + Pinocchio/coal
(fingertips, distances) + OSQP (SQP steps); the same NLP written symbolically in CasADi and
solved by IPOPT as the reference (solver "ipopt").

Layout: config (settings; the weights and the report are in planner/types.py), decoder (cached CasADi Functions), problem (build,
evaluate with Pinocchio/coal, linearise into QP matrices: no solver), sqp (the OSQP loop),
symbolic (the NLP as a CasADi graph: kinematics from the Pinocchio tree, analytic distances,
IPOPT / sqpmethod), path (optimise_path).
"""

from planner.optimise.config import OptimisedPath, OptimiserSettings
from planner.optimise.path import optimise_path
from planner.types import OptimiserWeights, SolverReport

__all__ = ["OptimisedPath", "OptimiserSettings", "OptimiserWeights", "SolverReport", "optimise_path"]

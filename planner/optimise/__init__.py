"""The OPTIMISED planner: latent waypoints optimised with CasADi (the decoder; the kinematic rows
from the hand's Pinocchio model as one graph, compiled to C, every object shape by formula) +
OSQP (SQP steps); the same NLP written symbolically in CasADi and solved by IPOPT as the
reference (solver "ipopt").

Layout: config (settings; the weights and the report are in planner/types.py), decoder (cached
CasADi Functions), path_problem (the problem and its iterates as data), problem (build, evaluate,
linearise into QP matrices: no solver), sqp (the OSQP loop), symbolic (the NLP as a CasADi
graph: the kinematic rows both solvers use, IPOPT / sqpmethod), path (optimise_path). The
kinematics and distances as CasADi graphs are the hand's (planner/kinematics/symbolic.py,
distances.py), their compiled C planner/compiled.py's.
"""

from planner.optimise.config import OptimisedPath, OptimiserSettings
from planner.optimise.path import optimise_path
from planner.types import OptimiserWeights, SolverReport

__all__ = ["OptimisedPath", "OptimiserSettings", "OptimiserWeights", "SolverReport", "optimise_path"]

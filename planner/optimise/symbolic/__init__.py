"""A symbolic reference: the latent-waypoint NLP of problem.py written entirely in CasADi.

The previous reference handed IPOPT the Pinocchio/coal terms through a casadi.Callback with dense
Jacobians (1.5 GB at 10 steps, 13 GB at 20). Here the same objective is a CasADi graph end to end, so IPOPT
(or CasADi's sqpmethod) gets exact, sparse first and second derivatives and the solver can be
built once and reused across requests:

* Forward kinematics (``symbolic_kinematics``): generated from the hand's Pinocchio model tree,
  joint by joint (jointPlacements, parents, the revolute axis of JointModelRX/RY/RZ/
  RevoluteUnaligned; the iCub MJCF gives JointModelRZ only), through the affine coupling
  q = q_offset_rad + q_per_motor_rad_per_deg @ motors_deg, to the fingertip frames and the two
  end centres of every collision capsule (axis = the geometry's local z).
* Distances, each the signed distance coal computes (negative on overlap):

  ======================  ===========  ===================================================
  pair                    how          formula
  ======================  ===========  ===================================================
  capsule - capsule       analytic     segment-segment distance minus both radii (exact,
                                       also on overlap: coal uses the same formula)
  capsule - ball          analytic     point-segment distance minus both radii (exact)
  capsule - box           analytic     segment-box signed distance minus the radius: outside,
                                       the exact minimum over the segment of the (convex,
                                       piecewise quadratic) squared point-box distance;
                                       overlapping, the depth by separating axes (the 3 face
                                       normals and the 3 edge x segment axes: every facet of
                                       the Minkowski difference), which is what EPA converges to
  capsule - cylinder      analytic     segment-cylinder signed distance minus the radius:
                                       the best gap over candidate directions (the caps, the
                                       side, the rim at an end of the segment, the rim along
                                       it), the last a grid and Newton search on two half
                                       circles (the line-circle quartic has no closed form);
                                       exact to 6e-14 mm against a search over the sphere
  ======================  ===========  ===================================================

  sqrt is regularised by DISTANCE_EPS_M2 (a change below 1e-10 m) so that touching or crossing
  segments keep finite derivatives. Measured (tests/test_symbolic.py, recorded grasps and random
  postures, objects jittered about the grasp frame; 2% of the finger pairs and 20-55% of the
  finger-object pairs overlapping): FK 4e-17 m
  from Pinocchio; capsule-capsule and capsule-ball 1e-11 mm from coal; capsule-box 1e-11 mm from
  coal run to convergence (gjk/epa_tolerance 1e-12), up to 7e-4 mm from coal at its default 1e-6;
  capsule-cylinder within 1e-3 mm of coal at its default (coal's own error: tightened, its EPA
  missed by up to 45 mm).
* The NLP (``symbolic_nlp``): x = (Z, sigma), Z the interior latents waypoint-major as the SQP
  flattens them, sigma = s / slack_scale_deg2 the max-jump slack; f = problem.py's total cost
  divided by cost_scale; g = the interior postures (bounded by lower/upper_deg) and
  ||jump_i||^2 / slack_scale - sigma <= 0. Everything request-specific is the parameter vector
  (``nlp_parameters``): ends, conditions, fade and offsets, aperture targets (per fingertip, with
  a mask, so the opposing fingers may change between requests), thresholds, object poses and
  dimensions, grip limits and masks, weights, prior centre and scale, the two scales. One
  nlpsol per (hand, decoder, steps, pair set, object kind, fade or not, solver), cached. At the
  straight line the symbolic total equals problem.line.costs["total"] to 1e-15 (balls, no
  object), 3e-11 (boxes: coal's tolerance) and within 1e-9 (cylinders: the same formula).
* Derivatives: the decoder is a batched MX graph (DecoderFunctions.decode_graph: the values of the
  SQP's numpy batch), the per-waypoint
  kinematics and distances an SX function mapped over the waypoints, so memory grows with the
  steps only through the map (about 30-60 MB above the loaded process at 10 to 50 steps, 95 MB
  at 1000, against the callback reference's 1.5 GB at 10). IPOPT gets the exact Hessian assembled from the problem's
  block-tridiagonal structure (_hessian_function, equal to CasADi's own to 1e-12 and about half
  the time per iteration). sqpmethod: see SolverChoice.

Not here: sqpmethod with the structured Hessian (it takes CasADi's).

Modules, in the order they build on each other: planner/kinematics/symbolic.py (the FK graph),
planner/kinematics/distances.py (the signed distances and the object's parameters), residuals
(the rows), evaluation (the SQP's compiled rows), nlp (structure, layout, costs, Hessian, the NLP
cache), solve (the nlpsol choice and the solve).
"""

from planner.kinematics.distances import (
    ANALYTIC_SHAPES,
    SHAPE_BALL,
    SHAPE_BOX,
    SHAPE_CYLINDER,
    SHAPE_NONE,
    capsule_object_distance_m,
    object_dimensions_m,
    object_kind,
    pose_vector,
)
from planner.kinematics.symbolic import SymbolicKinematics, symbolic_kinematics
from planner.optimise.symbolic.nlp import (
    SymbolicNlp,
    clear_cache,
    distance_function,
    nlp_parameters,
    nlp_structure,
    symbolic_costs,
    symbolic_nlp,
)
from planner.optimise.symbolic.solve import NLPSOL_PLUGINS, SolverChoice, SymbolicResult, solve_symbolic, solver

__all__ = [
    "ANALYTIC_SHAPES",
    "NLPSOL_PLUGINS",
    "SHAPE_BALL",
    "SHAPE_BOX",
    "SHAPE_CYLINDER",
    "SHAPE_NONE",
    "SolverChoice",
    "SymbolicKinematics",
    "SymbolicNlp",
    "SymbolicResult",
    "capsule_object_distance_m",
    "clear_cache",
    "distance_function",
    "nlp_parameters",
    "nlp_structure",
    "object_dimensions_m",
    "object_kind",
    "pose_vector",
    "solve_symbolic",
    "solver",
    "symbolic_costs",
    "symbolic_kinematics",
    "symbolic_nlp",
]

"""In-process planning time, on library grasps (placed and cached after their first request), on
postures the process has never seen (held-out pairs, perturbed anew at every request), and from
such a posture to a grasp named by type (to-named: what a robot sends, its measured posture and
the grasp it wants; one fresh end to place, the library's target placed once).

    python -m planner.bench.speed [--repeats 300] [--steps 10] [--planners linear joint_linear optimised]
    python -m planner.bench.speed --placements [--repeats 300]

--placements times the object placement alone (grasp_placement.place_object, both ends of each
fresh pair, every posture new so never cached), overall and by the object's shape.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.bench.pairs import FRESH_PAIR_SEED, FreshPostures, held_out_configuration_ids
from planner.data import load_grasp_data, resolve_data_dir
from planner.kinematics.grasp_placement import place_object
from planner.kinematics.placement import shape_key
from planner.kinematics.recorded_placements import NEAR_DEG
from planner.planning import HandContext, load_context, placements_searched, plan_regrasp, start_compiling
from planner.types import ConfigurationRef, JointsGrasp, LibraryGrasp, PlannerKind, RegraspRequest

WARM_UP = 10  # requests of each kind before timing (the models' first calls, the decoder's graphs)


def _summary(times_ms: list[float]) -> str:
    t = np.array(times_ms)
    return f"n={t.size} p50={np.median(t):.3f} ms p95={np.percentile(t, 95):.3f} ms mean={t.mean():.3f} ms"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--data", default=None, help="recorded data directory (default: resolve_data_dir)")
    parser.add_argument("--perturb-deg", type=float, default=1.0, help="fresh postures: the largest move per motor")
    parser.add_argument("--planners", nargs="+", default=["linear", "joint_linear", "optimised"], choices=[p.value for p in PlannerKind])
    parser.add_argument("--placements", action="store_true", help="time the object placement alone on fresh postures instead")
    parser.add_argument(
        "--held-out-objects", action="store_true",
        help="fresh postures of the configurations outside the training set (objects no recorded placement holds)",
    )
    parser.add_argument(
        "--no-recorded-placements", action="store_true",
        help="search every object placement from scratch (not from the recorded grasps' placements)",
    )
    args = parser.parse_args(argv)
    ctx = load_context(args.hand)
    if args.no_recorded_placements:
        ctx = placements_searched(ctx)
    start_compiling(ctx)  # as the server's workers do at start-up: the compiled functions made (and built, where not cached)
    hand = ctx.hand
    data = load_grasp_data(hand, resolve_data_dir(hand.name, args.data))
    objects = held_out_configuration_ids(hand) if args.held_out_objects else None
    fresh = FreshPostures(hand, data, args.perturb_deg, configuration_ids=objects)
    if objects is not None:
        print(f"fresh and to-named pairs of the {len(objects)} held-out configurations {list(objects)}, not the training ones")
    if args.placements:
        return _placements(ctx, fresh, args.repeats)
    # other perturbations than fresh's, or its initial postures would be placed already
    to_named = FreshPostures(hand, data, args.perturb_deg, stream=2, configuration_ids=objects)
    library = [(c, a, b) for c in hand.training_configuration_ids for a, b in [ctx.library.grasp_types_for(c)[:2]]]
    print(f"{hand.name}, {args.steps} steps; library: {len(library)} library pairs, cycled; fresh: the pairs of draw "
          f"{FRESH_PAIR_SEED}, each posture moved by up to {args.perturb_deg:g} deg anew at every request; to-named: the same "
          "pairs' initial postures so moved, their targets by grasp type")
    for planner in (PlannerKind(p) for p in args.planners):
        for label in ("library", "fresh", "to-named"):
            times_ms = []
            for k in range(WARM_UP + args.repeats):
                if label == "library":
                    c, a, b = library[k % len(library)]
                    initial, target = LibraryGrasp(a), LibraryGrasp(b)
                elif label == "fresh":
                    c, q0, q1 = fresh.next()
                    initial, target = JointsGrasp(tuple(q0)), JointsGrasp(tuple(q1))
                else:
                    c, q0, target_type = to_named.next_to_named()
                    initial, target = JointsGrasp(tuple(q0)), LibraryGrasp(target_type)
                request = RegraspRequest(hand.name, initial, target, ConfigurationRef(c), planner, args.steps)
                started = time.perf_counter()
                plan_regrasp(request, ctx)
                if k >= WARM_UP:
                    times_ms.append((time.perf_counter() - started) * 1e3)
            print(f"{planner.name:<13} {label:<8} {_summary(times_ms)}")
    return 0


def _placements(ctx: HandContext, fresh: FreshPostures, repeats: int) -> int:
    """The placement of both ends of ``repeats`` fresh pairs (after WARM_UP pairs), by shape, and
    how many kept a recorded grasp's placement (recorded_placements.py)."""
    hand = ctx.hand
    by_shape: dict[str, list[float]] = {}
    kept = 0
    for k in range(WARM_UP + repeats):
        c, q0, q1 = fresh.next()
        obj = hand.configurations[c]
        for q in (q0, q1):
            started = time.perf_counter()
            placement = place_object(hand.kinematics, hand.fingers.thumb, obj, q, hand.preshape_deg(q))
            if k >= WARM_UP:
                by_shape.setdefault(obj.shape, []).append((time.perf_counter() - started) * 1e3)
                near = ctx.recorded_placements.near(shape_key(obj), q) if ctx.recorded_placements is not None else None
                kept += near is not None and placement.pose is near.pose
    print(f"{hand.name}: the object placement of both ends of {repeats} fresh pairs (draw {FRESH_PAIR_SEED}, each posture moved anew)")
    print(f"placement     all      {_summary([t for times in by_shape.values() for t in times])}")
    for shape, times in sorted(by_shape.items()):
        print(f"placement     {shape:<8} {_summary(times)}")
    source = "none: searched from scratch" if ctx.recorded_placements is None else f"{kept} of {2 * repeats}"
    print(f"kept a recorded grasp's placement (within {NEAR_DEG:g} deg of it, in contact): {source}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

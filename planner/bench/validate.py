"""Validator benchmark and baselines (prints numbers).

    python -m planner.bench.validate [--quick] [--data DIR]

1. time of one validation of 10 steps x 3 runs (workers 1 and 2);
2. concurrency: 4 validations submitted at once from 4 Python threads, workers 1 vs 2,
   against the same 4 run one after another;
3. static hold rate of the recorded grasps of the 12 training configurations (each held as a
   two-waypoint trajectory of the same posture: 0.6 s settle + 0.3 s + 0.5 s hold, 1 run, seed 0),
   per grasp type, and on the prototype's subset (pinches, tripods, lateral on balls 1-3 and
   cylinders 6-7);
4. paper 000's protocol: for each training configuration 5 random pairs of its recorded grasps
   (fixed seed), 10 steps, 3 runs: held-run rate and median grip margin for LINEAR with
   size_offset 0 and -0.5 and JOINT_LINEAR, planned in-process from the JointsGrasp postures.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from planner.data import GraspData, load_grasp_data, resolve_data_dir, training_subset
from planner.bench.pairs import PAIR_SEED, paper_pairs
from planner.hands import Hand
from planner.planning import HandContext, load_context, plan_regrasp
from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest
from planner.validate import Validator

PROTOTYPE_TYPES = ("tripod", "palmar_pinch", "tip_pinch", "lateral")
PROTOTYPE_CONFIGURATIONS = (1, 2, 3, 6, 7)



def timing_trajectory(hand: Hand, data: GraspData) -> tuple[int, np.ndarray]:
    """Medium ball, tripod -> palmar pinch, 10 steps in joint space."""
    rows = [np.flatnonzero((data.configuration_ids == 2) & (data.grasp_type_ids == t))[0] for t in (1, 2)]
    return 2, np.linspace(data.positions_deg[rows[0]], data.positions_deg[rows[1]], 11)


def bench_timing(hand: Hand, data: GraspData, repeats: int) -> None:
    config, waypoints = timing_trajectory(hand, data)
    obj = hand.configurations[config]
    for workers in (1, 2):
        validator = Validator(hand, workers=workers)
        validator.validate(obj, waypoints)  # warm-up
        times = [validator.validate(obj, waypoints, seed=k).sim_ms for k in range(repeats)]
        print(f"validation 10 steps x 3 runs, workers={workers}: median {np.median(times):.1f} ms, min {min(times):.1f} ms (n={repeats})")


def bench_concurrency(hand: Hand, data: GraspData, n_requests: int = 4) -> None:
    config, waypoints = timing_trajectory(hand, data)
    obj = hand.configurations[config]
    for workers in (1, 2):
        validator = Validator(hand, workers=workers)
        validator.validate(obj, waypoints)
        started = time.perf_counter()
        for k in range(n_requests):
            validator.validate(obj, waypoints, seed=k)
        serial_ms = (time.perf_counter() - started) * 1e3
        with ThreadPoolExecutor(n_requests) as pool:
            started = time.perf_counter()
            list(pool.map(lambda k: validator.validate(obj, waypoints, seed=k), range(n_requests)))
            concurrent_ms = (time.perf_counter() - started) * 1e3
        print(
            f"{n_requests} validations, workers={workers}: one after another {serial_ms:.0f} ms, "
            f"from {n_requests} threads at once {concurrent_ms:.0f} ms"
        )


def bench_static(hand: Hand, data: GraspData, validator: Validator, stride: int) -> None:
    train = training_subset(hand, data)
    held: dict[str, list[bool]] = defaultdict(list)
    prototype: list[bool] = []
    reasons: dict[str, int] = defaultdict(int)
    for i in range(0, len(train), stride):
        config = int(train.configuration_ids[i])
        grasp_type = hand.grasp_types[int(train.grasp_type_ids[i])]
        posture = train.positions_deg[i]
        report = validator.validate(hand.configurations[config], np.stack([posture, posture]), runs=1, seed=0)
        held[grasp_type].append(report.success)
        if config in PROTOTYPE_CONFIGURATIONS and grasp_type in PROTOTYPE_TYPES:
            prototype.append(report.success)
        if not report.success:
            reasons[report.failure_reason.split(":")[0]] += 1
    print("static hold rate (1 s), training configurations:")
    for grasp_type, results in sorted(held.items()):
        print(f"  {grasp_type:<20} {np.mean(results):6.1%}  ({sum(results)}/{len(results)})")
    everything = [r for results in held.values() for r in results]
    print(f"  {'all':<20} {np.mean(everything):6.1%}  ({sum(everything)}/{len(everything)})")
    if prototype:
        print(f"  prototype subset     {np.mean(prototype):6.1%}  ({sum(prototype)}/{len(prototype)})")
    print("  failures: " + ", ".join(f"{k} x{n}" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1])))


def bench_pairs(ctx: HandContext, data: GraspData, per_configuration: int, runs: int) -> None:
    validator = ctx.validator
    pairs = paper_pairs(validator.hand, data, per_configuration, PAIR_SEED)
    variants = (("LINEAR size_offset 0", PlannerKind.LINEAR, 0.0), ("LINEAR size_offset -0.5", PlannerKind.LINEAR, -0.5), ("JOINT_LINEAR", PlannerKind.JOINT_LINEAR, 0.0))
    print(f"paper-protocol pairs: {len(pairs)} pairs x {runs} runs, 10 steps (pair seed {PAIR_SEED})")
    for label, planner, offset in variants:
        held_runs = total_runs = all_held = 0
        margins = []
        for k, pair in enumerate(pairs):
            request = RegraspRequest(
                validator.hand.name,
                JointsGrasp(tuple(pair.initial_deg)),
                JointsGrasp(tuple(pair.target_deg)),
                ConfigurationRef(pair.configuration_id),
                planner,
                10,
                offset,
            )
            plan = plan_regrasp(request, ctx)
            report = validator.validate(plan.object, plan.positions_deg, runs=runs, seed=k)
            held_runs += report.held_runs
            total_runs += report.runs
            all_held += report.success
            margins.extend(r.grip_margin_n for r in report.run_reports)
        print(
            f"  {label:<24} held runs {held_runs}/{total_runs} = {held_runs / total_runs:.1%}; "
            f"trajectories held in every run {all_held}/{len(pairs)}; median grip margin {np.median(margins):.2f} N "
            f"(over all runs, dropped = 0)"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None, help="recorded data directory (default: resolve_data_dir)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, every 10th grasp, 1 pair per configuration")
    args = parser.parse_args(argv)
    ctx = load_context(args.hand)
    hand = ctx.hand
    data = load_grasp_data(hand, resolve_data_dir(hand.name, args.data))
    validator = ctx.validator  # 2 rollout threads, as built by load_context
    bench_timing(hand, data, 5 if args.quick else 20)
    bench_concurrency(hand, data)
    bench_static(hand, data, validator, 10 if args.quick else 1)
    bench_pairs(ctx, data, 1 if args.quick else 5, 3)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

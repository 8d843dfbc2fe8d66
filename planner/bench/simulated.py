"""SIMULATED's throughput and speed (prints numbers).

    python -m planner.bench.simulated [--hand icub] [--pairs 10] [--pair-seed 7] [--repeats 3]

1. rollout throughput side by side, on the same model, batch, controls and thread count (the
   validator's 2): plain mujoco.rollout; Validator.continued (the search's batched call: the
   schedules, the persistent pool, the states joined to the settled start); the same with the
   search's chunks (failed runs stopped); steps per second of each, and the planner's share of
   plain rollout's;
2. whole searches on postures the process never saw (FreshPostures: a held-out draw, each
   posture moved by up to 1 deg): plan time p50 / p95 without validation, the simulated steps
   per second of the search as a whole (its rollouts, the outcome rule and the sampling
   included) against plain rollout's.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from planner.bench.pairs import FRESH_PAIR_SEED, FreshPostures
from planner.data import load_grasp_data, resolve_data_dir
from planner.planning import load_context, plan_regrasp
from planner.planning.spec import regrasp_validation
from planner.search.config import CANDIDATES, FIRST_SCENE_RUN, SCENES, SEARCH_HOLD_S, TIMESTEP_S
from planner.search.paths import joint_path
from planner.search.simulated import CHUNK_S
from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest, uniform_times_s


def bench_throughput(ctx, repeats: int) -> float:
    """Steps per second of plain rollout on a search iteration's batch (the medium ball, tripod ->
    palmar pinch, the default knobs' batch: 16 candidates x 3 scenes at the planning step); returns plain rollout's."""
    validator, hand = ctx.validator, ctx.hand
    obj = hand.configurations[2]
    tripod = ctx.library.lookup(2, "tripod", "x").positions_deg
    pinch = ctx.library.lookup(2, "palmar_pinch", "x").positions_deg
    times = uniform_times_s(11, validator.settings.step_s)
    settings = replace(validator.settings, timestep_s=TIMESTEP_S[0], hold_s=SEARCH_HOLD_S)
    spec = regrasp_validation(obj, np.linspace(tripod, pinch, 11), times, tripod, SCENES[0], 0)
    start = validator.settled_start(spec, range(FIRST_SCENE_RUN, FIRST_SCENE_RUN + SCENES[0]), settings)
    path = joint_path(hand, tripod, pinch, 10)
    rng = np.random.default_rng(0)
    plans = [path.positions(path.sigma0 * rng.standard_normal(path.dim))[0] for _ in range(CANDIDATES[0])]
    batch = validator.candidate_batch(start, settings, tripod, plans, times)  # the rows continued() rolls out
    models, states0, control = batch.models, batch.states0, batch.control
    steps = control.shape[0] * control.shape[1]
    chunk = round(CHUNK_S / settings.timestep_s)
    timings: dict[str, list[float]] = {"plain mujoco.rollout": [], "Validator.continued": [], "continued, failed runs stopped": []}
    for _ in range(repeats):
        began = time.perf_counter()
        validator.plain_rollout(models, states0, control)
        timings["plain mujoco.rollout"].append(time.perf_counter() - began)
        began = time.perf_counter()
        validator.continued(start, settings, tripod, plans, times)
        timings["Validator.continued"].append(time.perf_counter() - began)
        began = time.perf_counter()
        validator.continued(start, settings, tripod, plans, times, chunk_steps=chunk)
        timings["continued, failed runs stopped"].append(time.perf_counter() - began)
    plain = steps / np.median(timings["plain mujoco.rollout"])
    print(f"rollout throughput, {len(models)} rows x {control.shape[1]} steps at {settings.timestep_s * 1e3:g} ms, {validator.workers} threads, median of {repeats}:")
    for label, seconds in timings.items():
        rate = steps / np.median(seconds)
        print(f"  {label:<32} {np.median(seconds) * 1e3:7.0f} ms  {rate:9.0f} steps/s  {rate / plain:6.1%} of plain rollout (the stopped runs' steps counted as simulated)")
    return plain


def bench_searches(ctx, n_pairs: int, plain_steps_per_s: float, pair_seed: int) -> None:
    data = load_grasp_data(ctx.hand, resolve_data_dir(ctx.hand.name))
    fresh = FreshPostures(ctx.hand, data, seed=pair_seed)
    plan_ms, rates, held, scenes = [], [], 0, 0
    for k in range(n_pairs):
        configuration, initial, target = fresh.next()
        request = RegraspRequest(
            ctx.hand.name, JointsGrasp(tuple(initial)), JointsGrasp(tuple(target)), ConfigurationRef(configuration), PlannerKind.SIMULATED, seed=k,
        )
        plan = plan_regrasp(request, ctx)
        plan_ms.append(plan.plan_ms)
        s = plan.search
        rates.append(s.simulated_s / s.timestep_s / (s.search_ms / 1e3))
        held += s.held_scenes
        scenes += s.scenes
    print(
        f"SIMULATED (default knobs, no validation) on {n_pairs} postures never seen (draw {pair_seed}, +-1 deg): plan p50 "
        f"{np.percentile(plan_ms, 50):.0f} ms, p95 {np.percentile(plan_ms, 95):.0f} ms; the search simulates "
        f"{np.median(rates):.0f} steps/s (median), {np.median(rates) / plain_steps_per_s:.1%} of plain rollout's, settles, "
        f"sampling and the rule included; held {held}/{scenes} of its own scenes"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--pairs", type=int, default=10)
    parser.add_argument("--pair-seed", type=int, default=FRESH_PAIR_SEED)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    ctx = load_context(args.hand)
    plain = bench_throughput(ctx, args.repeats)
    bench_searches(ctx, args.pairs, plain, args.pair_seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Validator benchmark and calibration (prints numbers).

    python -m planner.bench.validate [--quick] [--data DIR] [--resize-objects] [--cross-size]

1. time of one validation of 10 steps x 3 runs with the final hold (workers 1 and 2);
2. concurrency: 4 validations submitted at once from 4 Python threads, workers 1 vs 2,
   against the same 4 run one after another;
3. calibration on the 330 recorded training grasps (real grasps that held on the robot), each
   held (current = the grasp, one waypoint: the same posture), 3 runs, strict rule: held runs,
   per grasp type, failures by rule; the same grasps opened (every flexion motor to its open
   limit, thumb opposition to its lower limit) and opened 20 deg on every flexion motor: dropped;
4. time step: the static verdicts at 2 ms and 1 ms, run by run; runs with mixed outcomes;
   cross-size: recorded grasps held still on every other object of their shape class (the verdict
   must see the size: grasps whose fingers enclose more than the object drop it);
5. paper 000's protocol from the real start: for each training configuration 5 random pairs of
   its recorded grasps (fixed seed), 10 steps, 3 runs, the hand holding the initial grasp:
   held runs, trajectories with mixed outcomes and the median grip margin, for LINEAR with
   size_offset 0 and -0.5, JOINT_LINEAR, OPTIMISED (-0.5, the default, and 0) and OPTIMISED with
   repair (planner/planning/repair.py), SIMULATED searching the synergy path and the joint line
   (with its search's own estimate beside the validation); first, as their ceiling, the pairs' two recorded grasps
   each held still, and per planner how many of the runs whose two ends hold it holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter, defaultdict
from pathlib import Path
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from planner.data import GraspData, load_grasp_data, resolve_data_dir, training_subset
from planner.bench.evaluate import RegraspTask, Variant, map_tasks, run_regrasp_task
from planner.bench.pairs import FRESH_PAIR_SEED, PAIR_SEED, FreshPostures, moved_posture, paper_pairs
from planner.hands import DEFAULT_MODELS_DIR, Hand
from planner.kinematics.grasp_placement import start_overlap_mm
from planner.planning import HandContext, load_context, placements_searched, plan_regrasp
from planner.types import ConfigurationRef, JointsGrasp, ObjectConfig, PlannerKind, RegraspRequest, ValidationSpec
from planner.validate import Validator

PROTOTYPE_TYPES = ("tripod", "palmar_pinch", "tip_pinch", "lateral")
PROTOTYPE_CONFIGURATIONS = (1, 2, 3, 6, 7)
STATIC_PERTURBATION_SEED = 11  # --perturb-deg's default draw: never used to choose a setting



def _spec(
    validator: Validator, obj: ObjectConfig, waypoints: np.ndarray, seed: int = 0, runs: int = 3, current_deg: np.ndarray | None = None
) -> ValidationSpec:
    """The waypoints at the validator's default step, from ``current_deg`` (None: waypoint 0)."""
    return ValidationSpec.of(obj, waypoints, runs, seed, validator.settings.step_s, current_deg)


def timing_trajectory(hand: Hand, data: GraspData) -> tuple[int, np.ndarray]:
    """Medium ball, tripod -> palmar pinch, 10 steps in joint space."""
    rows = [np.flatnonzero((data.configuration_ids == 2) & (data.grasp_type_ids == t))[0] for t in (1, 2)]
    return 2, np.linspace(data.positions_deg[rows[0]], data.positions_deg[rows[1]], 11)


def bench_timing(hand: Hand, data: GraspData, repeats: int) -> None:
    config, waypoints = timing_trajectory(hand, data)
    obj = hand.configurations[config]
    for workers in (1, 2):
        validator = Validator(hand, workers=workers)
        validator.validate(_spec(validator, obj, waypoints))  # warm-up
        times = [validator.validate(_spec(validator, obj, waypoints, k)).sim_ms for k in range(repeats)]
        print(f"validation 10 steps x 3 runs, workers={workers}: median {np.median(times):.1f} ms, min {min(times):.1f} ms (n={repeats})")


def bench_fresh_timing(ctx: HandContext, data: GraspData, n_pairs: int = 60) -> None:
    """One validation of 10 steps x 3 runs on postures the process has never seen (FreshPostures:
    the pairs of a held-out draw, each posture moved by up to 1 deg; 60: every pair of the draw),
    the joint-space line between them; sim_ms split by plans that held every run and plans that
    failed (a validation stops once every run has failed)."""
    hand = ctx.hand
    fresh = FreshPostures(hand, data)
    held_ms, failed_ms = [], []
    for k in range(n_pairs):
        configuration, initial, target = fresh.next()
        request = RegraspRequest(
            hand.name, JointsGrasp(tuple(initial)), JointsGrasp(tuple(target)), ConfigurationRef(configuration),
            PlannerKind.JOINT_LINEAR, 10, validate=True, runs=3, seed=k,
        )
        report = plan_regrasp(request, ctx).validation
        (held_ms if report.success else failed_ms).append(report.sim_ms)
    every = held_ms + failed_ms
    print(
        f"validation of 10 steps x 3 runs on fresh postures ({len(every)} pairs of draw {FRESH_PAIR_SEED}, each posture moved "
        f"by up to 1 deg): p50 {np.percentile(every, 50):.0f} ms, p90 {np.percentile(every, 90):.0f} ms; plans that held "
        + (f"({len(held_ms)}) p50 {np.percentile(held_ms, 50):.0f} ms" if held_ms else "(0)")
        + ", plans that failed "
        + (f"({len(failed_ms)}) p50 {np.percentile(failed_ms, 50):.0f} ms" if failed_ms else "(0)")
    )


def bench_concurrency(hand: Hand, data: GraspData, n_requests: int = 4) -> None:
    config, waypoints = timing_trajectory(hand, data)
    obj = hand.configurations[config]
    for workers in (1, 2):
        validator = Validator(hand, workers=workers)
        validator.validate(_spec(validator, obj, waypoints))
        started = time.perf_counter()
        for k in range(n_requests):
            validator.validate(_spec(validator, obj, waypoints, k))
        serial_ms = (time.perf_counter() - started) * 1e3
        with ThreadPoolExecutor(n_requests) as pool:
            started = time.perf_counter()
            list(pool.map(lambda k: validator.validate(_spec(validator, obj, waypoints, k)), range(n_requests)))
            concurrent_ms = (time.perf_counter() - started) * 1e3
        print(
            f"{n_requests} validations, workers={workers}: one after another {serial_ms:.0f} ms, "
            f"from {n_requests} threads at once {concurrent_ms:.0f} ms"
        )


def opened_deg(hand: Hand, posture_deg: np.ndarray, by_deg: float | None) -> np.ndarray:
    """``posture_deg`` with every flexion motor opened by ``by_deg`` (None: to its open limit, and
    the thumb's opposition to its lower limit too), never past the lower limits."""
    opened = np.array(posture_deg, dtype=np.float64)
    for k, motor in enumerate(hand.motors):
        if motor.role == "flexion" or (by_deg is None and motor.role == "opposition"):
            opened[k] = motor.min_deg if by_deg is None else max(motor.min_deg, opened[k] - by_deg)
    return opened


def static_reports(
    hand: Hand, data: GraspData, validator: Validator, stride: int, opened_by: float | None | str = "held", perturb_deg: float = 0.0,
    perturb_seed: int = STATIC_PERTURBATION_SEED,
):
    """(grasp type, report) per recorded training grasp: the hand holds it (current), then keeps
    it ("held") or opens at once to ``opened_by`` (None: fully open). ``perturb_deg``: each grasp
    first moved by up to that much per motor (draw ``perturb_seed``), as a robot's posture never
    is a recorded grasp."""
    train = training_subset(hand, data)
    rng = np.random.default_rng(perturb_seed)
    out = []
    for i in range(0, len(train), stride):
        posture = np.array(train.positions_deg[i])
        if perturb_deg:
            posture = moved_posture(hand, posture, rng, perturb_deg)
        waypoint = posture if opened_by == "held" else opened_deg(hand, posture, opened_by)
        obj = hand.configurations[int(train.configuration_ids[i])]
        report = validator.validate(_spec(validator, obj, waypoint[None], i, 3, posture))
        out.append((hand.grasp_types[int(train.grasp_type_ids[i])], report))
    return out


def _held_runs(reports) -> tuple[int, int]:
    return sum(r.held_runs for _, r in reports), sum(r.runs for _, r in reports)


def bench_static(
    hand: Hand, data: GraspData, validator: Validator, stride: int, perturb_deg: float = 0.0, perturb_seed: int = STATIC_PERTURBATION_SEED
) -> list:
    reports = static_reports(hand, data, validator, stride, perturb_deg=perturb_deg, perturb_seed=perturb_seed)
    by_type: dict[str, list] = defaultdict(list)
    rules: dict[str, int] = defaultdict(int)
    for grasp_type, report in reports:
        by_type[grasp_type].append(report)
        for run in report.run_reports:
            if not run.held:
                rules[run.failed_rule] += 1
    held, total = _held_runs(reports)
    moved = f", each moved by up to {perturb_deg:g} deg (draw {perturb_seed})" if perturb_deg else ""
    print(f"static hold of the recorded training grasps{moved}, strict rule, 3 runs each: held runs {held}/{total} = {held / total:.1%} (goal >= 95%)")
    for grasp_type, group in sorted(by_type.items()):
        h = sum(r.held_runs for r in group)
        t = sum(r.runs for r in group)
        print(f"  {grasp_type:<20} {h / t:6.1%}  ({h}/{t})")
    print("  failed runs by rule: " + ", ".join(f"{k} {n}" for k, n in sorted(rules.items(), key=lambda kv: -kv[1])))
    mixed = sum(0 < r.held_runs < r.runs for _, r in reports)
    print(f"  grasps with mixed outcomes over their runs: {mixed}/{len(reports)} = {mixed / len(reports):.1%}")
    inside = starts_inside(hand, data, validator, stride)
    for label, by in (("opened fully (flexion open, opposition lower limit)", None), ("opened 20 deg on every flexion motor", 20.0)):
        opened = static_reports(hand, data, validator, stride, by)
        held, total = _held_runs(opened)
        print(f"  {label}: dropped {total - held}/{total} = {(total - held) / total:.1%} of runs, "
              f"{sum(r.held_runs for (_, r), deep in zip(opened, inside) if deep)} of the {held} held of grasps that start inside")
    kept = sum(r.held_runs for (_, r), deep in zip(reports, inside) if deep)
    print(f"  grasps whose object starts over {START_INSIDE_MM:g} mm inside the hand at the pre-shape (where the simulation "
          f"begins): {int(np.sum(inside))}/{len(inside)}, holding {kept}/{3 * int(np.sum(inside))} runs")
    return reports


# How deep the hand at the pre-shape may overlap the placed object before a grasp counts as
# starting inside it (a quarter of the placement's contact tolerance: coal's depths are exact to
# well under that, and the refinement's own allowance is 0.5 mm)
START_INSIDE_MM = 0.5


def starts_inside(hand: Hand, data: GraspData, validator: Validator, stride: int) -> np.ndarray:
    """Per training grasp of static_reports (the same order): whether the simulation starts with
    the object over START_INSIDE_MM inside the hand (grasp_placement.start_overlap_mm, the object
    as the validator simulates it)."""
    train = training_subset(hand, data)
    out = []
    for i in range(0, len(train), stride):
        posture = train.positions_deg[i]
        obj = validator.gripped(hand.configurations[int(train.configuration_ids[i])], posture).obj
        out.append(start_overlap_mm(hand.kinematics, hand.fingers.thumb, obj, posture, hand.preshape_deg(posture)) > START_INSIDE_MM)
    return np.array(out, dtype=bool)


def bench_timestep(hand: Hand, data: GraspData, validator: Validator, stride: int) -> None:
    """The same static validations at the shipped time step and at half of it, run by run."""
    fine = Validator(hand, dataclasses.replace(validator.settings, timestep_s=validator.settings.timestep_s / 2))
    coarse_reports = static_reports(hand, data, validator, stride)
    fine_reports = static_reports(hand, data, fine, stride)
    same = total = 0
    for (_, a), (_, b) in zip(coarse_reports, fine_reports):
        for ra, rb in zip(a.run_reports, b.run_reports):
            same += ra.held == rb.held
            total += 1
    print(
        f"verdicts at {validator.settings.timestep_s * 1e3:g} ms and {fine.settings.timestep_s * 1e3:g} ms agree on "
        f"{same}/{total} = {same / total:.1%} of runs (one recorded grasp in {stride}; goal >= 97%)"
    )


# How far a pad gives under a squeeze, mm: MuJoCo's contact softness (solimp width 1 mm) and the
# capsules' round ends. A grasp whose unobstructed fingers enclose more than the object plus this
# on each side cannot squeeze it.
PAD_GIVE_MM = 1.0


def shape_class(obj) -> tuple:
    """Configurations that are the same kind of object held the same way: a ball, a cylinder held
    across (side) or along (top), a box."""
    return (obj.shape, obj.opposition_along_axis)


def bench_cross_size(hand: Hand, data: GraspData, validator: Validator, grasps: int = 8, runs: int = 3) -> list:
    """Recorded grasps held still on their own object and on every other configuration of the
    same shape class (the grasps of A simulated on B, 3 runs each): the verdict must see the size.
    Each row also counts the grasps whose fingers, unobstructed, enclose more than B plus the
    pads' give on each side (held_gap_mm): those cannot squeeze B and must drop it. Returns the
    rows (A, B, held, total, open held, open total)."""
    from planner.kinematics.grasp_placement import held_gap_mm

    configurations = sorted(set(int(c) for c in data.configuration_ids))
    rows_of = {c: np.flatnonzero(data.configuration_ids == c) for c in configurations}
    picked = {c: r[np.linspace(0, len(r) - 1, min(grasps, len(r))).round().astype(int)] for c, r in rows_of.items()}
    table = []
    print(f"cross-size: {grasps} recorded grasps of A held still on B ({runs} runs each); 'open': the grasps whose "
          f"unobstructed fingers enclose more than B + {PAD_GIVE_MM:g} mm a side (must drop)")
    for a in configurations:
        for b in configurations:
            obj_a, obj_b = hand.configurations[a], hand.configurations[b]
            if shape_class(obj_a) != shape_class(obj_b):
                continue
            held = total = open_held = open_total = 0
            gaps = []
            for row in picked[a]:
                posture = data.positions_deg[row]
                gap = held_gap_mm(hand.kinematics, hand.fingers.thumb, posture)
                gaps.append(gap)
                report = validator.validate(_spec(validator, obj_b, posture[None], int(row), runs, posture))
                held += report.held_runs
                total += report.runs
                if gap > obj_b.opposition_width_mm + 2.0 * PAD_GIVE_MM:
                    open_held += report.held_runs
                    open_total += report.runs
            table.append((a, b, held, total, open_held, open_total))
            print(f"  {obj_a.name:<38} on {obj_b.name:<38} ({obj_a.opposition_width_mm:>4.0f} -> {obj_b.opposition_width_mm:>4.0f} mm) "
                  f"held {held:>2}/{total}; median gap {np.median(gaps):5.1f} mm; open grasps {open_total // runs}, held {open_held}/{open_total}")
    own = [r for r in table if r[0] == r[1]]
    other = [r for r in table if r[0] != r[1]]
    open_held, open_total = sum(r[4] for r in other), sum(r[5] for r in other)
    print(f"  on their own objects: held {sum(r[2] for r in own)}/{sum(r[3] for r in own)}; on other same-shape objects: "
          f"held {sum(r[2] for r in other)}/{sum(r[3] for r in other)}; open-fingered grasps on another object: dropped "
          f"{open_total - open_held}/{open_total} = {(open_total - open_held) / max(open_total, 1):.1%} (goal >= 90%); the rest held "
          f"{sum(r[2] - r[4] for r in other)}/{sum(r[3] - r[5] for r in other)}")
    return table


def bench_pair_ends(validator: Validator, pairs, runs: int) -> np.ndarray:
    """About the ceiling of any anchored plan: each pair's two recorded grasps held still
    (current = the grasp, one waypoint: the same posture), run by run with the pair's seed. A
    plan starts by holding its initial grasp, so it cannot hold where that grasp drops the
    object, and it ends holding the target. With the opt-in resizing not exact: held still, each
    grasp sizes the object alone (planner/validate/gripped.py), where a regrasp sizes it by the
    wider of its two ends; on the named object (the default) the same object either way.
    Returns (pairs, runs): True where both ends held in that run."""
    both = np.zeros((len(pairs), runs), dtype=bool)
    initial = target = 0
    for k, pair in enumerate(pairs):
        obj = validator.hand.configurations[pair.configuration_id]
        start = validator.validate(_spec(validator, obj, pair.initial_deg[None], k, runs, pair.initial_deg))
        end = validator.validate(_spec(validator, obj, pair.target_deg[None], k, runs, pair.target_deg))
        initial += start.held_runs
        target += end.held_runs
        both[k] = [a.held and b.held for a, b in zip(start.run_reports, end.run_reports)]
    total = both.size
    print(
        f"  {'the two ends kept still':<24} initial grasp held {initial}/{total} = {initial / total:.1%}, target "
        f"{target}/{total} = {target / total:.1%}, both in the same run {int(both.sum())}/{total} = {both.mean():.1%} "
        "(a reference, not a planner: no plan holds where its initial grasp drops the object"
        + ("; each grasp sizes the object alone here)" if validator.settings.resize_object_to_grip else ")")
    )
    return both


def bench_pairs(
    ctx: HandContext, data: GraspData, per_configuration: int, runs: int, pair_seed: int = PAIR_SEED, without_repair: bool = False,
    only: tuple[str, ...] = (), workers: int = 0, ray_address: str | None = None,
) -> None:
    """``only``: the variants whose labels start with one of these (all when empty). The plans run
    here (``workers`` 0), in that many processes, or on a Ray cluster (``ray_address``), with
    the same results: every plan is a pure function of its request."""
    validator = ctx.validator
    pairs = paper_pairs(validator.hand, data, per_configuration, pair_seed)
    offset = ctx.hand.default_size_offset
    variants = (
        Variant("LINEAR size_offset 0", "cvae", PlannerKind.LINEAR, 0.0),
        Variant("LINEAR size_offset -0.5", "cvae", PlannerKind.LINEAR, -0.5),
        Variant("JOINT_LINEAR", "cvae", PlannerKind.JOINT_LINEAR, 0.0),
        Variant("OPTIMISED", "cvae", PlannerKind.OPTIMISED, -0.5),
        Variant("OPTIMISED size_offset 0", "cvae", PlannerKind.OPTIMISED, 0.0),
        Variant("OPTIMISED + repair", "cvae", PlannerKind.OPTIMISED, -0.5, repair=True),
        # the search's scenes are disjoint from the validation's runs (planner/search/config.py)
        Variant("SIMULATED synergy", "cvae", PlannerKind.SIMULATED, offset, search_space="synergy"),
        Variant("SIMULATED joint", "cvae", PlannerKind.SIMULATED, offset, search_space="joint"),
    )
    if without_repair:
        variants = tuple(v for v in variants if not v.repair)
    if only:
        variants = tuple(v for v in variants if v.label.startswith(only))
    print(
        f"paper-protocol pairs from the real start: {len(pairs)} pairs x {runs} runs, 10 steps (pair seed {pair_seed}, "
        f"models {ctx.models_dir / ctx.hand.name})"
    )
    ends_hold = bench_pair_ends(validator, pairs, runs)
    # one task at a time here: each gets this machine's rollout threads, as a server's request does
    threads = validator.workers if workers <= 0 and not ray_address else 1
    tasks = [
        RegraspTask(
            ctx.hand.name, str(ctx.models_dir), v, k, p.configuration_id, tuple(p.initial_deg), tuple(p.target_deg), runs,
            sim_threads=threads, resize_objects=ctx.validation_settings.resize_object_to_grip,
        )
        for v in variants
        for k, p in enumerate(pairs)
    ]
    results = map_tasks(run_regrasp_task, tasks, workers, ray_address, "paper-protocol pairs")
    for v in variants:
        rows = [r for r in results if r["variant"] == v.label]
        held_runs = sum(r["held_runs"] for r in rows)
        total_runs = sum(r["runs"] for r in rows)
        all_held = sum(r["held_runs"] == r["runs"] for r in rows)
        mixed = sum(0 < r["held_runs"] < r["runs"] for r in rows)
        held_where_ends_hold = sum(h for r in rows for h, ok in zip(r["run_held"], ends_hold[r["pair"]]) if ok)
        margins = [m for r in rows for m in r["run_margins_n"]]
        rules = Counter(rule for r in rows for rule in r["failed_rules"])
        plan_ms = [r["plan_ms"] for r in rows]
        print(
            f"  {v.label:<24} held runs {held_runs}/{total_runs} = {held_runs / total_runs:.1%}; held in every run "
            f"{all_held}/{len(rows)}; mixed outcomes {mixed}/{len(rows)}; median grip margin {np.median(margins):.2f} N "
            f"(dropped = 0); failed runs by rule: " + ", ".join(f"{k} {n}" for k, n in rules.most_common())
            + f"; plan + validation p50 {np.percentile(plan_ms, 50):.0f} ms, p95 {np.percentile(plan_ms, 95):.0f} ms"
            + f"; held {held_where_ends_hold}/{int(ends_hold.sum())} of the runs whose two ends hold when kept still"
        )
        if v.repair:
            print(f"    repaired plans chosen by change: {dict(Counter(r['repair_chosen'] for r in rows if r['repair_chosen']))}")
        searched = [r for r in rows if r["search_scenes"]]
        if searched and v.planner == PlannerKind.SIMULATED:  # a repair's answer is searched only where SIMULATED won
            own, scenes = sum(r["search_held_scenes"] for r in searched), sum(r["search_scenes"] for r in searched)
            chosen = Counter("iteration" if r["search_chosen"].startswith("iteration") else r["search_chosen"] for r in searched)
            search_ms = [r["search_ms"] for r in searched]
            print(
                f"    its search's own estimate (held rule without the margin ramps, on its {scenes} scenes, never the "
                f"validation's): {own}/{scenes} = {own / scenes:.1%} against the validation's {held_runs / total_runs:.1%}; "
                f"search p50 {np.percentile(search_ms, 50):.0f} ms, p95 {np.percentile(search_ms, 95):.0f} ms; plans chosen: {dict(chosen)}"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None, help="recorded data directory (default: resolve_data_dir)")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, every 10th grasp, 1 pair per configuration")
    parser.add_argument("--pair-seed", type=int, default=PAIR_SEED, help="draw of the paper-protocol pairs")
    parser.add_argument("--pairs-only", action="store_true", help="only the paper-protocol pairs (section 5)")
    parser.add_argument("--static-only", action="store_true", help="only the calibration on the recorded grasps (section 3)")
    parser.add_argument("--perturb-deg", type=float, default=0.0, help="--static-only: each grasp moved by up to this much per motor first")
    parser.add_argument("--perturb-seed", type=int, default=STATIC_PERTURBATION_SEED, help="--perturb-deg's draw")
    parser.add_argument(
        "--no-recorded-placements", action="store_true",
        help="search every object placement from scratch in this process (not from the recorded grasps' placements)",
    )
    parser.add_argument("--no-pairs", action="store_true", help="sections 1-4, without the paper-protocol pairs")
    parser.add_argument("--no-repair", action="store_true", help="the pairs without the repair variant")
    parser.add_argument("--workers", type=int, default=0, help="the pairs' plans in this many processes (0: here)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="the pairs' plans on this Ray cluster instead (pip install '.[cluster]')")
    parser.add_argument("--only", default="", help="comma-separated label prefixes of the pair variants to run (e.g. JOINT_LINEAR,SIMULATED)")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR, help="models/<hand>/ below this (a model seed's own)")
    parser.add_argument("--cross-size", action="store_true", help="only the cross-size table (recorded grasps on other same-shape objects)")
    parser.add_argument("--fresh-timing", action="store_true", help="only the validation time on postures never seen (perturbed pairs of another draw)")
    parser.add_argument(
        "--resize-objects", action="store_true",
        help="simulate every object resized to the grasp held (ValidationSettings.resize_object_to_grip), for comparison",
    )
    args = parser.parse_args(argv)
    ctx = load_context(args.hand, models_dir=args.models)
    if args.no_recorded_placements:
        ctx = placements_searched(ctx)
    if args.resize_objects:
        ctx = dataclasses.replace(ctx, validation_settings=dataclasses.replace(ctx.validation_settings, resize_object_to_grip=True))
    hand = ctx.hand
    data = load_grasp_data(hand, resolve_data_dir(hand.name, args.data))
    validator = ctx.validator  # 2 rollout threads, as built by load_context
    print(f"objects simulated {'resized to the grasp held (opt-in)' if ctx.validation_settings.resize_object_to_grip else 'as named: nominal size'}")
    if args.cross_size:
        bench_cross_size(hand, data, validator, 4 if args.quick else 8)
        return 0
    if args.fresh_timing:
        bench_fresh_timing(ctx, data)
        return 0
    if args.static_only:
        bench_static(hand, data, validator, 10 if args.quick else 1, args.perturb_deg, args.perturb_seed)
        return 0
    if not args.pairs_only:
        bench_timing(hand, data, 5 if args.quick else 20)
        bench_fresh_timing(ctx, data, 12 if args.quick else 60)
        bench_concurrency(hand, data)
        bench_static(hand, data, validator, 10 if args.quick else 1)
        bench_timestep(hand, data, validator, 10 if args.quick else 3)
        bench_cross_size(hand, data, validator, 4 if args.quick else 8)
    if not args.no_pairs:
        only = tuple(p.strip() for p in args.only.split(",") if p.strip())
        bench_pairs(ctx, data, 1 if args.quick else 5, 3, args.pair_seed, args.no_repair, only, args.workers, args.ray)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

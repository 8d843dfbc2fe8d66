"""OPTIMISED against LINEAR and JOINT_LINEAR on paper 000's comparison protocol.

    python -m planner.bench.optimise [--quick] [--seed 0] [--steps 10] [--pairs 5] [--no-ipopt]

Pairs: for each of the 12 training configurations, ``--pairs`` random pairs of recorded grasps
of that configuration (different rows), drawn with numpy's default_rng(seed) in configuration
order. LINEAR and OPTIMISED decode with the hand's default size offset (-0.5); JOINT_LINEAR
interpolates the recorded postures. Per planner: max and mean joint jump (deg), aperture
deviation (mm), minimum finger-object distance (mm, object placed as the optimiser places it),
and solve time p50/p95 (ms). Then the OSQP SQP against IPOPT on the same objective.
--quick: 2 pairs per configuration and IPOPT on the first 6 pairs only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.bench.pairs import PaperPair, paper_pairs
from planner.data import load_grasp_data, resolve_data_dir
from planner.optimise import OptimiserSettings, OptimiserWeights, optimise_path
from planner.optimise.decoder import decoder_functions
from planner.optimise.path import kinematic_terms, object_placer
from planner.optimise.problem import (
    build_problem,
    build_qp,
    interior_postures,
    kinematic_residuals,
    least_squares,
    min_distances_mm,
    qp_pattern,
    residuals_at,
)
from planner.planning import load_context
from planner.planning.linear import joint_line, synergy_line
from planner.planning.metrics import plan_metrics
from planner.types import Condition


def conditions(hand, pair: PaperPair) -> tuple[np.ndarray, np.ndarray]:
    cfg = hand.configurations[pair.configuration_id]
    c = Condition(cfg.size_label, cfg.shape)
    return c.vector(hand.shapes), c.shifted(hand.default_size_offset).vector(hand.shapes)


def _row(name: str, values: dict[str, np.ndarray]) -> str:
    def med(k):
        return float(np.median(values[k]))

    return (
        f"{name:<13} {med('max_jump'):8.2f} {float(np.mean(values['max_jump'])):8.2f} {med('mean_jump'):8.2f} "
        f"{med('aperture'):8.2f} {float(np.mean(values['aperture'])):8.2f} {med('min_object'):9.2f} "
        f"{med('min_finger'):9.2f} {np.percentile(values['ms'], 50):8.2f} {np.percentile(values['ms'], 95):8.2f}"
    )


PHASES = ("decode", "kinematic rows", "assembly", "qp")


def _best_ms(call, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return min(times) * 1e3


def phase_times_ms(problem, functions, terms) -> dict[str, float]:
    """What one SQP iteration spends, by phase, timed at the straight line (best of 5): the
    decoder, the kinematic rows and their derivatives along dq/dz (forward kinematics, every
    pair's distance and gradient: compiled C, or CasADi's virtual machine), and the
    assembly of the residuals, J and the QP's values (the QP's own solve time comes from the
    solver's runs)."""
    z = problem.z_line
    decoded = interior_postures(problem, functions, z)
    decode = _best_ms(lambda: interior_postures(problem, functions, z))
    rows = _best_ms(lambda: kinematic_residuals(problem, terms, decoded.positions_deg, decoded.jacobians_deg_per_latent))
    residuals = _best_ms(lambda: residuals_at(problem, terms, decoded, z))
    pattern = qp_pattern(problem)  # the SQP's own, made once per size
    it = problem.line

    def linearise() -> None:
        build_qp(problem, it, least_squares(problem, it), 1.0, pattern=pattern)

    return {
        "decode": decode,
        "kinematic rows": rows,
        "assembly": max(residuals - rows, 0.0) + _best_ms(linearise),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--pairs", type=int, default=5, help="pairs per training configuration")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-ipopt", action="store_true")
    args = parser.parse_args(argv)
    per_configuration = 2 if args.quick else args.pairs

    ctx = load_context(args.hand)
    hand, synergy = ctx.hand, ctx.synergies["cvae"]
    data = load_grasp_data(hand, resolve_data_dir(hand.name, args.data))
    pairs = paper_pairs(hand, data, per_configuration, args.seed)
    weights, settings = OptimiserWeights(), OptimiserSettings().for_hand(hand)
    functions = decoder_functions(synergy)

    # Warm the caches (CasADi batch Function per batch size, collision models per object) so
    # that the times are of requests to a running service.
    for pair in pairs[:: max(1, len(pairs) // 12)]:
        enc, dec = conditions(hand, pair)
        optimise_path(hand, synergy, hand.configurations[pair.configuration_id], pair.initial_deg, pair.target_deg, enc, dec, args.steps)

    keys = ("max_jump", "mean_jump", "aperture", "min_object", "min_finger", "ms")
    results = {name: {k: [] for k in keys} for name in ("LINEAR", "OPTIMISED", "JOINT_LINEAR")}
    ratios = {"max_jump": [], "aperture": []}
    statuses: dict[str, int] = {}
    never_worse = 0
    phases: dict[str, list[float]] = {k: [] for k in (*PHASES, "iteration")}
    for pair in pairs:
        obj = hand.configurations[pair.configuration_id]
        enc, dec = conditions(hand, pair)
        terms = kinematic_terms(hand, settings, obj)
        z0, z1 = synergy.encode(pair.initial_deg, enc), synergy.encode(pair.target_deg, enc)
        problem = build_problem(
            terms, functions, obj, z0, z1, dec, args.steps, weights, settings,
            hand.lower_deg, hand.upper_deg, pair.initial_type, pair.target_type,
            anchor_deg=(pair.initial_deg, pair.target_deg), plain_condition=enc, object_placer=object_placer(hand, obj),
        )
        started = time.perf_counter()
        _, linear = synergy_line(synergy, pair.initial_deg, pair.target_deg, enc, dec, args.steps)
        linear_ms = (time.perf_counter() - started) * 1e3
        started = time.perf_counter()
        joint = joint_line(pair.initial_deg, pair.target_deg, args.steps)
        joint_ms = (time.perf_counter() - started) * 1e3
        optimised = optimise_path(
            hand, synergy, obj, pair.initial_deg, pair.target_deg, enc, dec, args.steps, weights, settings,
            pair.initial_type, pair.target_type,
        )
        report = optimised.report
        for k, v in phase_times_ms(problem, functions, terms).items():
            phases[k].append(v)
        iterations = max(report.iterations, 1)
        phases["qp"].append(optimised.extras.get("qp_ms", 0.0) / iterations)
        phases["iteration"].append(report.solve_ms / iterations)
        statuses[report.status] = statuses.get(report.status, 0) + 1
        never_worse += report.cost_after["total"] <= report.cost_before["total"] + 1e-9
        metrics = {}
        for name, positions, ms in (
            ("LINEAR", linear, linear_ms),
            ("OPTIMISED", optimised.positions_deg, report.solve_ms),
            ("JOINT_LINEAR", joint, joint_ms),
        ):
            m = plan_metrics(hand, positions, pair.initial_deg, pair.target_deg)
            # anchored: every planner starts and ends at the recorded postures, so the object
            # sits where the validator places it there for all three (grasp_placement.py)
            min_object, min_finger = min_distances_mm(problem, terms, positions)
            row = results[name]
            row["max_jump"].append(m.max_joint_jump_deg)
            row["mean_jump"].append(m.mean_joint_jump_deg)
            row["aperture"].append(m.aperture_deviation_mm)
            row["min_object"].append(min_object)
            row["min_finger"].append(min_finger)
            row["ms"].append(ms)
            metrics[name] = m
        ratios["max_jump"].append(metrics["OPTIMISED"].max_joint_jump_deg / metrics["LINEAR"].max_joint_jump_deg)
        ratios["aperture"].append(
            metrics["OPTIMISED"].aperture_deviation_mm / max(metrics["LINEAR"].aperture_deviation_mm, 1e-9)
        )

    print(f"pairs: {len(pairs)} ({per_configuration} per training configuration, seed {args.seed}), steps {args.steps}")
    print(f"{'planner':<13} {'maxjump':>8} {'(mean)':>8} {'meanjump':>8} {'aperdev':>8} {'(mean)':>8} {'minobj':>9} {'minfing':>9} {'p50ms':>8} {'p95ms':>8}")
    print(f"{'':<13} {'median':>8} {'':>8} {'median':>8} {'median':>8} {'':>8} {'median':>9} {'median':>9}")
    for name, values in results.items():
        print(_row(name, {k: np.asarray(v) for k, v in values.items()}))
    lin, opt = results["LINEAR"], results["OPTIMISED"]
    med_pair_jump = float(np.median(opt["max_jump"])) / float(np.median(lin["max_jump"]))
    med_pair_ap = float(np.median(opt["aperture"])) / float(np.median(lin["aperture"]))
    print(
        f"OPTIMISED / LINEAR: median max jump {med_pair_jump:.3f} (goal <= 0.7), median aperture deviation "
        f"{med_pair_ap:.3f} (goal <= 0.5); per-pair ratio medians: max jump {np.median(ratios['max_jump']):.3f}, "
        f"aperture {np.median(ratios['aperture']):.3f}"
    )
    print(f"OPTIMISED p50 {np.percentile(opt['ms'], 50):.2f} ms (goal <= 20 ms); statuses {statuses}; never worse than the line on {never_worse}/{len(pairs)}")
    parts = ", ".join(f"{k} {np.median(phases[k]):.2f}" for k in PHASES)
    print(
        f"one SQP iteration, median over pairs (ms): {parts}; sum {sum(np.median(phases[k]) for k in PHASES):.2f}; "
        f"measured solve_ms / iterations {np.median(phases['iteration']):.2f} (it includes the set-up: placement, line, OSQP setup)"
    )

    if not args.no_ipopt:
        subset = pairs[:6] if args.quick else pairs
        osqp_ms, ipopt_ms, ipopt_own_ms, gaps, ipopt_status = [], [], [], [], {}
        for pair in subset:
            obj = hand.configurations[pair.configuration_id]
            enc, dec = conditions(hand, pair)
            common = (hand, synergy, obj, pair.initial_deg, pair.target_deg, enc, dec, args.steps, weights)
            a = optimise_path(*common, settings, pair.initial_type, pair.target_type)
            b = optimise_path(*common, OptimiserSettings(solver="ipopt"), pair.initial_type, pair.target_type)
            osqp_ms.append(a.report.solve_ms)
            ipopt_ms.append(b.report.solve_ms)
            ipopt_own_ms.append(b.extras["ipopt_ms"])
            ipopt_status[b.report.message] = ipopt_status.get(b.report.message, 0) + 1
            gap = (a.report.cost_after["total"] - b.report.cost_after["total"]) / b.report.cost_after["total"]
            gaps.append((gap, b.report.converged and not b.report.fell_back_to_linear))
        both = np.asarray([g for g, ok in gaps if ok])
        every = np.asarray([g for g, _ in gaps])
        print(
            f"OSQP-SQP vs IPOPT on {len(subset)} pairs: time p50 {np.median(osqp_ms):.2f} vs {np.median(ipopt_ms):.2f} ms "
            f"(speed-up {np.median(ipopt_ms) / np.median(osqp_ms):.1f}x, goal >= 2x)"
        )
        print(
            f"cost (SQP - IPOPT) / IPOPT where IPOPT succeeded ({both.size} pairs): median {np.median(both) * 100:+.2f}%, "
            f"max {both.max() * 100:+.2f}%, min {both.min() * 100:+.2f}%; |gap| <= 1% on {int(np.sum(np.abs(both) <= 0.01))}, "
            f"SQP <= IPOPT + 1% on {int(np.sum(both <= 0.01))}/{both.size}; over all pairs (IPOPT's fallback counted as "
            f"the line) SQP <= IPOPT + 1% on {int(np.sum(every <= 0.01))}/{every.size}"
        )
        print(
            f"IPOPT's solve call alone (without building the nlpsol, which is per request because "
            f"the Pinocchio callback holds the request's data): p50 {np.median(ipopt_own_ms):.2f} ms, "
            f"SQP speed-up on that {np.median(ipopt_own_ms) / np.median(osqp_ms):.1f}x"
        )
        print(f"IPOPT outcomes: {ipopt_status}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

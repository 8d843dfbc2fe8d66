"""Our OSQP SQP against the symbolic reference (planner/optimise/symbolic/) on paper 000's pairs.

    python -m planner.bench.symbolic [--data DIR] [--seeds 0 1] [--pairs 2] [--steps 10]
                                     [--qpsol qpoases] [--memory-steps 10 20 50] [--no-memory]

Pairs: planner.bench.pairs.paper_pairs per seed, ``--pairs`` per training configuration; each
request is built as optimise_path builds it (anchored, the validator's object placement). Per
pair: our SQP through optimise_path (cost after, its whole-request time), then on the same
PathProblem the symbolic NLP solved by IPOPT (exact Hessian) and by CasADi's sqpmethod (exact
Hessian with "regularize", and BFGS), each priced by problem.evaluate (the SQP's
objective) so the costs compare. Times: the nlpsol call alone; each structure's build (graph and
nlpsol) is paid once and listed apart. Memory: peak RSS of a fresh process that builds and
solves one request per object kind at each of ``--memory-steps`` (ru_maxrss is a process peak).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from planner.bench.optimise import conditions
from planner.bench.pairs import PaperPair, paper_pairs
from planner.data import load_grasp_data, resolve_data_dir
from planner.optimise import OptimiserSettings, OptimiserWeights, optimise_path
from planner.optimise import symbolic
from planner.optimise.decoder import decoder_functions
from planner.optimise.path import kinematic_terms, object_placer
from planner.optimise.problem import PathProblem, build_problem
from planner.planning import load_context

WORSE_BY = 0.01  # "our SQP is worse than IPOPT": its cost above IPOPT's by more than 1%
MEMORY_CONFIGURATIONS = (1, 16, 4)  # big ball, small box (long side), big cylinder (top): one per object kind


@dataclass(frozen=True)
class Outcome:
    cost: float  # problem.py's total at the returned latents
    ms: float
    status: str
    converged: bool
    iterations: int


def _build(ctx, pair: PaperPair, steps: int, weights: OptimiserWeights, settings: OptimiserSettings):
    """The PathProblem optimise_path builds for this pair (planner/optimise/path.py)."""
    hand, synergy = ctx.hand, ctx.synergies["cvae"]
    obj = hand.configurations[pair.configuration_id]
    enc, dec = conditions(hand, pair)
    functions = decoder_functions(synergy)
    terms = kinematic_terms(hand, settings, obj)
    problem = build_problem(
        terms, functions, obj, synergy.encode(pair.initial_deg, enc), synergy.encode(pair.target_deg, enc), dec, steps,
        weights, settings, hand.lower_deg, hand.upper_deg, pair.initial_type, pair.target_type,
        anchor_deg=(pair.initial_deg, pair.target_deg), plain_condition=enc if synergy.conditional else None,
        object_placer=object_placer(hand, obj),
    )
    return problem, functions, terms, (obj, enc, dec)


def _ours(ctx, pair: PaperPair, request, steps: int, weights: OptimiserWeights) -> Outcome:
    obj, enc, dec = request
    path = optimise_path(
        ctx.hand, ctx.synergies["cvae"], obj, pair.initial_deg, pair.target_deg, enc, dec, steps, weights,
        OptimiserSettings(solver="osqp"), pair.initial_type, pair.target_type,
    )
    r = path.report
    return Outcome(r.cost_after["total"], r.solve_ms, r.status, r.converged, r.iterations)


def _symbolic(problem: PathProblem, functions, terms, choice: symbolic.SolverChoice, builds: dict, kind: str) -> Outcome:
    result = symbolic.solve_symbolic(problem, functions, terms, choice)
    builds.setdefault((choice.name, kind), result.build_ms)
    return Outcome(result.best.costs["total"], result.solve_ms, result.status, result.success, result.iterations)


def _percentiles(values: list[float]) -> str:
    if not values:
        return "-"
    return f"p50 {np.percentile(values, 50):8.1f}  p95 {np.percentile(values, 95):8.1f}"


def _rss_mb() -> tuple[float, float]:
    """(current, peak) resident set of this process, MB (Linux /proc; the peak falls back to ru_maxrss)."""
    current, peak = float("nan"), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    current = float(line.split()[1]) / 1024
                elif line.startswith("VmHWM:"):
                    peak = float(line.split()[1]) / 1024
    except OSError:
        pass
    return current, peak


def memory_probe(hand_name: str, steps: int, configuration_id: int, data: str | None) -> dict:
    """RSS (MB) once the request is built, and after building the NLP and solving it with IPOPT.

    The peak is a process-wide high-water mark, so loading (all synergies) can dominate it; the
    growth of the current RSS across the symbolic build and solve is the NLP's own footprint.
    """
    ctx = load_context(hand_name)
    hand = ctx.hand
    grasps = load_grasp_data(hand, resolve_data_dir(hand.name, data))
    pair = next(p for p in paper_pairs(hand, grasps, 1, 0) if p.configuration_id == configuration_id)
    settings = OptimiserSettings().for_hand(hand)
    problem, functions, terms, _ = _build(ctx, pair, steps, OptimiserWeights(), settings)
    before, _ = _rss_mb()
    result = symbolic.solve_symbolic(problem, functions, terms)
    after, peak = _rss_mb()
    return dict(
        steps=steps, shape=hand.configurations[configuration_id].shape, rss_before_mb=before, rss_after_mb=after,
        rss_peak_mb=peak, status=result.status, solve_ms=result.solve_ms, build_ms=result.build_ms,
    )


def _memory_table(hand_name: str, steps_list: list[int], data: str | None) -> None:
    print("\nRSS of a fresh process per (object kind, steps): request built -> NLP built and solved by IPOPT")
    print(f"{'shape':<9} {'steps':>5} {'beforeMB':>9} {'afterMB':>8} {'growthMB':>9} {'peakMB':>7} "
          f"{'build ms':>9} {'solve ms':>9}  status")
    for configuration_id in MEMORY_CONFIGURATIONS:
        for steps in steps_list:
            command = [sys.executable, "-m", "planner.bench.symbolic", "--hand", hand_name, "--memory-probe", str(steps),
                       "--configuration", str(configuration_id)]
            if data:
                command += ["--data", data]
            done = subprocess.run(command, capture_output=True, text=True, check=False)
            lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
            if done.returncode != 0 or not lines:
                print(f"probe {configuration_id} x {steps} failed: {done.stderr.strip().splitlines()[-1:]}")
                continue
            r = json.loads(lines[-1])
            print(f"{r['shape']:<9} {r['steps']:>5} {r['rss_before_mb']:>9.0f} {r['rss_after_mb']:>8.0f} "
                  f"{r['rss_after_mb'] - r['rss_before_mb']:>9.0f} {r['rss_peak_mb']:>7.0f} {r['build_ms']:>9.0f} "
                  f"{r['solve_ms']:>9.0f}  {r['status']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--pairs", type=int, default=2, help="pairs per training configuration")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--qpsol", default="qpoases", help="sqpmethod's QP plugin (qpoases or osqp)")
    parser.add_argument("--exact-iterations", type=int, default=100, help="sqpmethod with the exact Hessian: iteration cap")
    parser.add_argument("--memory-steps", type=int, nargs="*", default=[10, 20, 50])
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--memory-probe", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--configuration", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_probe is not None:
        print(json.dumps(memory_probe(args.hand, args.memory_probe, args.configuration, args.data)))
        return 0

    ctx = load_context(args.hand)
    hand = ctx.hand
    data = load_grasp_data(hand, resolve_data_dir(hand.name, args.data))
    weights, settings = OptimiserWeights(), OptimiserSettings().for_hand(hand)
    choices = {
        "ipopt": symbolic.SolverChoice("ipopt"),
        "sqp-exact": symbolic.SolverChoice("sqpmethod", args.qpsol, "exact", args.exact_iterations),
        "sqp-bfgs": symbolic.SolverChoice("sqpmethod", args.qpsol, "limited-memory"),
    }
    pairs = [(seed, pair) for seed in args.seeds for pair in paper_pairs(hand, data, args.pairs, seed)]
    # warm our SQP's caches as planner.bench.optimise does (decoder batches, collision models)
    for _, pair in pairs[:: max(1, len(pairs) // 12)]:
        problem, functions, terms, request = _build(ctx, pair, args.steps, weights, settings)
        _ours(ctx, pair, request, args.steps, weights)

    symbolic.clear_cache()
    builds: dict = {}
    rows = []
    print(f"pairs: {len(pairs)} (seeds {args.seeds}, {args.pairs} per training configuration), steps {args.steps}; "
          f"sqpmethod QPs by {args.qpsol}; ms: ours = optimise_path's whole request, symbolic = the nlpsol call alone")
    header = f"{'seed':>4} {'cfg':>3} {'shape':<8} {'line':>9} {'ours':>9} {'ms':>6} "
    header += " ".join(f"{name:>10} {'ms':>7} {'it':>4} {'ok':>2}" for name in choices) + f" {'ours-ipopt':>10}"
    print(header)
    for seed, pair in pairs:
        problem, functions, terms, request = _build(ctx, pair, args.steps, weights, settings)
        ours = _ours(ctx, pair, request, args.steps, weights)
        kind = symbolic.nlp_structure(problem, functions, terms).kind
        results = {name: _symbolic(problem, functions, terms, choice, builds, kind) for name, choice in choices.items()}
        gap = (ours.cost - results["ipopt"].cost) / results["ipopt"].cost
        rows.append((kind, ours, results))
        line = (f"{seed:>4} {pair.configuration_id:>3} {request[0].shape:<8} {problem.line.costs['total']:>9.1f} "
                f"{ours.cost:>9.1f} {ours.ms:>6.1f} ")
        line += " ".join(f"{r.cost:>10.1f} {r.ms:>7.1f} {r.iterations:>4} {'y' if r.converged else 'n':>2}" for r in results.values())
        print(line + f" {gap * 100:>+9.2f}%", flush=True)

    print("\nsummary")
    ours_ms = [ours.ms for _, ours, _ in rows]
    print(f"ours (OSQP SQP)   request ms {_percentiles(ours_ms)}   statuses {_count(ours.status for _, ours, _ in rows)}")
    for name in choices:
        outcomes = [results[name] for _, _, results in rows]
        converged = sum(o.converged for o in outcomes)
        print(f"{name:<17} solve ms   {_percentiles([o.ms for o in outcomes])}   converged {converged}/{len(outcomes)}   "
              f"statuses {_count(o.status for o in outcomes)}")
    for name in choices:
        outcomes = [results[name] for _, _, results in rows]
        gaps = np.array([(ours.cost - o.cost) / o.cost for (_, ours, _), o in zip(rows, outcomes)])
        ok = np.array([o.converged for o in outcomes])
        print(f"ours vs {name:<10}: ours worse by > 1% on {int(np.sum(gaps > WORSE_BY))}/{gaps.size} "
              f"({int(np.sum(gaps[ok] > WORSE_BY))}/{int(ok.sum())} where {name} converged), better by > 1% on "
              f"{int(np.sum(gaps < -WORSE_BY))}; gap median {np.median(gaps) * 100:+.2f}%, max {gaps.max() * 100:+.2f}%, "
              f"min {gaps.min() * 100:+.2f}%")
    # The NLP is not convex and the solvers stop in different local minima: against the least
    # converged symbolic cost per pair, the SQP's shortfall is not one solver's luck.
    best = np.array([min([o.cost for o in results.values() if o.converged] or [np.inf]) for _, _, results in rows])
    has_best = np.isfinite(best)
    gaps = (np.array([ours.cost for _, ours, _ in rows])[has_best] - best[has_best]) / best[has_best]
    print(f"ours vs the best converged symbolic result ({int(has_best.sum())} pairs): worse by > 1% on "
          f"{int(np.sum(gaps > WORSE_BY))}, within 1% on {int(np.sum(np.abs(gaps) <= WORSE_BY))}; gap median "
          f"{np.median(gaps) * 100:+.2f}%, max {gaps.max() * 100:+.2f}%")
    by_kind: dict[str, list[float]] = {}
    for kind, _, results in rows:
        by_kind.setdefault(kind, []).append(results["ipopt"].ms)
    print("IPOPT solve ms p50 by object kind: " + ", ".join(f"{k} {np.median(v):.0f} ({len(v)} pairs)" for k, v in by_kind.items()))
    ipopt_ms = np.array([results["ipopt"].ms for _, _, results in rows])
    print(f"time ratio, median IPOPT solve alone / median of our whole request: {np.median(ipopt_ms) / np.median(ours_ms):.1f}x; "
          f"per-pair ratio median {np.median(ipopt_ms / np.array(ours_ms)):.1f}x")
    print("builds (graph + nlpsol, once per structure), ms: " + ", ".join(f"{m}/{k} {ms:.0f}" for (m, k), ms in builds.items()))
    if not args.no_memory and args.memory_steps:
        _memory_table(args.hand, args.memory_steps, args.data)
    return 0


def _count(values) -> dict[str, int]:
    counts: dict[str, int] = {}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    return counts


if __name__ == "__main__":
    raise SystemExit(main())

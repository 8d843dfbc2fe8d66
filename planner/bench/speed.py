"""In-process planning time.

    python -m planner.bench.speed [--repeats 500] [--steps 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from planner.planning import load_context, plan_regrasp
from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--repeats", type=int, default=500)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args(argv)
    ctx = load_context(args.hand)
    pairs = [(c, a, b) for c in ctx.hand.training_configuration_ids for a, b in [ctx.library.grasp_types_for(c)[:2]]]
    for planner in (PlannerKind.LINEAR, PlannerKind.JOINT_LINEAR):
        times_ms = []
        for k in range(args.repeats):
            c, a, b = pairs[k % len(pairs)]
            request = RegraspRequest(args.hand, LibraryGrasp(a), LibraryGrasp(b), ConfigurationRef(c), planner, args.steps)
            started = time.perf_counter()
            plan_regrasp(request, ctx)
            times_ms.append((time.perf_counter() - started) * 1e3)
        t = np.array(times_ms[10:])  # drop warm-up
        print(f"{planner.name:<13} steps={args.steps} n={t.size} p50={np.median(t):.3f} ms p95={np.percentile(t, 95):.3f} ms mean={t.mean():.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""OPTIMISED's plans written to a file, and compared with another release's (or backend's) file:
how far a change of the optimiser's evaluations moved its plans.

    python -m planner.bench.plans --write FILE [--hand icub]     # on each side of the change
    python -m planner.bench.plans --compare BEFORE AFTER [--hand icub]

The plans: the SQP on the 60 paper-protocol pairs of draw 0 (recorded ends) and on 60 postures
never seen (held-out draw 7, each moved by up to 1 deg, the same sequence on both sides), and
IPOPT on one pair of each of the 12 configurations of draw 0; 10 steps, shipped models. The comparison: each plan's
final cost relative to the other side's, by solver and by object shape, and the largest motor
difference.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from planner.bench.pairs import FreshPostures, paper_pairs
from planner.data import load_grasp_data, resolve_data_dir
from planner.planning import load_context, plan_regrasp
from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest

N_PAIRS, N_FRESH, N_IPOPT = 60, 60, 12


def _requests(hand, data) -> list[tuple[str, int, np.ndarray, np.ndarray, str]]:
    pairs = paper_pairs(hand, data, seed=0)[:N_PAIRS]
    fresh = FreshPostures(hand, data, 1.0)
    out = [("draw 0", p.configuration_id, p.initial_deg, p.target_deg, "osqp") for p in pairs]
    out += [("fresh", *fresh.next(), "osqp") for _ in range(N_FRESH)]
    out += [("ipopt", p.configuration_id, p.initial_deg, p.target_deg, "ipopt") for p in pairs[::5][:N_IPOPT]]
    return out


def write(path: Path, hand_name: str) -> None:
    ctx = load_context(hand_name)
    hand = ctx.hand
    plans = []
    for label, configuration, initial, target, solver in _requests(hand, load_grasp_data(hand, resolve_data_dir(hand.name, None))):
        request = RegraspRequest(
            hand.name, JointsGrasp(tuple(initial)), JointsGrasp(tuple(target)), ConfigurationRef(configuration),
            PlannerKind.OPTIMISED, 10, solver=solver,
        )
        plan = plan_regrasp(request, ctx)
        plans.append(dict(
            label=label, shape=hand.configurations[configuration].shape, cost=plan.solver.cost_after["total"],
            line_cost=plan.solver.cost_before["total"], iterations=plan.solver.iterations,
            positions_deg=np.asarray(plan.positions_deg).tolist(),
        ))
    path.write_text(json.dumps(plans))
    print(f"{len(plans)} plans written to {path}")


def compare(before: Path, after: Path) -> None:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    if [p["label"] for p in a] != [p["label"] for p in b]:
        raise SystemExit("the two files hold different requests")
    for label in dict.fromkeys(p["label"] for p in a):
        rows = [(x, y) for x, y in zip(a, b) if x["label"] == label]
        relative = np.array([abs(x["cost"] - y["cost"]) / max(abs(x["cost"]), 1e-12) for x, y in rows])
        line = max(abs(x["line_cost"] - y["line_cost"]) / max(abs(x["line_cost"]), 1e-12) for x, y in rows)
        moved = max(float(np.max(np.abs(np.array(x["positions_deg"]) - np.array(y["positions_deg"])))) for x, y in rows)
        same = sum(x["iterations"] == y["iterations"] for x, y in rows)
        ratio = np.mean([y["cost"] / x["cost"] for x, y in rows])
        print(f"{label}: {len(rows)} plans; final cost relative difference max {relative.max():.2e}, p50 {np.median(relative):.2e}, "
              f"above 1e-6 on {int(np.sum(relative > 1e-6))}; the straight line's {line:.2e}; largest motor difference {moved:.3g} deg; "
              f"same iterations {same}/{len(rows)}; mean cost ratio {ratio:.6f}")
        for shape in dict.fromkeys(x["shape"] for x, _ in rows):
            of_shape = [r for r, (x, _) in zip(relative, rows) if x["shape"] == shape]
            print(f"    {shape:<9} {len(of_shape):3d} plans, max {max(of_shape):.2e}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", type=Path, metavar="FILE")
    group.add_argument("--compare", type=Path, nargs=2, metavar=("BEFORE", "AFTER"))
    args = parser.parse_args(argv)
    if args.write:
        write(args.write, args.hand)
    else:
        compare(*args.compare)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Command line client for a running server.

    python -m planner.cli plan --from tripod --to palmar_pinch --object 2
    python -m planner.cli describe
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from planner.service.client import PLANNERS, PlanRegraspResponse, RegraspClient, ServiceError, planner_name


def _grasp(text: str) -> str | list[float]:
    """A grasp type name, or comma-separated motor angles in degrees."""
    if "," in text:
        return [float(v) for v in text.split(",")]
    return text


COLUMN_WIDTH = 10  # characters per motor column of the trajectory table


def short_motor_name(name: str, width: int = COLUMN_WIDTH) -> str:
    """``name`` when it fits ``width``, else its words after the first cut to their first letter
    (index_proximal -> index_p), so any hand's motor names fit the table's columns."""
    if len(name) <= width:
        return name
    first, *rest = name.split("_")
    return "_".join([first, *(word[:1] for word in rest)])[:width]


def print_plan(response: PlanRegraspResponse, motor_names: list[str]) -> None:
    short = [short_motor_name(n) for n in motor_names]
    print("step " + " ".join(f"{n:>{COLUMN_WIDTH}}" for n in short) + "   latent")
    for i, w in enumerate(response.waypoints):
        latent = " ".join(f"{v:+.3f}" for v in w.latent)
        print(f"{i:>4} " + " ".join(f"{v:>{COLUMN_WIDTH}.2f}" for v in w.positions_deg) + f"   {latent}")
    m = response.metrics
    print(
        f"planner {planner_name(response.planner)}  model {response.model or '-'}  "
        f"size label {response.encode_condition.size_label:+.2f} -> {response.decode_condition.size_label:+.2f}"
    )
    print(
        f"max jump {m.max_joint_jump_deg:.2f} deg  mean jump {m.mean_joint_jump_deg:.2f} deg  "
        f"aperture deviation {m.aperture_deviation_mm:.2f} mm  endpoint errors "
        f"{m.initial_error_deg:.2f} / {m.target_error_deg:.2f} deg  limit excess {m.max_limit_excess_deg:.2f} deg  "
        f"{response.plan_ms:.2f} ms"
    )
    if response.HasField("solver"):
        r = response.solver
        print(
            f"solver {r.method}: {r.status}, {r.iterations} iterations, cost {r.cost_before['total']:.1f} -> "
            f"{r.cost_after['total']:.1f}{' (fell back to the straight line)' if r.fell_back_to_linear else ''}, {r.solve_ms:.1f} ms"
        )
    if response.HasField("validation"):
        v = response.validation
        verdict = "held" if v.success else f"failed at waypoint {v.first_failing_step}: {v.failure_reason}"
        print(f"validation: {v.held_runs}/{v.runs} runs held ({verdict}); grip margin {v.grip_margin_n:.2f} N; {v.sim_ms:.0f} ms")
        for c in v.waypoints:
            print(f"  step {c.step:>3}: {', '.join(c.fingers_in_contact) or 'no contact':<36} {c.normal_force_n:6.2f} N  drift {c.displacement_mm:5.1f} mm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--address", default="localhost:50051")
    parser.add_argument("--tls-ca", type=Path, help="PEM CA that signed the server's certificate (a server with --tls-cert)")
    parser.add_argument("--tls-cert", type=Path, help="PEM certificate of this client (mutual TLS), with --tls-key")
    parser.add_argument("--tls-key", type=Path, help="PEM private key of --tls-cert")
    parser.add_argument("--hand", default="icub")
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", help="plan a regrasp and print the trajectory")
    angles = "grasp type name or comma-separated motor angles (deg), one per motor of the hand (see: describe)"
    plan.add_argument("--from", dest="initial", required=True, help=angles)
    plan.add_argument("--to", dest="target", required=True, help=angles)
    plan.add_argument("--object", type=int, required=True, help="object configuration id (see: describe)")
    plan.add_argument("--planner", choices=sorted(PLANNERS), default="linear")
    plan.add_argument("--steps", type=int, default=10)
    plan.add_argument("--size-offset", type=float, default=None, help="default -0.5 (paper 000)")
    plan.add_argument("--model", default="")
    plan.add_argument("--validate", action="store_true", help="simulate the plan in MuJoCo and print the report")
    plan.add_argument("--runs", type=int, default=0, help="validation runs (0 means 3)")
    sub.add_parser("describe", help="print the hand's motors, objects and library grasps")
    args = parser.parse_args(argv)

    if (args.tls_cert is None) != (args.tls_key is None) or (args.tls_cert is not None and args.tls_ca is None):
        parser.error("--tls-cert and --tls-key go together, and need --tls-ca")
    tls = {k: getattr(args, k).read_bytes() for k in ("tls_ca", "tls_cert", "tls_key") if getattr(args, k) is not None}
    with RegraspClient(args.address, **tls) as client:
        try:
            description = client.describe(args.hand)
            if args.command == "describe":
                for m in description.motors:
                    print(f"motor {m.name:<16} [{m.min_deg:6.1f}, {m.max_deg:6.1f}] deg")
                for o in description.objects:
                    print(f"object {o.id:>2} {o.name:<40} size {o.size_label:.1f}  grasps: {', '.join(o.library_grasps)}")
                return 0
            response = client.plan(
                _grasp(args.initial), _grasp(args.target), args.object, hand=args.hand, planner=args.planner,
                steps=args.steps, size_offset=args.size_offset, model=args.model, validate=args.validate, runs=args.runs,
            )
        except ServiceError as error:
            print(f"error: {error.code}: {error.details}", file=sys.stderr)
            return 1
    print_plan(response, [m.name for m in description.motors])
    return 0


if __name__ == "__main__":
    sys.exit(main())

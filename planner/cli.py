"""Command line client for a running server, and the viewer of a validated run.

    python -m planner.cli plan --from tripod --to palmar_pinch --object 2 [--validate] [--out plan.mcap]
    python -m planner.cli validate --trajectory plan.mcap --object 2 [--current DEG,...] [--out run.mcap]
    python -m planner.cli view plan.mcap [--port 8080]
    python -m planner.cli describe
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from planner.export.files import SUFFIXES, read_plan_file, trajectory_deg_for, write_plan_file
from planner.export.mcap_io import read_mcap
from planner.export.types import FileError, PlanFile, TrajectoryData
from planner.service.client import (
    PLANNERS,
    SOLVERS,
    JointPositions,
    ObjectSpec,
    OptimiserWeights,
    PlanRegraspResponse,
    RegraspClient,
    ServiceError,
    ValidateTrajectoryRequest,
    Waypoint,
    planner_name,
)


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
    if response.HasField("search"):
        r = response.search
        print(
            f"search ({r.space}): {r.status}, {r.iterations} iterations, {r.rollouts} rollouts, chosen {r.chosen} "
            f"(cost {r.cost:.2f}, held {r.held_scenes}/{r.scenes} search scenes), {r.search_ms:.0f} ms"
        )
    if response.HasField("validation"):
        print_validation(response.validation)


def print_validation(v) -> None:
    verdict = "held" if v.success else f"failed at waypoint {v.first_failing_step}: {v.failure_reason}"
    print(f"validation: {v.held_runs}/{v.runs} runs held ({verdict}); grip margin {v.grip_margin_n:.2f} N; {v.sim_ms:.0f} ms")
    for c in v.waypoints:
        print(f"  step {c.step:>3}: {', '.join(c.fingers_in_contact) or 'no contact':<36} {c.normal_force_n:6.2f} N  drift {c.displacement_mm:5.1f} mm")

WEIGHT_NAMES = tuple(f.name for f in OptimiserWeights.DESCRIPTOR.fields)  # each OPTIMISED weight gets a flag


def _out_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() not in SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text}: write .mcap (ROS 2) or .json")
    return path


def _angles_deg(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated motor angles in degrees") from None


def _add_validation_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=0, help="validation runs (0 means 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the validation's perturbations")
    parser.add_argument("--step-s", type=float, default=None, help="seconds between waypoints (default 0.3; [0.05, 5])")


def build_parser() -> argparse.ArgumentParser:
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
    _add_validation_flags(plan)
    plan.add_argument("--decoded-ends", action="store_true", help="paper 000's plan with decoded ends (not anchored)")
    plan.add_argument("--repair", action="store_true", help="with --validate: replan a plan that does not hold every run")
    plan.add_argument("--solver", choices=sorted(SOLVERS), default="osqp", help="OPTIMISED: the SQP (osqp) or the IPOPT reference")
    for name in WEIGHT_NAMES:
        plan.add_argument(f"--weight-{name.replace('_', '-')}", dest=f"weight_{name}", type=float, default=None,
                          metavar="W", help=f"OPTIMISED: the {name} cost weight (unset: the default)")
    plan.add_argument("--search-space", choices=("synergy", "joint"), default=None, help="SIMULATED: where it searches (default joint)")
    for name, kind in (("candidates", int), ("scenes", int), ("rollouts", int), ("timestep_s", float)):
        plan.add_argument(f"--search-{name.replace('_', '-')}", dest=f"search_{name}", type=kind, default=None,
                          help=f"SIMULATED: the search's {name} (unset: the default; see describe)")
    plan.add_argument("--out", type=_out_path, help="write the plan to FILE.mcap (ROS 2 JointTrajectory) or FILE.json; "
                      "with --validate also the recording of the validated run")
    validate = sub.add_parser("validate", help="validate a trajectory from a file (.mcap or .json), as ValidateTrajectory does")
    validate.add_argument("--trajectory", type=Path, required=True, help="a file written by plan --out, or any MCAP with one JointTrajectory")
    validate.add_argument("--object", type=int, default=None, help="object configuration id (default: the file's)")
    validate.add_argument("--current", type=_angles_deg, default=None,
                          help="the posture (deg, comma-separated) holding the object before waypoint 0 (default: the file's held grasp, else waypoint 0)")
    validate.add_argument("--last-waypoint-grips", action=argparse.BooleanOptionalAction, default=None,
                          help="the last waypoint is a grasp of the object, which sizes it too (default: what the file says; "
                          "plan --out files say yes, as PlanRegrasp validates its plans)")
    _add_validation_flags(validate)
    validate.add_argument("--out", type=_out_path, help="write the trajectory and the recording of the validated run")
    view = sub.add_parser("view", help="serve a browser viewer of the validated run a file holds")
    view.add_argument("file", type=Path, help="a .mcap or .json written with --validate --out")
    view.add_argument("--host", default="127.0.0.1", help="interface to listen on (default: loopback only)")
    view.add_argument("--port", type=int, default=8080)
    sub.add_parser("describe", help="print the hand's motors, objects and library grasps")
    return parser


def _search(args: argparse.Namespace) -> dict[str, float | int | str] | None:
    given = {n: getattr(args, f"search_{n}") for n in ("candidates", "scenes", "rollouts", "timestep_s") if getattr(args, f"search_{n}") is not None}
    if args.search_space is not None:
        given["space"] = args.search_space
    return given or None


def _weights(args: argparse.Namespace) -> dict[str, float] | None:
    given = {n: getattr(args, f"weight_{n}") for n in WEIGHT_NAMES if getattr(args, f"weight_{n}") is not None}
    return given or None


def _plan_file(response: PlanRegraspResponse, args: argparse.Namespace, motor_names: tuple[str, ...]) -> PlanFile:
    """What ``plan --out`` writes: the response's waypoints and, when validated, the recording
    the server returned (which also says the held grasp)."""
    positions_deg = np.array([list(w.positions_deg) for w in response.waypoints])
    times_s = np.array([w.time_from_start_s for w in response.waypoints])
    recorded = None
    v = response.validation
    if response.HasField("validation") and v.recording_mcap:
        recorded = read_mcap(v.recording_mcap, "the server's recording")
    initial = _grasp(args.initial)
    if recorded is not None and recorded.held_rad is not None:
        held = recorded.held_rad
    elif not isinstance(initial, str):
        held = np.radians(initial)
    else:
        held = None if args.decoded_ends else np.radians(positions_deg[0])  # anchored: waypoint 0 is the held grasp
    info = {"planner": planner_name(response.planner), "model": response.model, "object_id": str(args.object),
            "from": args.initial, "to": args.target, "last_waypoint_grips": "true"}
    return PlanFile(args.hand, TrajectoryData(motor_names, np.radians(positions_deg), times_s), held, info,
                    None if recorded is None else recorded.recording)


def _wrote(path: Path, plan: PlanFile) -> None:
    r = plan.recording
    what = "no recording (add --validate)" if r is None else f"run {r.run}'s recording, {len(r.times_s)} samples"
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB: {len(plan.trajectory.times_s)} waypoints, {what})")


def _last_grips(args: argparse.Namespace, file: PlanFile) -> bool:
    if args.last_waypoint_grips is not None:
        return args.last_waypoint_grips
    return file.info.get("last_waypoint_grips") == "true"


def _validate_request(args: argparse.Namespace, file: PlanFile, motor_names: tuple[str, ...]) -> ValidateTrajectoryRequest:
    source = str(args.trajectory)
    positions_deg, times_s = trajectory_deg_for(file, args.hand, motor_names, source)
    object_id = args.object
    if object_id is None:
        try:
            object_id = int(file.info["object_id"])
        except (KeyError, ValueError):
            raise FileError(source, "does not say its object: pass --object ID") from None
    request = ValidateTrajectoryRequest(
        hand=args.hand, object=ObjectSpec(configuration_id=object_id), runs=args.runs, seed=args.seed,
        waypoints=[Waypoint(positions_deg=list(p), time_from_start_s=float(t)) for p, t in zip(positions_deg, times_s)],
        last_waypoint_grips=_last_grips(args, file), return_recording=args.out is not None,
    )
    # A trajectory whose times are all 0 (a single waypoint at 0) takes step_s.
    if args.step_s is not None:
        request.step_s = args.step_s
    current = args.current
    if current is None and file.held_rad is not None:
        if len(file.held_rad) != len(motor_names):
            raise FileError(f"{source}: held_rad", f"has {len(file.held_rad)} values; the {args.hand} hand has {len(motor_names)} motors")
        current = np.degrees(file.held_rad).tolist()
    if current is not None:
        request.current.CopyFrom(JointPositions(positions_deg=current))
    return request


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "view":
            try:
                from planner.viewer import serve_until_interrupted  # the viewer extra (viser, mjviser)
            except ImportError as error:
                print(f"error: view needs the viewer extra ({error.name} is missing): pip install 'regrasp-planner[viewer]'", file=sys.stderr)
                return 1

            return serve_until_interrupted(args.file, args.host, args.port)
        return _client_command(parser, args)
    except FileError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    except OSError as error:
        where = f"{error.filename}: " if error.filename else ""
        print(f"error: {where}{error.strerror or error}", file=sys.stderr)
        return 1


def _client_command(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if (args.tls_cert is None) != (args.tls_key is None) or (args.tls_cert is not None and args.tls_ca is None):
        parser.error("--tls-cert and --tls-key go together, and need --tls-ca")
    if args.command == "plan" and args.repair and not args.validate:
        parser.error("--repair needs --validate (it replans a plan that does not hold in simulation)")
    trajectory = read_plan_file(args.trajectory) if args.command == "validate" else None  # a bad file fails before any call
    tls = {k: getattr(args, k).read_bytes() for k in ("tls_ca", "tls_cert", "tls_key") if getattr(args, k) is not None}
    with RegraspClient(args.address, **tls) as client:
        try:
            description = client.describe(args.hand)
            motor_names = tuple(m.name for m in description.motors)
            if args.command == "describe":
                for m in description.motors:
                    print(f"motor {m.name:<16} [{m.min_deg:6.1f}, {m.max_deg:6.1f}] deg")
                for o in description.objects:
                    print(f"object {o.id:>2} {o.name:<40} size {o.size_label:.1f}  grasps: {', '.join(o.library_grasps)}")
                return 0
            if args.command == "validate":
                report = client.validate(_validate_request(args, trajectory, motor_names), timeout_s=120.0)
                print_validation(report)
                if args.out is not None:
                    _write_validated(args.out, report, trajectory)
                return 0
            response = client.plan(
                _grasp(args.initial), _grasp(args.target), args.object, hand=args.hand, planner=args.planner,
                steps=args.steps, size_offset=args.size_offset, model=args.model, validate=args.validate, runs=args.runs,
                seed=args.seed, timeout_s=120.0 if args.validate or args.planner == "simulated" else None, step_s=args.step_s, decoded_ends=args.decoded_ends,
                repair=args.repair, solver=args.solver, weights=_weights(args), search=_search(args),
                return_recording=args.validate and args.out is not None,
            )
        except ServiceError as error:
            print(f"error: {error.code}: {error.details}", file=sys.stderr)
            return 1
    print_plan(response, list(motor_names))
    if args.out is not None:
        if response.HasField("validation") and response.validation.recording_left_out:
            print(f"warning: no recording in {args.out}: {response.validation.recording_left_out}", file=sys.stderr)
        plan_file = _plan_file(response, args, motor_names)
        write_plan_file(args.out, plan_file)
        _wrote(args.out, plan_file)
    return 0


def _write_validated(path: Path, report, trajectory: PlanFile) -> None:
    """The validated trajectory with its recording, as the server returned them (one MCAP file)."""
    if report.recording_left_out:
        print(f"warning: no recording in {path}: {report.recording_left_out}", file=sys.stderr)
        recorded = trajectory
    else:
        recorded = read_mcap(report.recording_mcap, "the server's recording")
        recorded = PlanFile(recorded.hand, recorded.trajectory, recorded.held_rad, {**trajectory.info, **recorded.info}, recorded.recording)
    write_plan_file(path, recorded)
    _wrote(path, recorded)


if __name__ == "__main__":
    sys.exit(main())

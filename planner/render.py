"""Render a validated regrasp to PNG frames and optionally a GIF (Pillow, the "render" extra), headless.

    python -m planner.render --object 2 --from tripod --to palmar_pinch --out DIR [--gif]

Plans the regrasp in-process (library grasps of the configuration), validates it, and renders
run 0 of the validation with MuJoCo's offscreen renderer (planner.validate.frames). MUJOCO_GL
defaults to egl here (Mesa's libEGL works without a display); osmesa needs libosmesa6.

It lives above both planning and validation because it calls both: inside planner/validate/ it
made planning -> validate -> planning a cycle.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from planner.planning import load_context, plan_regrasp
from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest, ValidationSpec


def write_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image  # the optional "render" extra: pip install -e '.[render]'

    Image.fromarray(rgb).save(path)


def main(argv: list[str] | None = None) -> int:
    # MuJoCo picks its GL backend when it is first imported. Nothing above imports it (planning
    # does not), so Mesa's EGL, which renders without a display, can still be chosen here.
    os.environ.setdefault("MUJOCO_GL", "egl")
    from planner.validate.frames import render_frames

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--object", type=int, required=True, help="configuration id")
    parser.add_argument("--from", dest="initial", required=True, help="library grasp type of the start")
    parser.add_argument("--to", dest="target", required=True, help="library grasp type of the goal")
    parser.add_argument("--planner", default="linear", choices=[p.value for p in PlannerKind])
    parser.add_argument("--size-offset", type=float, default=None)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=float, default=25.0, help="frames per simulated second")
    parser.add_argument("--size", default="480x360", help="WIDTHxHEIGHT")
    parser.add_argument("--gif", action="store_true", help="also write trajectory.gif")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)

    ctx = load_context(args.hand)
    request = RegraspRequest(
        args.hand, LibraryGrasp(args.initial), LibraryGrasp(args.target), ConfigurationRef(args.object),
        PlannerKind(args.planner), args.steps, args.size_offset,
    )
    plan = plan_regrasp(request, ctx)
    validator = ctx.validator
    # From the grasp the hand holds (the request's initial posture), at the plan's times, the
    # object sized by both grasps, as PlanRegrasp validates it.
    spec = ValidationSpec(plan.object, plan.positions_deg, plan.times_s, plan.initial_deg, 1, args.seed, last_grips=True)
    report = validator.validate(spec)
    sim = validator.simulate(spec, [0])
    width, height = (int(v) for v in args.size.split("x"))
    every = max(1, round(1.0 / (args.fps * validator.settings.timestep_s)))
    frames = render_frames(sim.models[0], sim.states[0], every, width, height)
    args.out.mkdir(parents=True, exist_ok=True)
    for k, frame in enumerate(frames):
        write_png(args.out / f"frame_{k:04d}.png", frame)
    if args.gif:
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(args.out / "trajectory.gif", save_all=True, append_images=images[1:], duration=int(1000 / args.fps), loop=0)
    run = report.run_reports[0]
    print(
        f"{len(frames)} frames in {args.out}; held={run.held} first_failing_step={run.first_failing_step} "
        f"{run.failure_reason!r} grip_margin={run.grip_margin_n:.2f} N"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Render a validated regrasp to PNG frames and optionally a GIF (Pillow, the "render" extra), headless.

    MUJOCO_GL=egl python -m planner.validate.render --object 2 --from tripod --to palmar_pinch --out DIR

Plans the regrasp in-process (library grasps of the configuration), validates it, and renders
run 0 of the validation with MuJoCo's offscreen renderer. MUJOCO_GL defaults to egl here (Mesa's
libEGL works without a display); osmesa needs libosmesa6.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import mujoco
import numpy as np

from planner.planning import load_context, plan_regrasp
from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest
from planner.validate.protocol import STATE_SPEC


def write_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image  # the optional "render" extra: pip install -e '.[render]'

    Image.fromarray(rgb).save(path)


def camera() -> mujoco.MjvCamera:
    # Gravity is +z (palm down): look up at the palmar side from below and in front.
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [0.04, -0.01, 0.03]
    cam.distance = 0.28
    cam.azimuth = 200.0
    cam.elevation = -160.0
    return cam


def render_frames(model: mujoco.MjModel, states: np.ndarray, every: int, width: int, height: int) -> list[np.ndarray]:
    data = mujoco.MjData(model)
    cam = camera()
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for k in range(0, states.shape[0], every):
            mujoco.mj_setState(model, data, states[k], STATE_SPEC)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, cam)
            frames.append(renderer.render().copy())
    return frames


def main(argv: list[str] | None = None) -> int:
    if not os.environ.get("MUJOCO_GL"):
        # MuJoCo picks its GL backend when first imported (already done by the package), so
        # start again with Mesa's EGL, which renders without a display.
        os.execve(sys.executable, [sys.executable, "-m", "planner.validate.render", *(sys.argv[1:] if argv is None else argv)],
                  {**os.environ, "MUJOCO_GL": "egl"})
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
    report = validator.validate(plan.object, plan.positions_deg, runs=1, seed=args.seed)
    sim = validator.simulate(plan.object, plan.positions_deg, [0], args.seed)
    width, height = (int(v) for v in args.size.split("x"))
    every = max(1, round(1.0 / (args.fps * validator.settings.timestep_s)))
    model = sim.models[0]
    model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    frames = render_frames(model, sim.states[0], every, width, height)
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

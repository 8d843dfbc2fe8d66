"""Plan files by name: .mcap or .json, and the checks a trajectory from a file must pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.export.conventions import MIN_TIME_STEP_S
from planner.export.json_io import plan_json, read_json
from planner.export.mcap_io import MAGIC, mcap_bytes, read_mcap
from planner.export.types import FileError, PlanFile

SUFFIXES = (".mcap", ".json")


def write_plan_file(path: Path, plan: PlanFile) -> None:
    """Write ``plan`` to ``path``, MCAP or JSON by its suffix."""
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        path.write_bytes(mcap_bytes(plan))
    elif suffix == ".json":
        path.write_text(plan_json(plan))
    else:
        raise FileError(str(path), f"unknown file type {path.suffix!r}: write .mcap (ROS 2) or .json")


def read_plan_file(path: Path) -> PlanFile:
    """The plan a .mcap or .json file holds (told apart by content, not name). FileError names what is wrong."""
    try:
        data = path.read_bytes()
    except OSError as error:
        raise FileError(str(path), f"cannot read it ({error.strerror})") from None
    if data.startswith(MAGIC):
        return read_mcap(data, str(path))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FileError(str(path), "neither MCAP (no MCAP magic) nor UTF-8 JSON") from None
    return read_json(text, str(path))


def trajectory_deg_for(plan: PlanFile, hand: str, motor_names: tuple[str, ...], source: str) -> tuple[np.ndarray, np.ndarray]:
    """The file's waypoints as (positions_deg in ``motor_names`` order, times_s), checked against
    the hand: the file's hand (when it names one) must be ``hand``, its joint names exactly the
    hand's motors (any order), its times finite, from >= 0, increasing by >= MIN_TIME_STEP_S."""
    t = plan.trajectory
    if plan.hand and plan.hand != hand:
        raise FileError(f"{source}: hand", f"the trajectory is for the {plan.hand!r} hand, not {hand!r} (pass --hand {plan.hand})")
    names = list(t.joint_names)
    unknown = [n for n in names if n not in motor_names]
    if unknown:
        raise FileError(f"{source}: joint_names", f"unknown to the {hand} hand: {', '.join(unknown)} (its motors: {', '.join(motor_names)})")
    if len(set(names)) != len(names):
        raise FileError(f"{source}: joint_names", "a joint is named twice")
    missing = [m for m in motor_names if m not in names]
    if missing:
        raise FileError(f"{source}: joint_names", f"missing the {hand} hand's motors {', '.join(missing)}")
    if t.positions_rad.shape[0] == 0:
        raise FileError(f"{source}: points", "the trajectory has no points")
    if not np.all(np.isfinite(t.positions_rad)):
        raise FileError(f"{source}: points", "positions must be finite")
    times = np.asarray(t.times_s, dtype=np.float64)
    if not np.all(np.isfinite(times)) or times[0] < 0:
        raise FileError(f"{source}: time_from_start", "times must be finite and start at >= 0 s")
    steps = np.diff(times)
    if np.any(steps < MIN_TIME_STEP_S):
        k = int(np.argmax(steps < MIN_TIME_STEP_S)) + 1
        raise FileError(
            f"{source}: points[{k}].time_from_start",
            f"{times[k]:.3f} s after {times[k - 1]:.3f} s: times must increase by at least {MIN_TIME_STEP_S} s",
        )
    order = [names.index(m) for m in motor_names]
    return np.degrees(t.positions_rad[:, order]), times

"""The render CLI draws a validated regrasp headless (MuJoCo's offscreen renderer over EGL)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
from PIL import Image

from planner.hands import REPO_ROOT


def test_render_writes_frames_that_show_the_scene(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "planner.render", "--object", "2", "--from", "tripod", "--to", "palmar_pinch",
         "--steps", "2", "--fps", "4", "--size", "160x120", "--gif", "--out", str(tmp_path)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300, env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert result.returncode == 0, result.stderr[-2000:]
    frames = sorted(tmp_path.glob("frame_*.png"))
    assert len(frames) >= 4 and (tmp_path / "trajectory.gif").is_file()
    image = np.asarray(Image.open(frames[len(frames) // 2]))
    assert image.shape == (120, 160, 3)
    # not a blank frame: the hand and the ball give many distinct colours
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50

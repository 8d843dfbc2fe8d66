"""The browser viewer of a validated run (python -m planner.cli view FILE): viser serves the
page, mjviser draws the recorded MuJoCo scene (the "viewer" extra)."""

from planner.viewer.app import RunViewer, serve_until_interrupted

__all__ = ["RunViewer", "serve_until_interrupted"]

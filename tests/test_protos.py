"""The committed stubs are what protos/generate.py makes from the .proto today."""

from __future__ import annotations

import subprocess
import sys

from planner.hands import REPO_ROOT


def test_generated_stubs_match_the_proto(tmp_path):
    subprocess.run([sys.executable, str(REPO_ROOT / "protos" / "generate.py"), "--out", str(tmp_path)], check=True)
    committed = REPO_ROOT / "planner" / "service" / "generated"
    fresh_files = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert fresh_files == sorted(
        p.relative_to(committed) for p in committed.rglob("*") if p.is_file() and "__pycache__" not in p.parts
    )
    for rel in fresh_files:
        assert (tmp_path / rel).read_text() == (committed / rel).read_text(), f"{rel} drifted: run python protos/generate.py"

"""planner.data: where a hand's recorded grasps are read from (flag, $REGRASP_DATA_DIR, ../shared)."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.data import DATA_DIR_ENV, resolve_data_dir


def test_the_flag_may_name_a_hand_folder_or_the_root_of_every_hand(data_dir: Path):
    root = data_dir.parent
    assert resolve_data_dir("icub", data_dir) == data_dir
    assert resolve_data_dir("icub", root) == data_dir
    assert resolve_data_dir("shadow", root) == root / "shadow"


def test_the_variable_set_to_the_root_serves_each_hand(data_dir: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv(DATA_DIR_ENV, str(data_dir.parent))
    assert resolve_data_dir("icub") == data_dir
    assert resolve_data_dir("shadow") == data_dir.parent / "shadow"


def test_a_folder_without_grasps_is_an_error_naming_it(tmp_path: Path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        resolve_data_dir("icub", tmp_path)

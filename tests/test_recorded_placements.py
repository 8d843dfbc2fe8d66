"""The recorded grasps' placements (planner/kinematics/recorded_placements.py): the search's own
results, kept for postures near them only where in contact, the search's elsewhere."""

from __future__ import annotations

import numpy as np
import pytest

from planner.data import load_grasp_data, resolve_data_dir, training_subset
from planner.kinematics import grasp_placement
from planner.kinematics.placement import shape_key
from planner.kinematics.recorded_placements import NEAR_DEG, RecordedPlacements


@pytest.fixture(scope="module", params=["icub", "shadow"])
def any_ctx(request):
    return request.getfixturevalue("ctx" if request.param == "icub" else "shadow_ctx")


def _entries(ctx):
    assert ctx.recorded_placements is not None, "models/<hand>/placements.json is shipped"
    return [e for group in ctx.recorded_placements.by_shape.values() for e in group]


def test_the_shipped_placements_are_the_searchs_of_every_recorded_training_grasp(any_ctx):
    """Every recorded training grasp has its entry, and the search from scratch finds it again
    (within 0.5 mm: the refinement, a nonconvex least squares, turns the last bits of another CPU
    or of the compiled functions against CasADi's virtual machine into another stop, 3 of the
    330 iCub entries by 0.002-0.13 mm in a full test run; the ninth part's change of the search
    moved 11 by over 1 mm): a table left behind by a change of the search fails here. Run
    `python -m planner.train --hand <hand> --only none` to write it anew."""
    ctx = any_ctx
    hand = ctx.hand
    train = training_subset(hand, load_grasp_data(hand, resolve_data_dir(hand.name)))
    entries = _entries(ctx)
    assert len(entries) == len(train)
    assert sorted(tuple(e.positions_deg) for e in entries) == sorted(tuple(q) for q in train.positions_deg)
    moved = []
    for e in entries:
        obj = hand.configurations[e.configuration_id]
        assert np.array_equal(e.open_deg, hand.preshape_deg(e.positions_deg))
        searched = grasp_placement.search_placement(hand.kinematics, hand.fingers.thumb, obj, e.positions_deg, e.open_deg)
        gap_mm = float(np.linalg.norm(searched.pose.translation - e.pose.translation)) * 1e3
        turn = float(np.linalg.norm(searched.pose.rotation - e.pose.rotation))
        if searched.opposing != e.opposing or gap_mm > 0.5 or turn > 1e-2 or abs(searched.span_fraction - e.span_fraction) > 1e-2:
            moved.append((e.data_row, gap_mm))
    assert len(moved) <= 3, moved


def test_the_table_reads_back_to_the_bit(ctx, tmp_path):
    path = tmp_path / "placements.json"
    ctx.recorded_placements.save(path)
    again = RecordedPlacements.load(path, ctx.hand.name, ctx.hand.n_motors, ctx.hand.configurations)
    for a, b in zip(_entries(ctx), [e for group in again.by_shape.values() for e in group]):
        assert a.data_row == b.data_row and a.opposing == b.opposing and a.span_fraction == b.span_fraction
        assert np.array_equal(a.positions_deg, b.positions_deg) and np.array_equal(a.open_deg, b.open_deg)
        assert np.array_equal(a.pose.homogeneous, b.pose.homogeneous)


def test_a_table_of_another_hand_or_shape_is_refused_naming_the_file(ctx, shadow_ctx, tmp_path):
    import json

    hand = ctx.hand
    path = tmp_path / "placements.json"
    shadow_ctx.recorded_placements.save(path)
    with pytest.raises(ValueError, match=r"placements.json: the placements of hand 'shadow', not 'icub'"):
        RecordedPlacements.load(path, hand.name, hand.n_motors, hand.configurations)
    ctx.recorded_placements.save(path)
    payload = json.loads(path.read_text())
    payload["entries"][3]["positions_deg"] = payload["entries"][3]["positions_deg"][:-1]
    path.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match=r"entry 3: want 9 motors"):
        RecordedPlacements.load(path, hand.name, hand.n_motors, hand.configurations)


def test_a_recorded_grasp_and_its_library_copy_get_the_recorded_placement(ctx):
    """library.json keeps its postures to 1e-6 deg: still the recorded grasp."""
    hand = ctx.hand
    for entry in ctx.library.entries[:12]:
        obj = hand.configurations[entry.configuration_id]
        near = ctx.recorded_placements.near(shape_key(obj), entry.positions_deg)
        assert near is not None and near.data_row == entry.data_row
        placed = grasp_placement.place_object(
            hand.kinematics, hand.fingers.thumb, obj, entry.positions_deg, hand.preshape_deg(entry.positions_deg)
        )
        assert placed.pose is near.pose and placed.span_fraction == near.span_fraction


def test_a_posture_near_a_recorded_grasp_keeps_its_placement_only_where_in_contact(any_ctx):
    """Training grasps moved by up to 1 deg: the placement is the nearest recorded grasp's
    where that is in contact at the posture's own place on its closing path (most of them),
    else the search's from scratch, the same to the bit; moved past NEAR_DEG, the search's."""
    ctx = any_ctx
    hand = ctx.hand
    kinematics, thumb = hand.kinematics, hand.fingers.thumb
    train = training_subset(hand, load_grasp_data(hand, resolve_data_dir(hand.name)))
    rng = np.random.default_rng(5)
    kept = searched = 0
    for i in rng.permutation(len(train))[:24]:
        obj = hand.configurations[int(train.configuration_ids[i])]
        recorded = np.array(train.positions_deg[i])
        held = np.clip(recorded + rng.uniform(-1.0, 1.0, recorded.shape), np.minimum(hand.lower_deg, recorded), np.maximum(hand.upper_deg, recorded))
        opened = hand.preshape_deg(held)
        near = ctx.recorded_placements.near(shape_key(obj), held)
        assert near is not None
        placed = grasp_placement.place_object(kinematics, thumb, obj, held, opened)
        if placed.pose is near.pose:
            kept += 1
            contacts = grasp_placement._contacts(kinematics, obj)
            labels = [label[0] for label in contacts.pair_labels]
            assert grasp_placement._ContactResiduals(contacts, labels, thumb, placed.opposing, held, opened).found(placed)
            assert placed.opposing == near.opposing and 0.0 <= placed.span_fraction <= 1.0
        else:
            searched += 1
            alone = grasp_placement.search_placement(kinematics, thumb, obj, held, opened)
            assert np.array_equal(placed.pose.homogeneous, alone.pose.homogeneous) and placed.span_fraction == alone.span_fraction
    assert kept >= 12, (kept, searched)

    # far from every recorded grasp of the object: the search alone
    obj = hand.configurations[int(train.configuration_ids[0])]
    far = np.array(train.positions_deg[0])
    others = ctx.recorded_placements._postures_deg[shape_key(obj)]
    for k in range(far.size):
        far[k] = hand.lower_deg[k] if far[k] - hand.lower_deg[k] > hand.upper_deg[k] - far[k] else hand.upper_deg[k]
    assert np.min(np.max(np.abs(others - far), axis=1)) > NEAR_DEG
    assert ctx.recorded_placements.near(shape_key(obj), far) is None
    placed = grasp_placement.place_object(kinematics, thumb, obj, far, hand.preshape_deg(far))
    alone = grasp_placement.search_placement(kinematics, thumb, obj, far, hand.preshape_deg(far))
    assert np.array_equal(placed.pose.homogeneous, alone.pose.homogeneous)

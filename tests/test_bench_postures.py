"""The postures the speed benchmarks time: never exactly a recorded grasp, new at every request."""

from __future__ import annotations

import numpy as np

from planner.bench.pairs import FreshPostures, paper_pairs
from planner.data import load_grasp_data


def test_fresh_postures_are_new_at_every_request_near_a_held_out_pair_and_within_the_limits(ctx, data_dir):
    hand = ctx.hand
    data = load_grasp_data(hand, data_dir)
    fresh = FreshPostures(hand, data, perturb_deg=1.0, seed=7)
    pairs = paper_pairs(hand, data, seed=7)
    drawn = [fresh.next() for _ in range(len(pairs) + 1)]
    for (configuration, initial, target), pair in zip(drawn, pairs):
        assert configuration == pair.configuration_id
        for moved, recorded in ((initial, pair.initial_deg), (target, pair.target_deg)):
            assert 0.0 < np.max(np.abs(moved - recorded)) <= 1.0
            # never further past a limit than the recorded posture
            assert np.all(moved >= np.minimum(hand.lower_deg, recorded)) and np.all(moved <= np.maximum(hand.upper_deg, recorded))
    # the pair list comes round again, the postures do not
    assert drawn[-1][0] == drawn[0][0] and not np.array_equal(drawn[-1][1], drawn[0][1])
    # the same seed draws the same postures
    again = FreshPostures(hand, data, perturb_deg=1.0, seed=7).next()
    assert np.array_equal(again[1], drawn[0][1]) and np.array_equal(again[2], drawn[0][2])


def test_the_placement_benchmark_times_both_ends_of_fresh_pairs_by_shape(ctx, data_dir, capsys):
    from planner.bench import speed

    hand = ctx.hand
    data = load_grasp_data(hand, data_dir)
    fresh = FreshPostures(hand, data, perturb_deg=1.0, seed=7)
    assert speed._placements(ctx, fresh, repeats=3) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[1]: line for line in lines if line.startswith("placement")}
    assert "n=6 " in rows["all"]  # both ends of 3 pairs, the warm-up's left out
    shapes = {hand.configurations[p.configuration_id].shape for p in paper_pairs(hand, data, seed=7)[speed.WARM_UP : speed.WARM_UP + 3]}
    assert set(rows) == {"all", *shapes}


def test_a_robots_request_moves_its_initial_posture_and_names_its_target_and_streams_differ(ctx, data_dir):
    """to-named (planner.bench.speed): the pair's initial posture moved, its target the pair's
    grasp type, which the library holds for that object; another stream of perturbations never
    gives fresh's postures (whose placements would be cached)."""
    hand = ctx.hand
    data = load_grasp_data(hand, data_dir)
    pairs = paper_pairs(hand, data, seed=7)
    fresh = FreshPostures(hand, data, perturb_deg=1.0, seed=7)
    named = FreshPostures(hand, data, perturb_deg=1.0, seed=7, stream=2)
    for pair in pairs:
        configuration, initial, target_type = named.next_to_named()
        _, fresh_initial, _ = fresh.next()
        assert configuration == pair.configuration_id and target_type == pair.target_type
        assert 0.0 < np.max(np.abs(initial - pair.initial_deg)) <= 1.0
        assert not np.array_equal(initial, fresh_initial)
        assert ctx.library.lookup(configuration, target_type, "target").grasp_type == target_type


def test_held_out_fresh_postures_are_of_the_configurations_outside_the_training_set(ctx, data_dir):
    """--held-out-objects: the 8 configurations no model trained on, whose objects the recorded
    placements do not hold."""
    from planner.bench.pairs import held_out_configuration_ids
    from planner.kinematics.placement import shape_key

    hand = ctx.hand
    data = load_grasp_data(hand, data_dir)
    held_out = held_out_configuration_ids(hand)
    assert len(held_out) == 8 and not set(held_out) & set(hand.training_configuration_ids)
    fresh = FreshPostures(hand, data, perturb_deg=1.0, seed=7, configuration_ids=held_out)
    drawn = {fresh.next()[0] for _ in range(5 * len(held_out))}
    assert drawn == set(held_out)
    assert all(shape_key(hand.configurations[c]) not in ctx.recorded_placements.by_shape for c in held_out)

"""The optimiser's kinematic rows (planner/optimise/symbolic/residuals.py) as compiled C and in
CasADi's virtual machine: the same values, equal to what Pinocchio and coal compute, a Jacobian
equal to their finite differences; without a compiler every plan still runs, the same, and the
server starts and says which backend it uses."""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time

import casadi
import grpc
import numpy as np
import pytest

from planner.hands import REPO_ROOT
from planner.kinematics import FINGER_FINGER, FINGER_OBJECT, compiled_placement
from planner import compiled
from planner.optimise import OptimiserWeights, optimise_path
from planner.optimise.decoder import decoder_functions
from planner.optimise.path import kinematic_terms, object_placer
from planner.optimise.problem import build_problem, interior_postures, kinematic_residuals
from planner.optimise.config import OptimiserSettings
from planner.optimise.symbolic import evaluation
from planner.kinematics.distances import object_kind
from planner.kinematics.symbolic import symbolic_kinematics
from planner.optimise.symbolic.residuals import BOUND_MARGIN_MM, BOUNDED_KINDS, stage_evaluation
from planner.service.generated.regrasp.v1 import regrasp_pb2 as pb
from planner.service.generated.regrasp.v1 import regrasp_pb2_grpc as pb_grpc
from planner.service.ports import free_port
from planner.types import Condition

HAS_COMPILER = compiled.backend().name == "compiled"
# (configuration id, initial and target library grasp index): a ball, a box and a cylinder
SHAPES = {"ball": (1, 0, 1), "box": (16, 1, 0), "cylinder": (5, 0, 2)}
LATENT_DIM = 2  # the shipped synergies': the stage is built for their dq/dz
# the grip term on, so that its rows are exercised too
WEIGHTS = OptimiserWeights(grip=1.0)


def _problem(ctx, configuration_id: int, a: int, b: int, weights: OptimiserWeights = WEIGHTS, with_object: bool = True):
    hand, synergy = ctx.hand, ctx.synergies["cvae"]
    obj = hand.configurations[configuration_id]
    types = ctx.library.grasp_types_for(configuration_id)
    first, second = types[a % len(types)], types[b % len(types)]
    initial = ctx.library.lookup(configuration_id, first, "initial").positions_deg
    target = ctx.library.lookup(configuration_id, second, "target").positions_deg
    condition = Condition(obj.size_label, obj.shape)
    encode, decode = condition.vector(hand.shapes), condition.shifted(hand.default_size_offset).vector(hand.shapes)
    settings = OptimiserSettings().for_hand(hand)
    functions = decoder_functions(synergy)
    terms = kinematic_terms(hand, settings, obj if with_object else None)
    problem = build_problem(
        terms, functions, obj if with_object else None, synergy.encode(initial, encode), synergy.encode(target, encode),
        decode, 10, weights, settings, hand.lower_deg, hand.upper_deg, first, second,
        anchor_deg=(initial, target), plain_condition=encode,
        object_placer=object_placer(hand, obj) if with_object else None,
    )
    return problem, functions, terms


def _directions(problem, seed: int = 0) -> np.ndarray:
    """Random directions in the motors at each interior waypoint (m, n_motors, LATENT_DIM), of
    the size of the decoder's dq/dz (tens of degrees per latent unit)."""
    return np.random.default_rng(100 + seed).normal(0.0, 20.0, (problem.n_interior, problem.n_motors, LATENT_DIM))


def _postures(problem, functions, seed: int = 0) -> np.ndarray:
    """The line's interior postures moved by up to 5 deg: away from where the line was evaluated."""
    line = interior_postures(problem, functions, problem.z_line).positions_deg
    return line + np.random.default_rng(seed).uniform(-5.0, 5.0, line.shape)


@pytest.fixture(scope="module", params=[*SHAPES, "none"])
def case(request, ctx):
    if request.param == "none":
        problem, functions, terms = _problem(ctx, *SHAPES["box"], with_object=False)
    else:
        problem, functions, terms = _problem(ctx, *SHAPES[request.param])
        assert object_kind(terms) == request.param
    return request.param, problem, functions, terms


def test_sx_function_computes_a_repeated_expression_once_with_the_same_values(ctx):
    """compiled.sx_function (CasADi's common subexpression elimination): the hand's forward
    kinematics, whose rotations every point repeats, and their derivatives along two seeds, as the
    stage builds them; fewer operations, the same values to the bit."""
    kin = symbolic_kinematics(ctx.hand.kinematics)
    q = casadi.SX.sym("q", kin.function.size1_in(0))
    seeds = casadi.SX.sym("seeds", LATENT_DIM, q.shape[0])
    outputs = []
    for points in kin.function(q):
        outputs += [points, casadi.mtimes(casadi.jacobian(casadi.vec(points), q), seeds.T)]
    plain = casadi.Function("plain", [q, seeds], outputs)
    merged = compiled.sx_function("merged", [q, seeds], outputs)
    assert merged.n_instructions() < 0.7 * plain.n_instructions()
    rng = np.random.default_rng(3)
    for _ in range(5):
        args = [rng.uniform(0.0, 60.0, q.shape[0]), rng.normal(0.0, 20.0, seeds.shape)]
        for ours, theirs in zip(merged(*args), plain(*args)):
            np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))


@pytest.mark.skipif(not HAS_COMPILER, reason=f"no C compiler: {compiled.backend().reason}")
def test_compiled_c_and_the_virtual_machine_give_the_same_rows(case):
    _, problem, functions, terms = case
    layout = evaluation.problem_stage_layout(problem, terms)
    machine = stage_evaluation(layout, symbolic_kinematics(terms.kinematics), LATENT_DIM)
    built = evaluation.stage_function(terms.kinematics, layout, LATENT_DIM, wait=True)
    assert built is not machine and built.is_a("External")  # a loaded library, not the graph
    parameters = evaluation.stage_parameters(layout, problem, terms)
    for k, (q, seeds) in enumerate(zip(_postures(problem, functions), _directions(problem))):
        at_waypoint = [value[:, k] if value.ndim == 2 else value for value in parameters.values()]
        args = [q, seeds.T, *at_waypoint]
        for ours, theirs in zip(built(*args), machine(*args)):
            np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=1e-12, atol=1e-9)


def test_the_rows_are_what_pinocchio_and_coal_compute(case):
    """The aperture rows from Pinocchio's fingertips, the collision and grip rows from coal's
    distances: the compiled graph is the objective the SQP solved with coal before."""
    kind, problem, functions, terms = case
    q = _postures(problem, functions)
    residuals, _, distances = kinematic_residuals(problem, terms, q, _directions(problem))
    coal = terms.evaluate(q, problem.object_placements, tips=None, tip_jacobians=False)
    object_pairs = terms.pair_kinds == FINGER_OBJECT
    # boxes and cylinders: exact formulas against coal's GJK/EPA at its default tolerance (up to
    # 7e-4 mm for boxes, 1e-3 mm for cylinders)
    tolerance_mm = 2e-3 if kind in ("box", "cylinder") else 1e-6
    if kind == "none":
        assert np.all(np.isinf(distances[:, object_pairs]))
        finite = ~object_pairs
    else:
        finite = np.ones(terms.n_pairs, dtype=bool)
    # A box's or cylinder's pair that no row reads (no grip row, its bound above 0 and its
    # threshold: residuals.py) has its lower bound for a distance: below coal's, above 0.
    bounded = np.zeros_like(distances, dtype=bool)
    if kind in BOUNDED_KINDS:
        bounded[:, object_pairs] = distances[:, object_pairs] < coal.distances_mm[:, object_pairs] - tolerance_mm
        assert bounded.sum() >= 0.1 * distances[:, object_pairs].size  # the bound leaves pairs out
        assert np.all(distances[bounded] > BOUND_MARGIN_MM) and np.all(distances[bounded] > problem.thresholds_mm[bounded])
        holding = np.zeros(terms.n_pairs, dtype=bool)
        if problem.uses_grip:
            holding = problem.grip_masks.any(axis=0)
        assert not np.any(bounded[:, holding])
    exact = finite[None, :] & ~bounded
    np.testing.assert_allclose(distances[exact], coal.distances_mm[exact], atol=tolerance_mm)

    w = problem.weights
    tips = list(problem.aperture_tips)
    gaps_mm = 1000.0 * np.linalg.norm(coal.tips_m[:, tips] - coal.tips_m[:, [problem.thumb_tip]], axis=-1)
    n_ap, n_pairs = len(tips), terms.n_pairs
    np.testing.assert_allclose(residuals[:, :n_ap], np.sqrt(w.aperture) * (gaps_mm - problem.aperture_targets_mm), atol=1e-9)
    expected = np.sqrt(w.collision) * np.maximum(problem.thresholds_mm - coal.distances_mm, 0.0)
    np.testing.assert_allclose(residuals[:, n_ap : n_ap + n_pairs][:, finite], expected[:, finite], atol=10 * tolerance_mm)
    grip = residuals[:, n_ap + n_pairs :]
    if problem.uses_grip:
        nearest = np.stack([np.min(np.where(mask, coal.distances_mm, np.inf), axis=1) for mask in problem.grip_masks], axis=1)
        np.testing.assert_allclose(grip, np.sqrt(w.grip) * np.maximum(nearest - problem.grip_limits_mm, 0.0), atol=10 * tolerance_mm)
        assert np.any(grip > 0)  # the 5 deg moves open some holding finger past its band
    else:
        assert kind == "none" and grip.size == 0


def test_the_jacobian_is_the_rows_finite_differences(case):
    """Every shape (a cylinder's rows at its rim directions held fixed: distances.py): the rows'
    derivatives along the given directions in the motors (the SQP's are dq/dz) against central
    differences along them."""
    kind, problem, functions, terms = case
    _assert_the_jacobian_is_the_differences(problem, functions, terms)


def test_the_jacobian_is_the_differences_where_finger_pairs_are_near_their_thresholds(case):
    """The finger-finger rows' gradients are computed only for pairs near their thresholds
    (residuals.py), which few pairs are at these postures: with every threshold 40 mm higher,
    many finger-finger rows are active, and their derivatives are still the differences."""
    _, problem, functions, terms = case
    raised = dataclasses.replace(problem, thresholds_mm=problem.thresholds_mm + 40.0)
    jacobian = _assert_the_jacobian_is_the_differences(raised, functions, terms)
    n_ap, n_ff = len(problem.aperture_tips), int(np.sum(terms.pair_kinds == FINGER_FINGER))
    assert np.count_nonzero(np.any(jacobian[:, n_ap : n_ap + n_ff] != 0.0, axis=2)) >= 20


def _assert_the_jacobian_is_the_differences(problem, functions, terms) -> np.ndarray:
    q = _postures(problem, functions, seed=1)
    directions = _directions(problem, seed=1)
    residuals, jacobian, _ = kinematic_residuals(problem, terms, q, directions)
    assert jacobian.shape == (*residuals.shape, LATENT_DIM)
    h = 1e-5
    checked = 0
    for j in range(LATENT_DIM):
        step = h * directions[:, :, j]
        up, down = kinematic_residuals(problem, terms, q + step, directions)[0], kinematic_residuals(problem, terms, q - step, directions)[0]
        fd = (up - down) / (2 * h)
        # a row whose hinge or nearest pair switches within the step has no derivative there
        smooth = np.abs((up - residuals) - (residuals - down)) < 1e-6 * (1.0 + np.abs(up - down))
        np.testing.assert_allclose(jacobian[..., j][smooth], fd[smooth], rtol=1e-4, atol=1e-4)
        checked += int(smooth.sum())
    assert checked > 0.95 * jacobian.size
    return jacobian


@pytest.fixture
def empty_cache(monkeypatch, tmp_path):
    """A library folder of its own, nothing built in it; the process's compiled functions
    forgotten before and after (and the environment restored)."""
    monkeypatch.setenv(compiled.CACHE_ENV, str(tmp_path))
    compiled.reset()
    evaluation.clear_cache()
    compiled_placement.clear_cache()
    yield tmp_path
    monkeypatch.undo()
    compiled.reset()
    evaluation.clear_cache()
    compiled_placement.clear_cache()


@pytest.fixture
def no_compiler(monkeypatch, empty_cache):
    """The process as on a machine without a C compiler."""
    monkeypatch.setenv(compiled.COMPILER_ENV, "none")
    compiled.reset()


def _optimised(ctx, configuration_id: int, a: int, b: int):
    problem, _, _ = _problem(ctx, configuration_id, a, b)
    request = dict(
        hand=ctx.hand, synergy=ctx.synergies["cvae"], obj=ctx.hand.configurations[configuration_id],
        initial_deg=problem.q_first_deg, target_deg=problem.q_last_deg,
    )
    condition = Condition(request["obj"].size_label, request["obj"].shape)
    return optimise_path(
        **request, encode_condition=condition.vector(ctx.hand.shapes),
        decode_condition=condition.shifted(ctx.hand.default_size_offset).vector(ctx.hand.shapes), steps=10,
    )


def test_without_a_compiler_the_optimiser_runs_in_the_virtual_machine_and_plans_the_same(ctx, no_compiler):
    assert compiled.backend().name == "vm" and "CasADi virtual machine" in compiled.backend().describe()
    in_machine = _optimised(ctx, *SHAPES["box"])
    layout = evaluation.problem_stage_layout(*_problem(ctx, *SHAPES["box"])[::2])
    assert not evaluation.stage_function(ctx.hand.kinematics, layout, LATENT_DIM, wait=True).is_a("External")
    compiled.reset()
    evaluation.clear_cache()
    os.environ.pop(compiled.COMPILER_ENV)
    if compiled.backend().name != "compiled":
        pytest.skip(f"no C compiler to compare with: {compiled.backend().reason}")
    assert evaluation.stage_function(ctx.hand.kinematics, layout, LATENT_DIM, wait=True).is_a("External")
    as_c = _optimised(ctx, *SHAPES["box"])
    np.testing.assert_allclose(as_c.positions_deg, in_machine.positions_deg, atol=1e-9)
    assert as_c.report.cost_after["total"] == pytest.approx(in_machine.report.cost_after["total"], rel=1e-12)


def test_a_failing_compiler_falls_back_to_the_virtual_machine_and_says_so(ctx, monkeypatch, empty_cache, caplog):
    failing = shutil.which("false")
    assert failing is not None
    monkeypatch.setenv(compiled.COMPILER_ENV, failing)
    compiled.reset()
    problem, _, terms = _problem(ctx, *SHAPES["ball"])
    layout = evaluation.problem_stage_layout(problem, terms)
    machine = stage_evaluation(layout, symbolic_kinematics(terms.kinematics), LATENT_DIM)
    with caplog.at_level("WARNING", logger="planner.compiled"):
        fallback = compiled.compiled(machine)
    assert not fallback.is_a("External")  # the graph (the problem built above made the same one)
    assert "compiling failed" in caplog.text
    assert "1 build(s) failed" in compiled.backend().describe()
    assert list(empty_cache.glob("*.so")) == []


@pytest.mark.skipif(not HAS_COMPILER, reason=f"no C compiler: {compiled.backend().reason}")
def test_a_library_is_built_once_and_found_again_by_its_source(ctx, empty_cache):
    problem, _, terms = _problem(ctx, *SHAPES["ball"], with_object=False)
    layout = evaluation.problem_stage_layout(problem, terms)
    compiled.compiled(stage_evaluation(layout, symbolic_kinematics(terms.kinematics), LATENT_DIM))
    (library,) = empty_cache.glob("stage_evaluation-*.so")
    built_at = library.stat().st_mtime_ns
    compiled.reset()  # as a new process: the same source finds the same file
    again = compiled.compiled(stage_evaluation(layout, symbolic_kinematics(terms.kinematics), LATENT_DIM))
    assert again.is_a("External") and library.stat().st_mtime_ns == built_at
    assert list(empty_cache.glob("*.so")) == [library]
    # another graph (other pairs) gets a library of its own
    other = dataclasses.replace(layout, finger_pairs=layout.finger_pairs[:-1])
    compiled.compiled(stage_evaluation(other, symbolic_kinematics(terms.kinematics), LATENT_DIM))
    assert len(list(empty_cache.glob("stage_evaluation-*.so"))) == 2


@pytest.mark.skipif(not HAS_COMPILER, reason=f"no C compiler: {compiled.backend().reason}")
def test_a_build_removes_the_folders_of_builds_abandoned_long_ago_and_leaves_recent_ones(empty_cache):
    abandoned, recent = empty_cache / f"{compiled.BUILD_PREFIX}killed", empty_cache / f"{compiled.BUILD_PREFIX}running"
    for folder in (abandoned, recent):
        folder.mkdir()
        (folder / "part.c").write_text("/* a build that never finished */")
    long_ago = time.time() - 3 * compiled.COMPILE_TIMEOUT_S
    os.utime(abandoned, (long_ago, long_ago))
    q = casadi.SX.sym("q", 2)
    assert compiled.compiled(casadi.Function("twice", [q], [2 * q])).is_a("External")
    assert not abandoned.exists() and recent.exists()


@pytest.mark.skipif(not HAS_COMPILER, reason=f"no C compiler: {compiled.backend().reason}")
def test_a_library_to_build_is_built_in_the_background_and_the_graph_runs_meanwhile(ctx, empty_cache):
    problem, _, terms = _problem(ctx, *SHAPES["ball"], with_object=False)
    graph = stage_evaluation(evaluation.problem_stage_layout(problem, terms), symbolic_kinematics(terms.kinematics), LATENT_DIM)
    handle = compiled.compiled_later(graph)
    # at once, the graph: nothing waits for the compiler
    assert not handle.is_compiled and not handle.current.is_a("External")
    assert handle.wait(timeout_s=300) and handle.is_compiled and handle.current.is_a("External")
    assert compiled.compiled_later(graph) is handle  # one build per source in a process


def test_the_server_starts_without_a_compiler_plans_and_says_which_backend():
    port = free_port()
    environment = {**os.environ, compiled.COMPILER_ENV: "none"}
    proc = subprocess.Popen(
        [sys.executable, str(REPO_ROOT / "server.py"), "--hand", "icub", "--port", str(port), "--host", "127.0.0.1",
         "--workers", "1", "--fast-lane", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=environment,
    )
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
            grpc.channel_ready_future(ch).result(timeout=120)
            stub = pb_grpc.RegraspPlannerStub(ch)
            described = stub.DescribeHand(pb.DescribeHandRequest(hand="icub"), timeout=10)
            assert described.evaluation_backend == f"CasADi virtual machine ({compiled.COMPILER_ENV}=none)"
            request = pb.PlanRegraspRequest(
                hand="icub", initial=pb.GraspSpec(library_grasp="tripod"), target=pb.GraspSpec(library_grasp="palmar_pinch"),
                object=pb.ObjectSpec(configuration_id=2), planner=pb.OPTIMISED,
            )
            response = stub.PlanRegrasp(request, timeout=60)
            assert len(response.waypoints) == 11 and response.solver.iterations > 0
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert "evaluations=CasADi virtual machine" in output, output


def test_a_copy_shares_the_prepared_stage_only_where_the_stage_reads_the_same(ctx):
    """build_problem's widened copy evaluates with the inputs prepared for the line's problem;
    a copy with another field the stage reads is refused, naming it."""
    problem, _, terms = _problem(ctx, *SHAPES["cylinder"])
    evaluation.share_prepared(problem, dataclasses.replace(problem, cost_scale=2.0 * problem.cost_scale))
    with pytest.raises(ValueError, match="thresholds_mm"):
        evaluation.share_prepared(problem, dataclasses.replace(problem, thresholds_mm=problem.thresholds_mm - 1.0))

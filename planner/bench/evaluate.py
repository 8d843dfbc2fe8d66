"""Many independent evaluations (training sweeps, planned-and-simulated regrasps), mapped over a
process pool or a Ray cluster. Tasks are small frozen values; each worker process loads the
hand, the models and the data once and keeps them for every task it runs."""

from __future__ import annotations

import dataclasses

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from tqdm import tqdm

from planner.data import conditions_of, load_grasp_data, resolve_data_dir, training_subset
from planner.hands import load_hand
from planner.planning import load_context, plan_regrasp
from planner.planning.metrics import apertures_mm
from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest, SearchSettings


@lru_cache(maxsize=4)
def _context(hand: str, models_dir: str, validator_threads: int = 1, resize_objects: bool = False):
    # One simulation thread per task by default: the pool's processes already use the cores.
    ctx = load_context(hand, models_dir=Path(models_dir), validator_threads=validator_threads)
    if resize_objects:  # the validator's opt-in (python -m planner.bench.validate --resize-objects)
        ctx = dataclasses.replace(ctx, validation_settings=dataclasses.replace(ctx.validation_settings, resize_object_to_grip=True))
    return ctx


@lru_cache(maxsize=4)
def _training_data(hand_name: str, data_dir: str | None):
    hand = load_hand(hand_name)
    train = training_subset(hand, load_grasp_data(hand, resolve_data_dir(hand_name, data_dir)))
    return train.positions_deg, conditions_of(hand, train.configuration_ids)


@dataclass(frozen=True)
class SweepTask:
    """Train one model at one latent dimension and measure its reconstruction."""

    hand: str
    data_dir: str | None
    model: str
    latent_dim: int
    epochs: int
    gplvm_iters: int
    seed: int = 0


def run_sweep_task(task: SweepTask) -> dict:
    from planner.synergy.evaluate import reconstruction_mse_deg2
    from planner.train import train_model

    x, c = _training_data(task.hand, task.data_dir)
    synergy = train_model(task.model, x, c, task.seed, task.epochs, task.latent_dim, task.gplvm_iters)
    return {"model": task.model, "latent_dim": task.latent_dim, "mse_deg2": reconstruction_mse_deg2(synergy, x, c)}


@dataclass(frozen=True)
class Variant:
    label: str
    model: str
    planner: PlannerKind
    size_offset: float
    decoded_ends: bool = False  # paper 000's unanchored plan
    search_space: str | None = None  # SIMULATED: where it searches ("synergy" or "joint")
    repair: bool = False  # validated plans that drop the object replanned (planner/planning/repair.py)


@dataclass(frozen=True)
class RegraspTask:
    hand: str
    models_dir: str
    variant: Variant
    pair_index: int
    configuration_id: int
    initial_deg: tuple[float, ...]
    target_deg: tuple[float, ...]
    runs: int
    steps: int = 10
    sim_threads: int = 1  # rollout threads of the task's validations and search (more when the tasks run one at a time)
    resize_objects: bool = False  # the validator's opt-in resizing of the object to the grasp


def run_regrasp_task(task: RegraspTask) -> dict:
    ctx = _context(task.hand, task.models_dir, task.sim_threads, task.resize_objects)
    v = task.variant
    request = RegraspRequest(
        task.hand, JointsGrasp(task.initial_deg), JointsGrasp(task.target_deg), ConfigurationRef(task.configuration_id),
        v.planner, task.steps, v.size_offset, validate=True, model=v.model, runs=task.runs, seed=task.pair_index,
        decoded_ends=v.decoded_ends,
        search=SearchSettings(space=v.search_space) if v.planner == PlannerKind.SIMULATED else None,
        repair=v.repair,
    )
    plan = plan_regrasp(request, ctx)
    report = plan.validation
    return {
        "variant": v.label,
        "pair": task.pair_index,
        "configuration_id": task.configuration_id,
        "held_runs": report.held_runs,
        "runs": report.runs,
        "run_held": [r.held for r in report.run_reports],
        "grip_margin_n": report.grip_margin_n,
        "max_joint_jump_deg": plan.metrics.max_joint_jump_deg,
        "start_jump_deg": plan.metrics.start_jump_deg,
        "endpoint_error_deg": max(plan.metrics.initial_error_deg, plan.metrics.target_error_deg),
        "failed_rules": [r.failed_rule for r in report.run_reports if not r.held],
        "aperture_deviation_mm": plan.metrics.aperture_deviation_mm,
        "first_failing_step": report.first_failing_step,
        "failure_reason": report.failure_reason,
        "plan_ms": plan.plan_ms,
        "run_margins_n": [r.grip_margin_n for r in report.run_reports],
        "repair_chosen": next((a.change for a in plan.repair_attempts if a.chosen), None),
        "search_ms": plan.search.search_ms if plan.search else None,
        # SIMULATED: its search's own estimate, on scenes the validation never uses
        "search_held_scenes": plan.search.held_scenes if plan.search else None,
        "search_scenes": plan.search.scenes if plan.search else None,
        "search_chosen": plan.search.chosen if plan.search else None,
    }


def size_sweep(hand: str, models_dir: str, n_points: int, sizes: Sequence[float], seed: int = 0) -> np.ndarray:
    """Paper 000 Figs. 11-12: thumb to opposing-finger fingertip distance (mm, the aperture metric;
    thumb-index on the iCub) of CVAE grasps decoded from
    random latent points and object shapes at each size label; shape (n_points, len(sizes))."""
    ctx = _context(hand, models_dir)
    cvae = ctx.synergies["cvae"]
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n_points, cvae.latent_dim))
    shapes = rng.integers(0, len(ctx.hand.shapes), size=n_points)
    out = np.empty((n_points, len(sizes)))
    for j, size in enumerate(sizes):
        c = np.zeros((n_points, cvae.condition_dim))
        c[:, 0] = size
        c[np.arange(n_points), 1 + shapes] = 1.0
        out[:, j] = apertures_mm(ctx.hand, cvae.decode(z, c))
    return out


def map_tasks(fn: Callable, tasks: Sequence, workers: int, ray_address: str | None, label: str) -> list:
    """fn over tasks, results in task order, with a progress bar. ``ray_address``: a running Ray
    cluster (ray.util.multiprocessing.Pool); else a pool of ``workers`` processes (0 = here)."""
    if ray_address:
        import ray
        from ray.util.multiprocessing import Pool

        connected_here = not ray.is_initialized()
        try:
            with Pool(ray_address=ray_address) as pool:
                return list(tqdm(pool.imap(fn, tasks), total=len(tasks), desc=label))
        finally:
            # Leave no driver attached: a driver whose cluster later stops exits its process.
            if connected_here:
                ray.shutdown()
    if workers <= 0:
        return [fn(t) for t in tqdm(tasks, desc=label)]
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return list(tqdm(pool.map(fn, tasks), total=len(tasks), desc=label))


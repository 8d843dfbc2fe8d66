"""SIMULATED: the cross-entropy method over a KnotPath, each candidate scored by simulating it
in the validator's scene, from the settled held grasp, in a few perturbed scenes.

The grasp held now is closed and settled once per request (Validator.settled_start); every
candidate continues from its saved states, all candidates x scenes of an iteration in one
mujoco.rollout call on a persistent thread pool. The cost is the held rule made smooth
(Validator.outcome: broken or not, and how close each part came to its bound), averaged over the
scenes, plus the joint jumps. The scenes are the request seed's perturbations numbered from
FIRST_SCENE_RUN, never the validation's, so a validated SIMULATED plan is judged on scenes its
search never saw.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from planner.search.cem import CrossEntropy
from planner.search.config import (
    FAIL_COST,
    FIRST_SCENE_RUN,
    GRIP_WEIGHT,
    JUMP_WEIGHT,
    OFF_PATH_CAP,
    SEARCH_HOLD_S,
    SPEED_CAP,
    SPEED_WEIGHT,
    SearchConfig,
)
from planner.search.paths import KnotPath
from planner.types import ObjectConfig, SearchReport, ValidationSpec, frozen_array

# Candidates are simulated this long at a time, and the runs that broke the held rule are not
# simulated further (Validator.continued).
CHUNK_S = 0.75
# The warm start the path's theta = 0 is, by space.
LINE_OF_SPACE = {"synergy": "linear", "joint": "joint_linear"}
# An iteration is started only while this many times the last one's duration is left before the
# deadline (beyond what the caller reserves, its validation): a late answer is of no use.
ITERATION_MARGIN = 1.5


@dataclass(frozen=True)
class SearchResult:
    positions_deg: np.ndarray
    latent: np.ndarray | None  # of the chosen plan, when it has one
    report: SearchReport


def run_cost(outcome) -> float:
    """One run's cost (a Validator.outcome): 0 for a run held with both fingers pressing twice the
    force needed, at rest and on its travel's axis."""
    return (
        FAIL_COST * (not outcome.held)
        + min(outcome.off_path_ratio, OFF_PATH_CAP)
        + GRIP_WEIGHT * outcome.grip_deficit
        + SPEED_WEIGHT * min(outcome.end_speed_ratio, SPEED_CAP)
    )


def jump_cost(positions_deg: np.ndarray, line_sq: float) -> float:
    jumps_sq = float(np.sum(np.diff(positions_deg, axis=0) ** 2))
    return JUMP_WEIGHT * (jumps_sq / line_sq - 1.0) if line_sq > 0 else 0.0


def search_plan(
    validator,  # planner.validate.Validator: typed loosely so that importing this loads no MuJoCo
    path: KnotPath,
    warm: dict[str, tuple[np.ndarray, np.ndarray | None]],
    obj: ObjectConfig,
    times_s: np.ndarray,
    seed: int,
    config: SearchConfig,
    should_stop: Callable[[], bool] | None = None,
    time_left_s: Callable[[], float | None] | None = None,
    reserve_s: float = 0.0,
    threads: int | None = None,
) -> SearchResult:
    """The best plan found for ``path``'s two grasps within ``config``'s budget.

    ``warm``: plans by name ("linear", "joint_linear", "optimised"; (positions, latent)), each
    scored in the first iteration beside the samples; the one the path's theta = 0 is comes from
    the path. ``should_stop`` and ``time_left_s`` are polled between iterations and between the
    rollout chunks of one: the best plan so far is returned, an iteration is not started when it
    would end later than ``reserve_s`` before the deadline and is abandoned when it gets there.
    Deterministic for the same inputs (the seed drives the samples).
    """
    started = time.perf_counter()
    should_stop = should_stop or (lambda: False)
    time_left_s = time_left_s or (lambda: None)
    settings = replace(validator.settings, timestep_s=config.timestep_s, hold_s=SEARCH_HOLD_S)
    line_name = LINE_OF_SPACE[path.space]
    line_positions, line_latent = path.positions(np.zeros(path.dim))
    template = ValidationSpec(
        obj, frozen_array(line_positions), frozen_array(times_s), frozen_array(path.initial_deg), config.scenes, seed, last_grips=True
    )
    simulated_s = 0.0
    line_sq = float(np.sum(np.diff(np.vstack([path.initial_deg, path.target_deg]), axis=0) ** 2)) / path.steps
    fixed = {name: plan for name, plan in warm.items() if name != line_name}
    chunk_steps = max(1, round(CHUNK_S / config.timestep_s))

    def settle():
        """The search's scenes settled in the grasp held now, those in which it kept the object only."""
        nonlocal simulated_s
        n = config.scenes
        start = validator.settled_start(template, range(FIRST_SCENE_RUN, FIRST_SCENE_RUN + n), settings, threads)
        simulated_s += n * start.schedule.exec_start * config.timestep_s
        kept = [r for r in range(n) if validator.outcome(start, r).held]
        return replace(
            start, models=[start.models[r] for r in kept], states=start.states[kept], sensors=start.sensors[kept],
            perturbations=[start.perturbations[r] for r in kept],
        )

    def out_of_time() -> bool:
        left = time_left_s()
        return should_stop() or (left is not None and left - reserve_s <= 0.0)

    def score(start, plans: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
        """(summed run cost, held scenes) of each plan over ``start``'s scenes; None when the
        deadline (less the reserve) came or the request was stopped before the batch was done."""
        nonlocal simulated_s
        sims = validator.continued(start, settings, path.initial_deg, plans, times_s, threads, chunk_steps, out_of_time)
        if sims is None:
            return None
        exec_start = start.schedule.exec_start
        # the steps rolled out: a run stopped once it broke the rule has NaN states from there
        simulated_s += sum(int(np.isfinite(sim.states[:, exec_start:, 0]).sum()) for sim in sims) * config.timestep_s
        costs, held = np.empty(len(plans)), np.empty(len(plans), dtype=int)
        for k, sim in enumerate(sims):
            outcomes = [validator.outcome(sim, r) for r in range(len(start.models))]
            costs[k] = sum(run_cost(o) for o in outcomes)
            held[k] = sum(o.held for o in outcomes)
        return costs, held

    def report(status: str, iterations: int, rollouts: int, scored: int, best: "_Scored | None", warm_scores: dict) -> SearchReport:
        chosen = best or _Scored(line_positions, line_latent, f"warm start {line_name}", 0.0, 0, 0, 0.0)
        return SearchReport(
            space=path.space, status=status, iterations=iterations, rollouts=rollouts, candidates=scored, scenes=config.scenes,
            first_scene_run=FIRST_SCENE_RUN, timestep_s=config.timestep_s, chosen=chosen.label,
            cost=chosen.cost if best else float("inf"), held_scenes=chosen.held, warm_costs={k: v[0] for k, v in warm_scores.items()},
            warm_held_scenes={k: v[1] for k, v in warm_scores.items()},
            search_ms=(time.perf_counter() - started) * 1e3, simulated_s=simulated_s,
        )

    start = settle()
    if not start.models:  # the grasp held now drops the object by itself in every scene: nothing to search
        return SearchResult(line_positions, line_latent, report("settle", 0, 0, 0, None, {}))
    n_settled = len(start.models)
    cem = CrossEntropy(path.sigma0, config.n_elite, [seed, FIRST_SCENE_RUN])
    pool: list[_Scored] = []  # every plan scored
    warm_scores: dict[str, tuple[float, int]] = {}
    rollouts = 0
    status = "budget"
    last_iteration_s = 0.0
    iteration = 0
    for iteration in range(config.iterations):
        left = time_left_s()
        if iteration and left is not None and left - reserve_s < ITERATION_MARGIN * last_iteration_s:
            status = "deadline"
            break
        if iteration and should_stop():
            status = "stopped"
            break
        began = time.perf_counter()
        thetas = cem.ask(config.candidates - (len(fixed) if iteration == 0 else 0))
        decoded = [path.positions(theta) for theta in thetas]
        plans = [p for p, _ in decoded]
        labels = [f"iteration {iteration}"] * len(plans)
        latents = [z for _, z in decoded]
        if iteration == 0:
            labels[0] = f"warm start {line_name}"
            for name, (positions, latent) in fixed.items():
                plans.append(np.asarray(positions))
                latents.append(latent)
                labels.append(f"warm start {name}")
        scores = score(start, plans)
        if scores is None:
            status = "stopped" if should_stop() else "deadline"
            break
        sums, held = scores
        rollouts += len(plans) * n_settled
        scored = [
            _Scored(plans[k], latents[k], labels[k], float(sums[k]), int(held[k]), n_settled, jump_cost(plans[k], line_sq))
            for k in range(len(plans))
        ]
        pool.extend(scored)
        cem.tell(thetas, np.array([c.cost for c in scored[: len(thetas)]]))
        for c in scored:
            if c.label.startswith("warm start"):
                warm_scores[c.label.removeprefix("warm start ")] = (c.cost, c.held)
        last_iteration_s = time.perf_counter() - began
    done = iteration + 1 if status == "budget" else iteration
    if not pool:  # stopped inside the first iteration: the path's own line, unscored
        return SearchResult(line_positions, line_latent, report(status, 0, 0, 0, None, {}))
    best = min(pool, key=lambda c: c.cost)
    return SearchResult(best.positions, best.latent, report(status, done, rollouts, len(pool), best, warm_scores))


@dataclass(frozen=True)
class _Scored:
    positions: np.ndarray
    latent: np.ndarray | None
    label: str
    run_cost_sum: float  # over the n scenes it was simulated in (those whose settle kept the object)
    held: int
    n: int
    jump: float

    @property
    def cost(self) -> float:
        return self.run_cost_sum / self.n + self.jump if self.n else float("inf")

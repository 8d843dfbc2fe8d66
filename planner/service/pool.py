"""Whole requests run in a pool of worker processes, so planning and simulation use every core
instead of queueing on one interpreter's GIL.

The front process (gRPC threads) admits at most ``max_in_flight`` requests; one more is refused
at once (Overloaded -> RESOURCE_EXHAUSTED) rather than queued without bound. Each admitted
request holds a slot in a shared byte array through which the front tells the worker it was
cancelled; the deadline travels with the request. No grpc here.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from planner.errors import Overloaded
from planner.planning import HandContext, load_context, plan_regrasp, validate_trajectory
from planner.planning.stop import StopSignal
from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest, ValidateRequest

# What a worker can be asked to do, by request type: the pure functions of planner.planning.
JOBS = {RegraspRequest: plan_regrasp, ValidateRequest: validate_trajectory}


@dataclass(frozen=True)
class PoolConfig:
    hand: str
    robots_dir: Path
    models_dir: Path
    workers: int = 2  # processes; 0 runs requests in the calling thread (debugging, tests)
    max_in_flight: int = 16  # admitted at once (running + queued for a worker)
    # mujoco.rollout threads for a validation while at most one heavy request is in flight: an
    # idle server answers a validated plan in ~260 ms with 2 instead of ~350 ms with 1. Under load
    # every validation gets one thread, since the worker processes already use the cores
    # (2 threads each there cost throughput: 5.1 against 5.8 req/s, planner.bench.load).
    sim_threads: int = 2
    # A separate process for cheap requests (LINEAR / JOINT_LINEAR without validation, ~1 ms), so
    # they never queue behind validations in the FIFO of the main workers. 0 disables it.
    fast_lane_workers: int = 1


# Per-process state of a worker, set once by the pool initializer: the standard pattern for
# ProcessPoolExecutor, since the loaded models and shared flags cannot travel with each task.
_worker_ctx: HandContext | None = None
_worker_flags = None


def _init_worker(config: PoolConfig, flags, fast_lane: bool) -> None:
    global _worker_ctx, _worker_flags
    _worker_ctx = load_context(config.hand, config.robots_dir, config.models_dir, validator_threads=1)
    _worker_flags = flags
    _warm_up_planners(_worker_ctx, fast_lane)


def _warm_up_planners(ctx: HandContext, fast_lane: bool = False) -> None:
    """One OPTIMISED plan with a one-run validation, so the CasADi functions of the optimiser and
    the simulator (its scenes compiled) are built at start-up rather than in the first client's
    request. The fast lane only ever runs cheap plans: one LINEAR plan, and no MuJoCo at all."""
    configuration = next(c for c in ctx.hand.training_configuration_ids if len(ctx.library.grasp_types_for(c)) >= 2)
    first, second = ctx.library.grasp_types_for(configuration)[:2]
    request = RegraspRequest(
        ctx.hand.name, LibraryGrasp(first), LibraryGrasp(second), ConfigurationRef(configuration),
        PlannerKind.LINEAR if fast_lane else PlannerKind.OPTIMISED, validate=not fast_lane, runs=1,
    )
    plan_regrasp(request, ctx)


def _warm_up() -> int:
    return os.getpid()


def _run_in_worker(
    request: RegraspRequest | ValidateRequest, deadline_monotonic_s: float | None, slot: int, sim_threads: int
):
    flags = _worker_flags
    stop = StopSignal(deadline_monotonic_s, lambda: flags[slot] != 0)
    return JOBS[type(request)](request, _worker_ctx, stop, sim_threads)


CHEAP_MAX_STEPS = 100


def is_cheap(request: RegraspRequest | ValidateRequest) -> bool:
    """Straight-line plans without simulation: about a millisecond of work (0.1 ms per step)."""
    return (
        isinstance(request, RegraspRequest)
        and not request.validate
        and request.planner in (PlannerKind.LINEAR, PlannerKind.JOINT_LINEAR)
        and request.steps <= CHEAP_MAX_STEPS
    )


class Admission:
    """One admitted request: its slot and whether it has finished (so a late cancel is ignored)."""

    def __init__(self, pool: "PlanningPool", slot: int) -> None:
        self._pool = pool
        self.slot = slot
        self.heavy = False  # set by submit: counted in the pool's heavy requests until released
        self._done = False
        self._lock = threading.Lock()

    def cancel(self) -> None:
        with self._lock:
            if not self._done:
                self._pool._flags[self.slot] = 1

    def release(self) -> None:
        with self._lock:
            if not self._done:
                self._done = True
                self._pool._release(self.slot, self.heavy)


class PlanningPool:
    def __init__(self, config: PoolConfig, ctx: HandContext | None = None) -> None:
        self.config = config
        mp = multiprocessing.get_context("spawn")  # never fork a process that runs gRPC threads
        self._flags = mp.RawArray("b", config.max_in_flight)
        self._free = list(range(config.max_in_flight))
        self._heavy_in_flight = 0
        self._lock = threading.Lock()
        self._executor: ProcessPoolExecutor | None = None
        self._fast: ProcessPoolExecutor | None = None
        self._local_ctx = ctx
        if config.workers > 0:
            self._executor = self._start(mp, config.workers, fast_lane=False)
            if config.fast_lane_workers > 0:
                self._fast = self._start(mp, config.fast_lane_workers, fast_lane=True)
            self.worker_pids = tuple(
                sorted(self._pids(self._executor, config.workers) | self._pids(self._fast, config.fast_lane_workers))
            )
        else:
            if self._local_ctx is None:
                self._local_ctx = load_context(config.hand, config.robots_dir, config.models_dir)
            self.worker_pids = (os.getpid(),)

    def _start(self, mp, workers: int, fast_lane: bool) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            workers, mp_context=mp, initializer=_init_worker, initargs=(self.config, self._flags, fast_lane)
        )

    @staticmethod
    def _pids(executor: ProcessPoolExecutor | None, workers: int) -> set[int]:
        """Start every worker and load its models now, not in the first requests."""
        if executor is None:
            return set()
        return {f.result() for f in [executor.submit(_warm_up) for _ in range(4 * workers)]}

    def admit(self) -> Admission:
        with self._lock:
            if not self._free:
                raise Overloaded(f"server busy: {self.config.max_in_flight} requests in flight; retry later")
            slot = self._free.pop()
        self._flags[slot] = 0
        return Admission(self, slot)

    def _release(self, slot: int, heavy: bool) -> None:
        with self._lock:
            self._free.append(slot)
            self._heavy_in_flight -= int(heavy)

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self.config.max_in_flight - len(self._free)

    def submit(self, request: RegraspRequest | ValidateRequest, admission: Admission, deadline_monotonic_s: float | None) -> Future:
        """Run plan_regrasp or validate_trajectory (by the request's type) in a worker."""
        cheap = is_cheap(request)
        with self._lock:
            if not cheap:
                admission.heavy = True
                self._heavy_in_flight += 1
            alone = self._heavy_in_flight <= 1
        sim_threads = self.config.sim_threads if alone else 1
        if self._executor is None:
            future: Future = Future()
            flags, slot = self._flags, admission.slot
            stop = StopSignal(deadline_monotonic_s, lambda: flags[slot] != 0)
            try:
                future.set_result(JOBS[type(request)](request, self._local_ctx, stop, sim_threads))
            except BaseException as error:  # handed to the caller through the future, as the pool does
                future.set_exception(error)
            return future
        executor = self._fast if self._fast is not None and cheap else self._executor
        return executor.submit(_run_in_worker, request, deadline_monotonic_s, admission.slot, sim_threads)

    def shutdown(self) -> None:
        for executor in (self._executor, self._fast):
            if executor is not None:
                executor.shutdown(wait=True, cancel_futures=True)

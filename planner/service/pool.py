"""Whole requests run in a pool of worker processes, so planning and simulation use every core
instead of queueing on one interpreter's GIL.

The front process (gRPC threads) admits at most ``max_in_flight`` requests, and cheap ones
(is_cheap) in slots of their own, so a flood of heavy work cannot refuse them; one more is
refused at once (Overloaded -> RESOURCE_EXHAUSTED) rather than queued without bound. Each
admitted request holds a slot in a shared byte array through which the front tells the worker it
was cancelled; the deadline travels with the request. A request cancelled or expired while it
waits for a worker leaves the queue at once and never reaches one. The front supervises the workers: one that
dies (killed, out of memory, a crash in native code) is replaced, and only the request it was
running fails (Unavailable -> UNAVAILABLE). No grpc here.
"""

from __future__ import annotations

import atexit
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
import traceback
import weakref
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

from planner.errors import Cancelled, DeadlineExceeded, Overloaded, PlanningError, Unavailable
from planner.planning import HandContext, ServedHands, load_hands, plan_regrasp, start_compiling, validate_trajectory
from planner.planning.recorded import RecordedRequest, record
from planner.planning.stop import StopSignal
from planner.service.logs import configure_logging
from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest, ValidateRequest

log = logging.getLogger("regrasp.pool")

# The lanes: MAIN workers run any request, FAST ones the cheap requests (is_cheap).
MAIN, FAST = "main", "fast"

# Scheduling niceness of the main workers (the front and the fast lane keep 0): see _worker_main.
MAIN_WORKER_NICENESS = 10

# What a worker can be asked to do, by request type: the pure functions of planner.planning.
JOBS = {RegraspRequest: plan_regrasp, ValidateRequest: validate_trajectory, RecordedRequest: record}


def run_job(
    request: RegraspRequest | ValidateRequest, hands: ServedHands, flags, slot: int, deadline_monotonic_s: float | None, sim_threads: int
):
    """plan_regrasp or validate_trajectory (by the request's type) on the request's hand, stopped
    by the deadline or by ``flags[slot]`` (the front's cancel): the one way a job runs, in a
    worker process or, with no workers, in the front's."""
    stop = StopSignal(deadline_monotonic_s, lambda: flags[slot] != 0)
    return JOBS[type(request)](request, hands.get(request.hand), stop, sim_threads)


@dataclass(frozen=True)
class PoolConfig:
    hands: tuple[str, ...]  # every worker loads each of these hands; a request picks its own
    robots_dir: Path
    models_dir: Path
    workers: int = 2  # processes; 0 runs requests in the calling thread (debugging, tests)
    max_in_flight: int = 16  # admitted at once (running + queued for a worker)
    max_cheap_in_flight: int = 16  # cheap requests (is_cheap) admitted at once, apart from max_in_flight
    # mujoco.rollout threads for a validation while at most one heavy request is in flight: an
    # idle server answers a validated plan in ~260 ms with 2 instead of ~350 ms with 1. Under load
    # every validation gets one thread, since the worker processes already use the cores
    # (2 threads each there cost throughput: 5.1 against 5.8 req/s, planner.bench.load).
    sim_threads: int = 2
    # A separate process for cheap requests (LINEAR / JOINT_LINEAR without validation, ~1 ms), so
    # they never queue behind validations in the FIFO of the main workers. 0 disables it.
    fast_lane_workers: int = 1
    log_json: bool = False  # the workers' own log lines (a crash while loading) as JSON, like the server's


# Per-process state of a worker, set once when it starts (_worker_main): the loaded models and
# the shared flags cannot travel with each task.
_worker_hands: ServedHands | None = None
_worker_flags = None


def _init_worker(config: PoolConfig, flags, fast_lane: bool) -> None:
    global _worker_hands, _worker_flags
    _worker_hands = load_hands(config.hands, config.robots_dir, config.models_dir, validator_threads=1)
    _worker_flags = flags
    for ctx in _worker_hands.contexts:
        _warm_up_planners(ctx, fast_lane)


def _warm_up_planners(ctx: HandContext, fast_lane: bool = False) -> None:
    """One OPTIMISED plan with a one-run validation, so the CasADi functions of the optimiser and
    the simulator (its scenes compiled) are built at start-up rather than in the first client's
    request. The fast lane only ever runs cheap plans: one LINEAR plan, and no MuJoCo at all."""
    if not fast_lane:
        start_compiling(ctx)
    configuration = next(c for c in ctx.hand.training_configuration_ids if len(ctx.library.grasp_types_for(c)) >= 2)
    first, second = ctx.library.grasp_types_for(configuration)[:2]
    request = RegraspRequest(
        ctx.hand.name, LibraryGrasp(first), LibraryGrasp(second), ConfigurationRef(configuration),
        PlannerKind.LINEAR if fast_lane else PlannerKind.OPTIMISED, validate=not fast_lane, runs=1,
    )
    plan_regrasp(request, ctx)


class RemoteTraceback(Exception):
    """A worker's traceback, chained as the cause of the exception it sent back."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


def _exit_with_the_front() -> None:
    """Exit as soon as the front process is gone, whatever the worker is computing: a SIGKILLed
    server must not leave workers finishing work nobody will read. The front's end of the spawn
    pipe (multiprocessing's parent sentinel) closes when it dies; a thread waits on it. Not
    prctl(PR_SET_PDEATHSIG): that fires when the spawning *thread* ends, and replacements are
    spawned from short-lived reader threads."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="front-watch", daemon=True).start()


def _worker_main(config: PoolConfig, flags, fast_lane: bool, conn) -> None:
    """A worker process: load the models, say ready, then run one task at a time from ``conn``
    and send back (ok, result or exception, traceback text) until told to stop (None)."""
    _exit_with_the_front()
    if not fast_lane:
        # Heavy requests are batch work: on a saturated machine the scheduler serves the front
        # (admission, refusals) and the fast lane first, so cheap plans stay fast under a flood.
        os.nice(MAIN_WORKER_NICENESS)
    # Ctrl-C in a terminal reaches the whole process group: the front decides when workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    configure_logging(config.log_json)
    try:
        _init_worker(config, flags, fast_lane)
    except Exception:
        logging.getLogger("regrasp.pool").exception("worker failed to load the models")
        raise SystemExit(1) from None
    conn.send(("ready", os.getpid()))
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return  # the front is gone
        if task is None:
            return
        # Received: from here a death fails this request; before it the front re-queues it.
        conn.send(("started",))
        try:
            outcome = (True, _run_in_worker(*task), "")
        except Exception as error:
            outcome = (False, error, traceback.format_exc())
        try:
            conn.send(outcome)
        except Exception as error:  # a result or an exception that does not pickle
            conn.send((False, RuntimeError(f"unpicklable outcome: {type(error).__name__}: {error}"), outcome[2]))


def _run_in_worker(
    request: RegraspRequest | ValidateRequest, deadline_monotonic_s: float | None, slot: int, sim_threads: int
):
    return run_job(request, _worker_hands, _worker_flags, slot, deadline_monotonic_s, sim_threads)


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

    def __init__(self, pool: "PlanningPool", slot: int, cheap: bool) -> None:
        self._pool = pool
        self.slot = slot
        self.cheap = cheap  # admitted in the cheap requests' slots
        self.heavy = False  # set by submit: counted in the pool's heavy requests until released
        self._done = False
        self._lock = threading.Lock()

    def cancel(self) -> None:
        """The client cancelled: the worker stops at its next check; a queued request leaves the queue."""
        with self._lock:
            if self._done:
                return
            self._pool._flags[self.slot] = 1
        self._pool.withdraw(self.slot, Cancelled("cancelled by the client while waiting for a worker"))

    def expire(self) -> None:
        """The deadline passed: a request still queued leaves the queue (a running one stops itself)."""
        self._pool.withdraw(self.slot, DeadlineExceeded("deadline passed while waiting for a worker"))

    def release(self) -> None:
        with self._lock:
            if not self._done:
                self._done = True
                self._pool._release(self.slot, self.heavy, self.cheap)


@dataclass
class _Task:
    request: RegraspRequest | ValidateRequest
    deadline_monotonic_s: float | None
    slot: int
    sim_threads: int
    future: Future
    started: bool = False  # the worker said it received it


class _Worker:
    """One worker process, the front's end of its pipe, and the task it runs (None: idle)."""

    def __init__(self, lane: str, process, conn) -> None:
        self.lane = lane  # MAIN or FAST
        self.process = process
        self.conn = conn
        self.loaded = False  # it said ready: its models are loaded
        self.broken = False  # a send to it failed: dead, though its reader may not know yet
        self.task: _Task | None = None

    @property
    def ready(self) -> bool:
        """Takes tasks."""
        return self.loaded and not self.broken


def _exit_reason(exitcode: int | None) -> str:
    if exitcode is None:
        return "its pipe closed"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


def _close_at_exit(pool_ref: "weakref.ref[PlanningPool]") -> None:
    pool = pool_ref()
    if pool is not None:
        with pool._lock:
            pool._closed = True


class PlanningPool:
    """Worker processes under supervision, in two lanes: MAIN runs every request, FAST (if
    configured) the cheap ones. A worker that dies is replaced; the request it was running fails
    with Unavailable (UNAVAILABLE: retry), queued ones wait for a worker. While the fast lane has
    no worker, cheap requests run in the main lane. ``serving`` is False only while the main lane
    has no worker that can take a request; listeners hear each change (the server's health)."""

    def __init__(self, config: PoolConfig, served: ServedHands | None = None, start: bool = True) -> None:
        self.config = config
        self._mp = multiprocessing.get_context("spawn")  # never fork a process that runs gRPC threads
        self._flags = self._mp.RawArray("b", config.max_in_flight + config.max_cheap_in_flight)
        self._free = list(range(config.max_in_flight))
        self._free_cheap = list(range(config.max_in_flight, config.max_in_flight + config.max_cheap_in_flight))
        self._heavy_in_flight = 0
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)  # a worker became ready or died
        self._workers: list[_Worker] = []
        self._queues: dict[str, deque[_Task]] = {MAIN: deque(), FAST: deque()}
        self._early_deaths = {MAIN: 0, FAST: 0}  # deaths in a row before ready, per lane (backoff)
        self._listeners: list[Callable[[bool], None]] = []
        self._notifying = threading.Lock()
        self._started = False
        self._closed = False
        self._start_error: str | None = None
        self._local_hands = served  # workers == 0: requests run on these contexts in the caller's thread
        # At interpreter exit multiprocessing terminates the workers: not a death to repair.
        atexit.register(_close_at_exit, weakref.ref(self))
        if config.workers == 0 and self._local_hands is None:
            self._local_hands = load_hands(config.hands, config.robots_dir, config.models_dir)
        if start:
            self.start()

    # -- processes -------------------------------------------------------------------------

    def start(self, timeout_s: float = 300.0) -> None:
        """Start every worker and wait until each has loaded its models (so no request pays for
        that); RuntimeError if one dies on the way or they are not ready in ``timeout_s``."""
        if self.config.workers == 0 or self._started:
            self._started = True
            return
        for lane, count in ((MAIN, self.config.workers), (FAST, self.config.fast_lane_workers)):
            for _ in range(count):
                self._spawn(lane)
        give_up = time.monotonic() + timeout_s
        with self._changed:
            while self._start_error is None and not all(w.ready for w in self._workers):
                left = give_up - time.monotonic()
                if left <= 0:
                    self._start_error = f"workers not ready within {timeout_s} s"
                    break
                self._changed.wait(left)
            error = self._start_error
            self._started = error is None
        if error is not None:
            self.shutdown()
            raise RuntimeError(f"planning workers failed to start: {error}")
        self._notify()

    def _spawn(self, lane: str) -> None:
        front, back = self._mp.Pipe(duplex=True)
        process = self._mp.Process(
            target=_worker_main, args=(self.config, self._flags, lane == FAST, back), name=f"regrasp-{lane}", daemon=True
        )
        process.start()
        back.close()  # the worker's end lives in the worker: its death then closes the pipe here
        worker = _Worker(lane, process, front)
        with self._lock:
            self._workers.append(worker)
        threading.Thread(target=self._read, args=(worker,), name=f"pool-{lane}-{process.pid}", daemon=True).start()

    def _read(self, worker: _Worker) -> None:
        """The worker's messages, in one thread per worker, until its pipe closes."""
        try:
            worker.conn.recv()  # ("ready", pid) once its models are loaded
            log.info("%s worker %d ready", worker.lane, worker.process.pid, extra={"fields": {"lane": worker.lane, "pid": worker.process.pid}})
            with self._changed:
                worker.loaded = True
                self._early_deaths[worker.lane] = 0
                self._dispatch(worker.lane)
                self._changed.notify_all()
            self._notify()
            while True:
                message = worker.conn.recv()
                if len(message) == 1:  # ("started",)
                    with self._lock:
                        if worker.task is not None:
                            worker.task.started = True
                    continue
                ok, value, remote_traceback = message
                with self._lock:
                    task, worker.task = worker.task, None
                    self._dispatch(worker.lane)
                if task is not None and not task.future.done():
                    if ok:
                        task.future.set_result(value)
                    else:
                        if remote_traceback:
                            value.__cause__ = RemoteTraceback(remote_traceback)
                        task.future.set_exception(value)
        except (EOFError, OSError):
            pass  # the worker exited: its end of the pipe closed
        except Exception:  # a message that does not unpickle here: treat the worker as lost
            log.exception("%s worker %d sent a message the front cannot read; replacing it", worker.lane, worker.process.pid)
            worker.process.kill()
        self._on_exit(worker)

    def _on_exit(self, worker: _Worker) -> None:
        worker.process.join(timeout=10)
        reason = _exit_reason(worker.process.exitcode)
        worker.conn.close()
        with self._changed:
            self._workers.remove(worker)
            task, worker.task = worker.task, None
            if task is not None and not task.started and not self._closed:
                # it died before reading the task (killed just as it was sent): run it elsewhere
                self._queues[worker.lane].appendleft(task)
                task = None
            was_ready, closed = worker.loaded, self._closed
            if not was_ready and not self._started and self._start_error is None:
                self._start_error = f"a {worker.lane} worker exited while loading ({reason})"
            if not was_ready:
                self._early_deaths[worker.lane] += 1
            if worker.lane == FAST and not any(w.ready for w in self._workers if w.lane == FAST):
                # cheap requests waiting for the fast lane go to the main one meanwhile
                self._queues[MAIN].extend(self._queues[FAST])
                self._queues[FAST].clear()
            for lane in (MAIN, FAST):
                self._dispatch(lane)
            self._changed.notify_all()
            delay_s = min(30.0, 0.5 * 2 ** self._early_deaths[worker.lane]) if not was_ready else 0.0
            replace = self._started and not closed
        if task is not None and not task.future.done():
            task.future.set_exception(Unavailable(
                f"the worker process running this request exited ({reason}); it is being replaced: retry"
            ))
        if closed:
            return
        log.warning(
            "%s worker %d exited (%s)%s; starting a replacement", worker.lane, worker.process.pid, reason,
            "; its request was answered UNAVAILABLE" if task is not None else "",
        )
        self._notify()
        if replace:
            if delay_s:
                time.sleep(delay_s)  # a worker that dies while loading would otherwise respawn in a loop
            with self._lock:
                if self._closed:
                    return
            self._spawn(worker.lane)

    def _dispatch(self, lane: str) -> None:
        """Hand queued tasks of ``lane`` to its idle ready workers. Call with the lock held."""
        queue = self._queues[lane]
        for worker in self._workers:
            if not queue:
                return
            if worker.lane == lane and worker.ready and worker.task is None:
                task = queue.popleft()
                try:
                    worker.conn.send((task.request, task.deadline_monotonic_s, task.slot, task.sim_threads))
                except (OSError, ValueError):
                    # It died and its reader has not seen it yet; the task never reached it, so it
                    # waits for another worker instead of failing.
                    worker.broken = True
                    queue.appendleft(task)
                    continue
                worker.task = task

    # -- health ------------------------------------------------------------------------------

    @property
    def serving(self) -> bool:
        """Whether a request of every kind can run now (cheap ones fall back to the main lane)."""
        if self.config.workers == 0:
            return True
        with self._lock:
            return self._started and not self._closed and any(w.ready for w in self._workers if w.lane == MAIN)

    def add_listener(self, listener: Callable[[bool], None]) -> None:
        """Call ``listener(serving)`` now and after every worker start or death."""
        with self._notifying:
            with self._lock:
                self._listeners.append(listener)
            listener(self.serving)

    def _notify(self) -> None:
        # One notification at a time, each reading the state when it runs: the last one told is
        # the current state, whichever thread's change came last.
        with self._notifying:
            serving = self.serving
            with self._lock:
                listeners = list(self._listeners)
            for listener in listeners:
                listener(serving)

    def pids(self, lane: str | None = None) -> tuple[int, ...]:
        """Process ids of the ready workers (of one lane: MAIN or FAST), sorted."""
        if self.config.workers == 0:
            return (os.getpid(),)
        with self._lock:
            return tuple(sorted(w.process.pid for w in self._workers if w.ready and lane in (None, w.lane)))

    @property
    def worker_pids(self) -> tuple[int, ...]:
        return self.pids()

    @property
    def busy_pids(self) -> tuple[int, ...]:
        """Process ids of the workers a request was sent to and has not come back from."""
        with self._lock:
            return tuple(sorted(w.process.pid for w in self._workers if w.task is not None))

    @property
    def running_pids(self) -> tuple[int, ...]:
        """Process ids of the workers that have begun their request (said "started"): one that
        dies now has its call answered UNAVAILABLE, where one that dies before is given the
        request again on another worker."""
        with self._lock:
            return tuple(sorted(w.process.pid for w in self._workers if w.task is not None and w.task.started))

    # -- requests ----------------------------------------------------------------------------

    def admit(self, cheap: bool = False) -> Admission:
        """A slot for one request; ``cheap`` (is_cheap) ones have slots of their own."""
        with self._lock:
            free = self._free_cheap if cheap else self._free
            if not free:
                limit = self.config.max_cheap_in_flight if cheap else self.config.max_in_flight
                raise Overloaded(f"server busy: {limit} {'cheap ' if cheap else ''}requests in flight; retry later")
            slot = free.pop()
        self._flags[slot] = 0
        return Admission(self, slot, cheap)

    def _release(self, slot: int, heavy: bool, cheap: bool) -> None:
        with self._lock:
            (self._free_cheap if cheap else self._free).append(slot)
            self._heavy_in_flight -= int(heavy)

    def withdraw(self, slot: int, error: PlanningError) -> bool:
        """Take the request of ``slot`` out of its queue if no worker has it yet, and fail it with
        ``error``; False if it is running (or done)."""
        with self._lock:
            found = next(((q, t) for q in self._queues.values() for t in q if t.slot == slot), None)
            if found is None:
                return False
            queue, task = found
            queue.remove(task)
        if not task.future.done():
            task.future.set_exception(error)
        return True

    @property
    def in_flight(self) -> int:
        """Admitted requests not yet released, cheap ones included."""
        with self._lock:
            config = self.config
            return config.max_in_flight + config.max_cheap_in_flight - len(self._free) - len(self._free_cheap)

    def submit(self, request: RegraspRequest | ValidateRequest, admission: Admission, deadline_monotonic_s: float | None) -> Future:
        """Run plan_regrasp or validate_trajectory (by the request's type) in a worker."""
        cheap = is_cheap(request)
        with self._lock:
            if not cheap:
                admission.heavy = True
                self._heavy_in_flight += 1
            alone = self._heavy_in_flight <= 1
        sim_threads = self.config.sim_threads if alone else 1
        future: Future = Future()
        if self.config.workers == 0:
            try:
                future.set_result(run_job(request, self._local_hands, self._flags, admission.slot, deadline_monotonic_s, sim_threads))
            except BaseException as error:  # handed to the caller through the future, as a worker's is
                future.set_exception(error)
            return future
        task = _Task(request, deadline_monotonic_s, admission.slot, sim_threads, future)
        with self._lock:
            if self._closed:
                raise Unavailable("the server is shutting down")
            fast_ready = any(w.ready and w.lane == FAST for w in self._workers)
            lane = FAST if cheap and fast_ready else MAIN
            self._queues[lane].append(task)
            self._dispatch(lane)
        return future

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Stop the workers once their current request is done (after ``timeout_s``: terminate);
        queued requests fail with Unavailable."""
        with self._lock:
            self._closed = True
            queued = [t for q in self._queues.values() for t in q]
            for q in self._queues.values():
                q.clear()
            workers = list(self._workers)
            for worker in workers:
                try:
                    worker.conn.send(None)
                except (OSError, ValueError):
                    pass
        for task in queued:
            if not task.future.done():
                task.future.set_exception(Unavailable("the server is shutting down"))
        give_up = time.monotonic() + timeout_s
        for worker in workers:
            worker.process.join(max(0.0, give_up - time.monotonic()))
            if worker.process.is_alive():
                worker.process.terminate()
                worker.process.join(5)
        self._notify()

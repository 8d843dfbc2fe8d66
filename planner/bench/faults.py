"""Faults under load over loopback: ``python -m planner.bench.load --faults [kill flood rss]``.

Each scenario starts its own server.py (--log-json, read back for the workers' pids and the
request lines) on a free port and prints what a user would ask of it:

- kill: a main worker SIGKILLed mid-load. Requests lost (what the retrying client still saw
  fail, and the UNAVAILABLE answers the server gave for the killed worker's call), the time from
  the kill to the replacement's "ready", and the longest gap between OK answers meanwhile.
- flood: clients sending validated OPTIMISED plans with a 0.25 s deadline and SIMULATED searches, and one client
  sending cheap LINEAR plans; the cheap plans' latency before and during the flood, and how long
  after the flood a heavy request is answered again.
- drain: SIGTERM (--grace-s 3, --drain-s 1) with heavy calls queued: how long health said
  NOT_SERVING before the port closed, what the calls got, and when the process exited.
- rss: the resident memory of the server and its workers over many mixed requests (custom
  objects of new sizes included, so that every cache fills): after a warm-up and at the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from planner.hands import REPO_ROOT
from planner.service.client import (
    PLANNERS,
    SHAPES,
    CustomObject,
    HandDescription,
    ObjectSpec,
    PlanRegraspRequest,
    RegraspClient,
    ServiceError,
    grasp_spec,
)
from planner.service.ports import free_port

SCENARIOS = ("kill", "flood", "rss", "drain")
FLOOD_CLIENTS = 24  # more than the 16 heavy slots: some are refused at admission
SEARCH_CLIENTS = 4  # SIMULATED searches in the flood beside them: seconds of simulation each


@dataclass
class Server:
    """server.py in a child process, its JSON log lines collected as they come (with arrival times)."""

    proc: subprocess.Popen
    port: int
    lines: list[tuple[float, dict]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def start(cls, hand: str, workers: int, fast_lane: int = 1, max_in_flight: int = 16, *flags: str) -> "Server":
        port = free_port()
        proc = subprocess.Popen(
            [sys.executable, str(REPO_ROOT / "server.py"), "--hand", hand, "--host", "127.0.0.1", "--port", str(port),
             "--workers", str(workers), "--fast-lane", str(fast_lane), "--max-in-flight", str(max_in_flight), "--log-json", *flags],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        server = cls(proc, port)
        threading.Thread(target=server._read, daemon=True).start()
        with RegraspClient(server.address) as probe:
            probe.wait_ready(300)
            probe.describe(hand, timeout_s=10)
        return server

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            with self.lock:
                self.lines.append((time.monotonic(), entry))

    def entries(self, since: float = 0.0) -> list[tuple[float, dict]]:
        with self.lock:
            return [(t, e) for t, e in self.lines if t >= since]

    def ready_workers(self, lane: str) -> list[tuple[float, int]]:
        """(time seen, pid) of each "worker ready" line of ``lane``, in order."""
        return [(t, int(e["pid"])) for t, e in self.entries() if e.get("lane") == lane and "pid" in e]

    def statuses(self, since: float = 0.0) -> Counter:
        return Counter(e["status"] for t, e in self.entries(since) if "rpc" in e and e.get("rpc") != "DescribeHand")

    def rss_mb(self) -> dict[int, float]:
        """VmRSS of the server and each of its child processes, MB."""
        pids = [self.proc.pid, *child_pids(self.proc.pid)]
        return {pid: rss for pid in pids if (rss := _rss_mb(pid)) is not None}

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def child_pids(pid: int) -> list[int]:
    """Processes whose parent is ``pid``, from /proc (no psutil in the lock)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        found.append(int(entry))
            except OSError:
                continue
    return found


def _rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def library_pairs(description: HandDescription) -> list[tuple[int, str, str]]:
    """(configuration id, initial, target) library grasps on the training configurations, in a fixed order."""
    pairs = []
    for o in description.objects:
        if o.in_training and len(o.library_grasps) >= 2:
            grasps = list(o.library_grasps)
            pairs.extend((o.id, a, b) for a, b in zip(grasps, grasps[1:] + grasps[:1]))
    return pairs


class Requests:
    """Request messages by kind, cycling over the hand's library pairs; ``custom_*`` kinds use
    a ball or cylinder of a new size each time (the joints of a library pair)."""

    def __init__(self, client: RegraspClient, hand: str) -> None:
        description = client.describe(hand, timeout_s=10)
        self.hand = description.hand
        self.pairs = library_pairs(description)
        # joint postures for custom objects: the ends of one library plan
        configuration, initial, target = self.pairs[0]
        plan = client.plan(initial, target, configuration, hand=self.hand, steps=1, timeout_s=30)
        self.joints = (list(plan.waypoints[0].positions_deg), list(plan.waypoints[-1].positions_deg))
        self._rng = np.random.default_rng(0)
        self._lock = threading.Lock()

    def make(self, kind: str, k: int) -> PlanRegraspRequest:
        configuration, initial, target = self.pairs[k % len(self.pairs)]
        planner, validate, steps, runs = {
            "linear": ("linear", False, 10, 0),
            "joint_linear": ("joint_linear", False, 10, 0),
            "optimised": ("optimised", False, 10, 0),
            "linear_validate": ("linear", True, 10, 1),
            "optimised_validate": ("optimised", True, 100, 3),
            "simulated": ("simulated", True, 10, 3),
            "custom_optimised": ("optimised", False, 10, 0),
            "custom_validate": ("linear", True, 10, 1),
        }[kind]
        request = PlanRegraspRequest(
            hand=self.hand, planner=PLANNERS[planner], steps=steps, validate=validate, runs=runs, seed=k % 7,
        )
        if kind.startswith("custom"):
            with self._lock:
                size_mm = float(self._rng.uniform(40.0, 90.0))
                shape = "ball" if self._rng.random() < 0.5 else "cylinder"
            dims = [size_mm] if shape == "ball" else [size_mm, 1.5 * size_mm]
            request.object.CopyFrom(ObjectSpec(custom=CustomObject(shape=SHAPES[shape], dimensions_mm=dims, size_label=0.5)))
            request.initial.CopyFrom(grasp_spec(self.joints[0]))
            request.target.CopyFrom(grasp_spec(self.joints[1]))
        else:
            request.object.CopyFrom(ObjectSpec(configuration_id=configuration))
            request.initial.CopyFrom(grasp_spec(initial))
            request.target.CopyFrom(grasp_spec(target))
        return request


@dataclass
class Outcome:
    kind: str
    code: str
    sent_s: float  # monotonic
    latency_ms: float
    details: str = ""


def drive(
    address: str,
    requests: Requests,
    clients: int,
    kinds: list[str],
    until: Callable[[int], bool],
    timeout_s: float = 30.0,
) -> list[Outcome]:
    """``clients`` threads, each with its own channel, sending ``kinds`` in turn until
    ``until(requests sent so far)`` is true."""
    outcomes: list[Outcome] = []
    lock = threading.Lock()
    sent = [0]

    def client(index: int) -> None:
        with RegraspClient(address, timeout_s=timeout_s) as stub:
            k = index
            while True:
                with lock:
                    if until(sent[0]):
                        return
                    sent[0] += 1
                kind = kinds[k % len(kinds)]
                request = requests.make(kind, k)
                k += clients
                started = time.monotonic()
                details = ""
                try:
                    stub.send(request)
                    code = "OK"
                except ServiceError as error:
                    code, details = error.code, error.details
                with lock:
                    outcomes.append(Outcome(kind, code, started, (time.monotonic() - started) * 1e3, details))

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return outcomes


def _percentiles(values: list[float]) -> str:
    if not values:
        return "n=0"
    t = np.asarray(values)
    return f"n={t.size} p50={np.percentile(t, 50):.2f} ms p95={np.percentile(t, 95):.2f} ms"


def scenario_kill(hand: str, seconds: float) -> None:
    server = Server.start(hand, workers=2)
    try:
        with RegraspClient(server.address) as probe:
            requests = Requests(probe, hand)
        kinds = ["linear", "optimised", "linear", "linear_validate"]
        begun = time.monotonic()
        kill_at = begun + seconds / 3
        killed: dict = {}

        def killer() -> None:
            time.sleep(max(0.0, kill_at - time.monotonic()))
            victim = server.ready_workers("main")[-1][1]
            os.kill(victim, signal.SIGKILL)
            killed.update(pid=victim, at=time.monotonic())

        threading.Thread(target=killer, daemon=True).start()
        outcomes = drive(server.address, requests, 4, kinds, lambda n: time.monotonic() - begun > seconds)
        give_up = time.monotonic() + 120
        replacement = None
        while replacement is None and time.monotonic() < give_up:
            later = [(t, pid) for t, pid in server.ready_workers("main") if t > killed["at"]]
            replacement = later[0] if later else None
            time.sleep(0.05)
        codes = Counter(o.code for o in outcomes)
        heavy_ok = sorted(o.sent_s + o.latency_ms / 1e3 for o in outcomes if o.code == "OK" and o.kind != "linear")
        after = [t for t in heavy_ok if t > killed["at"]]
        before = [t for t in heavy_ok if t <= killed["at"]]
        gap_s = (after[0] - (before[-1] if before else killed["at"])) if after else float("nan")
        server_codes = server.statuses()
        lost = sum(n for code, n in codes.items() if code not in ("OK", "RESOURCE_EXHAUSTED"))
        print(f"kill: 2 main workers + 1 fast lane, 4 clients, mix {','.join(kinds)}, {seconds:g} s; main worker {killed['pid']} SIGKILLed at {killed['at'] - begun:.1f} s")
        print(f"  client saw (after its UNAVAILABLE retries): {dict(codes)}; requests lost: {lost}")
        print(f"  server answered: {dict(server_codes)} (UNAVAILABLE: the killed worker's call)")
        if replacement is not None:
            print(f"  replacement worker {replacement[1]} ready {replacement[0] - killed['at']:.2f} s after the kill")
        else:
            print("  no replacement worker within 120 s")
        print(f"  longest wait for a heavy answer across the kill: {gap_s:.2f} s (the other main worker kept serving)")
        for kind in sorted(set(kinds)):
            print(f"  {kind:<16} {_percentiles([o.latency_ms for o in outcomes if o.kind == kind and o.code == 'OK'])}")
    finally:
        server.stop()


def scenario_flood(hand: str, seconds: float) -> None:
    server = Server.start(hand, workers=2)
    try:
        with RegraspClient(server.address) as probe:
            requests = Requests(probe, hand)
        quiet = drive(server.address, requests, 1, ["linear"], lambda n: n >= 200)
        heavy_idle = drive(server.address, requests, 1, ["optimised_validate"], lambda n: n >= 5)
        begun = time.monotonic()
        flood: list[Outcome] = []

        def flooders() -> None:
            # validated OPTIMISED plans with a short deadline, and SIMULATED searches (seconds each) with a long one
            flood.extend(drive(
                server.address, requests, FLOOD_CLIENTS, ["optimised_validate"], lambda n: time.monotonic() - begun > seconds, timeout_s=0.25,
            ))

        def searchers() -> None:
            flood.extend(drive(
                server.address, requests, SEARCH_CLIENTS, ["simulated"], lambda n: time.monotonic() - begun > seconds, timeout_s=30.0,
            ))

        flooding = [threading.Thread(target=flooders), threading.Thread(target=searchers)]
        for thread in flooding:
            thread.start()
        time.sleep(0.5)
        cheap = drive(server.address, requests, 1, ["linear"], lambda n: time.monotonic() - begun > seconds - 0.5)
        for thread in flooding:
            thread.join()
        ended = time.monotonic()
        recovered = None
        with RegraspClient(server.address, timeout_s=30) as client:
            while recovered is None and time.monotonic() - ended < 60:
                try:
                    client.send(requests.make("optimised_validate", 0))
                    recovered = time.monotonic() - ended
                except ServiceError:
                    time.sleep(0.01)
        print(
            f"flood: 2 main workers + 1 fast lane, 16 heavy slots; {FLOOD_CLIENTS} clients sending validated OPTIMISED plans (100 steps, "
            f"3 runs) with a 0.25 s deadline and {SEARCH_CLIENTS} sending validated SIMULATED plans (30 s deadline) for {seconds:g} s"
        )
        print(f"  flood answers: {dict(Counter((o.kind, o.code) for o in flood))}")
        print(f"  cheap LINEAR plans, idle server:   {_percentiles([o.latency_ms for o in quiet if o.code == 'OK'])}")
        print(f"  cheap LINEAR plans, during flood:  {_percentiles([o.latency_ms for o in cheap if o.code == 'OK'])}; "
              f"not OK: {dict(Counter(o.code for o in cheap if o.code != 'OK')) or 'none'}")
        print(f"  first heavy request after the flood answered {recovered if recovered is not None else float('nan'):.2f} s after it; "
              f"on the idle server one takes {_percentiles([o.latency_ms for o in heavy_idle if o.code == 'OK'])}")
    finally:
        server.stop()


def scenario_rss(hand: str, total: int, warm_up: int) -> None:
    server = Server.start(hand, workers=2)
    try:
        with RegraspClient(server.address) as probe:
            requests = Requests(probe, hand)
        kinds = ["linear"] * 4 + ["joint_linear"] * 2 + ["optimised"] * 2 + ["linear_validate", "custom_optimised", "custom_validate"]
        started = time.monotonic()
        first = drive(server.address, requests, 4, kinds, lambda n: n >= warm_up)
        warm = server.rss_mb()
        rest = drive(server.address, requests, 4, kinds, lambda n: n >= total - warm_up)
        end = server.rss_mb()
        wall_s = time.monotonic() - started
        codes = Counter(o.code for o in first + rest)
        examples = {o.code: f"{o.kind}: {o.details}" for o in reversed(first + rest) if o.code != "OK"}
        shared = sorted(set(warm) & set(end))
        total_warm, total_end = sum(warm[p] for p in shared), sum(end[p] for p in shared)
        print(f"rss: 2 main workers + 1 fast lane, 4 clients, {total} requests ({', '.join(sorted(set(kinds)))}) in {wall_s:.0f} s: {dict(codes)}")
        for pid in shared:
            role = "server" if pid == server.proc.pid else "child"
            print(f"  {role} {pid}: {warm[pid]:.0f} MB after {warm_up} requests -> {end[pid]:.0f} MB after {total} ({100 * (end[pid] / warm[pid] - 1):+.1f}%)")
        for code, example in sorted(examples.items()):
            print(f"  e.g. {code}: {example}")
        if set(warm) != set(end):
            print(f"  processes changed meanwhile: {sorted(set(warm) ^ set(end))}")
        print(f"  all processes: {total_warm:.0f} MB -> {total_end:.0f} MB ({100 * (total_end / total_warm - 1):+.1f}%)")
    finally:
        server.stop()


def scenario_drain(hand: str, grace_s: float = 3.0, drain_s: float = 1.0) -> None:
    server = Server.start(hand, 1, 1, 16, "--grace-s", str(grace_s), "--drain-s", str(drain_s))
    proc, address = server.proc, server.address
    try:
        with RegraspClient(address, timeout_s=60) as client:
            requests = Requests(client, hand)
            outcomes: list[Outcome] = []
            calls = threading.Thread(target=lambda: outcomes.extend(
                drive(address, requests, 4, ["optimised_validate"], lambda n: n >= 4, timeout_s=60)
            ))
            calls.start()
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            signalled = time.monotonic()
            not_serving_s = closed_s = None
            while closed_s is None and time.monotonic() - signalled < 30:
                status = client.health(timeout_s=1)
                if status == "NOT_SERVING" and not_serving_s is None:
                    not_serving_s = time.monotonic() - signalled
                if status not in ("SERVING", "NOT_SERVING"):
                    closed_s = time.monotonic() - signalled
                time.sleep(0.01)
            calls.join()
        proc.wait(timeout=60)
        exited_s = time.monotonic() - signalled
        print(f"drain: SIGTERM with 4 validated OPTIMISED calls (100 steps, 3 runs) on 1 worker, --grace-s {grace_s:g} --drain-s {drain_s:g}")
        print(f"  health NOT_SERVING {not_serving_s:.2f} s after the signal; the port closed at {closed_s:.2f} s")
        print(f"  the calls got: {dict(Counter(o.code for o in outcomes))}; exit code {proc.returncode} at {exited_s:.2f} s (goal: within grace + 2 s = {grace_s + 2:g} s)")
    finally:
        if proc.poll() is None:
            proc.kill()


def run(scenarios: list[str], hand: str, seconds: float, rss_requests: int) -> None:
    for name in scenarios:
        if name == "kill":
            scenario_kill(hand, seconds)
        elif name == "flood":
            scenario_flood(hand, seconds)
        elif name == "drain":
            scenario_drain(hand)
        else:
            scenario_rss(hand, rss_requests, max(1, rss_requests // 10))

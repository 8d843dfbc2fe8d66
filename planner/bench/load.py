"""Load test over loopback: N concurrent clients for T seconds, mixed request kinds.

    python -m planner.bench.load [--workers 1 2] [--clients 4] [--seconds 10] [--mix linear=1,joint_linear=1] [--warmup-passes 0]
        [--postures library|fresh|to-named]
    python -m planner.bench.load --faults [kill flood rss] [--seconds 15] [--rss-requests 10000]

Starts server.py itself on a free loopback port for each --workers value (or uses --address),
sends at most --max-requests, stops by itself, and prints latency p50/p95/p99, throughput and
errors by status. Each client has its own channel, as separate robots or notebooks would.
--faults runs the fault scenarios of planner/bench/faults.py instead (a worker killed mid-load,
a flood of short deadlines, memory over many mixed requests).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict

import numpy as np

from planner.bench.faults import SCENARIOS as FAULT_SCENARIOS
from planner.bench.faults import library_pairs
from planner.bench.faults import run as run_faults
from planner.bench.pairs import FreshPostures
from planner.data import load_grasp_data, resolve_data_dir
from planner.hands import REPO_ROOT, load_hand
from planner.service.client import RegraspClient, ServiceError
from planner.service.ports import free_port

KINDS = {
    "linear": dict(planner="linear", validate=False),
    "joint_linear": dict(planner="joint_linear", validate=False),
    "linear_validate": dict(planner="linear", validate=True),
    "optimised": dict(planner="optimised", validate=False),
    "optimised_validate": dict(planner="optimised", validate=True),
    "simulated": dict(planner="simulated", validate=True),
}


def run_load(
    address: str, clients: int, seconds: float, mix: dict[str, int], max_requests: int, timeout_s: float, hand: str,
    warmup_passes: int = 0, fresh: FreshPostures | None = None, named_targets: bool = False,
) -> dict:
    """warmup_passes: untimed passes over the library pairs, each with every kind of the mix,
    before the timed load (each worker process caches the object placements of what it has
    planned, so the first plans of a pair cost more than a running service's). fresh: send
    postures the server has never seen instead (every request new) of the library pairs;
    named_targets: only their initial postures, the targets by grasp type (a robot's request)."""
    with RegraspClient(address) as probe:
        probe.wait_ready(60)
        description = probe.describe(hand, timeout_s=10)
        base = library_pairs(description)
        for _ in range(warmup_passes):
            for configuration, initial, target in base:
                for kind in mix:
                    probe.plan(initial, target, configuration, hand=description.hand, steps=10, timeout_s=timeout_s, **KINDS[kind])
    schedule = [k for k, w in mix.items() for _ in range(w)]
    latencies: dict[str, list[float]] = defaultdict(list)
    statuses: Counter = Counter()
    lock = threading.Lock()
    sent = [0]
    end = time.monotonic() + seconds

    def client(index: int) -> None:
        with RegraspClient(address, timeout_s=timeout_s) as stub:
            k = index
            while time.monotonic() < end:
                with lock:
                    if sent[0] >= max_requests:
                        return
                    sent[0] += 1
                kind = schedule[k % len(schedule)]
                if fresh is None:
                    configuration, initial, target = base[k % len(base)]
                elif named_targets:
                    with lock:
                        configuration, q0, target = fresh.next_to_named()
                    initial = q0.tolist()
                else:
                    with lock:
                        configuration, q0, q1 = fresh.next()
                    initial, target = q0.tolist(), q1.tolist()
                k += clients
                started = time.perf_counter()
                try:
                    stub.plan(initial, target, configuration, hand=description.hand, steps=10, **KINDS[kind])
                    code = "OK"
                except ServiceError as error:
                    code = error.code
                elapsed_ms = (time.perf_counter() - started) * 1e3
                with lock:
                    statuses[(kind, code)] += 1
                    if code == "OK":
                        latencies[kind].append(elapsed_ms)

    started = time.monotonic()
    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall_s = time.monotonic() - started
    return {"latencies": latencies, "statuses": statuses, "wall_s": wall_s}


def _print(label: str, result: dict) -> None:
    ok = sum(len(v) for v in result["latencies"].values())
    print(f"{label}: {ok} OK in {result['wall_s']:.1f} s = {ok / result['wall_s']:.1f} req/s")
    for kind, values in sorted(result["latencies"].items()):
        t = np.array(values)
        print(f"  {kind:<20} n={t.size:<5} p50={np.percentile(t, 50):8.2f} ms p95={np.percentile(t, 95):8.2f} ms p99={np.percentile(t, 99):8.2f} ms")
    errors = {f"{k}:{c}": n for (k, c), n in result["statuses"].items() if c != "OK"}
    print(f"  errors by status: {errors or 'none'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--address", default=None, help="an already running server (else start one per --workers)")
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--max-requests", type=int, default=20000)
    parser.add_argument("--timeout-s", type=float, default=10.0)
    parser.add_argument("--mix", default="linear=1,joint_linear=1")
    parser.add_argument("--fast-lane", type=int, default=1, help="server's --fast-lane (0 to compare worker counts alone)")
    parser.add_argument("--sim-threads", type=int, default=2, help="server's --sim-threads")
    parser.add_argument("--faults", nargs="*", choices=FAULT_SCENARIOS, help="fault scenarios (none named: all)")
    parser.add_argument("--rss-requests", type=int, default=10000, help="--faults rss: requests sent")
    parser.add_argument("--warmup-passes", type=int, default=0, help="untimed passes over the library pairs first (per-process caches)")
    parser.add_argument(
        "--postures", choices=("library", "fresh", "to-named"), default="library",
        help="library grasps (placed once per worker), or postures never seen: held-out pairs perturbed anew at every "
             "request, or (to-named) their initial postures so perturbed and their targets by grasp type",
    )
    parser.add_argument("--data", default=None, help="--postures fresh or to-named: recorded data directory (default: resolve_data_dir)")
    args = parser.parse_args(argv)
    if args.faults is not None:
        run_faults(args.faults or list(FAULT_SCENARIOS), args.hand, args.seconds, args.rss_requests)
        return 0
    mix = {k: int(w) for k, w in (item.split("=") for item in args.mix.split(","))}
    unknown = set(mix) - set(KINDS)
    if unknown:
        parser.error(f"unknown kinds {unknown}; valid: {', '.join(KINDS)}")
    fresh = None
    named_targets = args.postures == "to-named"
    if args.postures in ("fresh", "to-named"):
        hand = load_hand(args.hand)
        fresh = FreshPostures(hand, load_grasp_data(hand, resolve_data_dir(hand.name, args.data)))
    if args.address:
        _print(args.address, run_load(args.address, args.clients, args.seconds, mix, args.max_requests, args.timeout_s, args.hand, args.warmup_passes, fresh,
                                        named_targets))
        return 0
    throughput = {}
    for workers in args.workers:
        port = free_port()
        proc = subprocess.Popen(
            [sys.executable, str(REPO_ROOT / "server.py"), "--hand", args.hand, "--host", "127.0.0.1", "--port", str(port),
             "--workers", str(workers), "--max-in-flight", str(max(16, 2 * args.clients)), "--fast-lane", str(args.fast_lane),
             "--sim-threads", str(args.sim_threads)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            result = run_load(
                f"127.0.0.1:{port}", args.clients, args.seconds, mix, args.max_requests, args.timeout_s, args.hand, args.warmup_passes, fresh, named_targets,
            )
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        _print(f"workers={workers} clients={args.clients} mix={args.mix} postures={args.postures}", result)
        throughput[workers] = sum(len(v) for v in result["latencies"].values()) / result["wall_s"]
    if 1 in throughput and 2 in throughput:
        print(f"throughput 2 workers / 1 worker = {throughput[2] / throughput[1]:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

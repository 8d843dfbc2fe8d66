"""Serve regrasp plans over gRPC.

    python server.py --hand icub [--port 50051] [--workers 2] [--max-in-flight 16] [--log-json]
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
from planner.planning import load_context
from planner.service.pool import PlanningPool, PoolConfig
from planner.service.server import create_server


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regrasp planner gRPC server")
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--port", type=int, default=50051)
    parser.add_argument("--host", default="[::]")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--robots", type=Path, default=DEFAULT_ROBOTS_DIR)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="planning processes (0: in the server's threads)")
    parser.add_argument("--max-in-flight", type=int, default=16, help="requests admitted at once; more get RESOURCE_EXHAUSTED")
    parser.add_argument("--sim-threads", type=int, default=2, help="MuJoCo rollout threads per validation")
    parser.add_argument("--fast-lane", type=int, default=1, help="extra processes for LINEAR/JOINT_LINEAR plans without validation (0: none)")
    parser.add_argument("--grace-s", type=float, default=10.0, help="on SIGTERM, how long in-flight requests may run on")
    parser.add_argument("--log-json", action="store_true", help="one JSON object per log line")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s" if args.log_json else "%(asctime)s %(levelname)s %(name)s %(message)s")
    log = logging.getLogger("regrasp.server")

    ctx = load_context(args.hand, args.robots, args.models)
    pool = PlanningPool(
        PoolConfig(ctx.hand.name, args.robots, args.models, args.workers, args.max_in_flight, args.sim_threads, args.fast_lane),
        ctx,
    )
    running = create_server(ctx, pool, f"{args.host}:{args.port}", log_json=args.log_json)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    running.server.start()
    log.info("serving hand=%s port=%d workers=%d max_in_flight=%d", ctx.hand.name, running.port, args.workers, args.max_in_flight)
    print(f"listening on port {running.port}", flush=True)
    stop.wait()
    log.info("shutting down: health NOT_SERVING, draining in-flight requests (grace %.1f s)", args.grace_s)
    running.stop(args.grace_s)
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())

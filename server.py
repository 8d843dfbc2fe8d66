"""Serve regrasp plans over gRPC.

    python server.py --hand icub [--port 50051] [--models models/] [--robots robots/]
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
from planner.planning import load_context
from planner.service.server import create_server

GRACE_S = 5.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regrasp planner gRPC server")
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--port", type=int, default=50051)
    parser.add_argument("--host", default="[::]")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--robots", type=Path, default=DEFAULT_ROBOTS_DIR)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    log = logging.getLogger("regrasp.server")

    ctx = load_context(args.hand, args.robots, args.models)
    server, port, health_servicer = create_server(ctx, f"{args.host}:{args.port}")
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: shutting down (grace %.0f s)", signum, GRACE_S)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    server.start()
    log.info("serving hand=%s on port %d (models %s)", ctx.hand.name, port, args.models)
    print(f"listening on port {port}", flush=True)
    stop.wait()
    health_servicer.enter_graceful_shutdown()
    server.stop(GRACE_S).wait()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())

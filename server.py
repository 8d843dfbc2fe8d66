"""Serve regrasp plans over gRPC.

    python server.py --hand icub [--hand shadow ...] [--host 127.0.0.1] [--port 50051] [--workers 2] [--max-in-flight 16] [--max-cheap-in-flight 16]
                     [--tls-cert CERT --tls-key KEY [--tls-client-ca CA]] [--reflection] [--log-json]
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR
from planner.compiled import backend
from planner.service.logs import configure_logging


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or localhost: reachable from this machine only."""
    bare = host.strip("[]")
    if bare == "localhost":
        return True
    try:
        return ipaddress.ip_address(bare).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to any interface


def grpc_address(host: str, port: int) -> str:
    bare = host.strip("[]")
    return f"[{bare}]:{port}" if ":" in bare else f"{bare}:{port}"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The flags, checked: a host beyond loopback needs TLS (exits 2 with the reason otherwise)."""
    parser = argparse.ArgumentParser(description="Regrasp planner gRPC server")
    parser.add_argument("--hand", action="append", dest="hands", metavar="HAND", help="a hand to serve (robots/HAND); repeat for several; default icub")
    parser.add_argument("--port", type=int, default=50051)
    parser.add_argument("--host", default="127.0.0.1", help="interface to listen on; any but loopback needs --tls-cert/--tls-key")
    parser.add_argument("--tls-cert", type=Path, help="PEM certificate chain of the server")
    parser.add_argument("--tls-key", type=Path, help="PEM private key of --tls-cert")
    parser.add_argument("--tls-client-ca", type=Path, help="PEM CA certificates; clients must present a certificate signed by one (mutual TLS)")
    parser.add_argument("--reflection", action="store_true", help="serve gRPC server reflection (for grpcurl without the .proto)")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--robots", type=Path, default=DEFAULT_ROBOTS_DIR)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="planning processes (0: in the server's threads)")
    parser.add_argument("--max-in-flight", type=int, default=16, help="requests admitted at once; more get RESOURCE_EXHAUSTED")
    parser.add_argument(
        "--max-cheap-in-flight", type=int, default=16,
        help="LINEAR/JOINT_LINEAR plans without validation admitted at once, apart from --max-in-flight",
    )
    parser.add_argument("--sim-threads", type=int, default=2, help="MuJoCo rollout threads per validation")
    parser.add_argument("--fast-lane", type=int, default=1, help="extra processes for LINEAR/JOINT_LINEAR plans without validation (0: none)")
    parser.add_argument("--grace-s", type=float, default=10.0, help="on SIGTERM, how long in-flight requests may run on")
    parser.add_argument(
        "--drain-s", type=float, default=1.0,
        help="on SIGTERM, how long health says NOT_SERVING while calls are still taken, before the port closes (within --grace-s)",
    )
    parser.add_argument("--log-json", action="store_true", help="everything the server logs as one JSON object per line")
    args = parser.parse_args(argv)
    args.hands = tuple(dict.fromkeys(args.hands or ["icub"]))
    if (args.tls_cert is None) != (args.tls_key is None):
        parser.error("--tls-cert and --tls-key go together")
    if args.tls_client_ca is not None and args.tls_cert is None:
        parser.error("--tls-client-ca needs --tls-cert and --tls-key")
    if args.tls_cert is None and not is_loopback(args.host):
        parser.error(
            f"--host {args.host} listens beyond this machine: give --tls-cert and --tls-key "
            "(and --tls-client-ca to require client certificates), or use --host 127.0.0.1"
        )
    for flag in ("tls_cert", "tls_key", "tls_client_ca"):
        path = getattr(args, flag)
        if path is not None and not path.is_file():
            parser.error(f"--{flag.replace('_', '-')} {path}: no such file")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.log_json:
        # gRPC's C core writes its own (non-JSON) lines to stderr; the Python side logs instead
        os.environ.setdefault("GRPC_VERBOSITY", "NONE")
    configure_logging(args.log_json)
    log = logging.getLogger("regrasp.server")
    # Imported after the logging is set up: importing grpc starts its C core.
    from planner.planning import load_hands
    from planner.service.pool import PlanningPool, PoolConfig
    from planner.service.server import BindError, Tls, create_server

    tls = None if args.tls_cert is None else Tls.from_files(args.tls_cert, args.tls_key, args.tls_client_ca)
    hands = load_hands(args.hands, args.robots, args.models)
    pool = PlanningPool(
        PoolConfig(
            hands.names, args.robots, args.models, workers=args.workers, max_in_flight=args.max_in_flight,
            max_cheap_in_flight=args.max_cheap_in_flight, sim_threads=args.sim_threads, fast_lane_workers=args.fast_lane,
            log_json=args.log_json,
        ),
        hands,
        start=False,  # bind first: a busy port fails in a second, not after the workers load
    )
    address = grpc_address(args.host, args.port)
    try:
        running = create_server(hands, pool, address, log_json=args.log_json, tls=tls, reflection_on=args.reflection)
    except BindError as error:
        log.error("%s", error)
        return 1
    pool.start()
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    running.server.start()
    log.info(
        "serving hands=%s address=%s port=%d tls=%s mutual_tls=%s reflection=%s workers=%d max_in_flight=%d evaluations=%s",
        ",".join(hands.names), address, running.port, tls is not None, args.tls_client_ca is not None, args.reflection,
        args.workers, args.max_in_flight, backend().describe(),
    )
    if not args.log_json:
        print(f"listening on port {running.port}", flush=True)
    # Wake every 0.2 s rather than block: a SIGTERM that lands on one of gRPC's threads only
    # flags Python's handler, which runs when the main thread next executes bytecode, and a main
    # thread blocked on the event without a timeout may never do so.
    while not stop.wait(0.2):
        pass
    log.info(
        "shutting down: health NOT_SERVING, the port open %.1f s more, in-flight requests cancelled at %.1f s",
        min(args.drain_s, args.grace_s), args.grace_s,
    )
    running.stop(args.grace_s, drain_s=args.drain_s)
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())

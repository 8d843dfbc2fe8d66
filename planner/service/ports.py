"""A free loopback port, for starting a local server (or Ray head) on a port known in advance."""

from __future__ import annotations

import socket


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on now. The socket is closed before the caller binds, so another
    process could take the port in between: good enough for tests and benchmarks on one machine."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]

"""Generate the Python stubs for protos/regrasp/v1/regrasp.proto into planner/service/generated/.

    python protos/generate.py [--out DIR]

The one place the protoc command lives; tests/test_protos.py regenerates into a temp folder and
diffs, so the committed stubs cannot drift from the .proto.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from grpc_tools import protoc

PROTO_ROOT = Path(__file__).resolve().parent
DEFAULT_OUT = PROTO_ROOT.parent / "planner" / "service" / "generated"
PROTO = "regrasp/v1/regrasp.proto"


def generate(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    import grpc_tools

    include = Path(grpc_tools.__file__).parent / "_proto"
    code = protoc.main(
        [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            f"--grpc_python_out={out}",
            PROTO,
        ]
    )
    if code != 0:
        raise SystemExit(f"protoc failed with exit code {code}")
    # protoc writes absolute imports (from regrasp.v1 import ...); make them package-relative so
    # the stubs live inside planner.service without a top-level 'regrasp' package.
    grpc_file = out / "regrasp" / "v1" / "regrasp_pb2_grpc.py"
    grpc_file.write_text(re.sub(r"^from regrasp\.v1 import", "from . import", grpc_file.read_text(), flags=re.M))
    for package in (out, out / "regrasp", out / "regrasp" / "v1"):
        (package / "__init__.py").write_text("")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    generate(parser.parse_args().out)
    sys.exit(0)

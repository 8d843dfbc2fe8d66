"""Instructions a request costs, counted by valgrind's callgrind: a figure that does not swing
with the machine (this 2-core machine's wall-clock speed moves by 2x within minutes, more than
most changes to measure), for comparing two trees back to back.

    python -m planner.bench.instructions [--hand icub] [--requests 40] [--planner optimised] [--by-library]

The child process makes the context, runs 10 warm-up requests, and only then is counted: the
given number of fresh requests (planner.bench.pairs.FreshPostures, the speed benchmark's fresh
postures), in process, from plan_regrasp. Needs valgrind (callgrind_control) on PATH. Under
callgrind a request takes 50-100 times as long: 40 OPTIMISED requests about a minute.
--by-library: the counted instructions per request by shared library (callgrind_annotate),
which tells the interpreter's and numpy's share from the compiled stage's and OSQP's.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

WARM_UP = 10
TOOLS = ("valgrind", "callgrind_control", "callgrind_annotate")


def _child(args: argparse.Namespace) -> int:
    """Under valgrind: warm up, say "ready", wait on the FIFO while the parent turns counting on, run the requests."""
    from planner.bench.pairs import FreshPostures
    from planner.compiled import wait_for_builds
    from planner.data import load_grasp_data, resolve_data_dir
    from planner.planning import load_context, plan_regrasp, start_compiling
    from planner.types import ConfigurationRef, JointsGrasp, PlannerKind, RegraspRequest

    ctx = load_context(args.hand)
    start_compiling(ctx)
    wait_for_builds()  # the compiled libraries counted, not CasADi's virtual machine meanwhile
    data = load_grasp_data(ctx.hand, resolve_data_dir(ctx.hand.name, args.data))
    fresh = FreshPostures(ctx.hand, data)
    planner = PlannerKind(args.planner)

    def request() -> RegraspRequest:
        c, q0, q1 = fresh.next()
        return RegraspRequest(ctx.hand.name, JointsGrasp(tuple(q0)), JointsGrasp(tuple(q1)), ConfigurationRef(c), planner, args.steps)

    for _ in range(WARM_UP):
        plan_regrasp(request(), ctx)
    requests = [request() for _ in range(args.requests)]
    go, stop = args.child.split(",")
    print("ready", flush=True)
    with open(go) as fifo:
        fifo.read()
    for r in requests:
        plan_regrasp(r, ctx)
    print("done", flush=True)
    with open(stop) as fifo:  # counting is turned off before the interpreter's shutdown
        fifo.read()
    return 0


def _by_library(out_file: Path, requests: int) -> list[tuple[float, str]]:
    annotated = subprocess.run(
        ["callgrind_annotate", "--inclusive=no", "--threshold=100", str(out_file)], capture_output=True, text=True, check=True
    ).stdout
    totals: dict[str, int] = defaultdict(int)
    for line in annotated.splitlines():
        found = re.match(r"^\s*([\d,]+) \(.*\[(.+)\]\s*$", line)
        if found:
            library = re.sub(r"-[0-9a-f]{16,}", "", Path(found.group(2)).name)  # one line for every build of a compiled stage
            totals[library] += int(found.group(1).replace(",", ""))
    return sorted(((count / requests, library) for library, count in totals.items()), reverse=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--requests", type=int, default=40)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--planner", default="optimised")
    parser.add_argument("--data", default=None, help="recorded data directory (default: resolve_data_dir)")
    parser.add_argument("--by-library", action="store_true")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)  # the FIFO, in the process under valgrind
    args = parser.parse_args(argv)
    if args.child:
        return _child(args)
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if missing:
        print(f"needs {', '.join(missing)} on PATH (valgrind's callgrind)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as directory:
        go, stop = Path(directory, "go"), Path(directory, "stop")
        out_file, log_file = Path(directory, "callgrind.out"), Path(directory, "valgrind.log")
        os.mkfifo(go)
        os.mkfifo(stop)
        command = [
            "valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out_file}",
            sys.executable, "-m", "planner.bench.instructions", "--child", f"{go},{stop}",
            "--hand", args.hand, "--requests", str(args.requests), "--steps", str(args.steps), "--planner", args.planner,
        ] + (["--data", args.data] if args.data else [])
        # one BLAS thread and a fixed hash seed: the same instructions run to run
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONHASHSEED="0")
        with open(log_file, "w") as log:  # a file, not a pipe nobody reads while the child runs
            child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
            assert child.stdout is not None
            for said, fifo, instrumentation in (("ready", go, "on"), ("done", stop, "off")):
                for line in child.stdout:
                    if line.strip() == said:
                        break
                else:
                    child.wait()
                    print(log_file.read_text()[-3000:], file=sys.stderr)
                    return 1
                subprocess.run(["callgrind_control", f"--instr={instrumentation}", str(child.pid)], check=True, capture_output=True)
                with open(fifo, "w") as signal:
                    signal.write(said)
            child.wait()
        text = log_file.read_text()
        counted = re.findall(r"Collected : (\d+)", text)
        if child.returncode != 0 or not counted:
            print(text[-3000:], file=sys.stderr)
            return 1
        per_request = int(counted[-1]) / args.requests
        print(f"{args.hand} {args.planner}, {args.requests} fresh requests after {WARM_UP} warm-ups: "
              f"{per_request / 1e6:.2f} M instructions a request")
        if args.by_library:
            for count, library in _by_library(out_file, args.requests)[:10]:
                print(f"  {count / 1e6:8.2f} M  {library}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

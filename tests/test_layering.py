"""Each heavy dependency lives in one room: grpc in planner/service, mujoco in planner/validate,
and planning loads MuJoCo only once something validates."""

from __future__ import annotations

import ast
import dataclasses
import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from planner.hands import REPO_ROOT

PACKAGE = REPO_ROOT / "planner"


def _imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at any depth of its code (function-local imports included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _importers(prefixes: tuple[str, ...]) -> set[str]:
    return {
        str(path.relative_to(REPO_ROOT))
        for path in PACKAGE.rglob("*.py")
        if any(name == p or name.startswith(p + ".") for name in _imported_modules(path) for p in prefixes)
    }


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO_ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports, at any depth (function-local and type-only
    imports included), each import of a name resolved to the module that defines it."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py") if "generated" not in p.parts}

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found.update(owner(alias.name) for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.update(owner(f"{node.module}.{alias.name}") for alias in node.names)
        graph[name] = {m for m in found if m and m != name}
    return graph


def test_the_import_graph_has_no_cycle_type_only_imports_included():
    graph = _import_graph()
    state: dict[str, str] = {}  # "open" while on the path, "done" after

    def walk(module: str, path: list[str]) -> None:
        state[module] = "open"
        for target in sorted(graph[module]):
            assert state.get(target) != "open", " -> ".join([*path[path.index(target):], module, target]) if target in path else target
            if target not in state:
                walk(target, [*path, module])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            walk(module, [])


# The ground floor: values, errors and caches every stage uses; they name no stage. The hand
# loads its kinematic model (planner.kinematics) and nothing else above it.
GROUND_FLOOR = {"planner", "planner.types", "planner.errors", "planner.cache", "planner.anchor"}


def test_the_ground_floor_imports_nothing_of_the_stages_above_it():
    graph = _import_graph()
    for module in GROUND_FLOOR:
        assert graph[module] <= GROUND_FLOOR, (module, graph[module] - GROUND_FLOOR)
    assert graph["planner.hands"] <= GROUND_FLOOR | {"planner.kinematics"}


def _run_fresh(code: str) -> dict:
    """Run ``code`` in a new interpreter (nothing imported yet) and return the JSON it prints last."""
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.splitlines()[-1])


def test_only_the_service_imports_grpc_or_the_generated_stubs():
    importers = _importers(("grpc", "grpc_health", "grpc_reflection", "planner.service.generated"))
    assert {p for p in importers if not p.startswith("planner/service/")} == set()


def test_only_the_validator_imports_mujoco():
    assert {p for p in _importers(("mujoco",)) if not p.startswith("planner/validate/")} == set()


def test_a_linear_plan_loads_neither_mujoco_nor_grpc():
    loaded = _run_fresh(
        "import json, sys\n"
        "from planner.planning import load_context, plan_regrasp\n"
        "from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest\n"
        "ctx = load_context('icub')\n"
        "plan = plan_regrasp(RegraspRequest('icub', LibraryGrasp('tripod'), LibraryGrasp('palmar_pinch'),"
        " ConfigurationRef(2), PlannerKind.LINEAR), ctx)\n"
        "assert len(plan.positions_deg) == 11\n"
        "print(json.dumps({m: m in sys.modules for m in ('mujoco', 'grpc')}))\n"
    )
    assert loaded == {"mujoco": False, "grpc": False}


def test_the_fast_lane_worker_starts_and_plans_without_mujoco():
    loaded = _run_fresh(
        "import json, sys\n"
        "from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR\n"
        "from planner.service import pool\n"
        "from planner.types import ConfigurationRef, LibraryGrasp, PlannerKind, RegraspRequest\n"
        "pool._init_worker(pool.PoolConfig(('icub',), DEFAULT_ROBOTS_DIR, DEFAULT_MODELS_DIR), bytearray(1), True)\n"
        "for kind in (PlannerKind.LINEAR, PlannerKind.JOINT_LINEAR):\n"
        "    request = RegraspRequest('icub', LibraryGrasp('tripod'), LibraryGrasp('palmar_pinch'), ConfigurationRef(2), kind)\n"
        "    assert pool.is_cheap(request)\n"
        "    pool._run_in_worker(request, None, 0, 1)\n"
        "print(json.dumps({'mujoco': 'mujoco' in sys.modules}))\n"
    )
    assert loaded == {"mujoco": False}


def test_concurrent_first_validations_build_one_validator(ctx):
    fresh = dataclasses.replace(ctx)  # the same hand and models, no validator built yet
    barrier = threading.Barrier(4)
    seen = []

    def first_use() -> None:
        barrier.wait()
        seen.append(fresh.validator)

    threads = [threading.Thread(target=first_use) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(seen) == 4 and all(v is seen[0] for v in seen)
    assert seen[0].settings == ctx.validation_settings


@pytest.mark.parametrize("module", ["planner.planning", "planner.validate", "planner.service.client"])
def test_importing_does_not_load_mujoco(module):
    assert _run_fresh(f"import json, sys, {module}\nprint(json.dumps('mujoco' in sys.modules))") is False

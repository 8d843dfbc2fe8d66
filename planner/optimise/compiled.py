"""CasADi Functions as compiled C: the C that CasADi generates, built once with the machine's C
compiler into a shared library cached on disk (keyed by the source's hash, so a changed graph or
model gets a new one), loaded with casadi.external. Where there is no compiler, or a build fails,
the same Function runs in CasADi's virtual machine: the same values, slower.

    REGRASP_CC            the compiler (default: $CC, else cc); "none" uses the virtual machine
    REGRASP_COMPILED_DIR  where the libraries are kept (default: $XDG_CACHE_HOME or ~/.cache, regrasp-planner/compiled)
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import casadi
import numpy as np

COMPILER_ENV = "REGRASP_CC"
CACHE_ENV = "REGRASP_COMPILED_DIR"
FLAGS = ("-O2", "-shared", "-fPIC")  # -O2: 5.4 s for the iCub's stage, a third faster to run than -O1 (3.4 s)
COMPILE_TIMEOUT_S = 300.0

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Backend:
    """How the optimiser's evaluations run in this process."""

    name: str  # "compiled" or "vm"
    compiler: str | None  # the compiler's path, when there is one
    cache_dir: Path
    reason: str = ""  # why the virtual machine, where it is used

    def describe(self) -> str:
        if self.name == "compiled":
            failed = sum(1 for loaded in _built.values() if loaded is None)
            fallback = f"; {failed} build(s) failed, those in CasADi's virtual machine" if failed else ""
            return f"compiled C ({self.compiler} {FLAGS[0]}, cached in {self.cache_dir}{fallback})"
        return f"CasADi virtual machine ({self.reason})"


def _cache_dir() -> Path:
    configured = os.environ.get(CACHE_ENV)
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "regrasp-planner" / "compiled"


def _compiler() -> tuple[str | None, str]:
    """(the compiler's path, or None with the reason)."""
    wanted = os.environ.get(COMPILER_ENV) or os.environ.get("CC") or "cc"
    if wanted.lower() == "none":
        return None, f"{COMPILER_ENV}=none"
    found = shutil.which(wanted)
    if found is None:
        return None, f"no C compiler {wanted!r} on PATH"
    return found, ""


_lock = threading.Lock()
_backend: Backend | None = None
_built: dict[str, casadi.Function | None] = {}  # source hash -> the loaded library's Function (None: its build failed)


def backend() -> Backend:
    """The backend in use, from the environment when first asked (the same for the process after)."""
    global _backend
    with _lock:
        if _backend is None:
            compiler, reason = _compiler()
            _backend = Backend("compiled" if compiler else "vm", compiler, _cache_dir(), reason)
        return _backend


def reset() -> None:
    """Read the environment again at the next call (tests hide the compiler)."""
    global _backend
    with _lock:
        _backend = None
        _built.clear()


def _generate(function: casadi.Function) -> str:
    with tempfile.TemporaryDirectory() as directory:
        name = f"{function.name()}.c"
        generator = casadi.CodeGenerator(name, {"with_header": False})
        generator.add(function)
        generator.generate(directory + os.sep)
        return Path(directory, name).read_text()


def _build(source: str, library: Path, compiler: str) -> None:
    """Compile into a temporary file beside ``library``, then rename: a concurrent process sees
    either no library or a whole one."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as directory:
        c_file = Path(directory, library.stem + ".c")
        c_file.write_text(source)
        built = Path(directory, library.name)
        subprocess.run([compiler, *FLAGS, str(c_file), "-o", str(built), "-lm"], check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
        os.replace(built, library)


def compiled(function: casadi.Function) -> casadi.Function:
    """``function`` as compiled C (built on first use, then loaded from the cache), or itself
    where the backend is the virtual machine or its build fails (logged once)."""
    chosen = backend()
    if chosen.name != "compiled":
        return function
    try:
        source = _generate(function)
    except RuntimeError as error:  # a graph CasADi cannot generate (a Python callback inside)
        log.warning("%s: no C generated (%s); it runs in CasADi's virtual machine", function.name(), error.args[0].splitlines()[-1])
        return function
    digest = hashlib.sha256("\n".join([source, chosen.compiler or "", *FLAGS, casadi.__version__]).encode()).hexdigest()[:24]
    with _lock:  # one build per source at a time; the others wait for it
        if digest not in _built:
            library = chosen.cache_dir / f"{function.name()}-{digest}.so"
            try:
                if not library.is_file():
                    _build(source, library, chosen.compiler)
                _built[digest] = casadi.external(function.name(), str(library))
            except (OSError, RuntimeError, subprocess.SubprocessError) as error:
                detail = getattr(error, "stderr", b"") or str(error).encode()
                log.warning("%s: compiling failed (%s); it runs in CasADi's virtual machine", function.name(), detail.decode(errors="replace")[-300:])
                _built[digest] = None
        loaded = _built[digest]
    return function if loaded is None else loaded


class BufferedCall:
    """A Function evaluated on numpy buffers bound once (casadi.FunctionBuffer): no conversion of
    arguments or results per call, which at these sizes costs more than the compiled code (the
    iCub's stage over 9 waypoints: 0.6 ms called with numpy arrays). Inputs that stay the same
    across calls are set once (``set_input``). Not to be shared between threads."""

    def __init__(self, function: casadi.Function) -> None:
        for i in range(function.n_in()):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f"{function.name()}: input {function.name_in(i)} is sparse")
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise ValueError(f"{function.name()}: output {function.name_out(i)} is sparse")
        self._function = function
        self._buffer, self._run = function.buffer()
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._shapes = [function.size_out(i) for i in range(function.n_out())]
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))

    def set_input(self, index: int, value) -> None:
        """Input ``index`` (its matrix, column-major as CasADi stores it) for the calls to come."""
        self._inputs[index][:] = np.ravel(np.asarray(value, dtype=np.float64), order="F")

    def __call__(self, *leading) -> list[np.ndarray]:
        """Set the first len(leading) inputs, evaluate, and return copies of the outputs as matrices."""
        for index, value in enumerate(leading):
            self.set_input(index, value)
        self._run()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"{self._function.name()}: evaluation failed (return code {self._buffer.ret()})")
        return [out.reshape(shape, order="F").copy() for out, shape in zip(self._outputs, self._shapes)]

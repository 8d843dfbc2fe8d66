"""CasADi Functions as compiled C: the C that CasADi generates, built once with the machine's C
compiler into a shared library cached on disk (keyed by the source's hash, so a changed graph or
model gets a new one), loaded with casadi.external. Where there is no compiler, or a build fails,
the same Function runs in CasADi's virtual machine: the same values, slower.

    REGRASP_CC            the compiler (default: $CC, else cc); "none" uses the virtual machine
    REGRASP_COMPILED_DIR  where the libraries are kept (default: $XDG_CACHE_HOME or ~/.cache, regrasp-planner/compiled)
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import casadi
import numpy as np

COMPILER_ENV = "REGRASP_CC"
CACHE_ENV = "REGRASP_COMPILED_DIR"
FLAGS = ("-O2", "-shared", "-fPIC")  # -O2: 5.4 s for the iCub's stage, a third faster to run than -O1 (3.4 s)
COMPILE_TIMEOUT_S = 300.0
BUILD_PREFIX = ".build-"  # a build's temporary folder inside the library folder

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
            failed = failed_builds()
            fallback = f"; {failed} build(s) failed, those in CasADi's virtual machine" if failed else ""
            return f"compiled C ({self.compiler} {FLAGS[0]}, cached in {self.cache_dir}{fallback})"
        return f"CasADi virtual machine ({self.reason})"


def sx_function(name: str, inputs: list, outputs: list, *names: list[str]) -> casadi.Function:
    """casadi.Function on SX expressions, with CasADi's common subexpression elimination: an
    expression built twice (a forward kinematics' rotations in every point and derivative, the
    distance formulas' shared terms) is computed once. The same values, since each merged node
    computes what its copies did; fewer operations for the virtual machine (the iCub's stage
    pieces 21-55% fewer) and less C for the compiler, whose own elimination found most of them."""
    return casadi.Function(name, inputs, outputs, *names, {"cse": True})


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
_handles: dict[str, "Compiled"] = {}  # source hash -> its handle, one per process


def backend() -> Backend:
    """The backend in use, from the environment when first asked (the same for the process after)."""
    global _backend
    with _lock:
        if _backend is None:
            compiler, reason = _compiler()
            _backend = Backend("compiled" if compiler else "vm", compiler, _cache_dir(), reason)
        return _backend


def failed_builds() -> int:
    with _lock:
        return sum(1 for handle in _handles.values() if handle.failed)


def wait_for_builds(timeout_s: float | None = None) -> bool:
    """Block until every build this process has started is over (benches that must count the
    compiled libraries, not the virtual machine meanwhile); False if ``timeout_s`` passed first."""
    with _lock:
        handles = list(_handles.values())
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    return all(handle.wait(None if deadline is None else max(0.0, deadline - time.monotonic())) for handle in handles)


def reset() -> None:
    """Read the environment again at the next call (tests hide the compiler)."""
    global _backend
    for handle in list(_handles.values()):
        handle.wait()
    with _lock:
        _backend = None
        _handles.clear()


def _generate(function: casadi.Function) -> str:
    with tempfile.TemporaryDirectory() as directory:
        name = f"{function.name()}.c"
        generator = casadi.CodeGenerator(name, {"with_header": False})
        generator.add(function)
        generator.generate(directory + os.sep)
        return Path(directory, name).read_text()


def _build(source: str, library: Path, compiler: str) -> None:
    """Compile into a temporary file beside ``library``, then rename, under a lock file: a
    concurrent process (the server's other workers) waits for this build and then finds it,
    and sees either no library or a whole one."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with open(library.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if library.is_file():
            return
        _remove_abandoned(library.parent)
        with tempfile.TemporaryDirectory(prefix=BUILD_PREFIX, dir=library.parent) as directory:
            c_file = Path(directory, library.stem + ".c")
            c_file.write_text(source)
            built = Path(directory, library.name)
            subprocess.run([compiler, *FLAGS, str(c_file), "-o", str(built), "-lm"], check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
            os.replace(built, library)


def _remove_abandoned(folder: Path) -> None:
    """The build folders of processes killed while they compiled (older than any build can take)."""
    for build in folder.glob(BUILD_PREFIX + "*"):
        try:
            if time.time() - build.stat().st_mtime > 2 * COMPILE_TIMEOUT_S:
                shutil.rmtree(build, ignore_errors=True)
        except OSError:  # another process removed it first
            pass


class Compiled:
    """A Function and its compiled library: ``current`` is the library once it is loaded, the
    Function (CasADi's virtual machine: the same values) until then, or for good where the
    backend is the virtual machine or the build failed (logged). A library already in the cache
    loads at once; one to build is built on a thread of its own (4-13 s for a hand's stage), so
    no request waits for a compiler."""

    def __init__(self, function: casadi.Function, source: str | None, library: Path | None, compiler: str | None) -> None:
        self.function = function
        self._loaded: casadi.Function | None = None
        self.failed = False
        self._done = threading.Event()
        if source is None or library is None or compiler is None:
            self._done.set()
        elif library.is_file():
            self._load(library)
        else:
            threading.Thread(target=self._build, args=(source, library, compiler), name=f"compile-{function.name()}", daemon=True).start()

    @property
    def current(self) -> casadi.Function:
        return self._loaded if self._loaded is not None else self.function

    @property
    def is_compiled(self) -> bool:
        return self._loaded is not None

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the build is over (built, failed, or none to do); True if it is."""
        return self._done.wait(timeout_s)

    def _load(self, library: Path) -> None:
        try:
            self._loaded = casadi.external(self.function.name(), str(library))
        except RuntimeError as error:
            self._fail(str(error))
        finally:
            self._done.set()

    def _build(self, source: str, library: Path, compiler: str) -> None:
        try:
            _build(source, library, compiler)
        except (OSError, subprocess.SubprocessError) as error:
            self._fail((getattr(error, "stderr", b"") or str(error).encode()).decode(errors="replace"))
            self._done.set()
            return
        self._load(library)

    def _fail(self, detail: str) -> None:
        self.failed = True
        log.warning("%s: compiling failed (%s); it runs in CasADi's virtual machine", self.function.name(), detail[-300:])


def compiled_later(function: casadi.Function) -> Compiled:
    """``function``'s Compiled handle (one per source and process: the same graph built twice
    shares one library)."""
    chosen = backend()
    if chosen.name != "compiled":
        return Compiled(function, None, None, None)
    try:
        source = _generate(function)
    except RuntimeError as error:  # a graph CasADi cannot generate (a Python callback inside)
        log.warning("%s: no C generated (%s); it runs in CasADi's virtual machine", function.name(), error.args[0].splitlines()[-1])
        return Compiled(function, None, None, None)
    digest = hashlib.sha256("\n".join([source, chosen.compiler or "", *FLAGS, casadi.__version__]).encode()).hexdigest()[:24]
    with _lock:
        handle = _handles.get(digest)
        if handle is None:
            library = chosen.cache_dir / f"{function.name()}-{digest}.so"
            handle = _handles[digest] = Compiled(function, source, library, chosen.compiler)
    return handle


def compiled(function: casadi.Function) -> casadi.Function:
    """``function`` as compiled C, waiting for its build if there is one to do (tests, benches);
    itself where the backend is the virtual machine or the build fails."""
    handle = compiled_later(function)
    handle.wait()
    return handle.current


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
        self._owner: object = None  # who bound the constant inputs last (bind)
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))

    def bind(self, owner: object, values: dict[int, np.ndarray]) -> None:
        """Set these inputs for ``owner``'s calls, unless the last to bind them was ``owner``
        (callers that share a buffer and keep their own constant inputs)."""
        if self._owner is not owner:
            for index, value in values.items():
                self.set_input(index, value)
            self._owner = owner

    def set_input(self, index: int, value) -> None:
        """Input ``index`` (its matrix, column-major as CasADi stores it) for the calls to come."""
        self._inputs[index][:] = np.ravel(np.asarray(value, dtype=np.float64), order="F")

    def __call__(self, *leading) -> list[np.ndarray]:
        """Set the first len(leading) inputs, evaluate, and return copies of the outputs as matrices."""
        for index, value in enumerate(leading):
            self._inputs[index][:] = np.ravel(value, order="F")
        self._run()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"{self._function.name()}: evaluation failed (return code {self._buffer.ret()})")
        return [out.reshape(shape, order="F").copy() for out, shape in zip(self._outputs, self._shapes)]


class ThreadCalls:
    """Per thread, a BufferedCall for each key (a FunctionBuffer holds its own work vectors), made
    again when the Function it was made from is another one (its library has loaded since)."""

    def __init__(self) -> None:
        self._local = threading.local()

    def get(self, key, source: casadi.Function, make=None) -> BufferedCall:
        """The thread's BufferedCall of ``make()`` (default: ``source`` itself) under ``key``."""
        calls = self._local.__dict__
        found = calls.get(key)
        if found is None or found[0] is not source:
            found = calls[key] = (source, BufferedCall(source if make is None else make()))
        return found[1]

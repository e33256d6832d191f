"""CasADi plumbing shared by every job: compilation, buffered calls, C entry points, the caches, one RK4.

Nothing here knows the vehicle. ``compiled_function`` compiles with gcc when it can and says whether it did
(``compiled``); callers report that flag (SPEC section 6 key ``compiled``), never hide it.

No process-wide state is changed: gcc runs in a temporary folder named on its command line (the working folder
stays), no signal handler or hook is installed (a front end does that: ``cli.common.noted_interrupts``), and
files are written by ``results.write_atomic``. A Ctrl-C that reaches gcc first stops the build with
KeyboardInterrupt, never with a silent fallback to the virtual machine.

Caches: every ``BoundedCache`` registers itself by name; ``caches()`` lists them with the folder of compiled
libraries kept between processes (``cache_dir()``), ``clear_caches()`` empties them (``segway_ocp.caches``,
``segway_ocp.clear_caches``).
"""

from __future__ import annotations

import collections
import ctypes
import hashlib
import linecache
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import weakref
from pathlib import Path
from typing import Callable, Hashable

import casadi as ca
import numpy as np

from .results import write_atomic

__all__ = ["jit_options", "compiled_function", "rk4", "usable_cores", "dense_call", "digest", "BoundedCache",
           "caches", "clear_caches", "DISK_CACHE", "cache_dir", "compile_library", "compile_entries", "CEntry",
           "LIBRARY_CFLAGS", "JIT_CFLAGS", "INTERRUPT", "check_interrupt"]

LIBRARY_CFLAGS = ("-O2", "-march=native", "-shared", "-fPIC")
JIT_CFLAGS = ("-O3", "-march=native", "-shared", "-fPIC")  #: ``compiled_function``'s gcc flags


def jit_options(jit: bool = True) -> dict:
    """How ``compiled_function`` compiles: ``{"compiler": "gcc", "flags": [...]}``, or {} when asked not to or no
    gcc is found (so ``bool(jit_options())`` says whether a build will be tried)."""
    if not jit or shutil.which("gcc") is None:
        return {}
    return {"compiler": "gcc", "flags": list(JIT_CFLAGS)}


def compiled_function(name, ins, outs, in_names, out_names, jit: bool = True):
    """A Function, compiled by gcc when possible (``(fn, True)``), else on CasADi's virtual machine (``(fn, False)``).

    The Function is generated into a library of its own in a temporary folder (``JIT_CFLAGS``), loaded and
    the folder removed: nothing stays on disk (these Functions hold their road or data as constants: a copy
    per road would pile up; ``compile_library`` keeps the reusable ones). The loaded Function keeps ``name``
    and the input and output names. A failed gcc falls back to the virtual machine; a Ctrl-C during gcc
    raises KeyboardInterrupt.
    """
    fn = ca.Function(name, ins, outs, in_names, out_names)
    if not jit_options(jit):
        return fn, False
    with tempfile.TemporaryDirectory(prefix="segway_ocp_lib_") as tmp:
        try:
            so = _gcc([fn], JIT_CFLAGS, tmp)
        except RuntimeError:  # CasADi cannot generate C for it: the virtual machine runs it
            so = None
        if so is None:
            return fn, False
        return ca.external(name, str(so)), True  # loaded: the file may go


def rk4(f: ca.Function, dt: float, n_sub: int = 1, name: str = "rk4") -> ca.Function:
    """Classical RK4 over one sample of length ``dt * n_sub`` with the inputs held.

    Parameters
    ----------
    f : casadi.Function
        ``f(x, u, p) -> xdot`` (continuous-time dynamics).
    dt : float
        Step [s].
    n_sub : int
        Steps per sample.

    Returns
    -------
    casadi.Function
        ``name(x0, u, p) -> xf`` (the input and output names of ``casadi.integrator``).
    """
    nx = f.size1_in(0)
    x0 = ca.SX.sym("x0", nx)
    u = ca.SX.sym("u", f.sparsity_in(1))
    p = ca.SX.sym("p", f.sparsity_in(2))
    x = x0
    for _ in range(n_sub):
        k1 = f(x, u, p)
        k2 = f(x + 0.5 * dt * k1, u, p)
        k3 = f(x + 0.5 * dt * k2, u, p)
        k4 = f(x + dt * k3, u, p)
        x = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x0, u, p], [x], ["x0", "u", "p"], ["xf"])


def usable_cores() -> int:
    """Cores this process may run on."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def dense_call(fn: ca.Function):
    """``fn`` called on dense numpy arrays through ``Function.buffer``: no DM conversions (3x faster per chunk).

    CasADi stores a (rows, cols) matrix column-major, i.e. as numpy's (cols, rows) row-major: every call gets
    fresh output arrays and returns their transposed views (no copies).
    """
    buf, evaluate = fn.buffer()

    def call(*args):
        ins = [np.ascontiguousarray(np.asarray(a, dtype=float).reshape(fn.size_in(i), order="F").T)
               for i, a in enumerate(args)]
        for i, a in enumerate(ins):
            buf.set_arg(i, memoryview(a))
        outs = [np.empty(fn.size_out(j)[::-1]) for j in range(fn.n_out())]
        for j, o in enumerate(outs):
            buf.set_res(j, memoryview(o))
        evaluate()
        return [o.T for o in outs]

    return call



def digest(*parts) -> str:
    """A SHA-1 hex digest of arrays (their bytes) and other values (their repr), for cache keys."""
    h = hashlib.sha1()
    for part in parts:
        h.update(part.tobytes() if isinstance(part, np.ndarray) else repr(part).encode())
    return h.hexdigest()


_REGISTRY: "weakref.WeakSet[BoundedCache]" = weakref.WeakSet()
_ASSIGNED = re.compile(r"\s*([A-Za-z_]\w*)\s*(?::[^=]+)?=\s*(?:\w+\.)*BoundedCache\(")


def _caller_name(depth: int) -> str:
    """``<module>.<variable>`` of the ``X = BoundedCache(...)`` line that called (``<module>:<line>`` otherwise)."""
    frame = sys._getframe(depth)
    module = frame.f_globals.get("__name__", "?")
    m = _ASSIGNED.match(linecache.getline(frame.f_code.co_filename, frame.f_lineno))
    return f"{module}.{m.group(1)}" if m else f"{module}:{frame.f_lineno}"


class BoundedCache:
    """A least-recently-used map of at most ``size`` entries (compiled Functions are large: keep few).

    ``get(key, build)`` returns the cached value or stores and returns ``build()``. Every cache registers itself
    under ``name`` (by default ``<module>.<variable>`` of the line that made it, e.g.
    ``segway_ocp.simulate._CHUNKS``) for ``caches()`` and ``clear_caches()``.
    """

    def __init__(self, size: int, name: str | None = None):
        if size < 1:
            raise ValueError(f"size = {size!r} is not allowed; expected an integer >= 1")
        self.size = size
        self.name = name if name is not None else _caller_name(2)
        self._items: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()
        _REGISTRY.add(self)

    def get(self, key: Hashable, build: Callable[[], object]):
        """The value stored under ``key``, or ``build()`` stored (evicting the least recently used) and returned."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = build()
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

    def __repr__(self) -> str:
        return f"BoundedCache({self.size}, name={self.name!r}) holding {len(self)}"

    def clear(self) -> None:
        """Drop every entry."""
        with self._lock:
            self._items.clear()


DISK_CACHE = "compiled libraries"  #: the name of the on-disk entry of ``caches()``


def caches() -> dict:
    """Every cache of the package: name -> ``{"size", "len", "where"}``.

    The in-memory ``BoundedCache`` objects (``size`` entries at most, ``len`` held, ``where`` "memory"; two
    live caches of one name are told apart by ``#2``, ``#3``...), and ``DISK_CACHE``: the compiled libraries
    kept between processes (``size`` None: unbounded, ``len`` the libraries there, ``where`` ``cache_dir()``).
    """
    out = {}
    for cache in sorted(_REGISTRY, key=lambda c: c.name):
        name, k = cache.name, 1
        while name in out:
            k += 1
            name = f"{cache.name}#{k}"
        out[name] = {"size": cache.size, "len": len(cache), "where": "memory"}
    folder = cache_dir()
    libs = sorted(folder.glob("*.so")) if folder.is_dir() else []
    out[DISK_CACHE] = {"size": None, "len": len(libs), "where": str(folder)}
    return out


def clear_caches(*, disk: bool = False) -> None:
    """Empty every in-memory cache (the next call builds again); with ``disk``, also remove the compiled
    libraries under ``cache_dir()`` (the next build runs gcc again)."""
    for cache in list(_REGISTRY):
        cache.clear()
    folder = cache_dir()
    if disk and folder.is_dir():
        for lib in folder.glob("*.so"):
            lib.unlink(missing_ok=True)


def cache_dir() -> Path:
    """Folder of the compiled libraries kept between processes: ``$SEGWAY_OCP_CACHE`` or the user cache folder."""
    env = os.environ.get("SEGWAY_OCP_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "segway_ocp"


def compile_library(fns: list, *, jit: bool = True, prefix: str = "lib", on_compile=None,
                    cflags: tuple = LIBRARY_CFLAGS) -> tuple[list, bool]:
    """Functions generated into one C library with ``casadi.CodeGenerator``, compiled by gcc, cached on disk.

    The library is named by a digest of the serialised Functions, the CasADi version and the flags, kept under
    ``cache_dir()`` and loaded with ``casadi.external``: a second process with the same Functions skips gcc.

    Parameters
    ----------
    fns : list of casadi.Function
        Generated into one library (names must differ).
    jit : bool
        False (or no gcc) returns ``fns`` themselves for CasADi's virtual machine.
    prefix : str
        File name prefix of the library.
    on_compile : callable, optional
        Called (no arguments) just before gcc runs (not when the library is on disk already).
    cflags : tuple of str
        gcc flags.

    Returns
    -------
    (list of casadi.Function, bool)
        The loaded Functions (same order) and whether they are compiled; a failed gcc gives ``(fns, False)``.
    """
    lib = _library(fns, jit, prefix, on_compile, cflags)
    if lib is None:
        return list(fns), False
    return [ca.external(f.name(), str(lib)) for f in fns], True


def compile_entries(fns: list, *, jit: bool = True, prefix: str = "lib", on_compile=None,
                    cflags: tuple = LIBRARY_CFLAGS) -> tuple[list, bool, list]:
    """``compile_library`` plus each Function's C entry point (``CEntry``; None when not compiled)."""
    lib = _library(fns, jit, prefix, on_compile, cflags)
    if lib is None:
        return list(fns), False, [None] * len(fns)
    return [ca.external(f.name(), str(lib)) for f in fns], True, [CEntry(lib, f) for f in fns]


def _gcc(fns, cflags, folder: str) -> Path | None:
    """``fns`` generated into one C file and compiled by gcc inside ``folder``: the library, or None if gcc failed.

    gcc gets absolute paths and ``folder`` as its working folder (the process's own is never changed). A gcc
    stopped by Ctrl-C raises KeyboardInterrupt (so does a Ctrl-C while waiting for it): never a VM fallback.
    """
    gen = ca.CodeGenerator("segway_lib.c", {"with_header": False})
    for f in fns:
        gen.add(f)
    gen.generate(folder + os.sep)
    so = Path(folder) / "segway_lib.so"
    try:
        run = subprocess.run(["gcc", *cflags, "-o", str(so), str(Path(folder) / "segway_lib.c"), "-lm"],
                             capture_output=True, cwd=folder)
    except OSError:
        return None
    if run.returncode == -signal.SIGINT:  # Ctrl-C reached gcc first: stop, never fall back to the VM
        raise KeyboardInterrupt
    return so if run.returncode == 0 else None  # None: the caller reports compiled = False


def _library(fns, jit, prefix, on_compile, cflags) -> Path | None:
    """The cached library of ``fns`` (built when missing), or None (no jit, no gcc, or gcc failed)."""
    if not jit or shutil.which("gcc") is None:
        return None
    key = digest(ca.__version__, tuple(cflags), *[f.serialize() for f in fns])[:20]
    lib = cache_dir() / f"{prefix}_{key}.so"
    if lib.exists():
        return lib
    if on_compile is not None:
        on_compile()
    with tempfile.TemporaryDirectory(prefix="segway_ocp_lib_") as tmp:
        so = _gcc(fns, cflags, tmp)
        if so is None:
            return None
        write_atomic(lib, lambda part: shutil.copyfile(so, part), by_name=True)  # never half a library
    return lib


class CEntry:
    """The C entry point of a Function in a library of ``compile_entries``, called through ctypes.

    Inputs and outputs are dense float64 buffers passed by address (nothing is copied), and ctypes releases
    the GIL during the call, so threads evaluate in parallel, each with its own ``workspace()``.
    """

    def __init__(self, lib: Path, fn: ca.Function):
        dll = ctypes.CDLL(str(lib))
        name = fn.name()
        self.name, self.n_in, self.n_out = name, fn.n_in(), fn.n_out()
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"input {fn.name_in(i)} of {name} is sparse; CEntry needs dense inputs")
        for j in range(fn.n_out()):
            if not fn.sparsity_out(j).is_dense():
                raise ValueError(f"output {fn.name_out(j)} of {name} is sparse; CEntry needs dense outputs")
        self.nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self.nnz_out = [fn.nnz_out(j) for j in range(fn.n_out())]
        int_size = getattr(dll, "segway_lib_casadi_int_size", None)
        if int_size is not None and int_size() != ctypes.sizeof(ctypes.c_longlong):
            raise ValueError(f"{lib.name}: casadi_int is not 64-bit; CEntry cannot call it")
        sz = [ctypes.c_longlong() for _ in range(4)]
        getattr(dll, f"{name}_work")(*[ctypes.byref(v) for v in sz])
        self.sizes = tuple(int(v.value) for v in sz)  # arg, res, iw, w
        self._eval = getattr(dll, name)
        self._eval.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._eval.restype = ctypes.c_int
        self._checkout = getattr(dll, f"{name}_checkout", None)
        self._release = getattr(dll, f"{name}_release", None)
        getattr(dll, f"{name}_incref", lambda: None)()
        self._dll = dll  # keeps the library loaded

    def workspace(self) -> "CWorkspace":
        """Argument/result pointer arrays and work vectors for one thread (not shared between threads)."""
        return CWorkspace(self)


class CWorkspace:
    """One thread's buffers for a ``CEntry``: ``ws(ins, outs)`` evaluates with buffer addresses (ints)."""

    def __init__(self, entry: CEntry):
        n_arg, n_res, n_iw, n_w = entry.sizes
        self.entry = entry
        self.arg = (ctypes.c_void_p * max(1, n_arg, entry.n_in))()
        self.res = (ctypes.c_void_p * max(1, n_res, entry.n_out))()
        self.iw = np.zeros(max(1, n_iw), dtype=np.int64)
        self.w = np.zeros(max(1, n_w))
        self.mem = entry._checkout() if entry._checkout is not None else 0
        self._ptrs = (ctypes.addressof(self.arg), ctypes.addressof(self.res), self.iw.ctypes.data,
                      self.w.ctypes.data)

    def __call__(self, ins, outs) -> None:
        """Evaluate: ``ins``/``outs`` are addresses of dense float64 buffers of the Function's sizes."""
        arg, res = self.arg, self.res
        for i, a in enumerate(ins):
            arg[i] = a
        for j, r in enumerate(outs):
            res[j] = r
        if self.entry._eval(*self._ptrs, self.mem):
            raise RuntimeError(f"the compiled {self.entry.name} returned an error")

    def __del__(self):
        rel = getattr(self.entry, "_release", None)
        if rel is not None:
            rel(self.mem)


# Ctrl-C while compiled CasADi code runs: CasADi may turn the KeyboardInterrupt into an error of its own that
# a caller handles as a failed evaluation. A front end's SIGINT handler (cli.common.noted_interrupts) sets this
# event; the library only reads it (the job's loop over cells), it never installs a handler.
INTERRUPT = threading.Event()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if ``INTERRUPT`` is set (a Ctrl-C noted by the front end, even if swallowed)."""
    if INTERRUPT.is_set():
        raise KeyboardInterrupt

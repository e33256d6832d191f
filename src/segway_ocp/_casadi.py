"""CasADi plumbing shared by every job: JIT compilation, buffered calls, C entry points, one bounded cache, one RK4.

Nothing here knows the vehicle. ``compiled_function`` JIT-compiles with gcc when it can and says whether it did
(``compiled``); callers report that flag (SPEC section 6 key ``compiled``), never hide it.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Callable, Hashable

import casadi as ca
import numpy as np

__all__ = ["jit_options", "compiled_function", "rk4", "usable_cores", "dense_call", "digest", "BoundedCache",
           "cache_dir", "compile_library", "compile_entries", "CEntry", "LIBRARY_CFLAGS", "noted_interrupts",
           "check_interrupt"]

LIBRARY_CFLAGS = ("-O2", "-march=native", "-shared", "-fPIC")


def jit_options(jit: bool = True) -> dict:
    """Options that JIT-compile a CasADi Function with gcc, or {} when asked not to or no gcc is found."""
    if not jit or shutil.which("gcc") is None:
        return {}
    return {"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_temp_suffix": True,
            "jit_name": "segway_ocp_jit",
            "jit_options": {"compiler": "gcc", "flags": ["-O3", "-march=native"], "verbose": False,
                            "cleanup": False}}


@contextlib.contextmanager
def _build_dir():
    """CasADi writes its JIT sources and objects into the working folder: build in a temporary one.

    The shared object is loaded once built, so the folder is emptied right after and removed at exit.
    """
    old = os.getcwd()
    tmp = tempfile.mkdtemp(prefix="segway_ocp_jit_")
    os.chdir(tmp)
    try:
        yield
    finally:
        os.chdir(old)
        shutil.rmtree(tmp, ignore_errors=True)


def compiled_function(name, ins, outs, in_names, out_names, jit: bool = True):
    """A Function, JIT-compiled when possible; falls back to CasADi's virtual machine if compilation fails."""
    opts = jit_options(jit)
    if opts:
        try:
            with _build_dir():
                return ca.Function(name, ins, outs, in_names, out_names, opts), True
        except RuntimeError:
            pass
    return ca.Function(name, ins, outs, in_names, out_names), False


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


class BoundedCache:
    """A least-recently-used map of at most ``size`` entries (compiled Functions are large: keep few).

    ``get(key, build)`` returns the cached value or stores and returns ``build()``.
    """

    def __init__(self, size: int):
        if size < 1:
            raise ValueError(f"size = {size!r} is not allowed; expected an integer >= 1")
        self.size = size
        self._items: collections.OrderedDict = collections.OrderedDict()

    def get(self, key: Hashable, build: Callable[[], object]):
        """The value stored under ``key``, or ``build()`` stored (evicting the least recently used) and returned."""
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        value = build()
        self._items[key] = value
        while len(self._items) > self.size:
            self._items.popitem(last=False)
        return value

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        """Drop every entry."""
        self._items.clear()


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
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="segway_ocp_lib_") as tmp:
        gen = ca.CodeGenerator("segway_lib.c", {"with_header": False})
        for f in fns:
            gen.add(f)
        gen.generate(tmp + os.sep)
        so = Path(tmp) / "segway_lib.so"
        try:
            run = subprocess.run(["gcc", *cflags, "-o", str(so), str(Path(tmp) / "segway_lib.c"), "-lm"],
                                 capture_output=True)
        except OSError:
            return None
        if run.returncode == -signal.SIGINT:  # Ctrl-C reached gcc first: stop, never fall back to the VM
            raise KeyboardInterrupt
        if run.returncode != 0:
            return None  # the caller reports compiled = False
        part = lib.with_name(f".{lib.name}.{os.getpid()}.tmp")
        shutil.copyfile(so, part)
        os.replace(part, lib)  # atomic: a concurrent build never sees half a library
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
# a caller handles as a failed evaluation, so the interrupt is also remembered here and re-raised at the next
# check (the job's loop over cells, the end of a job).
_INTERRUPT = {"seen": False}


def _note_interrupt(signum, frame):
    _INTERRUPT["seen"] = True
    raise KeyboardInterrupt


@contextlib.contextmanager
def noted_interrupts():
    """Within the block Ctrl-C raises KeyboardInterrupt as usual and is remembered for ``check_interrupt``.

    Only the main thread can install the handler; elsewhere the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _INTERRUPT["seen"] = False
    old, old_hook = signal.signal(signal.SIGINT, _note_interrupt), sys.unraisablehook
    sys.unraisablehook = _unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        sys.unraisablehook = old_hook


def _unraisable(unraisable) -> None:
    # a Ctrl-C that lands in a finalizer or weakref callback cannot propagate: it is noted, not printed
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and _INTERRUPT["seen"]:
        return
    sys.__unraisablehook__(unraisable)


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C came inside ``noted_interrupts`` (even if something swallowed it)."""
    if _INTERRUPT["seen"]:
        raise KeyboardInterrupt

"""Where results go and what happens when writing them fails: output folders within the path limit, exact
numbers and a digest of what was run in every name, and one frame per run (``guarded_run``) that turns Ctrl-C
and an ``OSError`` into one line and removes the files the run had written.
"""

from __future__ import annotations

import argparse
import contextlib
import contextvars
import gc
import hashlib
import json
import math
import os
import shutil
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from .flags import EXIT_INTERRUPTED, EXIT_USAGE, UsageError

__all__ = ["Written", "written", "running", "guarded_run", "os_error_text", "quiet_finalizers", "path_limits",
           "NAME_ROOM", "exact_text", "run_identity", "PRESENTATION_FLAGS", "noted_interrupts", "print_interrupted"]


def quiet_finalizers() -> None:
    """After an interrupt: finalizers of objects it left half-built (e.g. an h5netcdf file) may fail at exit;
    their "Exception ignored" tracebacks would break the one-line message, so they are not printed."""
    sys.unraisablehook = lambda unraisable: None
    gc.collect()


def _note_interrupt(signum, frame):
    from .._casadi import INTERRUPT  # noqa: PLC0415 - loaded once the flags are read

    INTERRUPT.set()
    raise KeyboardInterrupt


def _unraisable(unraisable) -> None:
    from .._casadi import INTERRUPT  # noqa: PLC0415

    # a Ctrl-C that lands in a finalizer or weakref callback cannot propagate: it is noted, not printed
    if isinstance(unraisable.exc_value, KeyboardInterrupt) and INTERRUPT.is_set():
        return
    sys.__unraisablehook__(unraisable)


@contextlib.contextmanager
def noted_interrupts():
    """Within the block Ctrl-C raises KeyboardInterrupt as usual and is remembered (``_casadi.INTERRUPT``).

    CasADi may turn the KeyboardInterrupt into an error of its own; the library's ``check_interrupt`` (after
    each cell of a sweep, at the end of a job) raises it again. The job's front end owns the process's signal
    handling, so this is the only place that installs a SIGINT handler or an unraisable hook; only the main
    thread can, elsewhere the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    from .._casadi import INTERRUPT  # noqa: PLC0415

    INTERRUPT.clear()
    old, old_hook = signal.signal(signal.SIGINT, _note_interrupt), sys.unraisablehook
    sys.unraisablehook = _unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        sys.unraisablehook = old_hook


class Written:
    """What this run may write and what was there before it: on a failure or an interrupt ``remove`` deletes the
    files that are new or changed since (the run's own), so no partial set of results stays behind.

    Folders are watched flat (``--out``: the checkpoints in its sub-folders are kept on purpose); a folder that
    did not exist (``--export-c DIR``) is removed with what the run put into it.
    """

    def __init__(self):
        self.folders: dict[Path, dict] = {}
        self.paths: dict[Path, tuple | None] = {}
        self.new_dirs: list[Path] = []
        self.made: list[tuple[Path, Path]] = []  # (top, leaf) of folder chains this run created: removed if empty
        self.stack = contextlib.ExitStack()  # closed when the run ends
        self.noting = False
        self.midline = False  # a progress line on the terminal is not finished: a message starts a new one

    def note_interrupts(self) -> None:
        """From now on until the run ends, Ctrl-C is also remembered where CasADi swallows it
        (``noted_interrupts``)."""
        if not self.noting:
            self.stack.enter_context(noted_interrupts())
            self.noting = True

    def check_interrupt(self) -> None:
        """Raise KeyboardInterrupt if a Ctrl-C came and was swallowed (``_casadi.check_interrupt``)."""
        if self.noting:
            from .._casadi import check_interrupt

            check_interrupt()

    @staticmethod
    def _stat(path: Path):
        try:
            st = path.stat()
        except OSError:
            return None
        return (st.st_mtime_ns, st.st_size, st.st_ino)

    def folder(self, folder: Path) -> None:
        """Watch the files directly inside ``folder``."""
        folder = Path(folder)
        if folder not in self.folders:
            self.folders[folder] = {p.name: self._stat(p) for p in folder.iterdir() if p.is_file()} \
                if folder.is_dir() else {}

    def path(self, path: Path) -> None:
        """Watch one file (e.g. the ``--animate`` PATH)."""
        self.paths.setdefault(Path(path), self._stat(Path(path)))

    def new_dir(self, path: Path) -> None:
        """A folder the run will create: removed whole on a failure if it did not exist before."""
        if not Path(path).exists():
            self.new_dirs.append(Path(path))
        else:
            self.folder(Path(path))

    def made_chain(self, top: Path, leaf: Path) -> None:
        """The folders from ``top`` down to ``leaf`` were created by this run (``--out``): each is removed on a
        failure when it is left empty."""
        self.made.append((Path(top), Path(leaf)))

    def _remove_empty_chains(self, gone: list) -> None:
        for top, leaf in self.made:
            d = leaf
            while True:
                with contextlib.suppress(OSError):
                    d.rmdir()  # only an empty folder goes
                    gone.append(d)
                if d == top or d == d.parent:
                    break
                d = d.parent

    def remove(self) -> list[Path]:
        """Remove what the run wrote; returns the removed paths (best effort: errors are ignored)."""
        gone = []
        candidates = [(p, before) for p, before in self.paths.items()]
        for folder, before in self.folders.items():
            if folder.is_dir():
                candidates += [(p, before.get(p.name)) for p in folder.iterdir() if p.is_file()]
        for p, before in candidates:
            now = self._stat(p)
            if now is not None and now != before and p.is_file():
                with contextlib.suppress(OSError):
                    p.unlink()
                    gone.append(p)
        for d in self.new_dirs:
            if d.is_dir():
                shutil.rmtree(d, ignore_errors=True)
                gone.append(d)
        self._remove_empty_chains(gone)
        return gone


_WRITTEN: contextvars.ContextVar = contextvars.ContextVar("segway_ocp_written", default=None)


def written() -> Written:
    """The ``Written`` record of the running job (a throw-away one outside ``job_main``)."""
    return _WRITTEN.get() or Written()


def running() -> bool:
    """True inside ``guarded_run`` (a job's run, not a test calling a helper)."""
    return _WRITTEN.get() is not None


def os_error_text(exc: OSError) -> str:
    """One line for an OSError: the path and the reason (``No space left on device``, ``File name too long``)."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    path = exc.filename if exc.filename is not None else None
    where = f"{os.fsdecode(path)!r}: " if path is not None else ""
    return f"cannot write {where}{reason}" if path is not None else f"a file operation failed: {reason}"


@contextlib.contextmanager
def guarded_run(prog: str, result: list):
    """The frame of one job's run: Ctrl-C at any moment (imports included) gives one line and 130, an OSError
    (a folder where a file goes, a full disk, a name too long) one line naming the path and the reason and 2;
    both remove the files the run wrote (``Written``). ``result`` receives the exit status of the failure."""
    record = Written()
    token = _WRITTEN.set(record)
    try:
        with record.stack:
            yield record
    except KeyboardInterrupt:
        record.remove()
        quiet_finalizers()
        print_interrupted(prog)
        result.append(EXIT_INTERRUPTED)
    except UsageError as exc:  # a check that could only be made once the work had begun
        record.remove()
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        result.append(EXIT_USAGE)
    except OSError as exc:
        removed = record.remove()
        kept = "; the files this run wrote were removed" if removed else ""
        print(f"{prog}: error: {os_error_text(exc)}{kept}", file=sys.stderr)
        result.append(EXIT_USAGE)
    finally:
        _WRITTEN.reset(token)


def print_interrupted(prog: str, detail: str = "") -> None:
    """``<prog>: interrupted<detail>`` on stderr, on a line of its own: after a newline when a progress line is
    open (a bar on a terminal, ``Written.midline``) or stderr is a terminal (which echoed ^C on the open line)."""
    rec = written()
    fresh = rec.midline or sys.stderr.isatty()
    rec.midline = False
    print(("\n" if fresh else "") + f"{prog}: interrupted{detail}", file=sys.stderr, flush=True)


def path_limits(p: Path) -> tuple[int, int]:
    """(PATH_MAX, NAME_MAX) of the file system holding ``p`` (its nearest existing ancestor) [bytes]."""
    q = p.absolute()
    while q != q.parent:
        try:
            if q.exists():
                break
        except OSError:  # a name too long for the file system: go up
            pass
        q = q.parent
    try:
        return os.pathconf(q, "PC_PATH_MAX"), os.pathconf(q, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):  # pragma: no cover - no pathconf (Windows)
        return 260, 255


#: room an output folder keeps for the names of the files written into it (stems are cut to fit) [bytes]
NAME_ROOM = 200


def exact_text(value) -> str:
    """A number as the shortest text that reads back to the same value (``repr``; integers without '.0'):
    1000001 and 1000000, 30.000001 and 30.000002 stay apart (``%g`` made each pair one name)."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value)).lower()
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    x = float(value)
    if math.isfinite(x) and x == int(x) and abs(x) < 1e16:
        return str(int(x))
    return repr(x)


#: flags that change where or how results are shown, not what is computed (left out of the run's digest)
PRESENTATION_FLAGS = frozenset({"out", "json", "animate", "export_c", "fresh", "scheduler", "workers", "timeout"})


def run_identity(problem, run=None, **parts) -> str:
    """A 10-digit digest of what was run: the problem's file text (a copy that kept the bundled ``name`` is
    another problem), the named ``parts`` and ``run`` (a parsed namespace: every flag but the
    ``PRESENTATION_FLAGS``; or any JSON-able description), all at full precision."""
    if isinstance(run, argparse.Namespace):
        run = {k: v for k, v in sorted(vars(run).items()) if k not in PRESENTATION_FLAGS and not k.startswith("_")}
    what = {"problem": getattr(problem, "source", None) or str(getattr(problem, "name", problem)),
            "parts": parts, "run": run}
    text = json.dumps(what, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:10]

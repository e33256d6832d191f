"""Frozen result types, run statuses, the SPEC section 6 JSON record, and atomic save/load (npz + JSON, no pickles).

- ``RunStatus``: how a run ended, an enum whose members carry their message (as diffrax's ``RESULTS``).
- ``write_atomic``: THE atomic writer (a uniquely named temporary file in the target folder, then a rename);
  figures, npz, JSON, text, NetCDF checkpoints and the compiled libraries all go through it, so two runs
  writing into one folder never collide and an interrupted write leaves no partial file.
- ``strict_json``: JSON text without NaN or Infinity (non-finite numbers become null).
"""

from __future__ import annotations

import enum
import importlib.metadata
import json
import math
import os
import platform
import secrets
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ._version import __version__
from .model import INPUT_NAMES, INPUT_UNITS, SLIP_STATE_NAMES, SLIP_STATE_UNITS

__all__ = ["RunStatus", "SimResult", "closed_loop_record", "run_success", "solver_health", "save_result", "load_result", "write_atomic",
           "write_json_atomic", "write_text_atomic", "temporary_name", "temporary_owner", "writer_id",
           "strict_json",
           "json_safe", "versions"]

STATE_LABELS = ("x [m]", "y [m]", "theta [rad]", "xdot [m/s]", "ydot [m/s]", "thetadot [rad/s]", "omega [rad/s]")
INPUT_LABELS = ("tau [N m]", "tau_w [N m]")


class RunStatus(enum.IntEnum):
    """How a run ended; each member's ``describe`` gives the result message.

    The integer values are what the compiled sample functions output (a double per sample), so a status can
    cross a CasADi Function without a lookup table.
    """

    COMPLETED = 0  #: ran for the whole duration
    FELL = 1  #: |theta| passed the problem's fall angle
    DIVERGED = 2  #: a state became non-finite or passed the divergence bound
    INTEGRATOR_FAILED = 3  #: the integrator (CVODES) raised an error

    def describe(self, t_end: float, fall_angle_deg: float | None = None) -> str:
        """The result message for a run that ended with this status at ``t_end`` [s].

        Parameters
        ----------
        t_end : float
            Time of the last valid sample [s].
        fall_angle_deg : float, optional
            The problem's fall angle [deg], named in the FELL message.
        """
        if self is RunStatus.FELL:
            return f"fell: |theta| passed {fall_angle_deg:g} deg after t = {t_end:.3f} s"
        if self is RunStatus.DIVERGED:
            return f"diverged: non-finite or unbounded state after t = {t_end:.3f} s"
        if self is RunStatus.INTEGRATOR_FAILED:
            return f"integrator failed: CVODES raised an error after t = {t_end:.3f} s"
        return "completed"

    @property
    def stopped_early(self) -> bool:
        """True for every status but COMPLETED (dimensionless flag)."""
        return self is not RunStatus.COMPLETED

    @property
    def word(self) -> str:
        """The ``status`` of every closed-loop record, one vocabulary for every controller: ``upright`` (ran its
        whole duration), ``fell``, ``diverged``, and ``integrator_failed`` (CVODES could not go on)."""
        return _STATUS_WORDS[self]


_STATUS_WORDS = {RunStatus.COMPLETED: "upright", RunStatus.FELL: "fell", RunStatus.DIVERGED: "diverged",
                 RunStatus.INTEGRATOR_FAILED: "integrator_failed"}


def run_success(status: RunStatus, complete: bool, stats: dict) -> tuple[bool, list[str]]:
    """The rule of ``SimResult.success`` (and of the record's ``success``): whether the run did what was asked
    with nothing hidden, and the reasons why not.

    ``success`` is true exactly when

    - the run ended ``upright`` after its whole duration (``complete``: every planned sample ran; not fell,
      diverged or stopped by the integrator), and
    - every solve of an online controller succeeded (``stats["solver_failures"]`` 0 or absent). A solve counts
      as a success only when its own check passed: the Riccati QP's KKT residual below its tolerance (and in
      ``converged`` mode the SQP step below ``tol``), IPOPT's ``Solve_Succeeded``; a failed solve is a sample
      whose input came from a fallback (the replayed plan or the DLQR), so a run with a fallback is never a
      success, and
    - no controller output was non-finite (``controller_bad_outputs`` 0) and no CVODES sample reached its
      contact-event cap (``event_cap_hits`` 0): nothing was replaced or cut short behind the record.

    Returns
    -------
    (bool, list of str)
        ``success`` and one short reason per rule broken (empty when it holds).
    """
    why = []
    if status is not RunStatus.COMPLETED:
        why.append(status.word)
    elif not complete:
        why.append("ended before its duration")
    failures = int(stats.get("solver_failures") or 0)
    if failures:
        n = stats.get("samples")
        why.append(f"{failures} failed solve{'s' if failures != 1 else ''}" + (f" of {n}" if n else ""))
    for key, what in (("controller_bad_outputs", "non-finite controller outputs"),
                      ("event_cap_hits", "samples beyond the contact-event cap")):
        if stats.get(key):
            why.append(f"{int(stats[key])} {what}")
    return not why, why


def solver_health(stats: dict) -> dict:
    """A run's solver figures from its ``stats``: ``solver_failures`` (samples whose solve failed [-]),
    ``fallback_fraction`` (share of samples whose input came from a fallback [-]) and ``max_iter_fraction``
    (share of samples whose solve stopped at its iteration cap [-]); all 0 for a controller without a solver."""
    n = int(stats.get("samples") or 0)
    statuses = stats.get("statuses") or {}
    return {"solver_failures": int(stats.get("solver_failures") or 0),
            "fallback_fraction": int(stats.get("fallbacks") or 0) / n if n else 0.0,
            "max_iter_fraction": int(statuses.get("MAX_ITER", 0)) / n if n else 0.0}


@dataclass(frozen=True, eq=False)
class SimResult:
    """A simulated run; arrays are shaped (signals, time) as in python-control.

    Attributes
    ----------
    t : (n,) time [s]
    x : (6, n) states ``[x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s)
    u : (2, n) applied inputs ``[tau, tau_w]`` [N m], held over [t_k, t_k+1) (after saturation)
    road : (2, n) road height [m] and slope [-] under the wheel, at s = x
    contact : (n,) bool, tyre in contact
    F_c : (n,) tyre force [N]
    saturated : (2, n) bool, input at its bound
    fell : the body passed the fall angle (or the state diverged); the arrays end at the last valid sample
    t_end : simulated time reached [s]
    success, message : whether the run did what was asked with nothing hidden (``run_success``: upright for its
        whole duration, every solve succeeded, no controller output replaced, no event cap hit), and why not
    config : what was run (problem, road, speed, seed, integrator, dt, controller, ...)
    stats : how it ran (wall time, steps, compile time, solver statistics, counts of hidden failures:
        ``compiled``, ``controller_bad_outputs``, ``event_cap_hits``)
    extra : job-specific arrays, e.g. solve times (name -> ndarray)
    status : RunStatus or None
        How the run ended (None: the producer did not say; ``message`` still does); in records its ``word``
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    road: np.ndarray
    contact: np.ndarray
    F_c: np.ndarray
    saturated: np.ndarray
    fell: bool
    t_end: float
    success: bool
    message: str
    config: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  #: job-specific arrays, e.g. solve times (name -> ndarray)
    status: RunStatus | None = None

    @property
    def theta_deg(self) -> np.ndarray:
        """Pitch [deg]."""
        return np.degrees(self.x[2])

    def to_xarray(self):
        """The run as an ``xarray.Dataset``: one variable per signal over the coordinate ``time`` [s].

        Each variable carries its ``units`` attribute (states and inputs from ``model.STATE_UNITS`` /
        ``INPUT_UNITS``); ``config``, ``stats`` and the outcome are JSON text attributes, so the dataset
        writes to NetCDF as it is (``ds.to_netcdf(path, engine="h5netcdf")``) and ``from_xarray`` reads it back.
        Job-specific arrays of ``extra`` with one value per sample become variables ``extra_<name>``.
        """
        return _to_xarray(self)

    @classmethod
    def from_xarray(cls, ds) -> "SimResult":
        """The run that ``to_xarray`` wrote (also after a NetCDF round trip)."""
        return _from_xarray(cls, ds)

    def metrics(self, speed: float | None = None) -> dict:
        """Pitch, speed-error, torque, saturation and flight figures of the run (SPEC section 6 keys).

        ``speed`` [m/s] is the reference for the speed error (default the run's ``config["speed_m_s"]``).
        """
        v = self.config.get("speed_m_s", 0.0) if speed is None else speed
        th = np.degrees(self.x[2])
        ev = self.x[3] - v
        return {
            "max_abs_theta_deg": _f(np.max(np.abs(th))),
            "rms_theta_deg": _f(np.sqrt(np.mean(th**2))),
            "rms_y_m": _f(np.sqrt(np.mean(self.x[1] ** 2))),
            "speed_rms_error_kmh": _f(3.6 * np.sqrt(np.mean(ev**2))),
            "max_abs_tau": _f(np.max(np.abs(self.u[0]))),
            "max_abs_tau_w": _f(np.max(np.abs(self.u[1]))),
            "rms_tau": _f(np.sqrt(np.mean(self.u[0] ** 2))),
            "rms_tau_w": _f(np.sqrt(np.mean(self.u[1] ** 2))),
            "saturated_fraction": _f(np.mean(np.any(self.saturated, axis=0))),
            "flight_fraction": _f(np.mean(~self.contact)),
            "lift_offs": int(np.count_nonzero(np.diff(self.contact.astype(np.int8)) == -1)),
        }


def _f(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def closed_loop_record(res: SimResult, **overrides) -> dict:
    """The SPEC section 6 JSON record of a closed-loop run.

    ``status`` is the run's ``RunStatus.word`` (``upright``, ``fell``, ``diverged``; never null), ``success``
    ``SimResult.success`` (the rule of ``run_success``); online controllers add ``fallback_fraction`` and
    ``max_iter_fraction`` (``solver_health``) beside ``solver_failures``, null for the others.
    """
    c = res.config
    m = res.metrics()
    st = res.stats
    online = st.get("solver_failures") is not None
    health = solver_health(st)
    rec = {
        "problem": c.get("problem"),
        "road": c.get("road"),
        "speed_kmh": c.get("speed_kmh"),
        "seed": c.get("seed"),
        "duration_s": c.get("duration_s"),
        "controller": c.get("controller"),
        "integrator": c.get("integrator"),
        "dt_s": c.get("dt_s"),
        "fell": bool(res.fell),
        "t_end_s": float(res.t_end),
        **{k: m[k] for k in ("max_abs_theta_deg", "rms_theta_deg", "rms_y_m", "speed_rms_error_kmh", "max_abs_tau",
                             "max_abs_tau_w", "rms_tau", "rms_tau_w", "saturated_fraction",
                             "flight_fraction")},
        "solve_ms_median": st.get("solve_ms_median"),
        "solve_ms_p95": st.get("solve_ms_p95"),
        "solve_ms_max": st.get("solve_ms_max"),
        "solver_failures": st.get("solver_failures"),
        "fallback_fraction": health["fallback_fraction"] if online else None,
        "max_iter_fraction": health["max_iter_fraction"] if online else None,
        "step_ms_median": st.get("step_ms_median"),
        "step_ms_p99": st.get("step_ms_p99"),
        "fallbacks": st.get("fallbacks"),
        "overruns": st.get("overruns"),
        "closed_loop_cost": st.get("closed_loop_cost"),
        "compiled": st.get("compiled"),
        "controller_bad_outputs": st.get("controller_bad_outputs", 0),
        "event_cap_hits": st.get("event_cap_hits"),
        "status": (RunStatus.FELL if res.fell else RunStatus.COMPLETED).word if res.status is None else
        res.status.word,
        "success": bool(res.success),
        "message": res.message,
        "wall_s": st.get("wall_s"),
    }
    if "nis_mean" in st:  # sensed: what the controller read, and how well the filter knew the state
        rec.update(sensing=c.get("sensing"), **{k: st[k] for k in ("theta_estimate_rms_deg",
                                                                   "thetadot_estimate_rms_deg_s", "nis_mean",
                                                                   "nis_above_95")})
    rec.update(overrides)
    return rec


def versions() -> dict:
    """Versions of the libraries a result depends on."""
    # read from the installed distributions' metadata: no need to import python-control just to name it
    out = {"segway_ocp": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "casadi", "control"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def writer_id() -> tuple[str, int]:
    """``(host, pid)`` of this process as temporary names carry them (the host name with '.' as '-')."""
    return socket.gethostname().replace(".", "-") or "host", os.getpid()


def temporary_name(path) -> Path:
    """A fresh temporary name beside ``path``: ``.<name>.<host>.<pid>.<random>.tmp`` (``writer_id``).

    Host and process id say whose it is (``temporary_owner``): a file left by a killed writer can be told
    from a live writer's.
    """
    path = Path(path)
    host, pid = writer_id()
    return path.with_name(f".{path.name}.{host}.{pid}.{secrets.token_hex(4)}.tmp")


def temporary_owner(name: str) -> tuple[str, int] | None:
    """``(host, pid)`` of a ``temporary_name`` file name, or None if ``name`` is not one."""
    if not (name.startswith(".") and name.endswith(".tmp")):
        return None
    parts = name[1:-len(".tmp")].rsplit(".", 3)  # name, host, pid, random
    if len(parts) != 4 or not parts[2].isdigit():
        return None
    return parts[1], int(parts[2])


def write_atomic(path, write: Callable, *, by_name: bool = False) -> Path:
    """Write ``path`` atomically: ``write`` fills a uniquely named temporary file, which is then renamed.

    The temporary file (``temporary_name``, in the same folder) is created with ``O_EXCL`` and mode 0666, so
    the process's umask applies as to any new file; it is removed if writing fails or is interrupted
    (KeyboardInterrupt included), so neither a partial file nor a stale temporary stays behind.

    Parameters
    ----------
    path : path-like
        The file to write (its folder is created).
    write : callable
        ``write(fh)`` writes the content to the binary file object ``fh``; with ``by_name``, ``write(name)``
        writes the (existing, empty) temporary file by its name (str), for writers that open files
        themselves (NetCDF, a compiler's output copied in).
    by_name : bool
        Pass the temporary file's name instead of an open file object.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = temporary_name(path)
        try:
            fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            break
        except FileExistsError:  # pragma: no cover - 32 random bits taken by this same process
            continue
    try:
        if by_name:
            os.close(fd)
            write(str(tmp))
        else:
            with os.fdopen(fd, "wb") as fh:
                write(fh)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path, text: str) -> Path:
    """Write a UTF-8 text file atomically (``write_atomic``)."""
    return write_atomic(Path(path), lambda fh: fh.write(text.encode("utf-8")))


def write_json_atomic(path, obj) -> Path:
    """Write a strict JSON file atomically (non-finite numbers become null; ``strict_json``)."""
    return write_text_atomic(path, strict_json(obj, indent=2) + "\n")


def json_safe(obj):
    """``obj`` with numpy values made plain and non-finite floats replaced by None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, enum.Enum):
        return obj.name.lower()
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def strict_json(obj, **kwargs) -> str:
    """``json.dumps`` of ``json_safe(obj)`` that refuses NaN and Infinity (``allow_nan=False``)."""
    return json.dumps(json_safe(obj), allow_nan=False, default=_json_default, **kwargs)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _signal_table(nx: int = 6):
    """(variable name, field, row or None, units) of every signal a SimResult of ``nx`` states holds (6, or 7 with
    slip: the wheel's spin rate ``omega`` last)."""
    rows = [(n, "x", i, u) for i, (n, u) in enumerate(zip(SLIP_STATE_NAMES[:nx], SLIP_STATE_UNITS[:nx]))]
    rows += [(n, "u", i, u) for i, (n, u) in enumerate(zip(INPUT_NAMES, INPUT_UNITS))]
    rows += [("yr", "road", 0, "m"), ("yr_slope", "road", 1, "1"), ("F_c", "F_c", None, "N"),
             ("contact", "contact", None, "1"), ("saturated_tau", "saturated", 0, "1"),
             ("saturated_tau_w", "saturated", 1, "1")]
    return rows


def _to_xarray(res: SimResult):
    import xarray as xr

    data = {}
    for name, fld, row, units in _signal_table(res.x.shape[0]):
        arr = getattr(res, fld)
        arr = arr if row is None else arr[row]
        if arr.dtype == bool:
            arr = arr.astype(np.int8)  # NetCDF has no boolean type
        data[name] = ("time", arr, {"units": units})
    for k, v in res.extra.items():
        v = np.asarray(v)
        if v.ndim == 1 and v.size == res.t.size and v.dtype.kind in "fiub":
            data[f"extra_{k}"] = ("time", v)
    attrs = {"fell": int(res.fell), "t_end_s": float(res.t_end), "success": int(res.success),
             "message": res.message, "status": "" if res.status is None else res.status.name,
             "config_json": strict_json(res.config), "stats_json": strict_json(res.stats),
             "versions_json": strict_json(versions())}
    return xr.Dataset(data, coords={"time": ("time", res.t, {"units": "s"})}, attrs=attrs)


def _from_xarray(cls, ds):
    def rows(fld, names):
        return np.vstack([ds[n].values for n in names])

    table = _signal_table(7 if "omega" in ds.data_vars else 6)
    names = {fld: [n for n, f, _, _ in table if f == fld] for fld in ("x", "u", "road", "saturated")}
    extra = {k[6:]: ds[k].values for k in ds.data_vars if k.startswith("extra_")}
    return cls(t=ds["time"].values, x=rows("x", names["x"]), u=rows("u", names["u"]),
               road=rows("road", names["road"]), contact=ds["contact"].values.astype(bool),
               F_c=ds["F_c"].values, saturated=rows("saturated", names["saturated"]).astype(bool),
               fell=bool(ds.attrs["fell"]), t_end=float(ds.attrs["t_end_s"]), success=bool(ds.attrs["success"]),
               message=str(ds.attrs["message"]), config=json.loads(ds.attrs["config_json"]),
               stats=json.loads(ds.attrs["stats_json"]), extra=extra,
               status=RunStatus[ds.attrs["status"]] if ds.attrs.get("status") else None)


def save_result(res: SimResult, stem) -> tuple[Path, Path]:
    """Save a run as ``stem.npz`` (arrays) and ``stem.json`` (config, stats, versions); both atomic."""
    stem = Path(stem)
    arrays = {"t": res.t, "x": res.x, "u": res.u, "road": res.road, "contact": res.contact, "F_c": res.F_c,
              "saturated": res.saturated}
    arrays.update({f"extra_{k}": np.asarray(v) for k, v in res.extra.items()})
    npz = stem.with_suffix(".npz")
    write_atomic(npz, lambda fh: np.savez_compressed(fh, **arrays))
    meta = {"fell": res.fell, "t_end": res.t_end, "success": res.success, "message": res.message,
            "status": None if res.status is None else res.status.name,
            "config": res.config, "stats": res.stats, "versions": versions(),
            "signals": {"x": STATE_LABELS[:res.x.shape[0]], "u": INPUT_LABELS, "road": ("yr [m]", "yr' [-]")}}
    js = stem.with_suffix(".json")
    write_json_atomic(js, meta)
    return npz, js


def load_result(stem) -> SimResult:
    """Load a run written by ``save_result``."""
    stem = Path(stem)
    with np.load(stem.with_suffix(".npz"), allow_pickle=False) as z:
        arr = {k: z[k] for k in z.files}
    meta = json.loads(stem.with_suffix(".json").read_text(encoding="utf-8"))
    extra = {k[6:]: v for k, v in arr.items() if k.startswith("extra_")}
    return SimResult(t=arr["t"], x=arr["x"], u=arr["u"], road=arr["road"], contact=arr["contact"],
                     F_c=arr["F_c"], saturated=arr["saturated"], fell=meta["fell"], t_end=meta["t_end"],
                     success=meta["success"], message=meta["message"], config=meta["config"],
                     stats=meta["stats"], extra=extra,
                     status=RunStatus[meta["status"]] if meta.get("status") else None)

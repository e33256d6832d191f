"""Checkpoints of a stability sweep: one small NetCDF file per finished cell, checked before it is used.

Layout
------
``<checkpoint>/<key>/<class>_<speed>kmh.nc``. ``key`` is a digest of everything a cell's records depend on
(``sweep_key``): the layout version ``FORMAT``, the package version, the source of the modules that compute a
record, the model (the serialised ``model.ode`` Function), the controller's set-up and the sweep's settings. A
new version of the code therefore never reads the cells of an older one. ``<speed>`` is ``repr(float)`` of the
speed in km/h, which round-trips exactly: two different speeds never share a file (12.34561 and 12.34564 km/h
are ``H_12.34561kmh.nc`` and ``H_12.34564kmh.nc``).

Checks on load
--------------
Each file records its key, class, speed [km/h], seeds, layout version and a digest of its data. ``load_cell``
returns the records only if all of them are the ones asked for; otherwise (no file: silently) it returns a
one-line message saying what is wrong with the file (unreadable or truncated, not a file, another cell, other
code), and the caller recomputes the cell. A checkpoint is never read as data unless every check passes.

Writes
------
Atomic (``results.write_atomic``): a hidden temporary file ``.<name>.<host>.<pid>.<random>.tmp`` in the same
folder, renamed over the target. An interrupted write removes its temporary file; one left by a killed
process is removed by ``clean_stale_temporaries`` (on this host: when its process is gone; from other hosts:
after an hour).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import time
from pathlib import Path

import numpy as np

from .._casadi import digest
from ..results import temporary_owner, write_atomic, writer_id

__all__ = ["FORMAT", "ENGINE", "code_digest", "cell_path", "write_netcdf_atomic", "save_cell", "load_cell",
           "clean_stale_temporaries", "load_map"]

#: version of the cell layout; part of the key
FORMAT = 4  # 3: the records' run_status and solver figures; 4: slip_rk4_outside
#: the NetCDF engine (NetCDF4 through h5py, a dependency)
ENGINE = "h5netcdf"
#: age after which a temporary file of another host counts as abandoned [s]
STALE_AFTER_S = 3600.0

#: modules whose source a record depends on (the NMPC's only for NMPC sweeps)
_RECORD_MODULES = ("problem", "model", "road", "_casadi", "controllers", "simulate", "results", "linear", "lqr",
                   "analysis.comfort", "analysis.run_records", "analysis.stability", "analysis.stability_loop",
                   "analysis.checkpoints", "loop", "sample", "registry", "nmpc")


def _source_bytes(module: str) -> bytes:
    """The source of ``segway_ocp.<module>`` (every ``.py`` file of it when it is a package)."""
    spec = importlib.util.find_spec(f"segway_ocp.{module}")
    if spec is None or spec.origin is None:
        return f"<no module segway_ocp.{module}>".encode()
    if spec.submodule_search_locations:
        files = sorted(p for loc in spec.submodule_search_locations for p in Path(loc).rglob("*.py"))
    else:
        files = [Path(spec.origin)]
    return b"".join(f.name.encode() + b"\0" + f.read_bytes() for f in files)


def code_digest(controller: str) -> str:
    """A digest of the source of the modules that compute a record of ``controller``'s sweep."""
    return digest(controller, *[_source_bytes(m) for m in _RECORD_MODULES])  # every controller: sample, registry


def cell_path(folder: Path, road_class: str, speed_kmh: float) -> Path:
    """The checkpoint file of a cell; the speed [km/h] is named exactly (``repr`` of the float)."""
    return Path(folder) / f"{road_class}_{float(speed_kmh)!r}kmh.nc"


# ----------------------------------------------------------------------------------------------------------------
# atomic writes and their temporaries


def write_netcdf_atomic(ds, path) -> None:
    """Write ``ds`` to ``path`` as NetCDF through ``results.write_atomic``: a reader never sees a partial file.

    The temporary file is removed whatever interrupts the write (an exception, KeyboardInterrupt).
    """
    write_atomic(path, lambda tmp: ds.to_netcdf(tmp, engine=ENGINE), by_name=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_own_temporaries(folder) -> list[Path]:
    """Remove this process's temporary files under ``folder`` (after an interrupt cut a write short)."""
    folder = Path(folder)
    me = writer_id()
    removed = []
    for f in (folder.rglob(".*.tmp") if folder.is_dir() else ()):
        if temporary_owner(f.name) == me and f.is_file():
            f.unlink(missing_ok=True)
            removed.append(f)
    return removed


def clean_stale_temporaries(folder) -> list[Path]:
    """Remove the temporary files of ``write_netcdf_atomic`` (and the temporary folders of a staged run, the
    paper's) left in ``folder`` by killed processes.

    A file of this host is stale when its process no longer runs; one of another host when it is older than
    ``STALE_AFTER_S``. Live writers' files are left alone. Returns the removed paths.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    host = writer_id()[0]
    removed = []
    for f in folder.glob(".*.tmp"):
        owner = temporary_owner(f.name)
        if owner is None:
            continue
        try:
            if owner[0] == host:
                stale = not _pid_alive(owner[1])
            else:
                stale = time.time() - f.stat().st_mtime > STALE_AFTER_S
            if stale and f.is_file():
                f.unlink()
                removed.append(f)
            elif stale and f.is_dir() and not f.is_symlink():
                shutil.rmtree(f)
                removed.append(f)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    return removed


# ----------------------------------------------------------------------------------------------------------------
# cells


def _data_digest(records: dict, names) -> str:
    return digest(*[np.ascontiguousarray(records[k]) for k in names])


def save_cell(folder, *, key: str, seeds, road_class: str, speed_kmh: float, records: dict) -> str | None:
    """Checkpoint one cell's records.

    Parameters
    ----------
    folder : path
        The sweep's checkpoint folder.
    key, seeds, road_class
        The sweep key, the seeds (in order), the class.
    speed_kmh : float
        The cell's speed [km/h], recorded exactly.
    records : dict
        Variable name -> array over ``seeds``.

    Returns
    -------
    str or None
        None, or a one-line message if the file could not be written (the records are still in the caller's
        hands: a failed checkpoint loses nothing but the resume).
    """
    import xarray as xr

    names = sorted(records)
    data = {k: ("seed", np.asarray(records[k])) for k in names}
    attrs = {"format": FORMAT, "key": key, "class": road_class, "speed_kmh": float(speed_kmh),
             "data_digest": _data_digest(records, names)}
    ds = xr.Dataset(data, coords={"seed": ("seed", np.asarray(seeds, dtype=np.int64))}, attrs=attrs)
    path = cell_path(folder, road_class, speed_kmh)
    try:
        write_netcdf_atomic(ds, path)
    except OSError as exc:
        return f"checkpoint {path} could not be written ({_short(exc)}); the cell's results are kept"
    return None


def _short(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg[:120]}" if msg else type(exc).__name__


def _read(path: Path):
    import xarray as xr

    with xr.open_dataset(path, engine=ENGINE) as ds:
        return ds.load()


def load_cell(folder, *, key: str, seeds, road_class: str, speed_kmh: float,
              dtypes: dict) -> tuple[dict | None, str | None]:
    """The records of a checkpointed cell, if its file holds exactly that cell of this sweep.

    Parameters
    ----------
    folder : path
        The sweep's checkpoint folder.
    key, seeds, road_class, speed_kmh
        What the file must hold: the sweep key, the seeds (in order), the class and the speed [km/h], exactly.
    dtypes : dict
        Variable name -> dtype of every record variable.

    Returns
    -------
    (records, message)
        ``(records, None)`` for a valid file; ``(None, None)`` when there is none; ``(None, message)`` with a
        one-line reason when a file is there but cannot be used (the cell is then to be recomputed).
    """
    path = cell_path(folder, road_class, speed_kmh)
    if not os.path.lexists(path):
        return None, None
    if not path.is_file():
        return None, f"checkpoint {path} is not a file; the cell is recomputed"
    try:
        ds = _read(path)
    except Exception as exc:  # a truncated or corrupt file raises anything from h5py up: never read it as data
        return None, f"checkpoint {path} is unreadable ({_short(exc)}); the cell is recomputed"
    problem = _mismatch(ds, key=key, seeds=seeds, road_class=road_class, speed_kmh=speed_kmh, dtypes=dtypes)
    if problem:
        return None, f"checkpoint {path} {problem}; the cell is recomputed"
    return {k: ds[k].values.astype(dt) for k, dt in dtypes.items()}, None


def _mismatch(ds, *, key, seeds, road_class, speed_kmh, dtypes) -> str | None:
    """Why ``ds`` is not the cell asked for (None if it is)."""
    a = ds.attrs
    held, speed = a.get("class"), a.get("speed_kmh")
    speed = None if speed is None else float(speed)
    if held != road_class or speed != float(speed_kmh):
        return (f"holds class {held} at {speed!r} km/h, not class {road_class} at {float(speed_kmh)!r} km/h "
                "(renamed or swapped?)")
    if a.get("format") != FORMAT or a.get("key") != key:
        return f"was computed by other code or settings (key {a.get('key')}, this sweep's {key})"
    if "seed" not in ds.coords or list(ds["seed"].values) != [int(s) for s in seeds]:
        return "holds other road seeds"
    n = len(seeds)
    names = sorted(dtypes)
    if any(k not in ds or ds[k].shape != (n,) for k in names):
        return "lacks variables or has the wrong shape"
    records = {k: ds[k].values.astype(dtypes[k]) for k in names}
    if a.get("data_digest") != _data_digest(records, names):
        return "has data that does not match its digest (damaged)"
    return None


def load_map(path):
    """A sweep Dataset saved by ``python -m segway_ocp.stability`` (NetCDF), loaded into memory."""
    return _read(Path(path))

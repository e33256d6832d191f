"""Stability maps of several controllers on the same roads and seeds, in one Dataset with a ``controller`` dim.

Each controller's map is an ordinary sweep (``analysis.stability.run_sweep``) of the same ``SweepSpec`` with
only ``controller`` changed, so every controller rides the same road profiles (class, seed) from the same start
state at the same speeds; each keeps its own checkpoints (the spec's key includes the controller), so an
interrupted comparison resumes per (controller, class, speed) cell. The maps are stacked along ``controller``
(the first named is the reference) and the differences to the reference are added:

- ``p_fall_minus_ref`` (controller, class, speed): P(fall) minus the reference's P(fall) [-];
- ``critical_speed_minus_ref_kmh`` (controller, class): critical speed minus the reference's [km/h], NaN where
  either has no critical speed in the sweep (``critical_speed_kmh`` NaN: none up to the highest speed).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace

import numpy as np

from . import variation
from .stability import CONTROLLERS, SweepSpec, run_sweep

__all__ = ["CompareResult", "compare_specs", "parse_controllers", "run_maps", "run_seconds", "stack_maps", "VaryResult",
           "run_varied"]


@dataclass(frozen=True, eq=False)
class CompareResult:
    """Finished maps of several controllers.

    Attributes
    ----------
    dataset : xarray.Dataset
        The maps stacked along ``controller`` (module notes), differences to the first controller included.
    results : dict
        controller -> ``SweepResult`` of its sweep.
    wall_s : float
        Wall time of the call [s].
    """

    dataset: object
    results: dict
    wall_s: float


def parse_controllers(text: str) -> tuple:
    """``lqr,nmpc,nmpc-nopreview`` -> a tuple of distinct controller names; ValueError naming the value."""
    names = tuple(x.strip() for x in str(text).split(",") if x.strip())
    if not names or any(n not in CONTROLLERS for n in names) or len(set(names)) != len(names):
        raise ValueError(f"controller = {text!r} is not allowed; expected one or more distinct names of "
                         f"{', '.join(CONTROLLERS)}, comma-separated")
    return names


def compare_specs(spec: SweepSpec, controllers) -> list[SweepSpec]:
    """``spec`` once per controller (only ``controller`` differs)."""
    return [replace(spec, controller=c) for c in controllers]


def stack_maps(datasets: dict):
    """Stack summarised sweep Datasets (controller -> Dataset, same grid) along ``controller``, with the
    differences to the first controller (module notes)."""
    import pandas as pd
    import xarray as xr

    names = list(datasets)
    ds = xr.concat([datasets[c] for c in names], dim=pd.Index(names, name="controller"),
                   combine_attrs="drop_conflicts")
    ds = ds.assign_coords(controller=("controller", np.array(names, dtype=object)))
    ref = names[0]
    ds["p_fall_minus_ref"] = ds["p_fall"] - ds["p_fall"].sel(controller=ref)
    ds["p_fall_minus_ref"].attrs = {"units": "1", "long_name": f"P(fall) minus that of {ref}"}
    ds["critical_speed_minus_ref_kmh"] = ds["critical_speed_kmh"] - ds["critical_speed_kmh"].sel(controller=ref)
    ds["critical_speed_minus_ref_kmh"].attrs = {
        "units": "km/h", "long_name": f"critical speed minus that of {ref}; NaN where either has none in the sweep"}
    ds.attrs.update({"title": f"stability maps: {', '.join(names)}", "reference_controller": ref,
                     "specs": json.dumps([json.loads(datasets[c].attrs["spec"]) for c in names])})
    ds.attrs.pop("spec", None)
    return ds


def run_seconds(spec: SweepSpec, result) -> float:
    """Simulated seconds [s] a finished ``SweepResult`` or ``CompareResult`` of ``spec`` ran (its computed cells,
    not those read from checkpoints)."""
    sweeps = result.results.values() if isinstance(result, CompareResult) else (result,)
    return sum(len(r.computed) for r in sweeps) * len(spec.seeds) * spec.duration


def run_maps(spec: SweepSpec, controllers, **sweep_options) -> CompareResult:
    """The maps of ``controllers`` on ``spec``'s grid, roads and seeds, one sweep each, in the order given.

    Parameters
    ----------
    spec : SweepSpec
        The grid and settings (its own ``controller`` is ignored).
    controllers : sequence of str
        Names of ``CONTROLLERS``; the first is the reference of the differences.
    **sweep_options
        Passed to every ``run_sweep`` (client, checkpoint, resume, retries, progress, on_cell, on_message,
        on_plan); ``progress`` receives the simulated seconds run over all controllers (cells read from
        checkpoints not counted), ``on_cell`` (controller, class, speed_kmh), ``on_plan`` (controller, cells read
        from checkpoints, cells in the map) as each controller's sweep starts.

    Returns
    -------
    CompareResult
    """
    t0 = time.perf_counter()
    progress, on_cell = sweep_options.pop("progress", None), sweep_options.pop("on_cell", None)
    on_plan = sweep_options.pop("on_plan", None)
    results = {}
    done = 0.0
    for s in compare_specs(spec, parse_controllers(",".join(controllers))):
        prog = None if progress is None else (lambda t, b=done: progress(b + t))
        cell = None if on_cell is None else (lambda c, v, name=s.controller: on_cell(name, c, v))
        plan = None if on_plan is None else (lambda *n, name=s.controller: on_plan(name, *n))
        results[s.controller] = run_sweep(s, progress=prog, on_cell=cell, on_plan=plan, **sweep_options)
        done += run_seconds(s, results[s.controller])
    ds = stack_maps({c: r.dataset for c, r in results.items()})
    return CompareResult(dataset=ds, results=results, wall_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------------------
# maps along a varied parameter (--vary)


@dataclass(frozen=True, eq=False)
class VaryResult:
    """The maps of one spec at every value of a parameter (``run_varied``).

    Attributes
    ----------
    dataset : xarray.Dataset
        The maps stacked along a dimension named after the parameter (its values the coordinate).
    results : tuple
        Per value its ``SweepResult`` (one controller) or ``CompareResult`` (several).
    specs : tuple of SweepSpec
        The spec of each value (its problem with the value set).
    wall_s : float
        Wall time [s].
    """

    dataset: object
    results: tuple
    specs: tuple
    wall_s: float


def run_varied(spec, controllers, name: str, values, **sweep_options) -> VaryResult:
    """The map of ``spec`` for ``controllers`` at each value of the parameter ``name`` (dotted), one after another;
    ``name`` "sensing": at each sensor set (``SweepSpec.sensing``, the values its names).

    Each value is a problem of its own (``problem.with_parameter``): its roads, its controllers' designs and its
    checkpoints (the sweep key covers the problem). ``sweep_options`` go to ``run_sweep`` / ``run_maps``;
    ``progress`` receives the simulated seconds run over all values (cells read from checkpoints not counted),
    ``on_cell`` (value, ...cell), ``on_plan`` (value, ...plan) as each sweep starts.
    """
    import xarray as xr

    t0 = time.perf_counter()
    progress, on_cell = sweep_options.pop("progress", None), sweep_options.pop("on_cell", None)
    on_plan = sweep_options.pop("on_plan", None)
    results, specs, sets, done = [], [], [], 0.0
    sensing = name == "sensing"  # what the controllers read: one map per sensor set
    for v in values:
        sp = replace(spec, sensing=v) if sensing else replace(
            spec, problem=variation.with_parameter(spec.problem, name, v, "--vary"))
        prog = None if progress is None else (lambda t, b=done: progress(b + t))
        cell = None if on_cell is None else (lambda *c, val=v: on_cell(val, *c))
        plan = None if on_plan is None else (lambda *n, val=v: on_plan(val, *n))
        if len(controllers) > 1:
            res = run_maps(sp, controllers, progress=prog, on_cell=cell, on_plan=plan, **sweep_options)
        else:
            res = run_sweep(replace(sp, controller=controllers[0]), progress=prog, on_cell=cell, on_plan=plan,
                            **sweep_options)
        done += run_seconds(sp, res)
        results.append(res)
        specs.append(sp)
        ds = res.dataset
        sets.append(ds.expand_dims({name: [str(v) if sensing else float(v)]}))
    ds = xr.concat(sets, dim=name, combine_attrs="drop_conflicts")
    ds[name].attrs.update({"long_name": "what the controllers read: ideal (the exact state) or a sensor set, one "
                                        "map each (--sensing)" if sensing else
                           f"problem parameter {name}, one map per value (--vary)"})
    ds.attrs.update({"vary": name, "specs": json.dumps([s.describe() for s in specs])})
    ds.attrs.pop("spec", None)
    return VaryResult(dataset=ds, results=tuple(results), specs=tuple(specs), wall_s=time.perf_counter() - t0)

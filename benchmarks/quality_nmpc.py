"""Quality table: NMPC (RTI) vs NMPC with the preview zeroed vs LQR, per road class and speed, several seeds.

    python benchmarks/quality_nmpc.py [--duration 10] [--seeds 3] [--problems transporter] [--speeds 10 20]
                                      [--theta0 5] [--out results/nmpc/quality]

Every run starts from the one start state ``controllers.start_state(v, theta0)`` on an ISO 8608 road of the
problem's own class table (the transporter: gradient road law once the physics branch is merged; the road
force law in use is printed). NMPC: ``nmpc.run_nmpc`` in RTI mode (the compiled closed-loop sample per sample;
its fallbacks come from solver failures only, samples longer than the deadline dt are counted as overruns, never
acted on), plant = switching contact, 1 ms RK4, input held over 20 ms. NMPC flat: the same controller told the
road ahead is flat at the height under the wheel (``run_nmpc(..., preview=False)``). LQR: ``lqr.lqr_controller`` (the
project's LQR) applied every 1 ms on the same plant, roads and starts (``simulate.simulate_batch``). Per class and
speed: falls out of the seeds, worst max |theta| [deg] and mean torque RMS sqrt(mean(tau^2 + tau_w^2)) [N m]
over the seeds (a run that fell counts up to its fall), NMPC fallback samples (overruns in the JSON) and the NMPC's
median / max whole step (the compiled sample call, the plant's steps included). Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_nmpc import make_road  # noqa: E402
from segway_ocp import load_problem  # noqa: E402
from segway_ocp import nmpc as nm_mod  # noqa: E402
from segway_ocp.controllers import Run, start_state  # noqa: E402
from segway_ocp.lqr import lqr_controller  # noqa: E402
from segway_ocp.road import class_table  # noqa: E402
from segway_ocp.simulate import simulate_batch  # noqa: E402


def torque_rms(res) -> float:
    u = res.u[:, :-1] if res.u.shape[1] > 1 else res.u
    return float(np.sqrt(np.mean(np.sum(u**2, axis=0)))) if u.size else 0.0


def max_theta(res) -> float:
    return float(np.max(np.abs(np.degrees(res.x[2]))))


def _row(p, c, v_kmh, seeds, groups, steps, fallbacks, overruns):
    row = {"problem": p.name, "class": c, "speed_kmh": v_kmh, "seeds": seeds}
    for name, rs in groups.items():
        row[f"{name}_falls"] = sum(bool(r.fell) for r in rs)
        row[f"{name}_max_theta_deg"] = max(max_theta(r) for r in rs)
        row[f"{name}_torque_rms"] = float(np.mean([torque_rms(r) for r in rs]))
    row["nmpc_fallbacks"] = fallbacks
    row["nmpc_overruns"] = overruns
    row["nmpc_step_ms_median"] = float(np.median(steps)) if steps.size else None
    row["nmpc_step_ms_max"] = float(np.max(steps)) if steps.size else None
    return row


def quality(problem_name: str, *, duration: float, seeds: int, speeds, theta0_deg: float = 5.0) -> list[dict]:
    p = load_problem(problem_name)
    classes = sorted(class_table(p))
    length = max(speeds) / 3.6 * duration * 1.2 + 30.0
    roads = {(c, s): make_road(p, c, length, s) for c in classes for s in range(seeds)}
    keys = list(roads)
    nm = nm_mod.build_nmpc(p, 0.0, mode="rti")
    rows = []
    for v_kmh in speeds:
        v = v_kmh / 3.6
        x0 = start_state(v, math.radians(theta0_deg))
        ctrl = lqr_controller(p, v)
        runs = [Run(speed=v, theta0=math.radians(theta0_deg), road=i, c=ctrl.c) for i in range(len(keys))]
        lqr_res = dict(zip(keys, simulate_batch(p, [roads[k] for k in keys], duration=duration, runs=runs,
                                                dt=1e-3, controller=ctrl)))
        for c in classes:
            groups = {"nmpc": [], "flat": [], "lqr": [lqr_res[(c, s)] for s in range(seeds)]}
            for s in range(seeds):
                for name, preview in (("nmpc", True), ("flat", False)):
                    groups[name].append(nm_mod.run_nmpc(p, roads[(c, s)], duration=duration, speed=v, x0=x0,
                                                        nmpc=nm, preview=preview))
            steps = np.concatenate([r.extra["step_ms"][1:] for r in groups["nmpc"]])
            fb = int(sum(r.stats["fallbacks"] for r in groups["nmpc"]))
            ov = int(sum(r.stats["overruns"] for r in groups["nmpc"]))
            rows.append(_row(p, c, v_kmh, seeds, groups, steps, fb, ov))
    return rows


def markdown(rows: list[dict], duration: float, theta0: float) -> str:
    out = []
    for name in dict.fromkeys(r["problem"] for r in rows):
        sub = [r for r in rows if r["problem"] == name]
        law = sub[0].get("road_force", "?")
        n = sub[0]["seeds"]
        out.append(f"### {name}, road force {law} ({duration:g} s runs from start_state(v, {theta0:g} deg), "
                   f"{n} seeds)\n")
        out.append("| class | km/h | falls NMPC / flat / LQR | max abs theta [deg] NMPC / flat / LQR "
                   "| torque RMS [N m] NMPC / flat / LQR | NMPC fallbacks | NMPC step median / max [ms] |")
        out.append("| --- | --- | --- | --- | --- | --- | --- |")
        for r in sorted(sub, key=lambda r: (r["class"], r["speed_kmh"])):
            g = ("nmpc", "flat", "lqr")
            out.append(f"| {r['class']} | {r['speed_kmh']:g} | {' / '.join(str(r[k + '_falls']) for k in g)} "
                       f"| {' / '.join(format(r[k + '_max_theta_deg'], '.3g') for k in g)} "
                       f"| {' / '.join(format(r[k + '_torque_rms'], '.3g') for k in g)} | {r['nmpc_fallbacks']} "
                       f"| {r['nmpc_step_ms_median']:.3f} / {r['nmpc_step_ms_max']:.2f} |")
        tot = {k: sum(r[k + "_falls"] for r in sub) for k in ("nmpc", "flat", "lqr")}
        out.append(f"\nfalls in all: NMPC {tot['nmpc']}, NMPC flat preview {tot['flat']}, LQR {tot['lqr']} "
                   f"of {len(sub) * n} runs each\n")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--seeds", type=int, default=3, help="road realisations per class and speed (default 3)")
    ap.add_argument("--problems", nargs="+", default=["transporter"])
    ap.add_argument("--speeds", nargs="+", type=float, default=[10.0, 20.0], help="[km/h]")
    ap.add_argument("--theta0", type=float, default=5.0, help="start tilt [deg]")
    ap.add_argument("--out", default="results/nmpc/quality", help="output stem (.md and .json)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for name in args.problems:
        law = str(getattr(getattr(load_problem(name), "contact", None), "road_force", "vertical"))
        rows += [dict(r, road_force=law) for r in quality(name, duration=args.duration, seeds=args.seeds,
                                                          speeds=args.speeds, theta0_deg=args.theta0)]
    md = markdown(rows, args.duration, args.theta0)
    print(md)
    stem = Path(args.out)
    stem.parent.mkdir(parents=True, exist_ok=True)
    for suffix, text in ((".md", md + "\n"), (".json", json.dumps(rows, indent=1) + "\n")):
        tmp = stem.with_suffix(suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, stem.with_suffix(suffix))  # atomic
    print(f"wall {time.perf_counter() - t0:.0f} s; wrote {stem.with_suffix('.md')} and {stem.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

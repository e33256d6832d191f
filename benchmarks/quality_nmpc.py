"""Quality table: NMPC (RTI) beside LQR over both problems, every road class, 10/20/30/40 km/h, three seeds.

    python benchmarks/quality_nmpc.py [--duration 10] [--seeds 3] [--problems paper transporter]
                                      [--out results/nmpc/quality]

Each run starts from a 5 deg tilt on an ISO 8608 road of the problem's own class table. NMPC: ``nmpc.run_nmpc``
in RTI mode with its real-time deadline (fallbacks counted), plant = switching contact, 1 ms RK4, input held over
20 ms. LQR: ``lqr.lqr_controller`` (the project's LQR) applied every 1 ms on the same plant, roads and starts
(``simulate.simulate_batch``). Per class and speed: runs upright out of the seeds, mean pitch RMS [deg] and mean
torque RMS sqrt(mean(tau^2 + tau_w^2)) [N m] over the seeds (a run that fell counts up to its fall), NMPC
fallback samples, and the NMPC's median / max solve time. Writes ``<out>.md`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from segway_ocp import Road, load_problem
from segway_ocp import nmpc as nm_mod
from segway_ocp.lqr import lqr_controller
from segway_ocp.road import class_table
from segway_ocp.simulate import simulate_batch

SPEEDS_KMH = (10.0, 20.0, 30.0, 40.0)


def torque_rms(res) -> float:
    u = res.u[:, :-1] if res.u.shape[1] > 1 else res.u
    return float(np.sqrt(np.mean(np.sum(u**2, axis=0)))) if u.size else 0.0


def pitch_rms(res) -> float:
    return float(np.sqrt(np.mean(np.degrees(res.x[2]) ** 2)))


def quality(problem_name: str, *, duration: float, seeds: int, theta0_deg: float = 5.0) -> list[dict]:
    p = load_problem(problem_name)
    table = class_table(p)
    classes = sorted(table)
    ref_cls = classes[0]
    length = max(SPEEDS_KMH) / 3.6 * duration * 1.2 + 30.0
    base = [Road.iso8608(ref_cls, length, seed=s, problem=p) for s in range(seeds)]
    nm = nm_mod.build_nmpc(p, 0.0, mode="rti")
    rows = []
    for v_kmh in SPEEDS_KMH:
        v = v_kmh / 3.6
        x0 = [0.0, 0.0, math.radians(theta0_deg), v, 0.0, 0.0]
        ctrl = lqr_controller(p, v)
        runs = [{"road": s, "scale": math.sqrt(table[c] / table[ref_cls]), "speed": v, "x0": x0}
                for c in classes for s in range(seeds)]
        lqr_res = simulate_batch(p, base, duration=duration, runs=runs, dt=1e-3, controller=ctrl)
        for ci, c in enumerate(classes):
            nres = []
            for s in range(seeds):
                road = Road.iso8608(c, length, seed=s, problem=p)
                nres.append(nm_mod.run_nmpc(p, road, duration=duration, speed=v, x0=x0, nmpc=nm))
            lres = lqr_res[ci * seeds:(ci + 1) * seeds]
            ms = np.concatenate([r.extra["solve_ms"][1:] for r in nres])
            rows.append({
                "problem": p.name, "class": c, "speed_kmh": v_kmh, "seeds": seeds,
                "nmpc_upright": sum(not r.fell for r in nres), "lqr_upright": sum(not r.fell for r in lres),
                "nmpc_pitch_rms_deg": float(np.mean([pitch_rms(r) for r in nres])),
                "lqr_pitch_rms_deg": float(np.mean([pitch_rms(r) for r in lres])),
                "nmpc_torque_rms": float(np.mean([torque_rms(r) for r in nres])),
                "lqr_torque_rms": float(np.mean([torque_rms(r) for r in lres])),
                "nmpc_flight": float(np.mean([r.metrics()["flight_fraction"] for r in nres])),
                "lqr_flight": float(np.mean([r.metrics()["flight_fraction"] for r in lres])),
                "nmpc_fallbacks": int(sum(r.stats["fallbacks"] for r in nres)),
                "nmpc_solve_ms_median": float(np.median(ms)) if ms.size else None,
                "nmpc_solve_ms_max": float(np.max(ms)) if ms.size else None,
            })
    return rows


def markdown(rows: list[dict], duration: float) -> str:
    out = []
    for name in dict.fromkeys(r["problem"] for r in rows):
        sub = [r for r in rows if r["problem"] == name]
        n = sub[0]["seeds"]
        out.append(f"### {name} ({duration:g} s runs from a 5 deg tilt, {n} seeds)\n")
        out.append("| class | km/h | upright NMPC / LQR | pitch RMS [deg] NMPC / LQR | torque RMS [N m] NMPC / LQR "
                   "| flight NMPC / LQR | NMPC fallbacks | solve median / max [ms] |")
        out.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in sorted(sub, key=lambda r: (r["class"], r["speed_kmh"])):
            out.append(f"| {r['class']} | {r['speed_kmh']:g} | {r['nmpc_upright']}/{n} / {r['lqr_upright']}/{n} "
                       f"| {r['nmpc_pitch_rms_deg']:.3g} / {r['lqr_pitch_rms_deg']:.3g} "
                       f"| {r['nmpc_torque_rms']:.3g} / {r['lqr_torque_rms']:.3g} "
                       f"| {r['nmpc_flight']:.2f} / {r['lqr_flight']:.2f} | {r['nmpc_fallbacks']} "
                       f"| {r['nmpc_solve_ms_median']:.3f} / {r['nmpc_solve_ms_max']:.2f} |")
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--seeds", type=int, default=3, help="road realisations per class and speed (default 3)")
    ap.add_argument("--problems", nargs="+", default=["paper", "transporter"])
    ap.add_argument("--out", default="results/nmpc/quality", help="output stem (.md and .json)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for name in args.problems:
        rows += quality(name, duration=args.duration, seeds=args.seeds)
    md = markdown(rows, args.duration)
    print(md)
    stem = Path(args.out)
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".md").write_text(md + "\n", encoding="utf-8")
    stem.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
    print(f"wall {time.perf_counter() - t0:.0f} s; wrote {stem.with_suffix('.md')} and {stem.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

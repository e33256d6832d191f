"""The foundation's measured identities and the smooth-contact trade-off, printed in one run.

    python benchmarks/foundation_checks.py

Prints: relative energy drift of the undamped, unforced paper problem (CVODES at tight tolerances and RK4 at
two steps, with their ratio); the observed RK4 order against a CVODES reference; the Welch PSD fit of a long
profile of every ISO class; and the difference between the smooth and switching contact laws on a class-C road
(transporter, 20 km/h, PD law) for three smoothing lengths.
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from segway_ocp import Road, energy, load_problem
from segway_ocp.road import ISO8608_CLASSES
from segway_ocp.controllers import pd_balance, start_state
from segway_ocp.simulate import simulate


def _drift(p, res):
    n = res.x.shape[1]
    E = energy(p).map(n)(res.x, np.zeros((2, n))).full().ravel()
    return np.max(np.abs(E - E[0])) / abs(E[0])


def main() -> int:
    p = load_problem("paper").with_vehicle(c=0.0)
    flat = Road.flat(200.0)
    x0 = np.array([0.0, 0.3, 0.4, 1.0, 0.0, 0.5])
    cv = simulate(p, flat, duration=10.0, dt=0.05, integrator="cvodes", x0=x0, stop_on_fall=False,
                  rtol=1e-13, atol=1e-13)
    d = [_drift(p, simulate(p, flat, duration=10.0, dt=dt, x0=x0, stop_on_fall=False, jit=False))
         for dt in (0.01, 0.005)]
    print(f"energy drift over 10 s (c = 0): CVODES {_drift(p, cv):.2e}; RK4 dt 0.01 {d[0]:.2e}, dt 0.005 {d[1]:.2e}, "
          f"ratio {d[0] / d[1]:.1f} (16 for order 4)")

    x0 = np.array([0.0, 0.2, 1.0, 1.0, 0.0, 2.0])
    ref = simulate(p, flat, duration=2.0, dt=0.005, integrator="cvodes", x0=x0, stop_on_fall=False,
                   rtol=1e-13, atol=1e-13)
    errs = [np.max(np.abs(simulate(p, flat, duration=2.0, dt=dt, x0=x0, stop_on_fall=False, jit=False).x[:, -1]
                          - ref.x[:, -1])) for dt in (0.02, 0.01, 0.005)]
    print("RK4 observed order:", ", ".join(f"{o:.2f}" for o in np.log2(np.array(errs[:-1]) / np.array(errs[1:]))))

    for cls, gd in ISO8608_CLASSES.items():
        road = Road.iso8608(cls, 10000.0, seed=3)
        f, P = scipy.signal.welch(road.heights[:-1], fs=1 / road.ds, nperseg=2**16)
        m = (f >= 0.02) & (f <= 2.5)
        slope, icpt = np.polyfit(np.log(f[m] / 0.1), np.log(P[m]), 1)
        print(f"class {cls}: Welch Gd(n0) / nominal = {np.exp(icpt) / gd:.4f}, w = {-slope:.4f}, "
              f"RMS {1e3 * road.rms():.1f} mm")

    t = load_problem("transporter")
    v = 20 / 3.6
    road = Road.iso8608("C", 150.0, seed=4, problem=t)
    kw = dict(duration=5.0, speed=v, controller=pd_balance(t), x0=start_state(v, np.radians(3)), jit=False)
    a = simulate(t, road, contact="switching", **kw)
    for e in (0.05, 0.02, 0.01):
        b = simulate(t, road, contact="smooth", smoothing=e, **kw)
        dy = a.x[1] - b.x[1]
        print(f"smooth contact, smoothing {e:g} d0: max |d theta| {np.degrees(np.abs(a.x[2] - b.x[2]).max()):.1e} "
              f"deg, y RMS difference {np.sqrt(np.mean(dy**2)) / np.sqrt(np.mean(a.x[1]**2)):.1%}, flight "
              f"fraction {b.metrics()['flight_fraction']:.3f} (switching {a.metrics()['flight_fraction']:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

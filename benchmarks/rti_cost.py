"""Cost of the NMPC's linearisation: instructions and time of ``OCP.lin`` with ``model.ode_jacobian`` beside the
same RK4 variational equations on ``casadi.jacobian`` of ``model.ode`` (the previous way), in one run.

    python benchmarks/rti_cost.py [--repeat 200]
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from segway_ocp import load_problem
from segway_ocp._casadi import compile_library
from segway_ocp.model import ode, ode_jacobian
from segway_ocp.nmpc.ocp import OCP, NMPCOptions, dlqr


def _jacobian_by_casadi(problem):
    """``(x, u, road) -> (xdot, A, B)`` by ``casadi.jacobian`` of the smooth-contact ``ode`` (the previous way)."""
    f = ode(problem, "smooth")
    x, u, r = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("r", 2)
    fx = f(x, u, r)
    return ca.Function("ode_jac", [x, u, r], [fx, ca.jacobian(fx, x), ca.jacobian(fx, u)], {"cse": True})


def _time(fn, args, repeat):
    fn(*args)
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn(*args)
    return (time.perf_counter() - t0) / repeat * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200, help="calls timed per Function (default 200)")
    args = ap.parse_args(argv)
    pb = load_problem("transporter")
    opts = NMPCOptions.from_problem(pb)
    ocp = OCP(pb, opts, dlqr(pb, 5.0, dt=opts.dt, n_sub=opts.n_sub))
    N = ocp.N
    print(f"transporter, N = {N}, dt = {opts.dt:g} s, {opts.n_sub} RK4 steps per interval")
    print(f"ode (smooth) {ode(pb, 'smooth').n_instructions()} instructions; Jacobian by casadi.jacobian "
          f"{_jacobian_by_casadi(pb).n_instructions()}, by model.ode_jacobian "
          f"{ode_jacobian(pb, 'smooth').n_instructions()}")
    print(f"OCP.lin: {ocp.lin.n_instructions()} instructions a stage")
    (lin,), compiled = compile_library([ocp.lin.map(N)], jit=True, prefix="bench_rti_cost")
    X = np.zeros((6, N))
    X[3] = 5.0
    z2 = np.zeros((2, N))
    us = _time(lin, (X, z2, z2, np.zeros((2, N * opts.n_sub)), X.copy()), args.repeat)
    print(f"OCP.lin mapped over {N} stages, compiled {compiled}: {us:.1f} us a call")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

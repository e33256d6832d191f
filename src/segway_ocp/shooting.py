"""The shooting map of one sample: ``n_sub`` RK4 steps (each ``n_micro`` RK4 micro steps on a slip problem) of the
smooth-contact ``model.ode`` with the road held at each step's midpoint, and its exact Jacobians by the variational
equations of the same steps. The NMPC's prediction (``nmpc.ocp``) and the estimator (``estimator``) both use it.
"""

from __future__ import annotations

import casadi as ca

from ._casadi import rk4
from .model import n_state, ode, ode_jacobian, rk4_substeps
from .problem import Problem

__all__ = ["stage_functions", "micro_steps"]

NU = 2  # inputs


def _rk4_var_step(fj: ca.Function, h: float, x, Sx, Su, u, road):
    """One RK4 step of ``h`` [s] with its variational equations: (x, Sx, Su) -> (x_next, Sx_next, Su_next)."""
    k, dkx, dku, sums = None, None, None, []
    for c, w in ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0)):
        xa = x if k is None else x + c * h * k
        ax, au = (Sx, Su) if k is None else (Sx + c * h * dkx, Su + c * h * dku)
        k, Jx, Ju = fj(xa, u, road)
        dkx, dku = Jx @ ax, Jx @ au + Ju
        sums.append((w, k, dkx, dku))
    return (x + (h / 6.0) * sum(w * kk for w, kk, _, _ in sums), Sx + (h / 6.0) * sum(w * d for w, _, d, _ in sums),
            Su + (h / 6.0) * sum(w * d for w, _, _, d in sums))


def _called(name: str, fn, shapes) -> ca.Function:
    """``fn`` on SX symbols of ``shapes`` as a Function that stays a call in the graphs it is used in."""
    syms = [ca.SX.sym(f"a{i}", *sh) for i, sh in enumerate(shapes)]
    outs = fn(*syms)
    return ca.Function(name, syms, list(outs) if isinstance(outs, tuple) else [outs],
                       {"cse": True, "never_inline": True})


def _rk4_variational(fj: ca.Function, h: float, x, u, roads, n_micro: int = 1):
    """End state and Jacobians d x_n / d x, d x_n / d u of ``roads.shape[1]`` RK4 steps of ``h`` [s], each
    ``n_micro`` RK4 steps of ``h / n_micro`` (one called Function, ``_called``, when n_micro > 1).

    ``fj(x, u, road) -> (xdot, A, B)`` is the ODE with its Jacobians (``model.ode_jacobian``). The variational
    equations of the same RK4 stages (the stage Jacobians propagated through the stage sums): the exact
    derivative of the discrete map, in half the instructions of ``casadi.jacobian`` of the unrolled steps
    (whose forward sweeps do not share the stage Jacobians).
    """
    nx, nu = x.numel(), u.numel()
    Sx, Su = ca.SX.eye(nx), ca.SX.zeros(nx, nu)
    if n_micro == 1:
        step = lambda *a: _rk4_var_step(fj, h, *a)  # noqa: E731 - inlined: the rolling graphs as before
    else:
        step = _called("rk4_var_micro", lambda *a: _rk4_var_step(fj, h / n_micro, *a),
                       [(nx, 1), (nx, nx), (nx, nu), (nu, 1), (2, 1)])
    for i in range(roads.shape[1]):
        for _ in range(n_micro):
            x, Sx, Su = step(x, Sx, Su, u, roads[:, i])
    return x, Sx, Su


def micro_steps(problem: Problem, dt: float, n_sub: int = 4) -> int:
    """RK4 steps per prediction step ``dt / n_sub`` [s]: 1 on a rolling problem; with slip the plant's rule
    (``model.rk4_substeps``: the slip mode's pole at rest under ``model.SLIP_LOAD_FACTOR`` times the static load
    inside RK4's region, the bound at every speed). Fewer, from the pole at the design speed, were tried: the
    plans' landings then left the region and 1-5 % of the QPs failed on classes F and G (module notes)."""
    return rk4_substeps(problem, dt / n_sub)


def stage_functions(problem: Problem, dt: float, n_sub: int = 4, *, smoothing: float | None = None,
                    n_micro: int = 1):
    """The shooting map and its exact Jacobians.

    Returns
    -------
    F : casadi.Function
        ``F(x[nx], u[2], road[2 x n_sub]) -> xn[nx]``: ``n_sub`` steps of ``dt / n_sub`` [s], each ``n_micro``
        RK4 steps, on the smooth-contact ``model.ode``, column i of ``road`` ([yr, yr'] at the midpoint of step
        i) held over step i. nx = ``model.n_state(problem)``.
    Fj : casadi.Function
        ``Fj(x, u, road) -> (xn, A[nx x nx], B[nx x 2])``, A = dxn/dx and B = dxn/du (the variational equations
        of the RK4 steps on ``model.ode_jacobian``, exact to round-off; xn equals F's to round-off).
    """
    nx = n_state(problem)
    f = ode(problem, "smooth", smoothing=smoothing)
    h = dt / n_sub
    step = rk4(f, h, 1) if n_micro == 1 else _called("rk4_micro", rk4(f, h / n_micro, n_micro), [(nx, 1), (NU, 1),
                                                                                                   (2, 1)])
    x, u, rd = ca.SX.sym("x", nx), ca.SX.sym("u", NU), ca.SX.sym("road", 2, n_sub)
    xn = x
    for i in range(n_sub):
        xn = step(xn, u, rd[:, i])
    F = ca.Function("shoot", [x, u, rd], [xn], ["x", "u", "road"], ["xn"])
    fj = ode_jacobian(problem, "smooth", smoothing=smoothing)
    xj, A, B = _rk4_variational(fj, h, x, u, rd, n_micro)
    Fj = ca.Function("shoot_jac", [x, u, rd], [xj, A, B], ["x", "u", "road"], ["xn", "A", "B"], {"cse": True})
    return F, Fj

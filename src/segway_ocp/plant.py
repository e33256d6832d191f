"""The plant inside the closed-loop sample (``sample``): a sample's RK4 steps on the road table, the road and the
tyre force at its start, and (``record``) the plant at every step."""

from __future__ import annotations

import casadi as ca

from .loop import locate, spline, stages
from .model import contact_force, n_state, params, rk4_substeps
from .problem import Problem

__all__ = ["plant_block", "plant_steps"]


def plant_block(problem: Problem, dt: float, n_steps: int, contact: str, smoothing, record: bool,
           substeps: int | None = None, parametric: bool = False):
    """``steps(x, u, table, grid, rd[, p])``: ``n_steps`` RK4 steps (MX) from x under u: (x_end, road at the start,
    F_c at the start, per-step records).

    On a slip plant each step of ``dt`` is ``model.rk4_substeps`` RK4 steps (the slip mode is fast), or
    ``substeps``. ``parametric``: ``steps`` takes the plant's parameters p (``model.params``) as a last input."""
    n_in = rk4_substeps(problem, dt) if substeps is None else int(substeps)
    st = stages(problem, dt / n_in, contact, smoothing, parametric=parametric)
    nx = n_state(problem)
    x0s, grid, rd = ca.SX.sym("x0", nx), ca.SX.sym("grid", 2), ca.SX.sym("rd", 2)
    loc = ca.Function("road_locate", [x0s, grid, rd], list(locate(x0s[0], grid, rd[0])))
    c0, t0 = ca.SX.sym("c0", 4), ca.SX.sym("t0")
    rds = spline(c0, t0, grid[1], rd[1])
    ps = [ca.SX.sym("p", len(params(problem)))] if parametric else []
    force = contact_force(problem, contact, smoothing=smoothing, parametric=parametric)
    at = ca.Function("road_force_at", [x0s, c0, t0, grid, rd, *ps], [rds, force(x0s, rds, *ps)])

    def steps(x, u, T, G, R, p=None):
        pp = [] if p is None else [p]
        idx, t = loc(x, G, R)
        xs_rec, rd_rec, fc_rec = [], [], []
        for _ in range(n_steps):
            c = T[idx]
            if record or not rd_rec:
                r, f = at(x, c, t, G, R, *pp)
                rd_rec.append(r)
                fc_rec.append(f)
            for i in range(n_in):
                xs, acc = x, ca.MX.zeros(nx)
                for j, stage in enumerate(st):
                    xs, acc, idx, t = stage(x, xs, acc, u, c if i == j == 0 else T[idx], t, G, R, *pp)
                x = xs
            xs_rec.append(x)
        return x, rd_rec[0], fc_rec[0], (ca.vertcat(*xs_rec), ca.vertcat(*rd_rec), ca.vertcat(*fc_rec))

    return steps


def plant_steps(problem: Problem, dt: float, n_steps: int, contact: str = "switching", smoothing=None):
    """``steps(x, u, table, grid, rd=[j, a]) -> x_end`` (MX): the closed loop's ``n_steps`` RK4 steps of ``dt``."""
    steps = plant_block(problem, dt, n_steps, contact, smoothing, False)
    return lambda x, u, T, G, R: steps(x, u, T, G, R)[0]

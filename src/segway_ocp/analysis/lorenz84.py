"""Lorenz-84 and Lorenz-63 as CasADi Functions, a generic RK4 stepper, and the seed's Table 1.

The seed paper (Sozinando et al. 2025, Section 5 and Figs. 9-10) names its bifurcation parameters a, b, F, G,
the parameters of the classical Lorenz-84 model, but derives no reduction of the Segway equations to it. This
module therefore provides the textbook model itself, plus the seed's Table 1 formulas that map the Segway's
physical parameters to numbers called a, b, F, G (see :func:`table1_parameters` for why those numbers cannot be
the Lorenz-84 parameters of its Fig. 10).

Conventions
-----------
- Autonomous vector fields are ``casadi.Function`` objects with the state as first input ``x`` (a dense column),
  optionally parameters ``p`` as second input, and one output ``xdot`` of the same size as ``x``.
- Time is dimensionless for the Lorenz systems; elsewhere it is in seconds.
- Trajectories are arrays shaped (states, time), as everywhere in segway_ocp.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._casadi import rk4 as _rk4

__all__ = [
    "LORENZ84_CLASSICAL",
    "LORENZ63_CLASSICAL",
    "lorenz84",
    "lorenz63",
    "check_vector_field",
    "rk4_step",
    "simulate_autonomous",
    "Table1Parameters",
    "table1_parameters",
]

#: Classical Lorenz-84 parameters (a, b, F, G) = (0.25, 4, 8, 1) (Lorenz 1984), chaotic.
LORENZ84_CLASSICAL = (0.25, 4.0, 8.0, 1.0)
#: Classical Lorenz-63 parameters (sigma, rho, beta) = (10, 28, 8/3), chaotic.
LORENZ63_CLASSICAL = (10.0, 28.0, 8.0 / 3.0)


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def _check_count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_params(f: ca.Function, p) -> np.ndarray:
    """The values of ``f``'s parameter input ``p`` (required if and only if f has one) as a flat array."""
    if f.n_in() == 2:
        if p is None:
            raise ValueError(f"f has a parameter input {f.name_in(1)!r}: pass its values as p")
        p = np.asarray(p, dtype=float).reshape(-1)
        if p.size != f.numel_in(1):
            raise ValueError(f"p must have {f.numel_in(1)} elements, got {p.size}")
        return p
    if p is not None:
        raise ValueError("p was given but f has no parameter input")
    return np.zeros(0)


def _vector_field(name: str, names: tuple[str, ...], values, parametric: bool, rhs) -> ca.Function:
    """Build an SX Function ``name`` from ``rhs(x, p)`` with either fixed or symbolic parameters."""
    x = ca.SX.sym("x", 3)
    if parametric:
        p = ca.SX.sym("p", len(names))
        return ca.Function(name, [x, p], [rhs(x, [p[i] for i in range(len(names))])], ["x", "p"], ["xdot"])
    for n, v in zip(names, values):
        if not math.isfinite(float(v)):
            raise ValueError(f"{n} must be finite, got {v!r}")
    return ca.Function(name, [x], [rhs(x, [float(v) for v in values])], ["x"], ["xdot"])


def lorenz84(a: float = 0.25, b: float = 4.0, F: float = 8.0, G: float = 1.0, *,
             parametric: bool = False) -> ca.Function:
    """The classical Lorenz-84 model as a CasADi Function.

    Parameters
    ----------
    a, b, F, G : float
        Model parameters (dimensionless). Defaults are the classical chaotic values (0.25, 4, 8, 1).
        Ignored when ``parametric`` is True.
    parametric : bool, optional
        If False (default) the Function is ``lorenz84(x) -> xdot`` with the given values built in. If True it is
        ``lorenz84(x, p) -> xdot`` with ``p = [a, b, F, G]`` a symbolic input (4,), for parameter sweeps;
        :data:`LORENZ84_CLASSICAL` holds the default values to pass as ``p``.

    Returns
    -------
    casadi.Function
        Named "lorenz84", inputs ``x`` (3,) [and ``p`` (4,)], output ``xdot`` (3,).

    Notes
    -----
    .. math::

        \\dot x = -y^2 - z^2 - a x + a F, \\quad
        \\dot y = x y - b x z - y + G, \\quad
        \\dot z = b x y + x z - z .
    """

    def rhs(s, q):
        x, y, z = s[0], s[1], s[2]
        a_, b_, F_, G_ = q
        return ca.vertcat(-y**2 - z**2 - a_ * x + a_ * F_,
                          x * y - b_ * x * z - y + G_,
                          b_ * x * y + x * z - z)

    return _vector_field("lorenz84", ("a", "b", "F", "G"), (a, b, F, G), parametric, rhs)


def lorenz63(sigma: float = 10.0, rho: float = 28.0, beta: float = 8.0 / 3.0, *,
             parametric: bool = False) -> ca.Function:
    """The classical Lorenz-63 model as a CasADi Function.

    Parameters
    ----------
    sigma, rho, beta : float
        Model parameters (dimensionless); defaults are the classical chaotic values (10, 28, 8/3).
        Ignored when ``parametric`` is True.
    parametric : bool, optional
        If True the Function takes a second input ``p = [sigma, rho, beta]`` (3,).

    Returns
    -------
    casadi.Function
        Named "lorenz63", inputs ``x`` (3,) [and ``p`` (3,)], output ``xdot`` (3,).

    Notes
    -----
    .. math::

        \\dot x = \\sigma (y - x), \\quad \\dot y = x (\\rho - z) - y, \\quad \\dot z = x y - \\beta z .

    The divergence is constant, :math:`-(\\sigma + 1 + \\beta)`, so the Lyapunov exponents sum to it exactly.
    """

    def rhs(s, q):
        x, y, z = s[0], s[1], s[2]
        sg, rh, bt = q
        return ca.vertcat(sg * (y - x), x * (rh - z) - y, x * y - bt * z)

    return _vector_field("lorenz63", ("sigma", "rho", "beta"), (sigma, rho, beta), parametric, rhs)


def check_vector_field(f: ca.Function, n_in: tuple[int, ...] = (1, 2)) -> int:
    """Validate an autonomous vector field Function and return its state dimension.

    Parameters
    ----------
    f : casadi.Function
        ``f(x[, p]) -> xdot`` with ``x`` a dense column and ``xdot`` of the same size.
    n_in : tuple of int
        Allowed numbers of inputs.

    Returns
    -------
    int
        The state dimension ``n``.
    """
    if not isinstance(f, ca.Function):
        raise ValueError(f"f must be a casadi.Function, got {type(f).__name__}")
    if f.n_in() not in n_in:
        raise ValueError(f"f must have {' or '.join(map(str, n_in))} input(s) (x[, p]), got {f.n_in()}: "
                         f"{f.name_in()}")
    if f.n_out() != 1:
        raise ValueError(f"f must have exactly one output (xdot), got {f.n_out()}: {f.name_out()}")
    sp = f.sparsity_in(0)
    if not (sp.is_column() and sp.is_dense()):
        raise ValueError(f"f's first input {f.name_in(0)!r} must be a dense column vector, got {sp.dim()}")
    n = sp.size1()
    if f.numel_out(0) != n:
        raise ValueError(f"f's output {f.name_out(0)!r} must have {n} elements like its state, "
                         f"got {f.numel_out(0)}")
    return n


def _symbolic(f: ca.Function):
    """Return (f, SX or MX): the SX expansion of ``f`` when possible, else ``f`` with MX symbols."""
    if f.is_a("SXFunction"):
        return f, ca.SX
    try:
        return f.expand(), ca.SX
    except RuntimeError:
        # Functions with nodes that have no SX form (interpolants, nested solvers) stay MX.
        return f, ca.MX


def rk4_step(f: ca.Function, dt: float, *, n_sub: int = 1) -> ca.Function:
    """One classical RK4 step of an autonomous vector field, as a CasADi Function (``_casadi.rk4``).

    Parameters
    ----------
    f : casadi.Function
        ``f(x[, p]) -> xdot``; see :func:`check_vector_field`.
    dt : float
        Step length [time unit of f], > 0.
    n_sub : int, optional
        Number of RK4 sub-steps of length ``dt / n_sub`` taken inside the step (default 1).

    Returns
    -------
    casadi.Function
        "rk4": inputs ``x0`` (n,) [and ``p`` as in f], output ``xf`` (n,): the state after ``dt``. The names
        follow ``casadi.integrator`` so that the two are interchangeable.
    """
    n = check_vector_field(f)
    dt = _check_positive("dt", dt)
    n_sub = _check_count("n_sub", n_sub)
    g, Sym = _symbolic(f)
    # the project's one RK4 steps fields f(x, u, p); an autonomous field has no input u
    x = Sym.sym("x", n)
    u = Sym.sym("u", 0, 1)
    p = Sym.sym("p", f.sparsity_in(1) if f.n_in() == 2 else ca.Sparsity.dense(0, 1))
    field = ca.Function("field", [x, u, p], [g(x, p) if f.n_in() == 2 else g(x)])
    step = _rk4(field, dt / n_sub, n_sub, name="rk4_xup")
    x0 = Sym.sym("x0", n)
    extra = [Sym.sym(f.name_in(i), f.sparsity_in(i)) for i in range(1, f.n_in())]
    xf = step(x0, Sym(0, 1), extra[0] if extra else Sym(0, 1))
    names = ["x0"] + [f.name_in(i) for i in range(1, f.n_in())]
    return ca.Function("rk4", [x0, *extra], [xf], names, ["xf"])


def simulate_autonomous(f: ca.Function, x0, dt: float, n_steps: int, *, p=None) -> np.ndarray:
    """Integrate an autonomous vector field with fixed-step RK4 (one CasADi ``mapaccum``, no Python loop).

    Parameters
    ----------
    f : casadi.Function
        ``f(x) -> xdot`` or ``f(x, p) -> xdot``.
    x0 : array_like, shape (n,)
        Initial state.
    dt : float
        Step length [time unit of f], > 0.
    n_steps : int
        Number of steps, >= 1.
    p : array_like, optional
        Parameter vector, required if and only if f has a second input.

    Returns
    -------
    numpy.ndarray, shape (n, n_steps + 1)
        The states at t = 0, dt, ..., n_steps * dt (the first column is ``x0``).
    """
    n = check_vector_field(f)
    n_steps = _check_count("n_steps", n_steps)
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.size != n:
        raise ValueError(f"x0 must have {n} elements (the state size of f), got {x0.size}")
    p = _check_params(f, p)
    args = [x0, p] if f.n_in() == 2 else [x0]
    step = rk4_step(f, dt)
    traj = np.asarray(step.mapaccum("simulate", n_steps)(*args))
    return np.hstack([x0[:, None], traj.reshape(n, n_steps)])


@dataclass(frozen=True)
class Table1Parameters:
    """The seed's Table 1 numbers for given physical parameters, under one reading of its garbled formulas.

    Attributes
    ----------
    a : float
        "Gravity-damping index".
    b : float
        "Mass-damping coupling index".
    F : float
        "Control torque ratio".
    G : float
        "Normalized vertical excitation".
    reading : str
        The name of the reading ("dimensionless" or "literal").
    text : str
        The formulas used, in plain text, and their units.
    """

    a: float
    b: float
    F: float
    G: float
    reading: str
    text: str


_TABLE1_TEXT = {
    "dimensionless": (
        "a = (m + mw + Iw/r^2)/(2c) * sqrt(g/L); "
        "b = m/(2c) * sqrt(g/L) * (m + mw)/(m + mw + Iw/r^2); "
        "F = (tau_w - tau)/(m g L); "
        "G = (Fy + c*ydot_r + k*yr - m g)/(c * sqrt(g L)). "
        "All four are dimensionless (c in kg/s). Lost minus sign read between k*yr and m g."),
    "literal": (
        "a = (m + mw + Iw/r^2)/(2c * sqrt(g/L)); "
        "b = m/(2c * sqrt(g/L)) * (m + mw)/(m + mw + Iw/r^2); "
        "F = (tau_w - tau)/(m g L); "
        "G = (Fy + c*ydot_r + k*yr)/(m g) / (c * sqrt(g/L)). "
        "Numerator over everything that follows it; a and b then carry units s^2, G 1/kg."),
}


def table1_parameters(m: float, mw: float, Iw: float, r: float, L: float, c: float, g: float,
                      tau_w: float, tau: float, Fy: float, yr: float, ydot_r: float, k: float, *,
                      reading: str = "dimensionless") -> Table1Parameters:
    """Evaluate the seed's Table 1 ("bifurcation control parameters") from physical parameters.

    Parameters
    ----------
    m, mw : float
        Body mass and wheel mass [kg] (the seed gives 0.2 kg "each wheel"; SPEC section 7 uses 0.2 in total).
    Iw : float
        Wheel inertia about the axle [kg m^2].
    r, L : float
        Wheel radius and axle to body centre of mass [m].
    c, k : float
        Tyre damping [N s/m] and stiffness [N/m].
    g : float
        Gravitational acceleration [m/s^2].
    tau_w, tau : float
        Wheel motor torque and body torque [N m].
    Fy : float
        Vertical wheel-ground force [N].
    yr, ydot_r : float
        Road height [m] and its rate seen by the wheel [m/s].
    reading : {"dimensionless", "literal"}, optional
        Which reading of the garbled formulas to use (see Notes).

    Returns
    -------
    Table1Parameters
        ``a, b, F, G``, the reading's name and a text with the formulas.

    Notes
    -----
    The extracted text of Table 1 lost fraction bars, square roots and minus signs ("a = m + m w + I w r 2 2 c g
    L", "b = m 2 c g L m + m w m + m w + I w r 2", "F = τ w τ m g L", "G = 1 c g L F y + c y ˙ r + k y r m g").
    Both readings keep the order of the symbols; they differ in whether √(g/L) multiplies (``"dimensionless"``,
    every quantity dimensionless) or divides (``"literal"``, numerator over all that follows); the formulas are
    in ``Table1Parameters.text``. With the seed's parameters: dimensionless a = 222.3, b = 185.3; literal
    a = 22.66, b = 18.89 (SPEC section 7). With Fy = yr = ydot_r = 0 the dimensionless G is -m g/(c √(gL)) =
    -375.8 and the literal G is 0. All lie far outside the seed's Fig. 10 ranges (a 8-40, b 0.5-3, F 1-1.5,
    G -2.8-2.8), so Fig. 10 cannot be a sweep of Table 1 around the seed's vehicle. F is read as the seed writes
    the θ torque (τw − τ); segway_ocp's own sign is τ − τw (SPEC §2).
    """
    _check_table1_inputs(dict(m=m, mw=mw, Iw=Iw, r=r, L=L, c=c, g=g, k=k),
                         dict(tau_w=tau_w, tau=tau, Fy=Fy, yr=yr, ydot_r=ydot_r), reading)
    M = m + mw + Iw / r**2          # total translational inertia [kg]
    w = math.sqrt(g / L)            # pendulum frequency scale [1/s]
    F = (tau_w - tau) / (m * g * L)
    excitation = Fy + c * ydot_r + k * yr   # vertical force at the contact [N]
    if reading == "dimensionless":
        a = M / (2 * c) * w
        b = m / (2 * c) * w * (m + mw) / M
        G = (excitation - m * g) / (c * math.sqrt(g * L))
    else:
        a = M / (2 * c * w)
        b = m / (2 * c * w) * (m + mw) / M
        G = excitation / (m * g) / (c * w)
    return Table1Parameters(a=a, b=b, F=F, G=G, reading=reading, text=_TABLE1_TEXT[reading])


def _check_table1_inputs(physical: dict, forcing: dict, reading: str) -> None:
    for name in ("m", "r", "L", "c", "g"):
        _check_positive(name, physical[name])
    for name in ("mw", "Iw", "k"):
        v = float(physical[name])
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"{name} must be a finite number >= 0, got {physical[name]!r}")
    for name, v in forcing.items():
        if not math.isfinite(float(v)):
            raise ValueError(f"{name} must be finite, got {v!r}")
    if reading not in _TABLE1_TEXT:
        raise ValueError(f"reading must be one of {sorted(_TABLE1_TEXT)}, got {reading!r}")

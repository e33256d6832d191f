"""Linearisation about the upright operating point, natural frequencies and critical speeds.

Conventions (SPEC section 1): state ``x = [x, y, theta, xdot, ydot, thetadot]``, input ``u = [tau, tau_w]``,
road input ``[yr, yr']``. Speeds are m/s in the library, km/h on the command line.

Operating point
---------------
Upright on a flat road, at rest or moving at a constant speed v: ``x_op = [0, 0, 0, v, 0, 0]``, ``u_op = 0``,
``road_op = [0, 0]``. The forward position x is a moving coordinate: nothing in the model depends on x itself
(the road enters as an input), so the column of A for x is zero and A, B do not depend on v. Only the road
matrix E does: the tyre compression rate is ``yr' xdot - ydot``, so the slope column carries ``c v``.
With ``[contact] road_force = "gradient"`` (SPEC 2a) the slope column also carries the force -k d0 yr' on x
(and through the mass matrix on theta); the second-order form uses the same law as ``model.ode``.
At the point the tyre is compressed by d0 > 0 and pushes with k d0 > 0, so the switching contact law is active
and smooth there; its exact Jacobian is the Kelvin-Voigt branch.

Linear model
------------
``A = df/dx``, ``B = df/du``, ``E = df/droad`` by ``casadi.jacobian`` on the same expression as ``model.ode``
(exact; no finite differences). In second-order form (the seed's Eq. 22)::

    M q'' + C q' + K q = B_q u + E_q [yr, yr']

with M the mass matrix of ``model.mechanics`` at the point, and K = -d rhs/dq, C = -d rhs/dq' the Jacobians of
the generalised forces (``rhs`` of M q'' = rhs); the term (dM/dq) q''_op vanishes because q''_op = 0.
At upright, K = diag(0, k, -m g L) and C = diag(0, c, 0): the vertical (y) motion decouples from x and theta,
and y, y' are *not controllable* (the coupling -m L sin(theta) vanishes at theta = 0). The pair (A, B) is still
stabilisable when c > 0, since the vertical mode is damped.

Natural frequencies and critical speeds
---------------------------------------
det(K - w^2 M) = 0 (the seed's Eq. 23) is solved as the generalised eigenproblem ``scipy.linalg.eig(K, M)``.
A mode with w^2 < 0 is unstable (|w| is its growth rate [1/s]); w^2 ~ 0 is the rigid-body (rolling) mode.
Each mode is named by the coordinate holding most of its kinetic energy (phi_i (M phi)_i / phi' M phi).
The seed's critical speed (Eq. 24) is ``v_cri = |w| / (2 pi n0)`` with n0 = 0.1 cycles/m; the ISO 8608 band
n_min <= n <= n_max excites the temporal frequency f = |w| / (2 pi) at speeds f / n_max <= v <= f / n_min.
Closed-loop modes use |lambda| of the closed-loop eigenvalues as w.

The seed's critical speed 19.165 m/s does not follow from its model: with the seed's numbers
sqrt(k / Iw) / (2 pi) = 19.165, a frequency in Hz (SPEC section 7). Our model gives v_cri = 0.72 m/s for the
vertical mode and 12.68 m/s for |w| of the unstable pitch mode of the ``paper`` problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from ..model import CONTACT_MODES, SLIP_STATE_NAMES, mechanics, n_state, ode, params
from ..problem import Problem

__all__ = ["Linearization", "Mode", "linearize", "natural_modes", "closed_loop_modes", "critical_speed",
           "excitation_band", "seed_claim", "controllability", "report", "markdown", "SEED_CRITICAL_SPEED",
           "COORDINATES"]

COORDINATES = ("x", "y", "theta", "phi")  # the generalised coordinates (phi, the wheel angle, with slip only)
SEED_CRITICAL_SPEED = 19.165  # the seed's Fig. 8b critical velocity [m/s]
_SEED_K, _SEED_IW = 0.29, 0.02e-3  # the seed's tyre stiffness [N/m] and wheel inertia [kg m^2] (Section 6)
_RIGID_TOL = 1e-9  # |w^2| below this fraction of the largest |w^2| counts as a rigid-body mode [-]


# ----------------------------------------------------------------------------------------------------------------
# modes and critical speeds

def critical_speed(omega: float, n0: float = 0.1) -> float:
    """The seed's Eq. 24: v_cri = |omega| / (2 pi n0) [m/s] for omega [rad/s] and n0 [cycles/m]."""
    return abs(omega) / (2 * math.pi * n0)


def excitation_band(omega: float, n_min: float = 0.011, n_max: float = 2.83) -> tuple[float, float]:
    """Speeds [m/s] at which road wavenumbers in [n_min, n_max] cycles/m excite f = |omega| / (2 pi).

    A wavenumber n seen at speed v is the temporal frequency f = n v, so f is excited for
    f / n_max <= v <= f / n_min.
    """
    f = abs(omega) / (2 * math.pi)
    return (f / n_max, f / n_min)


@dataclass(frozen=True)
class Mode:
    """One mode: a generalised eigenpair of (K, M) or a closed-loop eigenvalue.

    Attributes
    ----------
    label : str
        Dominant coordinate ``x``, ``y`` or ``theta``, by kinetic-energy share; a closed-loop mode whose second
        coordinate holds at least a quarter of it is named by both (``x+theta``).
    kind : {"unstable", "rigid", "oscillatory", "stable", "real"}
        Open loop: w^2 < 0, w^2 ~ 0 or w^2 > 0. Closed loop: ``oscillatory`` (complex pair) or ``real``.
    omega : float
        |w| [rad/s] (open loop: sqrt(|w^2|); closed loop: |lambda|).
    omega2 : float or None
        w^2 [rad^2/s^2] (open loop only).
    eigenvalue : complex or None
        Closed-loop eigenvalue [1/s] (closed loop only; of a conjugate pair the one with Im >= 0).
    zeta : float or None
        Damping ratio -Re(lambda) / |lambda| (closed loop only).
    f_hz : float
        omega / (2 pi) [Hz].
    v_cri : float
        The seed's critical speed |omega| / (2 pi n0) [m/s].
    v_band : (float, float)
        Speeds [m/s] over which the ISO 8608 band excites f_hz.
    vector : tuple
        Mode shape (q for open loop, normalised to a largest entry of 1).
    """

    label: str
    kind: str
    omega: float
    f_hz: float
    v_cri: float
    v_band: tuple[float, float]
    omega2: float | None = None
    eigenvalue: complex | None = None
    zeta: float | None = None
    vector: tuple = ()

    def as_dict(self) -> dict:
        """JSON-ready fields (complex as [re, im]; speeds also in km/h)."""
        d = {"label": self.label, "kind": self.kind, "omega_rad_s": self.omega, "f_hz": self.f_hz,
             "v_cri_m_s": self.v_cri, "v_cri_kmh": 3.6 * self.v_cri,
             "v_band_m_s": list(self.v_band), "v_band_kmh": [3.6 * v for v in self.v_band]}
        if self.omega2 is not None:
            d["omega2"] = self.omega2
        if self.eigenvalue is not None:
            d["eigenvalue"] = [self.eigenvalue.real, self.eigenvalue.imag]
            d["zeta"] = self.zeta
        return d


def natural_modes(M: np.ndarray, K: np.ndarray, *, n0: float = 0.1, n_min: float = 0.011,
                  n_max: float = 2.83) -> tuple[Mode, ...]:
    """Modes of det(K - w^2 M) = 0 (the seed's Eq. 23), sorted by w^2.

    Parameters
    ----------
    M, K : (3, 3) arrays
        Mass [kg, kg m, kg m^2] and stiffness matrices at the operating point.
    n0, n_min, n_max : float
        Reference wavenumber and ISO 8608 band [cycles/m].
    """
    w2, vec = scipy.linalg.eig(K, M)
    w2 = np.real_if_close(w2, tol=1e6)
    if np.iscomplexobj(w2):
        raise ValueError("det(K - w^2 M) = 0 has complex roots; K and M are not a conservative pair")
    w2 = w2.astype(float)
    vec = np.real(vec)
    scale = max(1.0, float(np.max(np.abs(w2))))
    modes = []
    for i in np.argsort(w2):
        phi = vec[:, i] / vec[np.argmax(np.abs(vec[:, i])), i]
        Mphi = M @ phi
        share = phi * Mphi / (phi @ Mphi)
        om2 = float(w2[i])
        if abs(om2) <= _RIGID_TOL * scale:
            kind, om2 = "rigid", 0.0
        else:
            kind = "unstable" if om2 < 0 else "oscillatory"
        om = math.sqrt(abs(om2))
        modes.append(Mode(label=COORDINATES[int(np.argmax(share))], kind=kind, omega=om, omega2=om2,
                          f_hz=om / (2 * math.pi), v_cri=critical_speed(om, n0),
                          v_band=excitation_band(om, n_min, n_max), vector=tuple(float(v) for v in phi)))
    return tuple(modes)


def closed_loop_modes(eigenvalues, *, n0: float = 0.1, n_min: float = 0.011, n_max: float = 2.83,
                      vectors: np.ndarray | None = None, M: np.ndarray | None = None) -> tuple[Mode, ...]:
    """Closed-loop modes from eigenvalues [1/s], |lambda| as w; each conjugate pair once, slowest first.

    With the eigenvectors (6 or 7, n) each mode is named by the coordinate of q = vector[:3] (slip: and the wheel
    angle omega / lambda) holding most of its
    kinetic energy Re(conj(q_i) (M q)_i) (M given), or by the largest |q_i| (M not given).
    """
    lam = np.asarray(eigenvalues, dtype=complex).ravel()
    keep = [i for i in range(lam.size) if lam[i].imag >= 0 or not np.any(np.isclose(lam, lam[i].conjugate()))]
    modes = []
    for i in sorted(keep, key=lambda j: abs(lam[j])):
        z = complex(lam[i])
        om = abs(z)
        label = ""
        if vectors is not None:
            qv = vectors[:3, i]
            if vectors.shape[0] == 7:  # slip: the wheel angle's part from its rate (phi = omega / lambda)
                qv = np.r_[qv, vectors[6, i] / z if z != 0 else 0.0]
            weight = np.abs(qv) if M is None else np.real(np.conj(qv) * (M @ qv))
            share = weight / max(float(np.sum(weight)), 1e-300)
            order = np.argsort(-share)
            # a mode with a second coordinate holding a quarter of the weight is named by both
            label = "+".join(COORDINATES[j] for j in order[:2] if share[j] >= 0.25) or COORDINATES[order[0]]
        modes.append(Mode(label=label, kind="oscillatory" if abs(z.imag) > 1e-12 * max(1.0, om) else "real",
                          omega=om, f_hz=om / (2 * math.pi), v_cri=critical_speed(om, n0),
                          v_band=excitation_band(om, n_min, n_max), eigenvalue=z,
                          zeta=(-z.real / om) if om > 0 else None))
    return tuple(modes)


def seed_claim(problem: Problem) -> dict:
    """The seed's critical speed beside sqrt(k / Iw) / (2 pi) for the seed's and this problem's numbers."""
    v = problem.vehicle
    return {"seed_v_cri_m_s": SEED_CRITICAL_SPEED,
            "seed_sqrt_k_over_Iw_over_2pi_hz": math.sqrt(_SEED_K / _SEED_IW) / (2 * math.pi),
            "sqrt_k_over_Iw_over_2pi_hz": math.sqrt(v.k / v.Iw) / (2 * math.pi),
            "note": "the seed's 19.165 m/s does not follow from its model; it equals sqrt(k/Iw)/(2 pi) = 19.165 "
                    "for the seed's numbers, a frequency in Hz, not a speed"}


# ----------------------------------------------------------------------------------------------------------------
# linearisation

@dataclass(frozen=True, eq=False)
class Linearization:
    """The linear model about an upright operating point.

    Attributes
    ----------
    A : (6, 6), B : (6, 2), E : (6, 2)
        xdot ~ A (x - x_op) + B (u - u_op) + E road, road = [yr, yr'] (flat at the point).
    M, C, K : (3, 3)
        Mass, damping and stiffness matrices of q = [x, y, theta] at the point (the seed's Eq. 22).
    B_q, E_q : (3, 2)
        Generalised-force input matrices: M q'' + C q' + K q = B_q u + E_q road.
    eigenvalues : (6,) complex
        Eigenvalues of A [1/s], sorted by real part.
    controllable : bool
        rank [B, AB, ..., A^5 B] == 6 (False at upright: y, y' are not controllable).
    controllable_rank : int
    uncontrollable_states : tuple of str
        States with a component in the uncontrollable subspace.
    stabilizable : bool
        PBH rank test at every eigenvalue with Re >= 0.
    modes : tuple of Mode
        Natural modes of (K, M) with critical speeds (module notes).
    x_op, u_op, road_op : arrays
        The operating point.
    speed : float
        Forward speed of the point [m/s].
    contact : str
        Tyre law linearised.
    residual : float
        |f(x_op, u_op, road_op) - [v, 0, 0, 0, 0, 0]|_inf: zero at an equilibrium of the moving frame [SI].
    band : (n0, n_min, n_max)
        Wavenumbers used for the critical speeds [cycles/m].
    problem_name : str
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    B_q: np.ndarray
    E_q: np.ndarray
    eigenvalues: np.ndarray
    controllable: bool
    controllable_rank: int
    uncontrollable_states: tuple
    stabilizable: bool
    modes: tuple
    x_op: np.ndarray
    u_op: np.ndarray
    road_op: np.ndarray
    speed: float
    contact: str
    residual: float
    band: tuple = (0.1, 0.011, 2.83)
    problem_name: str = ""
    meta: dict = field(default_factory=dict)

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretisation over ``dt`` [s]: (Ad, Bd, Ed).

        ``expm([[A, B, E], [0, 0, 0]] dt) = [[Ad, Bd, Ed], [0, I, 0; 0, 0, I]]``, i.e. Ad = e^{A dt} and
        Bd = int_0^dt e^{A s} ds B (inputs and road held over the sample).
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is not allowed; expected a finite number > 0 [s]")
        n, m, r = self.A.shape[0], self.B.shape[1], self.E.shape[1]
        big = np.zeros((n + m + r, n + m + r))
        big[:n, :n] = self.A
        big[:n, n:n + m] = self.B
        big[:n, n + m:] = self.E
        ex = scipy.linalg.expm(big * dt)
        return ex[:n, :n], ex[:n, n:n + m], ex[:n, n + m:]

    @property
    def controllable_indices(self) -> tuple[int, ...]:
        """State indices outside ``uncontrollable_states``."""
        return tuple(i for i, s in enumerate(SLIP_STATE_NAMES[:self.A.shape[0]]) if s not in self.uncontrollable_states)


def controllability(A: np.ndarray, B: np.ndarray, *, discrete: bool = False) -> tuple[int, tuple[int, ...], bool]:
    """Controllability rank, uncontrollable state indices and stabilisability of any pair (A, B).

    Parameters
    ----------
    A : (n, n) array
        State matrix ([1/s] when continuous, dimensionless when discrete).
    B : (n, m) array
        Input matrix.
    discrete : bool
        Stabilisability in the discrete sense (|z| < 1) instead of Re s < 0.

    Returns
    -------
    rank : int
        Rank of [B, AB, ..., A^(n-1) B] (blocks scaled to unit norm, so the units of time do not matter).
    uncontrollable : tuple of int
        States with a component in the uncontrollable subspace.
    stabilizable : bool
        PBH rank test at every eigenvalue on or outside the stability boundary.
    """
    n = A.shape[0]
    blocks = [B]
    for _ in range(n - 1):
        blocks.append(A @ blocks[-1])
    Wc = np.hstack([b / max(np.linalg.norm(b), 1e-300) for b in blocks])
    U, s, _ = np.linalg.svd(Wc)
    tol = max(Wc.shape) * np.finfo(float).eps * s[0] * 1e3
    rank = int(np.sum(s > tol))
    weight = np.sum(U[:, rank:] ** 2, axis=1)  # share of each state in the uncontrollable directions
    unc = tuple(i for i in range(n) if weight[i] > 1e-8)
    stab = True
    for lam in np.linalg.eigvals(A):
        if (abs(lam) >= 1 - 1e-12) if discrete else (lam.real >= -1e-12):
            sv = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
            if sv[-1] <= 1e-9 * max(1.0, sv[0]):
                stab = False
    return rank, unc, stab


def _controllability(A: np.ndarray, B: np.ndarray) -> tuple[int, tuple[str, ...], bool]:
    rank, unc, stab = controllability(A, B)
    return rank, tuple(SLIP_STATE_NAMES[i] for i in unc), stab


def linearize(problem: Problem, speed: float = 0.0, *, contact: str = "switching") -> Linearization:
    """Exact linearisation of ``model.ode`` about upright, moving at ``speed`` on a flat road.

    Parameters
    ----------
    problem : Problem
    speed : float
        Forward speed of the operating point [m/s] (0: at rest).
    contact : {"switching", "smooth"}
        Tyre law (at the point the switching law is in its smooth Kelvin-Voigt branch).

    Returns
    -------
    Linearization
        A, B, E, M, C, K, eigenvalues, controllability and natural modes (see the class).
    """
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact = {contact!r} is not allowed; expected one of {', '.join(CONTACT_MODES)}")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed)):
        raise ValueError(f"speed = {speed!r} is not allowed; expected a finite number [m/s]")
    nx = n_state(problem)  # 6, or 7 with slip (the wheel angle phi a fourth, cyclic coordinate)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", 2)
    rd = ca.SX.sym("road", 2)
    f = ode(problem, contact)(x, u, rd)
    pv = params(problem)
    psym = ca.SX.sym("p", pv.size)
    mech = mechanics(x, u, rd, psym, contact=contact, road_force=problem.contact.road_force)
    q, qd = x[:3], x[3:]
    # nothing depends on phi: its stiffness column is zero
    K_q = ca.horzcat(-ca.jacobian(mech["rhs"], q), ca.SX(nx - 3, nx - 6))
    outs = [f, ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(f, rd), mech["M"],
            K_q, -ca.jacobian(mech["rhs"], qd), ca.jacobian(mech["rhs"], u),
            ca.jacobian(mech["rhs"], rd)]
    outs = [ca.substitute(o, psym, pv) for o in outs]
    fn = ca.Function("linearize", [x, u, rd], outs)
    x_op = np.array([0.0, 0.0, 0.0, float(speed), 0.0, 0.0, float(speed) / problem.vehicle.r][:nx])
    u_op = np.zeros(2)
    road_op = np.zeros(2)
    f0, A, B, E, M, K, C, Bq, Eq = (np.array(v, dtype=float) for v in fn(x_op, u_op, road_op))
    xdot_op = np.zeros(nx)
    xdot_op[0] = float(speed)  # the frame moves; nothing else changes
    rank, unc, stab = _controllability(A, B)
    eig = np.linalg.eigvals(A)
    eig = eig[np.lexsort((eig.imag, eig.real))]
    rs = problem.road
    modes = natural_modes(M, K, n0=rs.n0, n_min=rs.n_min, n_max=rs.n_max)
    return Linearization(A=A, B=B, E=E, M=M, C=C, K=K, B_q=Bq, E_q=Eq, eigenvalues=eig,
                         controllable=rank == A.shape[0], controllable_rank=rank, uncontrollable_states=unc,
                         stabilizable=stab, modes=modes, x_op=x_op, u_op=u_op, road_op=road_op,
                         speed=float(speed), contact=contact, residual=float(np.max(np.abs(f0.ravel() - xdot_op))),
                         band=(rs.n0, rs.n_min, rs.n_max), problem_name=problem.name)


# ----------------------------------------------------------------------------------------------------------------
# report

def _c(z: complex) -> str:
    z = complex(z) + 0.0  # no "-0"
    if abs(z.imag) < 1e-12 * max(1.0, abs(z)):
        return f"{z.real + 0.0:.6g}"
    return f"{z.real:.6g} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.6g}j"


def _mode_rows(modes) -> list[str]:
    rows = ["| mode | kind | w [rad/s] | f [Hz] | v_cri [m/s] | v_cri [km/h] | ISO band excites at [km/h] |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for md in modes:
        lo, hi = md.v_band
        label = md.label if md.eigenvalue is None else f"{md.label} ({_c(md.eigenvalue)})"
        kind = md.kind if md.zeta is None else f"{md.kind}, zeta {md.zeta:.3g}"
        rows.append(f"| {label} | {kind} | {md.omega:.5g} | {md.f_hz:.5g} | {md.v_cri:.5g} | {3.6 * md.v_cri:.5g} "
                    f"| {3.6 * lo:.4g} - {3.6 * hi:.4g} |")
    return rows


def report(problem: Problem, lin: Linearization, design=None) -> dict:
    """The linear analysis as a JSON-ready dict (eigenvalues, modes, critical speeds, seed claim)."""
    claim = seed_claim(problem)
    rec = {"problem": problem.name, "speed_kmh": 3.6 * lin.speed, "contact": lin.contact,
           "eigenvalues": [[z.real, z.imag] for z in lin.eigenvalues],
           "controllable": lin.controllable, "controllable_rank": lin.controllable_rank,
           "uncontrollable_states": list(lin.uncontrollable_states), "stabilizable": lin.stabilizable,
           "M": lin.M.tolist(), "C": lin.C.tolist(), "K": lin.K.tolist(),
           "modes": [md.as_dict() for md in lin.modes], **claim,
           "our_v_cri_m_s": {md.label: md.v_cri for md in lin.modes if md.kind != "rigid"}}
    if design is not None:
        rec["lqr_K"] = design.K.tolist()
        rec["closed_loop_eigenvalues"] = [[z.real, z.imag] for z in design.closed_loop_eigenvalues]
        rec["closed_loop_modes"] = [md.as_dict() for md in design.modes]
    return rec


def markdown(problem: Problem, lin: Linearization, design=None) -> str:
    """results/linear/<problem>.md: the tables of ``main``."""
    claim = seed_claim(problem)
    pitch = [md for md in lin.modes if md.label == "theta"]
    vert = [md for md in lin.modes if md.label == "y"]
    n = lin.A.shape[0]
    slip = n == 7
    x_op = "[0, 0, 0, v, 0, 0, v / r]" if slip else "[0, 0, 0, v, 0, 0]"
    speed_note = ("With slip A depends on v (the friction's stiffness C_kappa F_c / max(|v|, v_low)): the slip "
                  "mode is fastest at rest." if slip else "A and B do not depend on v; only E does.")
    lines = [f"# Linear analysis: problem `{problem.name}`", "",
             f"Upright operating point x_op = {x_op}, v = {lin.speed:.4g} m/s "
             f"({3.6 * lin.speed:.4g} km/h), u_op = 0, flat road, {lin.contact} contact "
             f"(equilibrium residual {lin.residual:.2g}). {speed_note}", "",
             "## Eigenvalues of A [1/s]", "",
             ", ".join(_c(z) for z in lin.eigenvalues), "",
             f"Controllability rank {lin.controllable_rank} of {n}; uncontrollable: "
             f"{', '.join(lin.uncontrollable_states) or 'none'} (the y-theta coupling vanishes at theta = 0); "
             f"stabilisable: {'yes' if lin.stabilizable else 'no'}.", "",
             "## Natural modes, det(K - w^2 M) = 0, and critical speeds v_cri = |w| / (2 pi n0), "
             f"n0 = {lin.band[0]:g} cycles/m", "",
             *_mode_rows(lin.modes), "",
             f"ISO band excitation: speeds at which wavenumbers {lin.band[1]:g}-{lin.band[2]:g} cycles/m hit "
             "the mode's frequency.", ""]
    if design is not None:
        lines += [f"## Closed loop (LQR, {problem.name}.toml weights), |lambda| as w", "",
                  *_mode_rows(design.modes), ""]
    lines += ["## The seed's critical speed", "",
              f"The seed claims v_cri = {claim['seed_v_cri_m_s']:g} m/s (its Fig. 8b). This does not follow from "
              f"its model: with the seed's numbers sqrt(k/Iw)/(2 pi) = {claim['seed_sqrt_k_over_Iw_over_2pi_hz']:.5g}"
              f", a frequency in Hz, not a speed (for this problem's numbers it is "
              f"{claim['sqrt_k_over_Iw_over_2pi_hz']:.5g} Hz). Our model gives "
              + ", ".join(f"{md.v_cri:.4g} m/s ({md.label}, {md.kind})" for md in pitch + vert) + ".", ""]
    return "\n".join(lines)


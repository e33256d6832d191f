"""LDL^T of a symmetric positive definite CasADi SX matrix without pivoting (the model's mass matrix solve)."""

from __future__ import annotations

import casadi as ca

__all__ = ["spd_solve"]


def _ldl(M):
    """LDL^T factors of a symmetric positive definite SX matrix, no pivoting: (L rows, reciprocals of D).

    Written over the entries so that CasADi's simplification drops the structural zeros of M (e.g. the zero
    x-y coupling of the mass matrix) from the factor.
    """
    n = M.shape[0]
    L = [[None] * n for _ in range(n)]
    D, dinv = [None] * n, [None] * n
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j], dinv[j] = d, 1 / d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * D[k]
            L[i][j] = s * dinv[j]
    return L, dinv


def _ldl_solve(factors, B):
    """X with M X = B from ``_ldl`` factors of M (B: SX, n x m)."""
    L, dinv = factors
    n = len(dinv)
    cols = []
    for c in range(B.shape[1]):
        y = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s
        xs = [None] * n
        for i in reversed(range(n)):
            s = y[i] * dinv[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * xs[k]
            xs[i] = s
        cols.append(ca.vertcat(*xs))
    return ca.horzcat(*cols)


def spd_solve(M, B):
    """X with M X = B for a symmetric positive definite M (SX, n x n) by LDL^T without pivoting.

    Parameters
    ----------
    M : casadi.SX
        Symmetric positive definite (n, n) matrix (e.g. the mass matrix; only its lower triangle is read).
    B : casadi.SX
        Right-hand sides (n, m).

    Returns
    -------
    casadi.SX
        X (n, m). Fewer instructions than ``casadi.solve`` (one factorisation shared by all columns, structural
        zeros of M skipped); no pivoting is needed for an SPD matrix.
    """
    return _ldl_solve(_ldl(M), B)

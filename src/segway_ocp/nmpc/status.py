"""Status enums of the NMPC: one solve, and where a sample's input came from."""

from __future__ import annotations

import enum

__all__ = ["SolveStatus", "Fallback"]


class SolveStatus(enum.IntEnum):
    """Outcome of one NMPC solve (the ``status`` output of the solve Function is this code)."""

    SUCCESS = 0
    MAX_ITER = 1
    QP_NOT_CONVERGED = 2
    NONFINITE = 3
    IPOPT_FAILED = 4
    RAISED = 5
    INJECTED = 6
    IPOPT_ACCEPTABLE = 7

    @property
    def message(self) -> str:
        """What the status means, one line."""
        return _SOLVE_MESSAGES[self]

    @property
    def ok(self) -> bool:
        """True for SUCCESS."""
        return self is SolveStatus.SUCCESS


_SOLVE_MESSAGES = {
    SolveStatus.SUCCESS: "solved: the QP's KKT residual below its tolerance (and, in converged mode, the SQP step)",
    SolveStatus.MAX_ITER: ("not converged: the iteration cap was reached (the SQP's max_iter before its step fell "
                           "below tol, or IPOPT's max_iter)"),
    SolveStatus.QP_NOT_CONVERGED: ("not converged: the QP's KKT residual stayed above its tolerance (active-set "
                                   "iterations and the interior-point fallback both at their caps)"),
    SolveStatus.NONFINITE: "failed: a non-finite value in the plan",
    SolveStatus.IPOPT_FAILED: "failed: IPOPT did not return Solve_Succeeded (its return status is in the result)",
    SolveStatus.RAISED: "failed: the solver raised an exception",
    SolveStatus.INJECTED: "failed: a fault injected by the caller",
    SolveStatus.IPOPT_ACCEPTABLE: ("not converged: IPOPT stopped at its acceptable level "
                                   "(Solved_To_Acceptable_Level), not at its tolerance"),
}


class Fallback(enum.IntEnum):
    """Where the input of a closed-loop sample came from."""

    NONE = 0
    PLAN = 1
    LQR = 2

    @property
    def message(self) -> str:
        """Where the input came from, one line."""
        return {Fallback.NONE: "the NMPC solve", Fallback.PLAN: "the previous plan, shifted (replayed)",
                Fallback.LQR: "the DLQR fallback"}[self]

"""Design an LQR for the transporter, check it, and export it as standalone C.

    python examples/design_lqr.py [OUT_DIR]

Prints the gain, the closed-loop eigenvalues and the Riccati residual, then writes the gain and its closed loop
as C into OUT_DIR/lqr_c (build it with ``make -C OUT_DIR/lqr_c``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from segway_ocp import load_problem
from segway_ocp.export import export_lqr
from segway_ocp.lqr import design_lqr


def main(out_dir="results/examples", quick: bool = False) -> dict:
    problem = load_problem("transporter")
    speed = 20 / 3.6  # design speed [m/s]
    design = design_lqr(problem, speed)
    print("K [N m per SI state unit] =\n", np.array2string(design.K, precision=3))
    print("closed-loop eigenvalues [1/s]:", np.array2string(design.closed_loop_eigenvalues, precision=3))
    print(f"Riccati residual: {design.riccati_residual:.2e}; stable: "
          f"{bool(np.all(design.closed_loop_eigenvalues.real < 0))}")
    c_dir = export_lqr(problem, speed, Path(out_dir) / "lqr_c", dt=1e-3, design=design)
    print(f"C export: {c_dir} (make -C {c_dir})")
    return {"design": design, "c_dir": c_dir}


if __name__ == "__main__":
    main(*sys.argv[1:2])

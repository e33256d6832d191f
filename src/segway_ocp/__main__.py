"""``python -m segway_ocp``: list the jobs."""

import sys

JOBS = ("simulate", "linear", "lqr", "nmpc", "paper", "stability")

if __name__ == "__main__":
    print("segway_ocp jobs: " + ", ".join(f"python -m segway_ocp.{j}" for j in JOBS))
    sys.exit(0)

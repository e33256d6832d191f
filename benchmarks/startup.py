"""How long a job takes to answer: ``--help``, a bad flag, and the first line of output of a short run.

Each is a fresh ``python -m segway_ocp.<job>`` process (as a user starts it), timed from the start to its exit
(``--help``, a bad flag) or to the first line it prints on stdout or stderr (a run). The median of ``--repeat``
runs is printed with the machine's load average, so numbers from a busy machine are seen as such. Issue 24's goal
(a quiet machine): ``--help`` and a bad flag under 1 s, a job's first line under 2 s.

    python benchmarks/startup.py [--jobs simulate,stability] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

JOBS = ("simulate", "linear", "lqr", "nmpc", "paper", "stability")
# a short run of each job, for the time to its first line (its work is not timed)
RUNS = {"simulate": ["--duration", "0.2", "--speed", "10"], "linear": ["--speed", "10"],
        "lqr": ["--duration", "0.2", "--speed", "10"], "nmpc": ["--duration", "0.2", "--horizon", "10"],
        "paper": ["--quick"], "stability": ["--controller", "pd", "--classes", "A", "--speeds", "10", "--seeds", "1",
                                            "--duration", "1.5", "--settle", "0.2"]}


def _exit_time(cmd) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def _first_line_time(cmd) -> float:
    """Seconds from the start to the first line on stdout or stderr (the process is then stopped)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        p.stdout.readline()
        return time.perf_counter() - t0
    finally:
        p.kill()
        p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default=",".join(JOBS), help=f"comma-separated jobs (default {','.join(JOBS)})")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement, the median is printed (default 3)")
    args = ap.parse_args(argv)
    jobs = [j for j in args.jobs.split(",") if j]
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC, load average {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}, {os.cpu_count()} cores, median of {args.repeat}")
    print(f"  {'job':<10} {'--help [s]':>11} {'bad flag [s]':>13} {'first line [s]':>15}")
    with tempfile.TemporaryDirectory() as out:
        for job in jobs:
            base = [sys.executable, "-m", f"segway_ocp.{job}"]
            helps = [_exit_time(base + ["--help"]) for _ in range(args.repeat)]
            bad = [_exit_time(base + ["--frobnicate"]) for _ in range(args.repeat)]
            first = [_first_line_time(base + RUNS[job] + ["--out", out]) for _ in range(args.repeat)]
            print(f"  {job:<10} {statistics.median(helps):11.2f} {statistics.median(bad):13.2f} "
                  f"{statistics.median(first):15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

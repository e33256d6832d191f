"""Dask clusters for the stability sweeps: a LocalCluster of single-threaded worker processes, or a scheduler by
address. The sweep itself (``analysis.stability.run_sweep``) takes the Client."""

from __future__ import annotations

from .._casadi import usable_cores

__all__ = ["WORKER_ENVIRON", "local_client", "connect"]


#: environment of the worker processes: Dask's defaults less MALLOC_TRIM_THRESHOLD_. Setting that variable (Dask
#: sets 65536) turns off glibc's dynamic mmap threshold, so every large temporary array is mapped and unmapped
#: anew: measured here, a batch task runs 35 % slower with it.
WORKER_ENVIRON = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}
#: run in every local worker process at its start (a Dask preload given as script text): a terminal's Ctrl-C
#: reaches the whole process group; the client alone handles it (cancels, closes the cluster), so the workers
#: ignore SIGINT instead of each printing a KeyboardInterrupt traceback
_WORKER_PRELOAD = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"


def local_client(n_workers: int | None = None):
    """A LocalCluster of worker processes (one thread each, default one per core) on this machine, and its Client.

    The workers start with ``WORKER_ENVIRON`` and ignore SIGINT (Ctrl-C stops the client, which stops them). A
    batch task also runs its CasADi map on threads of its own; on this
    2-core machine the map's threads gave no measurable speed-up while worker processes did (see the benchmark),
    hence one process per core.
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": dict(WORKER_ENVIRON),
                          "distributed.worker.preload": [_WORKER_PRELOAD]}):
        cluster = LocalCluster(n_workers=n_workers or usable_cores(), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster)


def connect(address: str, timeout: float = 5.0):
    """A Client of the Dask scheduler at ``address`` (``tcp://host:port``).

    Parameters
    ----------
    address : str
        The scheduler's address.
    timeout : float
        Seconds to wait [s]; ConnectionError (one line) after about that long.
    """
    from distributed import Client

    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ConnectionError(f"cannot connect to the Dask scheduler at {address!r} within {timeout:g} s "
                              f"({msg[:160]})") from None

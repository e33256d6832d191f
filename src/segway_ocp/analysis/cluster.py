"""Dask clusters for the stability sweeps: a LocalCluster of single-threaded worker processes, or a scheduler by
address. The sweep itself (``analysis.stability.run_sweep``) takes the Client."""

from __future__ import annotations

import uuid

from .._casadi import usable_cores

__all__ = ["WORKER_ENVIRON", "local_client", "connect", "submit_tasks"]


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


def submit_tasks(client, fn, spec, tasks, finish, *, retries: int, group, name) -> None:
    """Run ``fn(spec, task)`` for every task on the cluster; ``finish(task, result)`` as each one completes.

    Tasks of one ``group(task)`` prefer one worker (round robin over the groups), so each worker builds only its
    share of what they share; a busy or lost worker's tasks may still run elsewhere (``allow_other_workers``),
    and a failed one is retried ``retries`` times. ``name(k, task)`` is the task's key, ``{call}`` in it
    replaced by a fresh id per call (never a stale result of an earlier sweep). Ctrl-C (or any error) cancels
    the cluster's remaining work before it propagates.
    """
    from distributed import as_completed

    workers = sorted(client.scheduler_info().get("workers", {}))
    groups = sorted({group(t) for t in tasks}, key=str)
    where = {g: [workers[i % len(workers)]] for i, g in enumerate(groups)} if workers else {}
    call = uuid.uuid4().hex[:8]
    futures = {}
    for k, task in enumerate(tasks):
        fut = client.submit(fn, spec, task, key=name(k, task).replace("{call}", call), retries=retries,
                            pure=False, workers=where.get(group(task)), allow_other_workers=True)
        futures[fut] = task
    try:
        for fut in as_completed(list(futures)):
            finish(futures[fut], fut.result())
    except BaseException:  # KeyboardInterrupt included: stop the cluster's work before leaving
        client.cancel(list(futures))
        raise

"""Where a sweep's missions run (`smc evaluate --scheduler`): a Dask LocalCluster on this
machine (the default), the workers of a Dask scheduler at an address, or this machine's
process pool (`pool`, no Dask); results in the jobs' order on every one.

Each job is a seeded mission that depends only on its arguments, so where it runs changes
no result: the CSV is byte for byte the same (tests/test_cluster.py). A remote cluster's
workers need the same smc-search installed (`pip install smc-search==VERSION`); a worker
of another version, or without it, is refused before any job is sent.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence

from smc.app.errors import UsageError

POOL = "pool"  # concurrent.futures.ProcessPoolExecutor on this machine
LOCAL = "local"  # a distributed.LocalCluster on this machine
TIMEOUT = 10.0  # s for a scheduler to answer, and for it to have a worker


def run(fn: Callable, jobs: Sequence, scheduler: str = LOCAL, workers: int | None = None,
        progress: bool = True) -> list:
    """fn(job) for every job, in the jobs' order: on `scheduler` (POOL, LOCAL, or the address
    of a Dask scheduler, tcp://HOST:PORT). `workers`: processes of the pool or the
    LocalCluster, one thread each (default: all cores); a remote cluster has its own."""
    jobs = list(jobs)
    workers = workers or os.cpu_count() or 1
    if scheduler == POOL:
        return _on_pool(fn, jobs, workers, progress)
    import logging

    from distributed import Client, LocalCluster

    if scheduler == LOCAL:
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
                Client(cluster) as client:
            return _on_dask(client, fn, jobs, progress)
    with _connect(scheduler) as client:
        _check_workers(client, scheduler)
        return _on_dask(client, fn, jobs, progress)


def check_scheduler(scheduler: str, workers: int | None) -> None:
    """The gate of --scheduler and --workers: LOCAL, POOL or an address of a form Dask
    knows (whether a scheduler answers there is found when the sweep starts)."""
    if scheduler in (LOCAL, POOL):
        return
    from distributed.comm import get_address_host_port

    try:
        host, _ = get_address_host_port(scheduler)
        if not host:
            raise ValueError("no host")
    except ValueError as e:
        raise UsageError(f"--scheduler {scheduler!r}: expected {LOCAL}, {POOL} or "
                         f"tcp://HOST:PORT ({e})") from None
    if workers is not None:
        raise UsageError(f"--workers {workers}: only with --scheduler {LOCAL} or {POOL}; "
                         f"the workers of {scheduler} are the cluster's own")


def _on_pool(fn: Callable, jobs: list, workers: int, progress: bool) -> list:
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(tqdm(pool.map(fn, jobs), total=len(jobs), desc="missions",
                         disable=not progress, dynamic_ncols=True))


def _on_dask(client, fn: Callable, jobs: list, progress: bool) -> list:
    """Every job as its own task, a bar fed as they complete; with progress, also which
    worker ran how many (from where each result lies)."""
    from distributed import as_completed
    from tqdm import tqdm

    futures = client.map(fn, jobs, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    results: list = [None] * len(jobs)
    try:
        with tqdm(total=len(jobs), desc="missions", disable=not progress,
                  dynamic_ncols=True) as bar:
            for f, result in as_completed(futures, loop=client.loop, with_results=True):
                results[index[f.key]] = result
                bar.update()
        if progress and futures:
            ran: dict[str, int] = {}
            for where in client.who_has(futures).values():
                for w in where[:1]:
                    ran[w] = ran.get(w, 0) + 1
            print("missions per worker: " + ", ".join(f"{w} {n}" for w, n in
                                                      sorted(ran.items())), file=sys.stderr)
    finally:
        client.cancel(futures)
    return results


def _connect(address: str):
    """A Client of the scheduler at `address`, or a UsageError naming it within TIMEOUT."""
    from distributed import Client

    try:
        return Client(address, timeout=TIMEOUT, set_as_default=False)
    except OSError as e:  # distributed's "Timed out trying to connect", TimeoutError too
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UsageError(f"--scheduler {address}: no Dask scheduler answered within "
                         f"{TIMEOUT:.0f} s" + ("" if "timed out" in why.lower()
                                               else f" ({why})")) from None


def _check_workers(client, address: str) -> None:
    """At least one worker, each with this smc-search version (a mission run by another
    version is another mission)."""
    from importlib.metadata import version

    try:
        client.wait_for_workers(1, timeout=TIMEOUT)
    except TimeoutError:
        raise UsageError(f"--scheduler {address}: no worker joined within {TIMEOUT:.0f} s"
                         ) from None
    ours = version("smc-search")
    theirs = client.run(version, "smc-search", on_error="return")
    bad = {w: v for w, v in theirs.items() if v != ours}
    if bad:
        w, v = sorted(bad.items())[0]
        v = "no smc-search" if isinstance(v, BaseException) else f"smc-search {v}"
        raise UsageError(f"--scheduler {address}: worker {w} has {v} ({len(bad)} of "
                         f"{len(theirs)} workers differ); this is smc-search {ours}: install "
                         f"smc-search=={ours} on every worker")

"""The Dask cluster of a build: a scheduler's address (--dask) or a local cluster (--workers).

The build's per-view stages run on it: the automatic SAM masks and the key views submit their
tasks through `map_unordered`, the grouping through grouping.distributed.group_objects_dask.

    with dask_client("tcp://scheduler:8786") as client:   # or dask_client(workers=4)
        build_scene_index(scene, out, masks=..., client=client)

Needs the `dask` extra (``pip install "extrinsplat[dask]"``); docs/distributed.md has the
cluster recipes.

The local cluster's workers are spawned with the environment of `worker_environment`: distributed's
nanny by default sets ``MALLOC_TRIM_THRESHOLD_`` in every worker's environment, and any glibc malloc
tunable set so turns off glibc's dynamic mmap threshold, so that every array above 128 KiB is
mapped afresh and its pages faulted in and zeroed on each allocation (some 14 % of the grouping's
time); and Numba's pool must be the worker's share of the cores, not all of them.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Callable, Iterator, Sequence

from extrinsplat.grouping.distributed import MALLOC_TUNABLES

__all__ = ["dask_client", "local_cluster_config", "map_unordered", "worker_environment"]


def worker_environment(workers: int, cores: int | None = None) -> dict[str, str | None]:
    """The environment variables of the worker processes of a local cluster of `workers` processes.

    ``NUMBA_NUM_THREADS`` is the worker's share of the cores (Numba's pool runs inside each task;
    Numba reads it once, when the process starts its threads); the glibc malloc tunables are
    unset (None), so that glibc keeps its dynamic mmap threshold; the BLAS and OpenMP pools keep
    distributed's one thread.

    Parameters
    ----------
    workers : int
        Worker processes on this machine, >= 1.
    cores : int, optional
        The machine's cores; default ``os.cpu_count()``.

    Returns
    -------
    dict of str to str or None
        Variable -> value, None for a variable to leave unset, as
        ``distributed.nanny.pre-spawn-environ`` takes them.
    """
    cores = (os.cpu_count() or 1) if cores is None else cores
    env: dict[str, str | None] = {name: None for name in MALLOC_TUNABLES}
    env["NUMBA_NUM_THREADS"] = str(max(1, cores // max(1, workers)))
    return env


def local_cluster_config(workers: int, cores: int | None = None) -> dict:
    """The dask config under which `dask_client` starts its local cluster of `workers` processes.

    The workers' spawn environment (`worker_environment`) and no statistical profiler on the
    workers (it samples every thread's stack every 10 ms, for a dashboard the local cluster does
    not serve).

    Parameters
    ----------
    workers : int
        Worker processes, >= 1.
    cores : int, optional
        The machine's cores; default ``os.cpu_count()``.

    Returns
    -------
    dict
        Dotted config keys -> values, for ``dask.config.set``.
    """
    spawn = {f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in worker_environment(workers, cores).items()}
    return {**spawn, "distributed.worker.profile.enabled": False}


@contextlib.contextmanager
def dask_client(address: str | None = None, workers: int | None = None) -> Iterator[object | None]:
    """A `distributed.Client` for the build, closed (with its local cluster) on exit.

    Parameters
    ----------
    address : str, optional
        A running scheduler, e.g. ``tcp://host:8786``.
    workers : int, optional
        Start a local cluster of this many worker processes, one thread each, instead (spawned
        with `local_cluster_config`: Numba's pool the worker's share of the cores, glibc's
        malloc untuned).

    Yields
    ------
    distributed.Client or None
        None when neither is given (the build runs in this process).

    Raises
    ------
    ValueError
        Both given, or `workers` < 1.
    ImportError
        dask[distributed] is not installed.
    """
    if address and workers:
        raise ValueError("give --dask ADDRESS or --workers N, not both")
    if not address and workers is None:
        yield None
        return
    if workers is not None and workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    try:
        import dask
        import distributed
    except ImportError:
        raise ImportError('--dask and --workers need dask[distributed]: pip install "extrinsplat[dask]"') from None
    if address:
        with distributed.Client(address) as client:
            yield client
        return
    with _spawn_environ(), dask.config.set(local_cluster_config(workers)), distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:  # fmt: skip
        yield client


@contextlib.contextmanager
def _spawn_environ() -> Iterator[None]:
    """Run the local cluster's lifetime with no malloc tunable in this process's environment, then restore it.

    A worker process inherits this process's environment: a nanny started earlier in it with
    distributed's default config has left ``MALLOC_TRIM_THRESHOLD_`` there (the nanny sets its
    pre-spawn variables in its own process). The nanny also sets ``NUMBA_NUM_THREADS`` here;
    both are put back as they were on exit.
    """
    names = (*MALLOC_TUNABLES, "NUMBA_NUM_THREADS")
    saved = {name: os.environ.get(name) for name in names}
    for name in MALLOC_TUNABLES:
        os.environ.pop(name, None)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def map_unordered(client, fn: Callable, items: Sequence, *, shared: Sequence = (), name: str = "build") -> Iterator:
    """``fn(*shared, item)`` for every item on the cluster, yielding the results as tasks finish.

    The `shared` arguments go to every worker once (``scatter(broadcast=True)``); one task per
    item. A task's error is raised here, at its result; the tasks left are cancelled when the
    generator ends, early or not, so a stopped build leaves nothing running.

    Parameters
    ----------
    client : distributed.Client
        The cluster's client.
    fn : callable
        A module-level function (workers import it by name), pure: a task lost with a worker
        is rerun elsewhere.
    items : sequence
        One task's last argument each.
    shared : sequence, optional
        The first arguments of every task, sent once.
    name : str, optional
        The tasks' key prefix, as the dashboard shows them.

    Yields
    ------
    object
        ``fn``'s results, in the order the tasks finish (not the order of `items`).
    """
    from distributed import as_completed

    if not len(items):
        return
    token = uuid.uuid4().hex[:10]
    sent = [client.scatter(s, broadcast=True, hash=False) for s in shared]
    futures = [client.submit(fn, *sent, item, key=f"{name}-{token}-{k}") for k, item in enumerate(items)]
    try:
        for future in as_completed(futures):
            yield future.result()
            future.release()  # its result is on the client now: the worker may drop it
    finally:
        client.cancel(futures + sent)

"""The Dask cluster of a build: a scheduler's address (--dask) or a local cluster (--workers).

The build's per-view stages run on it: the automatic SAM masks and the key views submit their
tasks through `map_unordered`, the grouping through grouping.distributed.group_objects_dask.

    with dask_client("tcp://scheduler:8786") as client:   # or dask_client(workers=4)
        build_scene_index(scene, out, masks=..., client=client)

Needs the `dask` extra (``pip install "extrinsplat[dask]"``); docs/distributed.md has the
cluster recipes.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Iterator, Sequence

__all__ = ["dask_client", "map_unordered"]


@contextlib.contextmanager
def dask_client(address: str | None = None, workers: int | None = None) -> Iterator[object | None]:
    """A `distributed.Client` for the build, closed (with its local cluster) on exit.

    Parameters
    ----------
    address : str, optional
        A running scheduler, e.g. ``tcp://host:8786``.
    workers : int, optional
        Start a local cluster of this many worker processes, one thread each, instead.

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
        import distributed
    except ImportError:
        raise ImportError('--dask and --workers need dask[distributed]: pip install "extrinsplat[dask]"') from None
    if address:
        with distributed.Client(address) as client:
            yield client
        return
    with distributed.LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:  # fmt: skip
        yield client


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

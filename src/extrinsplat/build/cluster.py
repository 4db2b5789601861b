"""The Dask cluster of a build: a scheduler's address (--dask) or a local cluster (--workers).

    with dask_client("tcp://scheduler:8786") as client:   # or dask_client(workers=4)
        build_scene_index(scene, out, masks=..., client=client)

Needs the `dask` extra (``pip install "extrinsplat[dask]"``); docs/distributed.md has the
cluster recipes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["dask_client"]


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

"""Dask distributed as the worker pool of ``parallel.open_pool`` (the optional ``[dask]`` extra).

``DaskPool.start(None, workers=N)`` starts a ``LocalCluster`` of N worker processes with one thread
each, the scheduler and workers listening on 127.0.0.1 only and no dashboard;
``DaskPool.start("tcp://HOST:PORT")`` connects to an existing scheduler and uses its workers. Nothing
else is contacted (Dask sends no telemetry). Tasks go through ``parallel.call_limited``, which sets
their thread limit on whichever worker runs them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from .parallel import THREAD_VARS, call_limited

__all__ = ["DASK_EXTRA", "DaskPool"]

T = TypeVar("T")
R = TypeVar("R")

DASK_EXTRA = "needs the 'dask' extra: pip install 'kinedepth-viz[dask]'"
"""The one line of a missing ``distributed``."""


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise ImportError(f"--executor dask / tcp://HOST:PORT {DASK_EXTRA}") from None
    return distributed


class DaskPool:
    """An open Dask client (and its local cluster, if this pool started one)."""

    def __init__(self, client: Any, cluster: Any | None, workers: int) -> None:
        self._client = client
        self._cluster = cluster
        self.workers = workers

    @classmethod
    def start(cls, address: str | None, *, workers: int = 1, connect_timeout_s: float = 10.0) -> DaskPool:
        """A pool on a new ``LocalCluster`` of ``workers`` processes (``address`` None) or on the
        scheduler at ``address``.

        Raises:
            ImportError: no ``distributed`` (one line naming the extra).
            ConnectionError: the scheduler did not answer within ``connect_timeout_s``.
        """
        distributed = _distributed()
        if address is None:
            cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                scheduler_port=0,
                dashboard_address=None,
                silence_logs=logging.ERROR,
                env={k: "1" for k in THREAD_VARS},  # the workers' environment, read when they import numpy
            )
            try:
                client = distributed.Client(cluster, set_as_default=False)
            except BaseException:
                cluster.close()
                raise
            return cls(client, cluster, workers)
        try:
            client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise ConnectionError(
                f"--executor {address}: no Dask scheduler answered within {connect_timeout_s:g} s ({type(e).__name__})"
            ) from None
        n = len(client.scheduler_info().get("workers", {})) or 1
        return cls(client, None, n)

    def map(
        self, fn: Callable[[T], R], tasks: Sequence[T], *, desc: str = "", unit: str = "it", progress: bool = False
    ) -> list[R]:
        """``[fn(t) for t in tasks]`` on the cluster, in task order (the first failure is raised)."""
        from tqdm import tqdm

        distributed = _distributed()
        results: list[Any] = [None] * len(tasks)
        futures = self._client.map(call_limited, [(fn, i, t) for i, t in enumerate(tasks)], pure=False)
        bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)
        try:
            for fut in distributed.as_completed(futures, loop=self._client.loop):
                i, res = fut.result()
                results[i] = res
                bar.update()
        finally:
            bar.close()
            for fut in futures:
                fut.cancel()
        return results

    def close(self) -> None:
        """Close the client, and the local cluster if this pool started it."""
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()

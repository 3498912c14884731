"""The one worker pool of the long runs: benchmark trajectories, pick-and-place trials, tuning trials.

``map_tasks(fn, tasks, workers=..., executor=...)`` returns ``[fn(t) for t in tasks]``, in task order,
computed on one of three executors (``Executor.parse``):

- ``process`` (the default): in this process (``workers == 1``) or on a standard-library ``spawn``
  process pool; no dependency beyond the standard library;
- ``dask``: a Dask ``LocalCluster`` of ``workers`` processes on this machine (one thread each, the
  scheduler on 127.0.0.1, no dashboard), the optional ``[dask]`` extra (``eval.dask_pool``);
- ``tcp://HOST:PORT``: the workers of an existing Dask scheduler; nothing else is contacted.

Every task runs with one torch thread, set by the task itself (``call_limited``), because a remote
worker never runs a local initializer; the local pools also start their processes with one
OpenMP/BLAS thread (``THREAD_VARS``). So a task's result depends only on its arguments and the output
is the same for any ``workers`` and any executor. ``fn`` must be a module-level function (it is sent by
name) whose result can be sent back (pickled by the pool's own transport, never written to disk).

``open_pool`` keeps one pool open over several ``map`` calls (the tuner maps one batch of trials per
recording; a Dask cluster takes seconds to start).
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Literal, Protocol, TypeVar

__all__ = ["THREAD_VARS", "Executor", "TaskPool", "call_limited", "map_tasks", "open_pool"]

T = TypeVar("T")
R = TypeVar("R")

THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables set to 1 for the local workers: the children read them when they import numpy/torch."""

CONNECT_TIMEOUT_S = 10.0
"""How long ``tcp://HOST:PORT`` waits for the scheduler to answer before a one-line error."""


@dataclasses.dataclass(frozen=True)
class Executor:
    """Where ``map_tasks`` runs its tasks (the ``--executor`` flag)."""

    kind: Literal["process", "dask", "scheduler"] = "process"
    """``process``: standard-library pool; ``dask``: a local Dask cluster; ``scheduler``: an existing one."""
    address: str | None = None
    """``scheduler``: its ``tcp://HOST:PORT``; None otherwise."""

    @classmethod
    def parse(cls, text: str | Executor | None) -> Executor:
        """``process`` | ``dask`` | ``tcp://HOST:PORT`` (None: ``process``).

        Raises:
            ValueError: anything else, or a ``tcp://`` address without a host or a port in 1..65535.
        """
        if isinstance(text, Executor):
            return text
        if text is None or text == "process":
            return cls()
        if text == "dask":
            return cls("dask")
        if text.startswith("tcp://"):
            host, colon, port = text.removeprefix("tcp://").rpartition(":")
            if not (colon and host and port.isdigit() and 0 < int(port) <= 65535):
                raise ValueError(f"expected tcp://HOST:PORT (a port in 1..65535), got {text!r}")
            return cls("scheduler", text)
        raise ValueError(f"expected 'process', 'dask' or tcp://HOST:PORT, got {text!r}")

    def __str__(self) -> str:
        return self.address if self.kind == "scheduler" and self.address else self.kind


def call_limited(job: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    """Run one task ``(fn, index, task)`` with one torch thread; returns ``(index, fn(task))``.

    The limit is set by the task, not by a pool initializer: a worker of a remote Dask scheduler runs
    no code of ours before its first task.
    """
    import torch

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    fn, i, task = job
    return i, fn(task)


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


class TaskPool(Protocol):
    """An open pool: ``map`` as often as needed, results in task order."""

    workers: int
    """How many tasks it runs at once."""

    def map(
        self, fn: Callable[[T], R], tasks: Sequence[T], *, desc: str = "", unit: str = "it", progress: bool = False
    ) -> list[R]:
        """``[fn(t) for t in tasks]``."""


def _bar(total: int, desc: str, unit: str, progress: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)


class InProcessPool:
    """``workers == 1``: every task in this process, torch set to one thread while it runs, then restored."""

    workers = 1

    def map(
        self, fn: Callable[[T], R], tasks: Sequence[T], *, desc: str = "", unit: str = "it", progress: bool = False
    ) -> list[R]:
        """``[fn(t) for t in tasks]`` in this process."""
        import torch

        results: list[Any] = [None] * len(tasks)
        threads = torch.get_num_threads()
        bar = _bar(len(tasks), desc, unit, progress)
        try:
            for i, task in enumerate(tasks):
                results[i] = call_limited((fn, i, task))[1]
                bar.update()
        finally:
            bar.close()
            torch.set_num_threads(threads)
        return results


class ProcessPool:
    """A standard-library ``spawn`` pool of ``workers`` processes, each with one OpenMP/BLAS/torch thread."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        os.environ.update({k: "1" for k in THREAD_VARS})
        try:  # the children inherit the environment when they start, here
            self._pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def map(
        self, fn: Callable[[T], R], tasks: Sequence[T], *, desc: str = "", unit: str = "it", progress: bool = False
    ) -> list[R]:
        """``[fn(t) for t in tasks]`` on the pool, in task order."""
        results: list[Any] = [None] * len(tasks)
        bar = _bar(len(tasks), desc, unit, progress)
        try:
            for i, res in self._pool.imap_unordered(call_limited, [(fn, i, t) for i, t in enumerate(tasks)]):
                results[i] = res
                bar.update()
        finally:
            bar.close()
        return results

    def close(self) -> None:
        """Stop the processes."""
        self._pool.terminate()
        self._pool.join()


@contextlib.contextmanager
def open_pool(
    executor: str | Executor | None = None, *, workers: int = 1, connect_timeout_s: float = CONNECT_TIMEOUT_S
) -> Iterator[TaskPool]:
    """An open pool of ``executor`` (``Executor.parse``), closed on exit.

    Args:
        executor: ``process`` (default), ``dask`` or ``tcp://HOST:PORT``.
        workers: ``process``: 1 runs in this process, more start a ``spawn`` pool; ``dask``: the local
            cluster's worker processes; ignored for a scheduler (its workers are what it has).
        connect_timeout_s: a scheduler that does not answer within this is a ``ConnectionError``.

    Raises:
        ValueError: a bad executor or ``workers < 1``. ImportError: ``dask``/``tcp://`` without the
            ``[dask]`` extra. ConnectionError: the scheduler did not answer.
    """
    spec = Executor.parse(executor)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if spec.kind == "process":
        if workers == 1:
            yield InProcessPool()
            return
        pool = ProcessPool(workers)
        try:
            yield pool
        finally:
            pool.close()
        return
    from .dask_pool import DaskPool

    dask_pool = DaskPool.start(spec.address, workers=workers, connect_timeout_s=connect_timeout_s)
    try:
        yield dask_pool
    finally:
        dask_pool.close()


def map_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    workers: int = 1,
    executor: str | Executor | TaskPool | None = None,
    desc: str = "",
    unit: str = "it",
    progress: bool = False,
) -> list[R]:
    """``[fn(t) for t in tasks]`` on ``executor`` with ``workers`` (at most one per task), with a tqdm bar.

    Args:
        fn: a module-level function of one task.
        tasks: the tasks, each passed to ``fn`` as its one argument.
        workers: worker processes (``open_pool``); never more than there are tasks.
        executor: ``process`` (default), ``dask`` or ``tcp://HOST:PORT`` (``Executor.parse``), or a pool
            of ``open_pool`` that stays open after this call (``workers`` is then the pool's).
        desc, unit, progress: the progress bar on stderr (shown only with ``progress``).

    Returns:
        The results in the order of ``tasks``.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not tasks:
        return []
    if hasattr(executor, "map"):  # an open pool of open_pool
        return executor.map(fn, tasks, desc=desc, unit=unit, progress=progress)
    with open_pool(executor, workers=min(workers, len(tasks))) as pool:
        return pool.map(fn, tasks, desc=desc, unit=unit, progress=progress)

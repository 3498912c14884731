"""The one worker pool of the long runs: the benchmark's trajectories and the pick-and-place trials.

``map_tasks(fn, tasks, workers=...)`` returns ``[fn(t) for t in tasks]``, in task order, computed either
in this process (``workers == 1``) or on a ``spawn`` process pool. Either way every task runs with one
torch thread (and, in a worker, one OpenMP/BLAS thread), so a task's result depends only on its
arguments and the output is the same for any ``workers``. ``fn`` must be a module-level function (it is
pickled by name) whose result is picklable.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["THREAD_VARS", "map_tasks"]

T = TypeVar("T")
R = TypeVar("R")

THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Environment variables set to 1 for the workers: the children read them when they import numpy/torch."""


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _call(job: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    fn, i, task = job
    return i, fn(task)


def map_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    *,
    workers: int = 1,
    desc: str = "",
    unit: str = "it",
    progress: bool = False,
) -> list[R]:
    """``[fn(t) for t in tasks]`` on ``workers`` processes (at most one per task), with a tqdm bar.

    Args:
        fn: a module-level function of one task.
        tasks: the tasks, each passed to ``fn`` as its one argument.
        workers: 1 runs in this process (torch set to one thread while it runs, then restored); more
            start a ``spawn`` pool of ``min(workers, len(tasks))`` processes.
        desc, unit, progress: the progress bar on stderr (shown only with ``progress``).

    Returns:
        The results in the order of ``tasks``.
    """
    from tqdm import tqdm

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not tasks:
        return []
    results: list[Any] = [None] * len(tasks)
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)
    try:
        if workers == 1:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                for i, task in enumerate(tasks):
                    results[i] = fn(task)
                    bar.update()
            finally:
                torch.set_num_threads(threads)
        else:
            saved = {k: os.environ.get(k) for k in THREAD_VARS}
            os.environ.update({k: "1" for k in THREAD_VARS})
            try:
                with mp.get_context("spawn").Pool(min(workers, len(tasks)), initializer=_init_worker) as pool:
                    for i, res in pool.imap_unordered(_call, [(fn, i, t) for i, t in enumerate(tasks)]):
                        results[i] = res
                        bar.update()
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
    finally:
        bar.close()
    return results

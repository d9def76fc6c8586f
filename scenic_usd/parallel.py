"""Process pools, set up one way for the dataset build, the evaluation and the batch engine.

``imap(fn, items, workers, ...)`` runs ``fn`` on every item in ``workers`` processes and yields
the results in the order of ``items`` (``ordered=False``: as they finish), or in this process
when one worker would do. ``executor(...)`` is the same set-up as a
``concurrent.futures.ProcessPoolExecutor`` for callers that submit and wait themselves.

Both take ``start`` (the multiprocessing start method: ``"fork"`` shares what the parent has
loaded, ``"spawn"`` starts each worker clean; ``None`` is the platform's default, ``spawn`` on
Windows), ``torch_threads`` and ``blas_threads`` (threads per worker: with the pool filling the
cores, more threads per worker only compete with each other), and an ``initializer`` run once
in each worker after the thread limits.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

__all__ = ["mp_context", "imap", "executor"]

T = TypeVar("T")
R = TypeVar("R")


def mp_context(start: str | None = None):
    """The multiprocessing context for ``start`` ("fork", "spawn", "forkserver"); ``None``: the
    platform's default start method, but ``spawn`` on Windows."""
    if start is None and os.name == "nt":
        start = "spawn"
    return multiprocessing.get_context(start)


def _worker_init(torch_threads: int | None, blas_threads: int | None, initializer: Callable | None,
                 initargs: tuple) -> None:
    if blas_threads is not None:
        from threadpoolctl import threadpool_limits

        threadpool_limits(blas_threads)
    if torch_threads is not None:
        try:
            import torch

            torch.set_num_threads(torch_threads)
        except ImportError:  # pragma: no cover  (torch is a dependency; a worker without it has no threads to limit)
            pass
    if initializer is not None:
        initializer(*initargs)


def _pool_init(torch_threads, blas_threads, initializer, initargs) -> tuple[Callable | None, tuple]:
    """The (initializer, initargs) a pool gets: the caller's own when no thread limit is asked
    for, else one that applies the limits and then calls it."""
    if torch_threads is None and blas_threads is None:
        return initializer, tuple(initargs)
    return _worker_init, (torch_threads, blas_threads, initializer, tuple(initargs))


def imap(fn: Callable[[T], R], items: Iterable[T], workers: int, *, start: str | None = None,
         torch_threads: int | None = None, blas_threads: int | None = None, initializer: Callable | None = None,
         initargs: tuple = (), ordered: bool = True) -> Iterator[R]:
    """``fn(item)`` for every item, in a pool of ``workers`` processes.

    Results come in the order of ``items`` (``multiprocessing.Pool.imap``), or as they finish
    with ``ordered=False`` (``imap_unordered``). With ``workers`` <= 1 or fewer than two items
    the results are computed here, in order, by a plain loop: ``initializer`` runs here first
    and the thread limits, which are for pool workers, are not applied.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        if initializer is not None:
            initializer(*initargs)
        yield from map(fn, items)
        return
    init, args = _pool_init(torch_threads, blas_threads, initializer, initargs)
    with mp_context(start).Pool(workers, initializer=init, initargs=args) as pool:
        yield from (pool.imap if ordered else pool.imap_unordered)(fn, items)


def executor(workers: int, *, start: str | None = None, torch_threads: int | None = None,
             blas_threads: int | None = None, initializer: Callable | None = None,
             initargs: tuple = ()) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` processes set up like ``imap``'s pool."""
    init, args = _pool_init(torch_threads, blas_threads, initializer, initargs)
    return ProcessPoolExecutor(workers, mp_context=mp_context(start), initializer=init, initargs=args)

"""Where batch rows run: a local process pool, or Ray actors on one machine or a cluster.

Both engines have one method, ``map(task, rows, initializer, initargs)``: ``initializer``
runs once in each worker process (it loads the model), then ``task(row)`` runs there for
each row, and the rows' results are yielded as they finish, in any order. ``task`` must
return the row's result and not raise (``scenic_usd.batch.tasks.run_row``); a worker that
dies (killed, out of memory, pre-empted) fails only the row it was running, and the engine
starts another worker for the rest.

Ray is an optional import (``pip install 'scenic-usd[ray]'``): only ``RayEngine.map``
imports it, so the local engine works without it.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterator

from scenic_usd.batch.manifest import Row
from scenic_usd.batch.tasks import one_line, result
from scenic_usd.errors import InputError
from scenic_usd.parallel import executor

ENGINES = ("local", "ray")
WORKER_DIED = "the worker process died while running this row"


def make_engine(name: str, workers: int | None = None, address: str | None = None):
    if name == "local":
        if address:
            raise InputError("--address", "only the ray engine connects to an address")
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(workers, address)
    raise InputError("--engine", f"expected one of {', '.join(ENGINES)}, got {name!r}")


class LocalEngine:
    """A pool of ``workers`` processes on this machine (default: one per CPU).

    Processes are spawned, not forked, so each starts clean of the parent's threads and
    loads the model itself, as a Ray worker does. When a worker dies the pool breaks and every
    row in flight fails with it; those rows are rerun one at a time in a new pool, so the one
    that kills its worker again is failed alone and the others finish.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)

    def map(self, task: Callable[[Row], dict], rows: list[Row], initializer: Callable | None = None,
            initargs: tuple = ()) -> Iterator[dict]:
        queue = deque(rows)
        suspects: deque[Row] = deque()  # in flight when a worker died: rerun alone
        running: dict = {}  # future -> (row, ran alone)
        size = min(self.workers, len(rows)) or 1

        def new_pool():
            return executor(size, start="spawn", initializer=initializer, initargs=initargs)

        pool = new_pool()
        try:
            while queue or suspects or running:
                if suspects:
                    if not running:
                        row = suspects.popleft()
                        running[pool.submit(task, row)] = (row, True)
                else:
                    while queue and len(running) < size:
                        row = queue.popleft()
                        running[pool.submit(task, row)] = (row, False)
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for future in done:
                    row, alone = running.pop(future)
                    try:
                        res = future.result()
                    except BrokenProcessPool:
                        broken = True
                        if not alone:
                            suspects.append(row)
                            continue
                        res = result(row, "failed", WORKER_DIED)
                    except Exception as exc:  # e.g. a result that cannot be pickled
                        res = result(row, "failed", one_line(exc))
                    yield res
                if broken:
                    suspects.extend(row for row, _ in running.values())
                    running.clear()
                    pool.shutdown(cancel_futures=True)
                    pool = new_pool()
        finally:
            pool.shutdown(cancel_futures=True)


class RayEngine:
    """Ray actors, one CPU each: ``workers`` of them (default: one per CPU of the cluster).

    ``address`` is ``ray.init``'s: None starts a Ray instance on this machine, ``auto`` joins
    the cluster this machine belongs to (``ray start``), ``ray://HOST:10001`` a remote one.
    When Ray is already initialised in this process it is used as it is. Each actor runs the
    initializer once, then its rows one at a time; an actor that dies fails the row it ran and
    is replaced. Every node needs scenic-usd installed and the manifest's paths on a shared
    file system. Worker output stays in Ray's logs so it does not break the progress bar.
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        self.workers = workers
        self.address = address

    def map(self, task: Callable[[Row], dict], rows: list[Row], initializer: Callable | None = None,
            initargs: tuple = ()) -> Iterator[dict]:
        ray = import_ray()
        own = not ray.is_initialized()
        if own:
            local = {} if self.address else {"include_dashboard": False}  # a new instance needs no dashboard
            try:
                ray.init(address=self.address, log_to_driver=False, **local)
            except ConnectionError as exc:
                raise InputError("--address", f"cannot connect to Ray at {self.address} ({one_line(exc)})") from None
        try:
            actor_cls = ray.remote(num_cpus=1)(_RayWorker)
            n = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            idle = [actor_cls.remote(initializer, initargs) for _ in range(min(n, len(rows)))]
            queue = deque(rows)
            running: dict = {}  # object ref -> (actor, row)
            while queue or running:
                while idle and queue:
                    actor, row = idle.pop(), queue.popleft()
                    running[actor.run.remote(task, row)] = (actor, row)
                (ref,), _ = ray.wait(list(running), num_returns=1)
                actor, row = running.pop(ref)
                try:
                    res = ray.get(ref)
                except ray.exceptions.RayActorError:
                    res, actor = result(row, "failed", WORKER_DIED), actor_cls.remote(initializer, initargs)
                except ray.exceptions.RayError as exc:
                    res = result(row, "failed", one_line(exc))
                idle.append(actor)
                yield res
        finally:
            if own:
                ray.shutdown()


class _RayWorker:
    """A Ray actor: the initializer once, then rows."""

    def __init__(self, initializer: Callable | None, initargs: tuple):
        if initializer is not None:
            initializer(*initargs)

    def run(self, task: Callable[[Row], dict], row: Row) -> dict:
        return task(row)


def import_ray():
    try:
        import ray
    except ImportError:
        raise InputError("--engine", "ray is not installed (pip install 'scenic-usd[ray]')") from None
    return ray

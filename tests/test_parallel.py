"""``scenic_usd.parallel``: the one process-pool set-up of the dataset build, the evaluation and
the local batch engine."""

from __future__ import annotations

import multiprocessing
import os
import time

import pytest
import torch  # imported here so that forked workers inherit it instead of importing it each
from threadpoolctl import threadpool_info

from scenic_usd.parallel import executor, imap, mp_context

_STATE: dict = {}


def _slow_square(x: int) -> int:
    time.sleep(0.03 * (x % 4 == 0))  # every fourth item finishes late: a pool returns others first
    return x * x


def _remember(value) -> None:
    _STATE["init"] = value


def _worker_facts(_x) -> dict:
    return {"pid": os.getpid(), "torch": torch.get_num_threads(), "init": _STATE.get("init"),
            "blas": sorted({lib["num_threads"] for lib in threadpool_info() if lib.get("user_api") == "blas"})}


@pytest.mark.parametrize("start", ["fork", None])
def test_ordered_results_are_a_plain_loops(start):
    items = list(range(13))
    assert list(imap(_slow_square, items, 3, start=start)) == [_slow_square(x) for x in items]


def test_unordered_gives_the_same_results():
    items = list(range(13))
    assert sorted(imap(_slow_square, items, 3, start="fork", ordered=False)) == sorted(map(_slow_square, items))


def test_workers_get_thread_limits_then_the_initializer():
    facts = list(imap(_worker_facts, range(4), 2, start="fork", torch_threads=1, blas_threads=1,
                      initializer=_remember, initargs=("loaded",)))
    assert all(f["pid"] != os.getpid() for f in facts)
    assert {f["torch"] for f in facts} == {1} and {f["init"] for f in facts} == {"loaded"}
    assert all(f["blas"] in ([], [1]) for f in facts)
    assert "init" not in _STATE  # nothing ran in this process


def test_one_worker_or_one_item_runs_here_without_thread_limits(monkeypatch):
    threads = torch.get_num_threads()
    monkeypatch.setitem(_STATE, "init", None)
    for workers, items in ((1, range(3)), (4, [0])):
        facts = list(imap(_worker_facts, items, workers, start="fork", torch_threads=1, initializer=_remember,
                          initargs=("here",)))
        assert [f["pid"] for f in facts] == [os.getpid()] * len(items)
        assert {f["init"] for f in facts} == {"here"}
        assert torch.get_num_threads() == threads
    assert list(imap(_slow_square, [], 4)) == []


def test_stopping_early_closes_the_pool():
    before = set(multiprocessing.active_children())
    it = imap(_slow_square, range(50), 2, start="fork")
    assert next(it) == 0
    assert len(set(multiprocessing.active_children()) - before) == 2
    it.close()  # the pool's context exits: its workers are terminated and joined
    assert set(multiprocessing.active_children()) <= before


def test_executor_uses_the_same_set_up():
    with executor(2, start="fork", torch_threads=1, initializer=_remember, initargs=("exec",)) as ex:
        assert ex._mp_context.get_start_method() == "fork"
        facts = list(ex.map(_worker_facts, range(3)))
    assert {f["torch"] for f in facts} == {1} and {f["init"] for f in facts} == {"exec"}
    with executor(1, start="spawn") as ex:  # no limits asked for: the caller's initializer as it is
        assert ex._mp_context.get_start_method() == "spawn" and ex._initializer is None


def test_default_context_is_the_platforms():
    assert mp_context().get_start_method() == (
        "spawn" if os.name == "nt" else multiprocessing.get_context().get_start_method())
    assert mp_context("fork").get_start_method() == "fork"

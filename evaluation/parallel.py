"""Independent per-shape work in forked worker processes (results identical for any n_jobs).

The children inherit the parent's memory (bundle, null side) by ``fork``; only the small
per-shape records travel back.  Without ``fork`` (or inside a daemon process such as a
Celery prefork worker, which cannot have children) the work runs in-process.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")
_STATE: dict[str, Any] = {}


def _run(i: int) -> tuple[int, Any]:
    return i, _STATE["fn"](_STATE["items"][i])


def can_fork() -> bool:
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


def map_shapes(fn: Callable[[T], Any], items: Sequence[T], n_jobs: int = 1,
               on_done: Callable[[int, T], None] | None = None) -> list[Any]:
    """``[fn(item) for item in items]``, in order, with up to ``n_jobs`` forked processes.

    ``on_done(n_done, item)`` is called in the parent as results arrive.
    """
    items = list(items)
    if n_jobs <= 1 or len(items) < 2 or not can_fork() or _STATE:
        out = []
        for k, item in enumerate(items):
            out.append(fn(item))
            if on_done:
                on_done(k + 1, item)
        return out
    _STATE.update(fn=fn, items=items)
    try:
        res: list[Any] = [None] * len(items)
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp.get_context("fork")) as pool:
            for done, (i, rec) in enumerate(pool.map(_run, range(len(items)), chunksize=1), 1):
                res[i] = rec
                if on_done:
                    on_done(done, items[i])
        return res
    finally:
        _STATE.clear()

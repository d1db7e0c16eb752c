"""Deterministic parallel generation: results in input order, whatever the number of workers.

Data generators here are pure functions of (seed, index): every item seeds its own generator from
`item_rng`, so the output does not depend on how items are split among processes. Workers are
forked where the platform can (Linux): a forked worker needs no ``if __name__ == "__main__"``
guard in the caller's script and shares the parent's memory. Workers only run numpy and OpenCV,
never torch, so torch's thread pools in a training parent do not matter to them. Elsewhere they
are spawned and limited to one thread each.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")
R = TypeVar("R")


def item_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of item `index` of a set made with `seed` (independent streams per item)."""
    return np.random.default_rng([int(seed), int(index)])


def default_workers() -> int:
    """Worker processes for data generation: the CPUs this process may use, at most 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))


def _single_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass


def _worker_setup(
    initializer: Callable[..., None] | None, initargs: tuple, fresh_process: bool
) -> None:
    if fresh_process:
        # Only in a fresh process: a forked child must not touch the thread pools it inherited
        # (cv2.setNumThreads after a fork can wait forever on a lock held by a parent thread).
        _single_thread()
    if initializer is not None:
        initializer(*initargs)


def ordered_map(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int = 1,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    start_method: str | None = None,
) -> Iterator[R]:
    """Yield ``fn(item)`` for every item, in order; stop consuming when the caller stops.

    Args:
        fn: a module-level function (it is pickled to the workers).
        items: the inputs; may be endless (e.g. ``itertools.count()``): at most
            ``4 * workers`` items are in flight at a time.
        workers: processes; 1 runs everything in this process.
        initializer: called once per worker (in this process when workers = 1), e.g. to install
            a large shared object.
        initargs: its arguments.
        start_method: "fork" (shares the parent's memory, so big `initargs` are not pickled)
            or "spawn"; None = fork where available.
    """
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        for item in items:
            yield fn(item)
        return
    import multiprocessing
    from collections import deque
    from concurrent.futures import ProcessPoolExecutor

    if start_method is None:
        forkable = "fork" in multiprocessing.get_all_start_methods()
        start_method = "fork" if forkable else "spawn"
    context = multiprocessing.get_context(start_method)
    in_flight: deque[Any] = deque()
    iterator = iter(items)
    limit = 4 * workers
    with ProcessPoolExecutor(
        workers,
        mp_context=context,
        initializer=_worker_setup,
        initargs=(initializer, initargs, start_method != "fork"),
    ) as pool:
        try:
            for item in iterator:
                in_flight.append(pool.submit(fn, item))
                if len(in_flight) >= limit:
                    yield in_flight.popleft().result()
            while in_flight:
                yield in_flight.popleft().result()
        finally:
            for future in in_flight:
                future.cancel()

"""Where independent jobs run — serially, on a process pool, on Dask — for `seo-eval` and `seo-eval fleet`.

A `Mapper` takes a picklable function and its inputs and yields the results in input order, so a
sweep's results do not depend on where it ran.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from typing import Protocol, TypeVar

A = TypeVar("A")
R = TypeVar("R")


class Mapper(Protocol):
    def __call__(self, fn: Callable[[A], R], items: list[A], /) -> Iterable[R]: ...


def default_workers() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))


def serial_map(fn: Callable[[A], R], items: list[A], /) -> Iterable[R]:
    return map(fn, items)


def process_map(workers: int) -> Mapper:
    """A pool of `workers` forked processes (each keeps its own caches, e.g. the detectors)."""

    def mapper(fn: Callable[[A], R], items: list[A], /) -> Iterable[R]:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(workers) as pool:
            yield from pool.imap(fn, items, chunksize=1)

    return mapper


def dask_map(scheduler: str | None, workers: int = 1) -> Mapper:
    """A Dask distributed cluster: the one at `scheduler` (e.g. tcp://127.0.0.1:8786), else a local one
    of `workers` processes on 127.0.0.1 (no dashboard listener) for the duration of the map."""

    def mapper(fn: Callable[[A], R], items: list[A], /) -> Iterable[R]:
        from distributed import Client, LocalCluster

        cluster = None
        if scheduler is not None:
            client = Client(scheduler)  # type: ignore[no-untyped-call]
        else:
            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=workers, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
            )
            client = Client(cluster)  # type: ignore[no-untyped-call]
        try:
            futures = client.map(fn, items, pure=False)
            results: list[R] = client.gather(futures)  # type: ignore[no-untyped-call]
            yield from results
        finally:
            client.close()  # type: ignore[no-untyped-call]
            if cluster is not None:
                cluster.close()

    return mapper

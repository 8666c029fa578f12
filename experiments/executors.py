"""Where independent jobs run — serially, on a process pool, on Dask — for `seo-eval` and `seo-eval fleet`,
and how none of them can hang the run (issue 20). A `Mapper` takes a picklable function and its inputs
and yields the results in input order, so a sweep's results do not depend on where it ran.

* Every job runs inside `Guarded`: whatever it raises comes back as a `TaskFailed`, which always pickles
  (its arguments are strings), so a process pool or Dask can hand it to the parent. (An exception whose
  `__init__` takes other arguments than its message cannot be unpickled: multiprocessing's result thread
  then died and the run waited forever.) The first failure stops the run: the pool is terminated, Dask's
  futures are cancelled, and the error names the job and the original exception.
* A per-job timeout: `Guarded` arms SIGALRM where it runs in a process's main thread (serial, process
  pool), and the parent's watchdog stops the run when no job has finished for `watchdog_s` (a job stuck
  in C code, a worker killed by the OOM killer, a Dask worker that went away).
* A Dask scheduler that does not answer is refused after `CONNECT_TIMEOUT_S`, before any job.

A failure stops the run at once, whatever its place among the items.
"""

from __future__ import annotations

import functools
import os
import queue
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

A = TypeVar("A")
T = TypeVar("T")
R = TypeVar("R")


class Mapper(Protocol):
    def __call__(self, fn: Callable[[A], R], items: list[A], /) -> Iterable[R]: ...


def default_workers() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))


TIMEOUT_S = 300.0  # one drive takes ~0.2 CPU-s; 300 s is a drive that will not end
GRACE_S = 30.0  # the parent's watchdog waits this much longer than a job's own timeout
CONNECT_TIMEOUT_S = 5.0


class TaskFailed(Exception):
    """A job raised (or timed out). `usage`: the error is the user's (a config error), exit 2 in a CLI."""

    def __init__(self, task: str, error_type: str, message: str, usage: bool = False) -> None:
        super().__init__(task, error_type, message, usage)
        self.task, self.error_type, self.message, self.usage = task, error_type, message, usage

    def __str__(self) -> str:
        return f"{self.task}: {self.error_type}: {self.message}"


class TaskTimedOut(TaskFailed):
    pass


class BackendUnavailable(Exception):
    """The cluster cannot be reached (nothing ran)."""


class _Alarm(BaseException):  # BaseException: a job's own `except Exception` does not swallow it
    pass


def _on_alarm(_signum: int, _frame: Any) -> None:
    raise _Alarm()


@dataclass(frozen=True)
class Guarded(Generic[T, R]):
    """`fn` with its failures as `TaskFailed` (types in `usage_errors` marked as the user's) and a
    timeout of `timeout_s` where signals can be used (a process's main thread)."""

    fn: Callable[[T], R]
    timeout_s: float | None = TIMEOUT_S
    usage_errors: tuple[type[BaseException], ...] = ()

    def __call__(self, item: T) -> R:
        use_alarm = self.timeout_s is not None and threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGALRM, _on_alarm) if use_alarm else None
        try:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, self.timeout_s or 0.0)
            return self.fn(item)
        except _Alarm:
            raise TaskTimedOut(str(item), "timeout", f"no result after {self.timeout_s:g} s") from None
        except TaskFailed:
            raise
        except Exception as exc:
            usage = isinstance(exc, self.usage_errors)
            raise TaskFailed(str(item), type(exc).__name__, str(exc), usage) from None
        finally:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 0.0)
                signal.signal(signal.SIGALRM, previous)


def serial_map(fn: Callable[[A], R], items: list[A], /) -> Iterable[R]:
    return map(fn, items)


def _watch(done: queue.Queue[tuple[int, Any, bool]], items: list[Any], watchdog_s: float) -> Iterator[Any]:
    """The results in the order of `items`, from `done` ((index, result or exception, ok)) as they arrive;
    the first failure raises at once, whatever its place."""
    pending = set(range(len(items)))
    ready: dict[int, Any] = {}
    following = 0
    while pending:
        try:
            i, value, ok = done.get(timeout=watchdog_s)
        except queue.Empty:
            raise TaskTimedOut(
                str(items[min(pending)]),
                "timeout",
                f"no job finished in {watchdog_s:g} s ({len(pending)} left)",
            ) from None
        pending.discard(i)
        if not ok:
            if isinstance(value, TaskFailed):
                raise value
            raise TaskFailed(str(items[i]), type(value).__name__, str(value))
        ready[i] = value
        while following in ready:
            yield ready.pop(following)
            following += 1


def _put(done: queue.Queue[tuple[int, Any, bool]], i: int, ok: bool, value: Any) -> None:
    done.put((i, value, ok))


def process_map(workers: int, watchdog_s: float = TIMEOUT_S + GRACE_S) -> Mapper:
    """A pool of `workers` forked processes (each keeps its own caches, e.g. the detectors); terminated
    (running jobs killed) when the run stops."""

    def mapper(fn: Callable[[Any], Any], items: list[Any], /) -> Iterator[Any]:
        import multiprocessing

        done: queue.Queue[tuple[int, Any, bool]] = queue.Queue()
        pool = multiprocessing.get_context("fork").Pool(workers)
        try:
            for i, item in enumerate(items):
                pool.apply_async(
                    fn,
                    (item,),
                    callback=functools.partial(_put, done, i, True),
                    error_callback=functools.partial(_put, done, i, False),
                )
            yield from _watch(done, items, watchdog_s)
        finally:
            pool.terminate()
            pool.join()

    return mapper


def dask_map(
    scheduler: str | None,
    workers: int = 1,
    watchdog_s: float = TIMEOUT_S + GRACE_S,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> Mapper:
    """A Dask distributed cluster: the one at `scheduler` (e.g. tcp://127.0.0.1:8786; refused after
    `connect_timeout_s` if it does not answer), else a local one of `workers` processes on 127.0.0.1 (no
    dashboard listener) for the duration of the map. The rest is cancelled when one job fails."""

    def mapper(fn: Callable[[Any], Any], items: list[Any], /) -> Iterator[Any]:
        cluster = None
        address = scheduler
        if address is None:
            from distributed import LocalCluster

            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=workers,
                threads_per_worker=1,
                host="127.0.0.1",
                dashboard_address=None,
                processes=True,
            )
            address = cluster.scheduler_address
        try:
            yield from _on_cluster(connect(address, connect_timeout_s), fn, items)
        finally:
            if cluster is not None:
                cluster.close()

    def _on_cluster(client: Any, fn: Callable[[Any], Any], items: list[Any]) -> Iterator[Any]:
        try:
            futures = client.map(fn, items, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            done: queue.Queue[tuple[int, Any, bool]] = queue.Queue()

            def finished(future: Any) -> None:
                ok = future.status == "finished"
                try:
                    value = future.result() if ok else future.exception()
                except Exception as exc:  # cancelled, lost: still a failure of that job
                    ok, value = False, exc
                done.put((index[future.key], value, ok))

            for f in futures:
                f.add_done_callback(finished)
            try:
                yield from _watch(done, items, watchdog_s)
            finally:
                client.cancel(futures)
        finally:
            client.close(timeout=connect_timeout_s)

    return mapper


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A Dask client of `scheduler`, or BackendUnavailable after `timeout_s` (Dask's default is 30 s)."""
    from distributed import Client

    try:
        return Client(scheduler, timeout=timeout_s)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise BackendUnavailable(
            f"--scheduler {scheduler}: no Dask scheduler answered within {timeout_s:g} s ({exc})"
        ) from None

"""A thread pool that works in a process forked after it was used.

A :class:`concurrent.futures.ThreadPoolExecutor` copied into a child by ``os.fork()`` (a
``multiprocessing`` worker with the ``fork`` start method, a Lightning or joblib worker forked
from a process that already solved an MPC) has lost its threads but not its bookkeeping: it
believes an idle worker exists, queues the task, and the caller waits for it forever.
:class:`ForkSafePool` gives the same ``submit`` and ``map`` but starts a fresh executor in a
child on its first use there (``os.register_at_fork`` bumps a counter in every child; the pool
compares it with the one it was made under, a plain integer read per call). The parent's
executor is left alone in the child (its locks may be held by threads that no longer exist);
the parent keeps using its own.

    pool = ForkSafePool(1)
    pool.submit(fn, *args).result()     # in the parent, and in any forked child
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

__all__ = ["ForkSafePool", "fork_generation"]

_GENERATION = 0


def _after_fork_in_child() -> None:
    global _GENERATION
    _GENERATION += 1


if hasattr(os, "register_at_fork"):  # POSIX; elsewhere there is no fork to survive
    os.register_at_fork(after_in_child=_after_fork_in_child)


def fork_generation() -> int:
    """How many ``os.fork()`` calls separate this process from the one that imported mpcil.

    Returns:
        0 in that process, 1 in its children, 2 in their children, ...
    """
    return _GENERATION


class ForkSafePool:
    """``ThreadPoolExecutor(workers)`` made again in a forked child (module docstring).

    Args:
        workers: worker threads (>= 1).
        name: prefix of the threads' names.
    """

    def __init__(self, workers: int, name: str = "mpcil") -> None:
        if isinstance(workers, bool) or int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = int(workers)
        self.name = name
        self._generation = -1
        self._executor: ThreadPoolExecutor | None = None

    def executor(self) -> ThreadPoolExecutor:
        """This process's executor (made on first use, and again after a fork).

        Returns:
            The executor.
        """
        if self._executor is None or self._generation != _GENERATION:
            self._executor = ThreadPoolExecutor(self.workers, thread_name_prefix=self.name)
            self._generation = _GENERATION
        return self._executor

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Run ``fn(*args)`` on a worker thread.

        Args:
            fn: the function.
            *args: its arguments.

        Returns:
            Its future.
        """
        return self.executor().submit(fn, *args)

    def map(self, fn: Callable[..., Any], *iterables: Iterable[Any]) -> Iterator[Any]:
        """``fn`` over ``iterables`` on the worker threads, results in order.

        Args:
            fn: the function.
            *iterables: its arguments.

        Returns:
            An iterator over the results.
        """
        return self.executor().map(fn, *iterables)

    def shutdown(self, wait: bool = True) -> None:
        """Shut down this process's executor (a copy inherited from the parent is dropped).

        Args:
            wait: wait for the running tasks.
        """
        executor, self._executor = self._executor, None
        if executor is not None and self._generation == _GENERATION:
            executor.shutdown(wait=wait)

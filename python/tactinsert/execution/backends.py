"""The executor interface, its serial and local-process backends, and the choice of a backend.

A task is a module-level (picklable) function and its arguments; ``Executor.submit`` returns a
``concurrent.futures.Future`` for its result, and ``as_completed`` yields the futures as they
finish (checking a cancel event between polls), so that every backend is driven by the same
loop. What a task declares it needs (``Resources``) is honoured by Ray, which places it on a node
with that many free CPUs and GPUs; the process pool runs one task per process, whatever it
declares, and the serial backend runs them one after another in this process.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

# What each task process starts with: one native (rayon) and one OpenMP thread. A task is one
# env and one small network at a time; more threads per process only contend on a small machine.
TASK_THREAD_ENV: dict[str, str] = {"RAYON_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


# s: how often ``as_completed`` wakes up to look at its cancel event
POLL_S = 0.5


@dataclass(frozen=True)
class Resources:
    """What one task needs: CPUs (may be fractional) and GPUs (0: none; a fraction shares
    one). Ray schedules by them; the other backends run one task per process or in turn."""

    cpus: float = 1.0
    gpus: float = 0.0

    def __post_init__(self) -> None:
        if not self.cpus > 0:
            raise ValueError(f"cpus: expected a number > 0, got {self.cpus!r}")
        if not self.gpus >= 0:
            raise ValueError(f"gpus: expected a number >= 0, got {self.gpus!r}")


class Executor:
    """Runs tasks and returns futures of their results; see the module docstring.

    ``kind`` names the backend, ``slots`` is how many tasks it runs at once (for sizing
    chunks), ``startup_s`` what its start cost (s). Use it as a context manager: leaving the
    block by an exception cancels what is still running."""

    kind = "base"

    def __init__(self) -> None:
        self.startup_s = 0.0

    @property
    def slots(self) -> int:
        """How many one-CPU tasks run at once."""
        return 1

    @property
    def gpus(self) -> float:
        """How many GPUs tasks can ask for (Ray's cluster; 0 for the local backends, whose
        tasks use whatever device their config names)."""
        return 0.0

    def share(self, obj: Any) -> Any:
        """A handle of ``obj`` to pass to many tasks (Ray stores it once in its object store;
        the others pass the object itself)."""
        return obj

    def submit(
        self,
        fn: Callable[..., Any],
        *args: Any,
        resources: Resources | None = None,
        name: str = "",
    ) -> cf.Future:
        """Run ``fn(*args)`` as a task needing ``resources``; ``name`` labels it (Ray's
        dashboard and logs)."""
        raise NotImplementedError

    def cancel(self, futures: Iterable[cf.Future]) -> None:
        """Stop the tasks of ``futures`` that have not finished (those running are killed)."""
        for f in futures:
            f.cancel()

    def close(self) -> None:
        """Release the backend's processes (a connected Ray cluster is left running)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()


def as_completed(
    executor: Executor, futures: Iterable[cf.Future], cancel: Any = None
) -> Iterator[cf.Future]:
    """The futures as they finish. ``cancel`` (a ``threading.Event``): once set, the tasks
    still running are stopped and KeyboardInterrupt is raised."""
    pending = set(futures)
    while pending:
        done, pending = cf.wait(pending, timeout=POLL_S, return_when=cf.FIRST_COMPLETED)
        yield from done
        if cancel is not None and cancel.is_set() and pending:
            executor.cancel(pending)
            raise KeyboardInterrupt("cancelled")


class SerialExecutor(Executor):
    """Every task in this process, at the moment it is submitted (its future is done when
    ``submit`` returns, with its result or its exception)."""

    kind = "serial"

    def submit(
        self,
        fn: Callable[..., Any],
        *args: Any,
        resources: Resources | None = None,
        name: str = "",
    ) -> cf.Future:
        """Run ``fn(*args)`` now; the returned future holds its result or exception."""
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args))
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # the caller sees it from result(), as with a pool
            fut.set_exception(exc)
        return fut


def _init_task_process() -> None:
    """A pool process: Ctrl-C is the parent's to handle, one native and one OpenMP thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(TASK_THREAD_ENV)


class ProcessExecutor(Executor):
    """``workers`` local processes (spawn context), one task each at a time; the arguments and
    results must pickle. A process that dies fails its task (``BrokenProcessPool``): no retry,
    which is Ray's."""

    kind = "process"

    def __init__(self, workers: int) -> None:
        super().__init__()
        if workers < 1:
            raise ValueError(f"workers: expected >= 1, got {workers}")
        self.workers = int(workers)
        t0 = time.perf_counter()
        self.pool = cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=mp.get_context("spawn"),
            initializer=_init_task_process,
        )
        self.startup_s = time.perf_counter() - t0  # the processes start with the first tasks

    @property
    def slots(self) -> int:
        """The number of processes."""
        return self.workers

    def submit(
        self,
        fn: Callable[..., Any],
        *args: Any,
        resources: Resources | None = None,
        name: str = "",
    ) -> cf.Future:
        """Queue ``fn(*args)`` for the next free process."""
        return self.pool.submit(fn, *args)

    def cancel(self, futures: Iterable[cf.Future]) -> None:
        """Drop the queued tasks and kill the processes (a running task cannot be cancelled
        otherwise); the pool is unusable afterwards."""
        for f in futures:
            f.cancel()
        self._terminate()

    def _terminate(self) -> None:
        # concurrent.futures has no public way to stop a running task: its processes are ended
        # here, as multiprocessing.Pool.terminate does.
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join()

    def close(self) -> None:
        """Wait for the running tasks and end the processes."""
        self.pool.shutdown(wait=True, cancel_futures=True)

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self._terminate()
        else:
            self.close()


def make_executor(
    workers: int = 1,
    ray: str | None = None,
    dashboard: bool = False,
    num_cpus: int | None = None,
) -> Executor:
    """The backend the command line asks for: Ray when ``ray`` is given (``"local"``: a new
    local instance of ``num_cpus`` CPUs, default all; ``"auto"`` or ``HOST:PORT``: an existing
    cluster), else a pool of ``workers`` processes, else (one worker) the serial backend."""
    if ray is not None:
        from tactinsert.execution.ray_backend import RayExecutor

        return RayExecutor(
            address=None if ray == "local" else ray, num_cpus=num_cpus, dashboard=dashboard
        )
    if workers > 1:
        return ProcessExecutor(workers)
    return SerialExecutor()

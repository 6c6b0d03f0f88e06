"""The Ray backend of the executor: tasks on a local Ray instance or an existing cluster.

Ray is an optional extra (``pip install tactinsert[ray]``): it is imported when a
``RayExecutor`` is made, never at the import of this module, and its absence is a
``RayMissingError`` that names the extra. Each task is a Ray task with the CPUs and GPUs it
declares and ``max_retries`` retries of a task whose worker process or node died (an exception
raised by the task itself is not retried: it would fail again). Every node of a cluster needs
tactinsert installed, at the same version, and the output folder at the same path (a shared
filesystem; docs/guide.md).
"""

from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable, Iterable
from typing import Any

from tactinsert.execution.backends import TASK_THREAD_ENV, Executor, Resources

RAY_EXTRA_HINT = "pip install tactinsert[ray]"


# Retries of a task whose worker died (Ray's default for tasks is 3).
MAX_RETRIES = 3


class RayMissingError(ValueError):
    """Ray was asked for but is not installed (the ``ray`` extra)."""


def import_ray() -> Any:
    """The ``ray`` module, or RayMissingError naming the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise RayMissingError(
            f"--ray: Ray is not installed ({exc}); install the extra: {RAY_EXTRA_HINT}"
        ) from None
    return ray


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    """The body of every Ray task: ``fn(*args)`` (Ray resolves the shared handles first)."""
    return fn(*args)


def init_ray(
    address: str | None = None,
    num_cpus: int | None = None,
    dashboard: bool = False,
) -> bool:
    """Connect to Ray unless this process already is: a new local instance (``address``
    None; ``num_cpus`` CPUs, default all) or the cluster at ``address`` (``"auto"``: the one
    started on this machine with ``ray start``). The dashboard is off unless ``dashboard``.
    Returns whether this call started the connection (and so should end it)."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {
        "include_dashboard": dashboard,
        "runtime_env": {"env_vars": dict(TASK_THREAD_ENV)},
        "logging_level": "WARNING",
    }
    if address is None:
        if num_cpus is not None:
            kwargs["num_cpus"] = int(num_cpus)
    else:
        kwargs["address"] = address
    ray.init(**kwargs)
    return True


class RayExecutor(Executor):
    """Tasks as Ray tasks (see the module docstring). ``address``, ``num_cpus`` and
    ``dashboard`` as ``init_ray``; a Ray connection made before (a test's ``ray.init``, a
    Tune trial) is used as it is and left open by ``close``."""

    kind = "ray"

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        dashboard: bool = False,
        max_retries: int = MAX_RETRIES,
    ) -> None:
        super().__init__()
        if max_retries < 0:
            raise ValueError(f"max_retries: expected >= 0, got {max_retries}")
        t0 = time.perf_counter()
        self.ray = import_ray()
        self.owned = init_ray(address, num_cpus, dashboard)
        self.max_retries = int(max_retries)
        self._remote = self.ray.remote(_call)
        self._refs: dict[cf.Future, Any] = {}
        self.startup_s = time.perf_counter() - t0

    @property
    def slots(self) -> int:
        """The cluster's CPUs."""
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    @property
    def gpus(self) -> float:
        """The cluster's GPUs."""
        return float(self.ray.cluster_resources().get("GPU", 0.0))

    def share(self, obj: Any) -> Any:
        """``obj`` put once in Ray's object store; tasks receive the object."""
        return self.ray.put(obj)

    def submit(
        self,
        fn: Callable[..., Any],
        *args: Any,
        resources: Resources | None = None,
        name: str = "",
    ) -> cf.Future:
        """``fn(*args)`` as a Ray task with the CPUs and GPUs of ``resources``."""
        r = resources or Resources()
        ref = self._remote.options(
            num_cpus=r.cpus,
            num_gpus=r.gpus,
            max_retries=self.max_retries,
            retry_exceptions=False,
            name=name or getattr(fn, "__name__", "task"),
        ).remote(fn, *args)
        fut = ref.future()
        self._refs[fut] = ref
        fut.add_done_callback(lambda f: self._refs.pop(f, None))
        return fut

    def cancel(self, futures: Iterable[cf.Future]) -> None:
        """Cancel the tasks (those running are killed: ``ray.cancel(force=True)``)."""
        for f in futures:
            ref = self._refs.get(f)
            if ref is not None and not f.done():
                self.ray.cancel(ref, force=True)

    def close(self) -> None:
        """Cancel what is still running and end the Ray connection if this executor made it."""
        self.cancel(list(self._refs))
        if self.owned:
            self.ray.shutdown()
            self.owned = False

"""Where trainings and evaluation chunks run: one interface, three backends.

An ``Executor`` takes tasks (a picklable function and its arguments) with the resources each
declares (``Resources``: CPUs, GPUs) and hands back ``concurrent.futures.Future`` objects that
complete as the tasks finish, so that a caller can journal each result as it arrives. The
backends:

- ``SerialExecutor`` (``backends``): in this process, one task at a time;
- ``ProcessExecutor`` (``backends``): a pool of local processes (spawn), what ``evaluate
  --workers`` and ``reproduce --workers`` use;
- ``RayExecutor`` (``ray_backend``): Ray tasks, on a local Ray instance or an existing cluster
  (``--ray auto`` or ``--ray ADDRESS``), with Ray's retries of a task whose worker died.

``make_executor`` picks one from the command line's ``--workers`` and ``--ray``. The tasks
themselves (a training that resumes from its last checkpoint, a chunk of evaluation trials) are
in ``tasks``; the sweep on Ray Tune is in ``sweep``.
"""

from __future__ import annotations

from tactinsert.execution.backends import (
    Executor,
    ProcessExecutor,
    Resources,
    SerialExecutor,
    make_executor,
)
from tactinsert.execution.ray_backend import RAY_EXTRA_HINT, RayExecutor, RayMissingError

__all__ = [
    "RAY_EXTRA_HINT",
    "Executor",
    "ProcessExecutor",
    "RayExecutor",
    "RayMissingError",
    "Resources",
    "SerialExecutor",
    "make_executor",
]

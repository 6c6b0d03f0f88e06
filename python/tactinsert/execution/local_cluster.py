"""Ray nodes started on this machine (``ray start --block``), for a cluster of several nodes on
one host: the two-node tests and the executor benchmark's scaling run. Each node runs in its own
process group, so stopping it also ends the Ray processes it started."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for a head node)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_node(args: list[str], log: Path | None = None) -> subprocess.Popen:
    """``ray start --block ARGS`` in its own process group, its output into ``log`` (or
    discarded); usage statistics off."""
    ray = Path(sys.executable).parent / "ray"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    out = log.open("w") if log is not None else subprocess.DEVNULL
    try:
        return subprocess.Popen(
            [str(ray), "start", "--block", "--disable-usage-stats", *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    finally:
        if log is not None:
            out.close()


def stop_node(proc: subprocess.Popen) -> None:
    """End a node: Ctrl-C to ``ray start --block`` (it ends the Ray processes it started), then
    SIGKILL to its whole process group (the raylet's workers included)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=20)

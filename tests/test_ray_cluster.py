"""A two-node Ray cluster started on this machine (a head and a second node on 127.0.0.1, one
CPU each, stopped by the fixture whatever happens): an evaluation and a tiny sweep give the
serial results, also when a worker running a trial is killed mid-training and when the driver
is killed and the sweep is run again (Tune's restore)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import ray

from ray_support import assert_same_trials, shared_reference, tiny_spec
from tactinsert.agents.baselines import RandomPolicy
from tactinsert.evaluation import runner as ev
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.execution import RayExecutor
from tactinsert.execution.local_cluster import free_port, start_node, stop_node
from tactinsert.execution.sweep import TUNE_DIR, run_sweep, trial_key
from tactinsert.execution.tasks import WORKER_FILE

pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.usefixtures("one_torch_thread")]

TESTS = Path(__file__).resolve().parent
START_S = 90.0  # s: the most a node may take to start on the small shared machine


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The address of a two-node cluster of one CPU per node, for the module."""
    logs = tmp_path_factory.mktemp("ray_logs")
    temp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # short: Ray's socket paths are limited
    port = free_port()
    address = f"127.0.0.1:{port}"
    nodes: list[subprocess.Popen] = []
    try:
        nodes.append(
            start_node(
                [
                    "--head",
                    "--node-ip-address=127.0.0.1",
                    f"--port={port}",
                    "--num-cpus=1",
                    "--include-dashboard=false",
                    f"--temp-dir={temp}",
                ],
                logs / "head.log",
            )
        )
        _wait_for(lambda: _connectable(port), "the head node", logs / "head.log")
        nodes.append(
            start_node(
                [f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1"],
                logs / "worker.log",
            )
        )
        ray.init(address=address, logging_level="WARNING")
        try:
            _wait_for(
                lambda: ray.cluster_resources().get("CPU", 0) == 2,
                "the second node",
                logs / "worker.log",
            )
            assert sum(n["Alive"] for n in ray.nodes()) == 2
        finally:
            ray.shutdown()
        yield address
    finally:
        for proc in reversed(nodes):
            stop_node(proc)


def _connectable(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _wait_for(cond, what: str, log: Path) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > START_S:
            pytest.fail(f"{what} did not start in {START_S:.0f} s:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny sweep run serially, without Ray."""
    return shared_reference(tmp_path_factory)


def test_an_evaluation_across_two_nodes_is_the_serial_one(cluster):
    cfg = EvalConfig(objects=("hexagon", "ellipse"), trials=8, seed=11)
    serial = ev.evaluate(
        RandomPolicy(), cfg, name="r", env_factory=ev.make_fake_env, progress=False
    )
    with RayExecutor(address=cluster) as r:
        assert r.slots == 2
        spread = ev.evaluate(
            RandomPolicy(), cfg, name="r", env_factory=ev.make_fake_env, progress=False,
            executor=r, chunk=2,
        )  # fmt: skip
    assert spread.trials == serial.trials


def _wait_for_checkpoint(run: Path, timeout: float = 120.0) -> dict:
    t0 = time.monotonic()
    while not ((run / "checkpoint.pt").is_file() and (run / WORKER_FILE).is_file()):
        assert time.monotonic() - t0 < timeout, f"no checkpoint in {run}"
        time.sleep(0.05)
    return json.loads((run / WORKER_FILE).read_text())


def test_a_worker_killed_mid_training_is_retried_and_the_sweep_is_the_serial_one(
    cluster, reference, tmp_path
):
    spec = tiny_spec(tmp_path / "sweep")
    run = spec.out / "runs" / trial_key(spec.points()[0])
    killed: dict = {}

    def kill_when_checkpointed() -> None:
        worker = _wait_for_checkpoint(run)
        killed["mid_training"] = not (run / "summary.json").is_file()
        os.kill(worker["pid"], signal.SIGKILL)
        killed["pid"] = worker["pid"]

    watcher = threading.Thread(target=kill_when_checkpointed, daemon=True)
    watcher.start()
    rows = run_sweep(spec, address=cluster, verbose=0)
    watcher.join(timeout=5)
    assert killed.get("mid_training") is True
    assert json.loads((run / WORKER_FILE).read_text())["pid"] != killed["pid"]  # a new worker
    assert [r["status"] for r in rows] == ["done", "done"]
    assert_same_trials(spec, reference)


DRIVER = """
import sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from ray_support import tiny_spec
from tactinsert.execution.sweep import run_sweep
run_sweep(tiny_spec(Path({out!r})), address={address!r}, verbose=0)
"""


def test_a_killed_driver_is_resumed_by_running_the_sweep_again(cluster, reference, tmp_path):
    spec = tiny_spec(tmp_path / "sweep")
    code = DRIVER.format(tests=str(TESTS), out=str(spec.out), address=cluster)
    env = {**os.environ, "TUNE_GLOBAL_CHECKPOINT_S": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    with (tmp_path / "driver.log").open("w") as log:
        driver = subprocess.Popen(
            [sys.executable, "-c", code],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    try:
        run = spec.out / "runs" / trial_key(spec.points()[0])
        worker = _wait_for_checkpoint(run)
        t0 = time.monotonic()
        while not list((spec.out / TUNE_DIR).glob("experiment_state*.json")):
            assert time.monotonic() - t0 < 60, (tmp_path / "driver.log").read_text()[-3000:]
            time.sleep(0.05)
        assert not (run / "summary.json").is_file()  # the kill lands mid-training
        os.killpg(driver.pid, signal.SIGKILL)
        driver.wait(timeout=20)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait(timeout=20)
    # Ray ends the dead driver's trials; the rerun must not race one still writing its folder.
    t0 = time.monotonic()
    while _alive(worker["pid"]):
        assert time.monotonic() - t0 < 60, "the dead driver's trial kept running"
        time.sleep(0.1)
    logs: list[str] = []
    rows = run_sweep(spec, address=cluster, verbose=0, log=logs.append)
    assert any("resuming" in line for line in logs)
    assert [r["status"] for r in rows] == ["done", "done"]
    assert_same_trials(spec, reference)

"""The executor on a real local Ray instance: evaluation chunks and a tiny Tune sweep on the fake
env give what the serial run gives; chunks stream into the journal; Ray missing names the extra."""

from __future__ import annotations

import json
import sys

import pytest
import ray

from ray_support import assert_same_trials, serial_reference, tiny_spec
from tactinsert.agents.baselines import RandomPolicy
from tactinsert.cli import main
from tactinsert.evaluation import runner as ev
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.execution import RAY_EXTRA_HINT, RayExecutor, RayMissingError, Resources
from tactinsert.execution.backends import SerialExecutor, as_completed
from tactinsert.execution.ray_backend import import_ray
from tactinsert.execution.sweep import RESULTS_CSV, run_sweep

pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.usefixtures("one_torch_thread")]


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of 2 CPUs, no dashboard, for the module; shut down after."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        yield
    finally:
        ray.shutdown()


def test_executors_agree_and_a_connected_ray_is_left_open(local_ray):
    with SerialExecutor() as s:
        serial = sorted(
            f.result() for f in as_completed(s, [s.submit(pow, i, 2) for i in range(6)])
        )
    with RayExecutor() as r:
        assert not r.owned and r.slots == 2
        futs = [r.submit(pow, i, 2, resources=Resources(cpus=0.5)) for i in range(6)]
        on_ray = sorted(f.result() for f in as_completed(r, futs))
    assert serial == on_ray == [i * i for i in range(6)]
    assert ray.is_initialized()  # the test's connection, not the executor's
    with pytest.raises(ValueError, match="cpus"):
        Resources(cpus=0)


def test_evaluation_on_ray_is_the_serial_one_and_streams_into_the_journal(local_ray, tmp_path):
    cfg = EvalConfig(objects=("cylinder", "cuboid", "charger"), trials=7, seed=3)
    pol = RandomPolicy()
    serial = ev.evaluate(pol, cfg, name="r", env_factory=ev.make_fake_env, progress=False)
    journal = tmp_path / "trials.jsonl"
    with RayExecutor() as r:
        on_ray = ev.evaluate(
            pol,
            cfg,
            name="r",
            env_factory=ev.make_fake_env,
            progress=False,
            executor=r,
            chunk=3,
            journal=journal,
        )
    assert on_ray.trials == serial.trials  # every field of every trial, in the protocol's order
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + 21 and "evaluation" in json.loads(lines[0])
    # A driver that died after 8 trials had been journaled: a rerun runs the other 13 only.
    journal.write_text("\n".join(lines[:9]) + "\n")
    with RayExecutor() as r:
        resumed = ev.evaluate(
            pol,
            cfg,
            name="r",
            env_factory=ev.make_fake_env,
            progress=False,
            executor=r,
            chunk=3,
            journal=journal,
        )
    again = journal.read_text().splitlines()
    assert again[:9] == lines[:9] and len(again) == 1 + 21  # nothing ran twice
    assert resumed.trials == serial.trials


def test_a_tiny_sweep_on_ray_tune_is_the_serial_run(local_ray, tmp_path):
    spec = tiny_spec(tmp_path / "sweep")
    rows = run_sweep(spec, verbose=0)
    assert [(r["seed"], r["status"]) for r in rows] == [(0, "done"), (1, "done")]
    assert all(r["eval_success"] is not None and r["attempts_total"] >= 40 for r in rows)
    assert (spec.out / RESULTS_CSV).is_file() and (spec.out / "tune").is_dir()
    assert_same_trials(spec, serial_reference(spec, tmp_path / "serial"))
    # the same sweep again: restored, nothing to run, the same table
    assert run_sweep(spec, verbose=0) == rows


def test_ray_missing_names_the_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(RayMissingError, match=RAY_EXTRA_HINT.replace("[", r"\[")):
        import_ray()
    argv = ["evaluate", "zero", "--ray", "--trials", "1", "--out", str(tmp_path / "e")]
    assert main([*argv, "--no-progress"]) == 2
    assert not (tmp_path / "e").exists()
    err = capsys.readouterr().err
    assert RAY_EXTRA_HINT in err and "Traceback" not in err

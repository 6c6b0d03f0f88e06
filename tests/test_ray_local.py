"""The executor on a real local Ray instance: evaluation chunks and a tiny Tune sweep on the fake
env give what the serial run gives; chunks stream into the journal; Ray missing names the extra."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import pytest
import ray

from ray_support import assert_same_trials, shared_reference, tiny_spec
from tactinsert.agents.baselines import RandomPolicy
from tactinsert.cli import main
from tactinsert.evaluation import runner as ev
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.execution import RAY_EXTRA_HINT, RayExecutor, RayMissingError, Resources
from tactinsert.execution.backends import TASK_THREAD_ENV, SerialExecutor, as_completed
from tactinsert.execution.ray_backend import import_ray
from tactinsert.execution.sweep import (
    RESULTS_CSV,
    SweepSpec,
    parse_axes,
    run_sweep,
    split_values,
    trial_config,
)
from tactinsert.reproduction.pipeline import reproduce
from tactinsert.training.setup import resolve_device

pytestmark = [pytest.mark.xdist_group("ray"), pytest.mark.usefixtures("one_torch_thread")]


TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of 2 CPUs, no dashboard, for the module; shut down after. Its
    workers can import the test modules (the stub trainer and policies of test_reproduce)."""
    env = {**TASK_THREAD_ENV, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path])}
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        logging_level="WARNING",
        runtime_env={"env_vars": env},
    )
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


def test_a_tiny_sweep_on_ray_tune_is_the_serial_run(local_ray, tmp_path, tmp_path_factory):
    spec = tiny_spec(tmp_path / "sweep")
    rows = run_sweep(spec, verbose=0)
    assert [(r["seed"], r["status"]) for r in rows] == [(0, "done"), (1, "done")]
    assert all(r["eval_success"] is not None and r["attempts_total"] >= 30 for r in rows)
    assert (spec.out / RESULTS_CSV).is_file() and (spec.out / "tune").is_dir()
    # each trial reported its training to Tune as it went, then its evaluation
    reports = [
        [json.loads(line) for line in p.read_text().splitlines()]
        for p in (spec.out / "tune").glob("*/result.json")
    ]
    assert len(reports) == 2
    for rep in reports:
        assert len(rep) >= 3 and all("rolling_success" in r for r in rep)
        assert "eval_success" not in rep[0] and "eval_success" in rep[-1]
    assert_same_trials(spec, shared_reference(tmp_path_factory))


def test_ray_missing_names_the_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(RayMissingError, match=RAY_EXTRA_HINT.replace("[", r"\[")):
        import_ray()
    argv = ["evaluate", "zero", "--ray", "--trials", "1", "--out", str(tmp_path / "e")]
    assert main([*argv, "--no-progress"]) == 2
    assert not (tmp_path / "e").exists()
    err = capsys.readouterr().err
    assert RAY_EXTRA_HINT in err and "Traceback" not in err


def test_reproduce_on_ray_gives_the_sequential_table(local_ray, tmp_path):
    """Every training at once as a Ray task, each evaluation's chunks as its training ends: the
    table of the sequential pipeline (stub trainer and fake env of test_reproduce)."""
    from test_reproduce import CountingLoader, StubTrainer, small_cfg

    def go(out: Path, executor):
        return reproduce(
            small_cfg(out, policies=("rl_star", "sl"), scripted=("oracle",)),
            train_fn=StubTrainer(),
            load_fn=CountingLoader(),
            env_factory=ev.make_fake_env,
            make_plots=False,
            log=lambda _: None,
            executor=executor,
        )

    sequential = go(tmp_path / "seq", None)
    with RayExecutor() as r:
        on_ray = go(tmp_path / "ray", r)
    assert [x.policy for x in on_ray.results] == ["rl_star", "bootstrap", "sl", "oracle"]
    assert [x.policy for x in sequential.results] == [x.policy for x in on_ray.results]
    for a, b in zip(sequential.results, on_ray.results, strict=True):
        assert a.trials == b.trials
    assert (tmp_path / "seq" / "table_i.csv").read_text() == (
        tmp_path / "ray" / "table_i.csv"
    ).read_text()
    state = json.loads((tmp_path / "ray" / "reproduce.json").read_text())
    assert set(state["trained"]) == {"rl_star", "sl", "bootstrap"}
    assert {v["executor"] for v in state["evaluated"].values()} == {"ray"}


def test_the_device_is_resolved_and_a_gpu_trial_needs_a_gpu(local_ray, tmp_path):
    """CPU by default; auto is the GPU where torch sees one; a GPU torch does not see, or more
    GPUs than the Ray cluster has, is refused before any work."""
    import torch

    assert resolve_device("cpu") == torch.device("cpu")
    gpu = torch.cuda.is_available()
    assert resolve_device("auto").type == ("cuda" if gpu else "cpu")
    n = torch.cuda.device_count() if gpu else 0
    with pytest.raises(ValueError, match="run.device"):
        resolve_device(f"cuda:{n}")
    with pytest.raises(ValueError, match="run.device"):
        resolve_device("tpu")
    spec = tiny_spec(tmp_path / "gpu", seeds=(0,))
    assert trial_config(spec.points()[0], spec.common()).run.device == "cpu"
    wants = dataclasses.replace(spec, gpus=1.0)
    assert trial_config(wants.points()[0], wants.common()).run.device == "cuda"
    more = dataclasses.replace(spec, gpus=ray.cluster_resources().get("GPU", 0.0) + 1)
    with pytest.raises(ValueError, match="--gpus-per-trial"):
        run_sweep(more, verbose=0)


def test_sweep_axes_and_a_refused_override_fail_before_any_trial(tmp_path, capsys):
    assert split_values("256,512") == ["256", "512"]
    assert split_values("[16,16],[32, 32]") == ["[16,16]", "[32, 32]"]
    axes = parse_axes(["network.lstm_hidden=8,16", "td3.batch_size=16"], "--set")
    assert axes == (("network.lstm_hidden", ("8", "16")), ("td3.batch_size", ("16",)))
    spec = SweepSpec(out=tmp_path / "s", configs=("sl", "rl_star"), seeds=(0, 1, 2), sets=axes)
    points = spec.points()
    assert len(points) == 2 * 3 * 2 and len({str(p) for p in points}) == 12
    with pytest.raises(ValueError, match="--set"):
        parse_axes(["network.lstm_hidden"], "--set")
    out = tmp_path / "refused"
    argv = ["sweep", "--configs", "rl_star", "--set", "network.nope=1,2", "--out", str(out)]
    assert main(argv) == 2
    assert "network.nope" in capsys.readouterr().err and not (out / "tune").exists()
    assert main(["sweep", "--configs", "nope", "--out", str(out)]) == 1
    assert "config" in capsys.readouterr().err
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "other.txt").write_text("not a sweep")
    assert main(["sweep", "--configs", "rl_star", "--out", str(taken)]) == 1
    assert "a sweep resumes only its own folder" in capsys.readouterr().err
    assert sorted(p.name for p in taken.iterdir()) == ["other.txt"]

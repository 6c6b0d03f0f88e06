"""``reproduce`` resumes rather than restarts (stubbed trainer and fake env; fast)."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tactinsert import paper
from tactinsert.cli import main
from tactinsert.reproduction.pipeline import ReproduceConfig, reproduce
from tactinsert.reproduction.report import BOOTSTRAP
from test_evaluation import FakeLearnedPolicy, fake_factory

GAINS = {"rl_star": 0.9, "sl": 0.3, "rl_no_curriculum": 0.6, "rl_rgb": 0.7, "rl_ft": 0.5}


class StubTrainer:
    """Writes a checkpoint, metrics.csv and summary.json like the trainer. ``crash_on``: raise
    KeyboardInterrupt once in that config; ``stop_on``: return early once, summary unfinished
    (what the real trainer does on a first Ctrl-C)."""

    def __init__(self, crash_on: str | None = None, stop_on: str | None = None) -> None:
        self.calls: list[tuple[str, bool, int | None]] = []
        self.crash_on = crash_on
        self.stop_on = stop_on

    def __call__(self, config, out, seed=0, budget=None, resume=False, progress=True):
        out = Path(out)
        self.calls.append((config, resume, budget))
        out.mkdir(parents=True, exist_ok=True)
        if resume:
            assert (out / "checkpoint.pt").read_text().startswith("partial"), "resume of nothing"
        if config == self.crash_on:
            self.crash_on = None
            (out / "checkpoint.pt").write_text(f"partial {config}")
            raise KeyboardInterrupt
        if config == self.stop_on:
            self.stop_on = None
            (out / "checkpoint.pt").write_text(f"partial {config}")
            (out / "summary.json").write_text('{"finished": false}')
            return out
        (out / "checkpoint.pt").write_text(f"done {config} budget {budget}")
        rows = ["episode,attempts_total,env,object,reward,success,attempts,stage"]
        for e in range(40):
            env = "line_wall" if e < 20 else "hole"
            rows.append(f"{e},{3 * (e + 1)},{env},cylinder,{e / 4:.2f},{int(e % 3 == 0)},3,{env}")
        (out / "metrics.csv").write_text("\n".join(rows) + "\n")
        (out / "summary.json").write_text('{"finished": true}')
        return out


class CountingLoader:
    def __init__(self) -> None:
        self.loaded: list[str] = []

    def __call__(self, spec):
        from tactinsert.evaluation.runner import load_any

        p = Path(spec)
        if not p.exists():
            return load_any(spec)  # scripted rows
        name = p.parent.name if p.is_file() else p.name
        if p.name == "bootstrap_policy.pt":
            name = BOOTSTRAP
        self.loaded.append(name)
        gain = 0.1 if name == BOOTSTRAP else GAINS[name]
        return FakeLearnedPolicy(gain), name, {"path": str(p)}


def small_cfg(out: Path, **kw) -> ReproduceConfig:
    base = dict(
        out=out,
        trials=6,
        objects=("cylinder", "cuboid", "paper_box"),
        scripted=(),
        bootstrap=True,
        progress=False,
    )
    return ReproduceConfig(**{**base, **kw})


def run(cfg, trainer, loader):
    return reproduce(
        cfg,
        train_fn=trainer,
        load_fn=loader,
        env_factory=fake_factory(0.5),
        make_plots=False,
        log=lambda _: None,
    )


def test_reproduce_resumes_instead_of_restarting(tmp_path):
    cfg = small_cfg(tmp_path)
    t1, l1 = StubTrainer(crash_on="rl_no_curriculum"), CountingLoader()
    with pytest.raises(KeyboardInterrupt):
        run(cfg, t1, l1)
    assert t1.calls == [
        ("rl_star", False, None),
        ("rl_star", False, 1),  # the bootstrap row: RL*'s config stopped while still frozen
        ("sl", False, None),
        ("rl_no_curriculum", False, None),
    ]
    assert l1.loaded == ["rl_star", "bootstrap", "sl"]  # evaluated as soon as trained

    # Second invocation: finished trainings and evaluations are skipped; the interrupted one
    # resumes from its checkpoint; the rest start fresh.
    t2, l2 = StubTrainer(), CountingLoader()
    out2 = run(cfg, t2, l2)
    assert t2.calls == [
        ("rl_no_curriculum", True, None),
        ("rl_rgb", False, None),
        ("rl_ft", False, None),
    ]
    assert l2.loaded == ["rl_no_curriculum", "rl_rgb", "rl_ft"]
    assert [r.policy for r in out2.results] == ["rl_star", BOOTSTRAP, *paper.POLICIES[1:]]

    # Third: nothing left to do, and the same table as a straight run would give.
    t3, l3 = StubTrainer(), CountingLoader()
    out3 = run(cfg, t3, l3)
    assert t3.calls == [] and l3.loaded == []
    assert out3.table_md == out2.table_md
    straight = run(small_cfg(tmp_path / "straight"), StubTrainer(), CountingLoader())

    def body(md: str) -> list[str]:  # without the lines that name --out and the wall times
        return [x for x in md.splitlines() if not x.startswith(("Command:", "Machine:"))]

    assert body(straight.table_md) == body(out3.table_md)
    assert out3.table_md.count("Machine:") == 1
    import torch

    from tactinsert.versions import software_versions

    assert f"torch {torch.__version__}," in out3.table_md  # the software it was produced with
    assert software_versions()["torch"] == torch.__version__
    state = json.loads((tmp_path / "reproduce.json").read_text())
    assert set(state["trained"]) == {*paper.POLICIES, BOOTSTRAP}
    assert state["trained"]["rl_no_curriculum"]["resumed"] is True
    assert set(state["wall_s"]["train"]) == {*paper.POLICIES, BOOTSTRAP}  # interrupted one too
    # RL* beat its bootstrap (gain 0.9 vs 0.1 in the fake), and the margin says so.
    m = out3.margin
    assert m is not None and m["margin_points"] == pytest.approx(m["rl_star"] - m["bootstrap"])
    assert m["margin_points"] > 0
    assert "Learning check" in out3.table_md


def test_a_bootstrap_snapshot_of_the_trainer_is_used_when_present(tmp_path):
    class Snapshotting(StubTrainer):
        def __call__(self, config, out, **kw):
            run = super().__call__(config, out, **kw)
            (Path(out) / "bootstrap_policy.pt").write_text("bootstrap actor")
            return run

    cfg = small_cfg(tmp_path, policies=("rl_star",))
    t, loader = Snapshotting(), CountingLoader()
    res = run(cfg, t, loader)
    assert t.calls == [("rl_star", False, None)]  # no extra bootstrap-only run
    assert [r.policy for r in res.results] == ["rl_star", BOOTSTRAP]


def test_a_gracefully_stopped_training_stops_the_reproduction_and_resumes(tmp_path):
    cfg = small_cfg(tmp_path, policies=("sl", "rl_ft"), bootstrap=False)
    t1, l1 = StubTrainer(stop_on="rl_ft"), CountingLoader()
    with pytest.raises(KeyboardInterrupt):
        run(cfg, t1, l1)
    assert l1.loaded == ["sl"]  # the half-trained rl_ft was not evaluated
    t2, l2 = StubTrainer(), CountingLoader()
    run(cfg, t2, l2)
    assert t2.calls == [("rl_ft", True, None)] and l2.loaded == ["rl_ft"]


class FakeClock:
    """``time`` for ``tactinsert.reproduction.pipeline``: ``perf_counter`` reads ``now``, which only
    the test moves, so that the wall times recorded are known exactly."""

    def __init__(self) -> None:
        self.now = 100.0

    def perf_counter(self) -> float:
        return self.now

    strftime = staticmethod(time.strftime)
    gmtime = staticmethod(time.gmtime)


@pytest.fixture()
def clock(monkeypatch) -> FakeClock:
    import tactinsert.reproduction.pipeline as R

    fake = FakeClock()
    monkeypatch.setattr(R, "time", fake)
    return fake


def _wait_for(check: Callable[[], bool], what: str) -> None:
    """Poll ``check`` until it holds (a background thread's write); fail naming ``what`` if it
    never does."""
    pause = threading.Event()
    for _ in range(6000):
        if check():
            return
        pause.wait(0.01)
    pytest.fail(f"never happened: {what}")


def test_a_sigterm_during_a_training_still_records_its_wall_time(tmp_path, clock):
    """The CLI turns SIGTERM into Ctrl-C, so the interrupted step's time is counted."""
    import os
    import signal

    from tactinsert.cli import sigterm_as_ctrl_c

    class Terminated(StubTrainer):
        def __call__(self, config, out, **kw):
            if config == "rl_ft":
                clock.now += 0.5  # the training ran for 0.5 s
                os.kill(os.getpid(), signal.SIGTERM)
            return super().__call__(config, out, **kw)

    cfg = small_cfg(tmp_path, policies=("sl", "rl_ft"), bootstrap=False)
    with pytest.raises(KeyboardInterrupt), sigterm_as_ctrl_c():
        run(cfg, Terminated(), CountingLoader())
    state = json.loads((tmp_path / "reproduce.json").read_text())
    assert state["wall_s"]["train"]["rl_ft"] == 0.5 and "rl_ft" not in state["trained"]


def test_a_running_step_records_its_wall_time_as_it_goes(tmp_path, clock):
    """A step's time reaches the state file while it runs (what a kill, which no ``finally``
    sees, leaves of it), and its total at the end is the step's whole duration, counted once."""
    from tactinsert.reproduction.pipeline import State

    path = tmp_path / "reproduce.json"

    def on_disk() -> float | None:
        return json.loads(path.read_text()).get("wall_s", {}).get("train", {}).get("rl_star")

    state = State(path, {"seed": 0})
    with state.timed("train", "rl_star", every=0.01):
        clock.now += 2.5
        _wait_for(lambda: on_disk() == 2.5, "the ticker wrote the running step's 2.5 s")
        clock.now += 0.5
    assert on_disk() == 3.0  # the whole duration, each second counted once
    # a second invocation's step adds to it; an exception inside still counts
    with pytest.raises(RuntimeError), State(path, {"seed": 0}).timed("train", "rl_star"):
        clock.now += 0.75
        raise RuntimeError("stopped")
    assert on_disk() == 3.75


def test_retrained_checkpoint_is_evaluated_again(tmp_path):
    cfg = small_cfg(tmp_path, policies=("rl_star",), bootstrap=False)
    run(cfg, StubTrainer(), CountingLoader())
    (tmp_path / "runs" / "rl_star" / "checkpoint.pt").write_text("done rl_star, retrained")
    loader = CountingLoader()
    run(cfg, StubTrainer(), loader)
    assert loader.loaded == ["rl_star"]


def test_other_settings_in_the_same_folder_are_refused(tmp_path):
    run(small_cfg(tmp_path, policies=("sl",)), StubTrainer(), CountingLoader())
    with pytest.raises(ValueError, match="other settings"):
        run(small_cfg(tmp_path, policies=("sl",), trials=7), StubTrainer(), CountingLoader())


def test_a_folder_of_other_physics_is_refused(tmp_path, monkeypatch):
    """A reproduction made with the pyramidal friction cone is not resumed on
    the elliptic one: its trainings and evaluations would give a table of two simulators."""
    import dataclasses

    from tactinsert.sim import scenes

    pyramidal = dataclasses.replace(scenes.GraspPhysics(), cone="pyramidal")
    monkeypatch.setattr(scenes, "GraspPhysics", lambda: pyramidal)
    run(small_cfg(tmp_path, policies=("sl",)), StubTrainer(), CountingLoader())
    monkeypatch.undo()
    with pytest.raises(ValueError, match="other settings"):
        run(small_cfg(tmp_path, policies=("sl",)), StubTrainer(), CountingLoader())


def test_rows_can_be_added_to_a_finished_reproduction(tmp_path):
    run(small_cfg(tmp_path, policies=("sl",), bootstrap=False), StubTrainer(), CountingLoader())
    t, loader = StubTrainer(), CountingLoader()
    out = run(small_cfg(tmp_path, policies=("sl", "rl_ft"), bootstrap=False), t, loader)
    assert t.calls == [("rl_ft", False, None)] and loader.loaded == ["rl_ft"]
    assert [r.policy for r in out.results] == ["sl", "rl_ft"]


def test_a_resumed_reproduction_keeps_the_finished_rows_in_its_partial_table(tmp_path):
    """Rows evaluated by an earlier invocation stay in table_i.md while a new row trains, and
    after that training is interrupted (the table on disk is never emptied by a resume)."""
    run(
        small_cfg(tmp_path, policies=("sl", "rl_ft"), bootstrap=False),
        StubTrainer(),
        CountingLoader(),
    )
    cfg = small_cfg(tmp_path, policies=("sl", "rl_rgb", "rl_ft"), bootstrap=False, overlap=True)

    class LookThenCrash(StubTrainer):
        def __call__(self, config, out, **kw):
            self.table = (tmp_path / "table_i.md").read_text()
            return super().__call__(config, out, **kw)

    t = LookThenCrash(crash_on="rl_rgb")
    with pytest.raises(KeyboardInterrupt):
        run(cfg, t, CountingLoader())
    for md in (t.table, (tmp_path / "table_i.md").read_text()):
        assert "| SL | ours |" in md and "| RL F/T | ours |" in md
        assert "| RL RGB | ours |" not in md
    out = run(cfg, StubTrainer(), CountingLoader())  # resumes RGB, then the full table
    assert [r.policy for r in out.results] == ["sl", "rl_rgb", "rl_ft"]


def test_reproduce_writes_tables_and_plots(tmp_path):
    cfg = small_cfg(tmp_path, policies=("rl_star", "sl"), scripted=("zero",))
    res = reproduce(
        cfg,
        train_fn=StubTrainer(),
        load_fn=CountingLoader(),
        env_factory=fake_factory(0.5),
        log=lambda _: None,
    )
    for key in ("table_md", "table_csv", "table_json", "learning_curves", "success", "attempts"):
        assert res.paths[key].is_file() and res.paths[key].stat().st_size > 0, key
    assert res.paths["failures_rl_star"].read_bytes()[:4] == b"\x89PNG"
    md = res.paths["table_md"].read_text()
    assert "| RL* | ours |" in md and "| SL | ours |" in md and "zero" in md
    data = json.loads(res.paths["table_json"].read_text())
    assert data["paper"]["sl"]["cuboid"] == {"success": 15.2, "attempts": 3.83}
    csv_lines = res.paths["table_csv"].read_text().splitlines()
    assert len(csv_lines) == 1 + 4 * 3  # rl_star, bootstrap, sl, zero x 3 objects


def test_quick_preset_is_the_demo_job():
    q = ReproduceConfig.quick_preset()
    assert q.quick and q.bootstrap and q.policies == ("rl_star",)
    assert q.train_configs["rl_star"].endswith("_quick")
    assert q.budgets == {"rl_star": 2000} and q.trials == 50
    assert set(q.objects) == set(paper.TRAINING_OBJECTS)


def test_cli_evaluate_scripted_oracle(tmp_path, monkeypatch, capsys):
    import tactinsert.agents.baselines as bl
    import tactinsert.evaluation.runner as ev
    from test_evaluation import SCALE

    monkeypatch.setattr(ev, "make_env", fake_factory(0.0))
    monkeypatch.setattr(bl, "_default_action_scale", lambda: np.asarray(SCALE))
    rc = main(
        [
            "evaluate",
            "oracle",
            "--objects",
            "cylinder,cuboid",
            "--trials",
            "5",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "100.0" in out and (tmp_path / "summary.json").is_file()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert [o["object"] for o in s["objects"]] == ["cylinder", "cuboid"]
    capsys.readouterr()
    assert main(["evaluate", "oracle", "--objects", "teapot"]) == 2  # a usage error
    assert "argument --objects: unknown objects teapot" in capsys.readouterr().err


def test_env_opts_parse_json_values_else_strings():
    from tactinsert.commands.evaluate import parse_env_opts, parse_objects

    assert parse_env_opts(["decide_by=truth", "randomize_sensor=true", "x=0.5"]) == {
        "decide_by": "truth",
        "randomize_sensor": True,
        "x": 0.5,
    }
    with pytest.raises(ValueError):
        parse_env_opts(["novalue"])
    assert parse_objects("novel") == paper.NOVEL_OBJECTS
    assert parse_objects("cuboid, charger") == ("cuboid", "charger")


def _result(policy: str, success: dict[str, list[bool]], attempts: int = 2):
    from tactinsert.evaluation.protocol import EvalConfig
    from tactinsert.evaluation.results import EvalResult, ObjectResult, TrialRecord

    trials = [
        TrialRecord(policy, o, i, 0.001 * i, 0.0, 0.0, i, s, attempts if s else 15,
                    "success" if s else "max_attempts", 0.0, 0.0, 0.0, 0.0)
        for o, ss in success.items()
        for i, s in enumerate(ss)
    ]  # fmt: skip
    objs = [
        ObjectResult.from_trials(policy, o, [t for t in trials if t.object == o]) for o in success
    ]
    cfg = EvalConfig(objects=tuple(success), trials=len(next(iter(success.values()))))
    return EvalResult(policy, cfg, objs, trials)


def test_findings_follow_the_numbers():
    from tactinsert.reproduction.findings import findings

    n = 40
    allobj = paper.TABLE_OBJECTS

    def rates(**r):
        return {
            o: [i < round(n * r.get(o, r.get("default", 0.5))) for i in range(n)] for o in allobj
        }

    star = _result("rl_star", rates(default=0.95), attempts=2)
    sl = _result("sl", rates(default=0.5))
    nocur = _result("rl_no_curriculum", rates(default=0.95), attempts=4)  # as good, slower
    rgb = _result(
        "rl_rgb", rates(default=0.95, big_bottle=0.3, small_bottle=0.3, charger=0.3, paper_box=0.3)
    )
    ft = _result("rl_ft", rates(default=1.0, cuboid=0.5, charger=0.5, paper_box=0.5))
    f = {
        x.claim.split(" ")[0] + x.claim.split(" ")[1]: x
        for x in findings([star, sl, nocur, rgb, ft])
    }
    assert f["RL*inserts"].holds is True and "McNemar" in f["RL*inserts"].evidence
    assert f["Thecurriculum"].holds is False  # same successes: not better (p = 1)
    assert f["Flowgeneralizes"].holds is True
    assert f["F/Tis"].holds is True
    # RL* 95 % on every object and 2 attempts: above the paper's 89.6 % cuboid but below 97.1 %.
    assert f["RL*at"].holds is False and "cylinder 95.0 %" in f["RL*at"].evidence
    # Missing rows are reported as not evaluated, not as failures.
    g = findings([star])
    assert [x.holds for x in g][:4] == [None, None, None, None]


def test_failure_table_splits_the_protocol_distribution_in_halves():
    from tactinsert.evaluation.protocol import sample_trials
    from tactinsert.evaluation.results import TrialRecord
    from tactinsert.reproduction.plots import failure_table

    plan = sample_trials("cuboid", 2000, 0)
    r_cut = paper.EVAL_XY_RANGE * math.sqrt(2 / math.pi)
    trials = []
    for i, (x, y, th) in enumerate(plan.errors):
        both = abs(th) > paper.EVAL_THETA_RANGE / 2 and math.hypot(x, y) > r_cut
        trials.append(
            TrialRecord("p", "cuboid", i, x, y, th, 0, not both, 1, "", 0.0, 0.0, 0.0, 0.0)
        )
    q = failure_table(trials)
    assert q["large_theta_large_xy"] == 0.0 and q["small_theta_small_xy"] == 100.0
    for k in ("small_theta_small_xy", "small_theta_large_xy", "large_theta_small_xy"):
        assert q[k + "_n"] == pytest.approx(500, abs=80)  # each quadrant about a quarter


def test_overlapped_evaluation_gives_the_same_table(tmp_path):
    """overlap=True evaluates RL* in a background process while SL trains; the table is the
    serial one (picklable policy and env factory, as the real ones are)."""
    from tactinsert.evaluation.runner import make_fake_env

    def go(out: Path, overlap: bool):
        cfg = small_cfg(out, policies=("rl_star", "sl"), bootstrap=False, overlap=overlap)
        return reproduce(
            cfg,
            train_fn=StubTrainer(),
            load_fn=CountingLoader(),
            env_factory=make_fake_env,
            make_plots=False,
            log=lambda _: None,
        )

    serial, overlapped = go(tmp_path / "serial", False), go(tmp_path / "overlap", True)
    assert [r.policy for r in overlapped.results] == ["rl_star", "sl"]
    for a, b in zip(serial.results, overlapped.results, strict=True):
        assert a.trials == b.trials
    state = json.loads((tmp_path / "overlap" / "reproduce.json").read_text())
    assert state["evaluated"]["rl_star"]["background"] is True  # beside SL's training
    assert state["evaluated"]["sl"]["background"] is False  # nothing left to train
    # Wall-time options are not settings: the folder resumes with other values.
    again = go(tmp_path / "overlap", False)
    assert [r.trials for r in again.results] == [r.trials for r in overlapped.results]


def _gated_fake_env(signals: str, obs_mode: str, config):
    """``make_fake_env`` once the file ``release`` appears in ``signals``; it first leaves
    ``started`` there, and ``waited_out`` if the release never came (a picklable factory for
    the evaluation's worker process, with ``functools.partial``)."""
    from tactinsert.evaluation.runner import make_fake_env

    sig = Path(signals)
    (sig / "started").touch()
    pause = threading.Event()
    for _ in range(12000):
        if (sig / "release").exists():
            break
        pause.wait(0.01)
    else:
        (sig / "waited_out").touch()
    return make_fake_env(obs_mode, config)


def test_an_interrupted_training_stops_the_background_evaluation(tmp_path):
    """Ctrl-C (KeyboardInterrupt) in the training beside a background evaluation: the
    evaluation is cancelled at once (not waited for), not marked done, and redone on resume.
    The background evaluation's env is held until the test releases it, which it never does
    before the reproduction returns: had the reproduction waited for the evaluation, the env's
    wait would have run out (``waited_out``) and the evaluation finished."""
    import functools

    from tactinsert.evaluation.runner import make_fake_env

    sig = tmp_path / "signals"
    sig.mkdir()
    out = tmp_path / "repro"
    cfg = small_cfg(out, policies=("rl_star", "sl"), bootstrap=False, overlap=True)

    class StopWhenStarted(StubTrainer):
        def __call__(self, config, out, **kw):
            if config == "sl" and not kw.get("resume"):
                _wait_for(lambda: (sig / "started").exists(), "the background evaluation began")
                (Path(out) / "checkpoint.pt").parent.mkdir(parents=True, exist_ok=True)
                (Path(out) / "checkpoint.pt").write_text("partial sl")
                raise KeyboardInterrupt
            return super().__call__(config, out, **kw)

    with pytest.raises(KeyboardInterrupt):
        reproduce(
            cfg,
            train_fn=StopWhenStarted(),
            load_fn=CountingLoader(),
            env_factory=functools.partial(_gated_fake_env, str(sig)),
            make_plots=False,
            log=lambda _: None,
        )
    assert not (sig / "waited_out").exists()  # the evaluation was stopped, not waited for
    (sig / "release").touch()
    state = json.loads((out / "reproduce.json").read_text())
    assert "rl_star" in state["trained"] and state["evaluated"] == {}
    # resumed: RL*'s evaluation is done again, SL's training continues
    trainer = StubTrainer()
    res = reproduce(
        cfg,
        train_fn=trainer,
        load_fn=CountingLoader(),
        env_factory=make_fake_env,
        make_plots=False,
        log=lambda _: None,
    )
    assert trainer.calls == [("sl", True, None)]
    assert [r.policy for r in res.results] == ["rl_star", "sl"]
    state = json.loads((out / "reproduce.json").read_text())
    assert set(state["evaluated"]) == {"rl_star", "sl"}

"""``tactinsert reproduce`` and ``tactinsert bench`` through the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tactinsert import paper
from tactinsert.cli import main
from tactinsert.reproduction.report import BOOTSTRAP
from test_evaluation import fake_factory
from test_reproduce import CountingLoader, StubTrainer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture()
def stubbed_reproduce(monkeypatch):
    """``tactinsert.reproduction.pipeline.reproduce`` with the stub trainer, the counting loader
    and the fake env of tests/test_reproduce.py in place of training and MuJoCo; the rest of the
    pipeline (state file, evaluations, tables) is the real one. Yields the configurations the
    command passed and the stub trainer."""
    import tactinsert.reproduction.pipeline as R

    real = R.reproduce
    seen: list = []
    trainer = StubTrainer()

    def reproduce(cfg, **kw):
        assert kw == {}  # the command runs the default pipeline
        seen.append(cfg)
        return real(
            cfg,
            train_fn=trainer,
            load_fn=CountingLoader(),
            env_factory=fake_factory(0.5),
            make_plots=False,
            log=lambda _: None,
        )

    monkeypatch.setattr(R, "reproduce", reproduce)
    return seen, trainer


def test_reproduce_command_passes_its_flags_and_writes_the_table(
    tmp_path: Path, stubbed_reproduce, capsys: pytest.CaptureFixture[str]
) -> None:
    seen, trainer = stubbed_reproduce
    out = tmp_path / "repro"
    args = ["reproduce", "--out", str(out), "--seed", "3", "--trials", "4"]
    args += ["--policies", "sl,rl_ft", "--workers", "1", "--no-overlap", "--no-progress"]
    assert main(args) == 0
    (cfg,) = seen
    assert (cfg.out, cfg.seed, cfg.trials) == (out, 3, 4)
    assert tuple(cfg.policies) == ("sl", "rl_ft")
    assert (cfg.workers, cfg.overlap, cfg.progress, cfg.quick) == (1, False, False, False)
    assert trainer.calls == [("sl", False, None), ("rl_ft", False, None)]
    printed = capsys.readouterr().out
    assert "| SL | ours |" in printed and "| RL F/T | ours |" in printed
    table = out / "table_i.md"
    assert table.is_file() and f"table_md           {table}" in printed
    state = json.loads((out / "reproduce.json").read_text())
    assert set(state["trained"]) == {"sl", "rl_ft"}
    assert {"sl", "rl_ft"} <= set(state["evaluated"])
    # run again on the same folder: everything is done, nothing is trained again
    assert main(args) == 0
    assert len(trainer.calls) == 2


def test_reproduce_quick_is_the_demo_preset(tmp_path: Path, stubbed_reproduce, capsys) -> None:
    seen, trainer = stubbed_reproduce
    out = tmp_path / "demo"
    args = ["reproduce", "--quick", "--out", str(out), "--trials", "2", "--workers", "1"]
    assert main([*args, "--no-overlap", "--no-progress"]) == 0
    (cfg,) = seen
    assert cfg.quick and cfg.bootstrap and tuple(cfg.policies) == ("rl_star",)
    assert set(cfg.objects) == set(paper.TRAINING_OBJECTS) and cfg.trials == 2
    assert [c[0] for c in trainer.calls][0] == cfg.train_configs["rl_star"]
    printed = capsys.readouterr().out
    assert "learning: RL*" in printed and "untrained bootstrap" in printed
    state = json.loads((out / "reproduce.json").read_text())
    assert {"rl_star", BOOTSTRAP} <= set(state["evaluated"])


@pytest.mark.parametrize(
    ("flags", "names"),
    [
        (["--policies", "rl_star,teapot"], "--policies"),
        (["--workers", "0"], "--workers"),
        (["--trials", "-1"], "--trials"),
    ],
)
def test_reproduce_refuses_bad_flags_in_one_line(
    tmp_path: Path, stubbed_reproduce, capsys, flags: list[str], names: str
) -> None:
    seen, _ = stubbed_reproduce
    assert main(["reproduce", "--out", str(tmp_path / "r"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tactinsert reproduce: error: ") and names in err[-1], err
    assert "Traceback" not in "\n".join(err)
    assert seen == []  # refused before anything ran
    assert not (tmp_path / "r" / "reproduce.json").exists()


def test_bench_td3_pendulum_prints_its_json_line(capsys: pytest.CaptureFixture[str]) -> None:
    """The cheapest benchmark at its smallest: 200 env steps (all of them random, before any
    learning), then the evaluation of the untrained actor; the last line is its JSON record."""
    assert main(["bench", "td3-pendulum", "--steps", "200", "--seed", "1"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    rec = json.loads(last)
    assert rec["bench"] == "td3-pendulum" and rec["steps"] == 200
    assert rec["target"] == -250.0 and rec["passed"] is (rec["mean_return"] >= -250.0)
    assert rec["best_eval"] is None  # no evaluation during so short a run


def test_bench_refuses_an_unknown_benchmark(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "nope"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'nope'" in err and "Traceback" not in err

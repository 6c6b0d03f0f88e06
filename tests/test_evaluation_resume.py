"""An interrupted evaluation keeps its finished trials and resumes with the missing ones only.

Every trial is a function of its own plan entry (common random numbers), so an evaluation
stopped after k trials and rerun gives the records of one uninterrupted run: the same code
computes each trial in the same process, so the result files are compared byte for byte.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import tactinsert.agents.baselines as bl
import tactinsert.evaluation.runner as ev
from tactinsert.agents.baselines import RandomPolicy
from tactinsert.cli import main
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.evaluation.results import TRIALS_JOURNAL, EvalResult

CFG = EvalConfig(objects=("cylinder", "cuboid"), trials=6, seed=3)
RESULT_FILES = ("trials.csv", "summary.csv", "table.md")


class CountingPolicy(RandomPolicy):
    """The random policy (reseeded per trial), counting its trials (one ``reset`` each) and
    raising KeyboardInterrupt, as Ctrl-C would, when trial number ``stop_at`` is to start."""

    def __init__(self, stop_at: int | None = None) -> None:
        super().__init__()
        self.stop_at = stop_at
        self.trials = 0

    def reset(self, seed: int | None = None) -> None:
        if self.stop_at is not None and self.trials + 1 == self.stop_at:
            raise KeyboardInterrupt
        self.trials += 1
        super().reset(seed)


def _run(out: Path, policy: object, cfg: EvalConfig = CFG, **kw: object) -> EvalResult:
    res = ev.evaluate(
        policy,
        cfg,
        name="random",
        env_factory=ev.make_fake_env,
        progress=False,
        journal=out / TRIALS_JOURNAL,
        **kw,
    )
    res.write(out)
    return res


def _summary_without_wall_time(out: Path) -> dict:
    """summary.json less ``meta`` (the wall time of the invocation, the one thing a run's own
    clock decides)."""
    s = json.loads((out / "summary.json").read_text())
    assert set(s.pop("meta")) == {"wall_s"}
    return s


def _assert_same_results(a: Path, b: Path) -> None:
    for name in RESULT_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert _summary_without_wall_time(a) == _summary_without_wall_time(b)


def _journal_lines(out: Path) -> list[str]:
    return (out / TRIALS_JOURNAL).read_text().splitlines()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("whole")
    pol = CountingPolicy()
    res = _run(out, pol)
    assert pol.trials == 12
    assert len({t.attempts for t in res.trials}) > 2  # the trials differ: the check can fail
    return out


def _interrupted(out: Path, finished: int) -> None:
    with pytest.raises(KeyboardInterrupt):
        _run(out, CountingPolicy(stop_at=finished + 1))
    assert len(_journal_lines(out)) == 1 + finished  # the header, then one line per trial
    assert not (out / "summary.json").exists()


def test_a_rerun_runs_only_the_missing_trials_and_gives_the_uninterrupted_result(
    tmp_path: Path, uninterrupted: Path
) -> None:
    _interrupted(tmp_path, 8)  # all 6 of the first object, 2 of the second
    pol = CountingPolicy()
    _run(tmp_path, pol)
    assert pol.trials == 12 - 8
    _assert_same_results(tmp_path, uninterrupted)
    again = CountingPolicy()  # a finished evaluation rerun runs nothing and writes the same
    _run(tmp_path, again)
    assert again.trials == 0
    _assert_same_results(tmp_path, uninterrupted)


def test_a_torn_last_line_is_dropped_and_its_trial_runs_again(
    tmp_path: Path, uninterrupted: Path
) -> None:
    _interrupted(tmp_path, 3)
    with (tmp_path / TRIALS_JOURNAL).open("ab") as f:  # killed in the middle of a write
        f.write(b'{"policy": "random", "object": "cyl')
    pol = CountingPolicy()
    _run(tmp_path, pol)
    assert pol.trials == 12 - 3
    lines = _journal_lines(tmp_path)
    assert len(lines) == 13 and all(json.loads(line) for line in lines)
    _assert_same_results(tmp_path, uninterrupted)


def test_parallel_workers_resume_a_serial_start(tmp_path: Path, uninterrupted: Path) -> None:
    _interrupted(tmp_path, 5)
    # The workers hold copies of the policy: the journal counts the trials they ran.
    _run(tmp_path, RandomPolicy(), workers=2, chunk=2)
    lines = _journal_lines(tmp_path)
    keys = [(r["object"], r["trial"]) for r in map(json.loads, lines[1:])]
    assert len(keys) == 12 and len(set(keys)) == 12  # 7 more trials, none run twice
    _assert_same_results(tmp_path, uninterrupted)


def test_other_arguments_into_the_same_folder_are_refused_before_any_trial(
    tmp_path: Path,
) -> None:
    _interrupted(tmp_path, 4)
    before = (tmp_path / TRIALS_JOURNAL).read_bytes()
    other = EvalConfig(objects=CFG.objects, trials=7, seed=CFG.seed)
    pol = CountingPolicy()
    with pytest.raises(ValueError, match=r"other arguments \(protocol\.trials 6 there, 7 here\)"):
        _run(tmp_path, pol, other)
    assert pol.trials == 0
    assert (tmp_path / TRIALS_JOURNAL).read_bytes() == before


def test_a_journal_of_another_evaluation_can_be_replaced(
    tmp_path: Path, uninterrupted: Path
) -> None:
    """``replace_other`` (reproduce, in its own folder): the trials of another evaluation are
    stale; they are dropped and every trial of this one runs."""
    other = EvalConfig(objects=CFG.objects, trials=CFG.trials, seed=CFG.seed + 1)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, CountingPolicy(stop_at=4), other)
    pol = CountingPolicy()
    _run(tmp_path, pol, replace_other=True)
    assert pol.trials == 12
    assert json.loads(_journal_lines(tmp_path)[0])["evaluation"]["protocol"]["seed"] == CFG.seed
    _assert_same_results(tmp_path, uninterrupted)


def test_the_cli_resumes_and_refuses_other_arguments(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(ev, "make_env", ev.make_fake_env)
    args = ["evaluate", "random", "--objects", "cylinder", "--trials", "5", "--no-progress"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main([*args, "--out", str(whole)]) == 0

    count = {"trials": 0, "stop_at": 3}  # Ctrl-C as the third trial starts
    reset = bl.RandomPolicy.reset

    def counting(self: RandomPolicy, seed: int | None = None) -> None:
        count["trials"] += 1
        if count["trials"] == count["stop_at"]:
            raise KeyboardInterrupt
        reset(self, seed)

    monkeypatch.setattr(bl.RandomPolicy, "reset", counting)
    assert main([*args, "--out", str(part)]) == 130
    assert len(_journal_lines(part)) == 1 + 2
    count.update(trials=0, stop_at=None)
    assert main([*args, "--out", str(part)]) == 0
    assert count["trials"] == 5 - 2
    _assert_same_results(part, whole)

    capsys.readouterr()
    other = ["evaluate", "random", "--objects", "cylinder", "--trials", "6", "--no-progress"]
    assert main([*other, "--out", str(part)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert str(part) in err and "other arguments" in err and "trials 5 there, 6 here" in err

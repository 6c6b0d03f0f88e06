"""The options that replace a config's fields, the simulation's physics and a policy's search:
``train --set``, ``--physics`` (train, evaluate, probe), ``evaluate --yaw-sweep-deg --xy-bound``,
``evaluate --failures`` and ``probe --calibrate-detector``. Values are checked against what was
asked for on the command line, or against files written by hand."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tactinsert.cli import main
from tactinsert.commands import _overrides
from tactinsert.commands._args import UsageError
from tactinsert.commands.evaluate import WithSearch
from tactinsert.sim.scenes import GraspPhysics
from tactinsert.training import config as C


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``argv``: exit 2, no traceback, and the error on one line (argparse's own errors
    follow its usage lines); that line."""
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"tactinsert {argv[0]}: error: "), err
    return line


# -- train --set ------------------------------------------------------------------------------
def test_set_reads_each_value_by_the_type_of_its_field() -> None:
    cfg = _overrides.apply_sets(
        C.get_config("rl_star"),
        [
            "augment_symmetry=false",
            "network.lstm_hidden=256",
            "network.mlp_hidden=128,64",
            "network.conv_channels=[16, 32, 32, 32]",
            'env.obs_mode="rgb"',
            "td3.gamma=0.9",
        ],
    )
    assert cfg.augment_symmetry is False
    assert cfg.network.lstm_hidden == 256
    assert cfg.network.mlp_hidden == (128, 64)
    assert cfg.network.conv_channels == (16, 32, 32, 32)
    assert cfg.env.obs_mode == "rgb"
    assert cfg.td3.gamma == 0.9
    # every field not named keeps the named config's value
    base = C.get_config("rl_star")
    assert cfg.budget == base.budget and cfg.network.features == base.network.features


@pytest.mark.parametrize(
    ("item", "named"),
    [
        ("nope=1", "--set nope: TrainConfig has no field 'nope'"),
        ("network.nope=1", "--set network.nope: NetworkConfig has no field 'nope'"),
        ("network.lstm_hidden=abc", "--set network.lstm_hidden: expected an integer"),
        ("augment_symmetry=maybe", "--set augment_symmetry: expected true or false"),
        ("network=3", "--set network: is a group of fields"),
        ("budget.x=1", "--set budget.x: TrainConfig.budget has no fields"),
        ("network.lstm_hidden", "--set: expected KEY=VALUE"),
    ],
)
def test_a_bad_set_key_or_value_exits_2_naming_the_key(
    item: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["train", "--config", "rl_ft_quick", "--fake-env", "--set", item, "--out", str(out)]
    assert named in _refused(argv, capsys)
    assert not out.exists()


def test_a_set_env_the_simulator_refuses_exits_2_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["train", "--config", "rl_ft_quick", "--set", "env.obs_mode=xyz", "--out", str(out)]
    assert "--set env: obs_mode: expected one of" in _refused(argv, capsys)
    assert not out.exists()


def test_set_is_refused_on_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["train", "--config", "rl_ft_quick", "--resume", "--set", "budget=5"]
    assert "--set: a resumed run keeps the config" in _refused(
        argv + ["--out", str(tmp_path)], capsys
    )


def _tiny_fake(name: str) -> C.TrainConfig:
    """``rl_ft`` on the fake env at the smallest sizes the trainer runs."""
    cfg = C.get_config("rl_ft")
    return dataclasses.replace(
        cfg,
        budget=10,
        env=dataclasses.replace(cfg.env, backend="fake"),
        network=dataclasses.replace(
            cfg.network, lstm_hidden=16, lstm_layers=1, mlp_hidden=(16, 16), critic_hidden=(32, 32)
        ),
        td3=dataclasses.replace(cfg.td3, batch_size=16),
        bootstrap=dataclasses.replace(
            cfg.bootstrap,
            attempts=20,
            heldout_attempts=10,
            regression=dataclasses.replace(cfg.bootstrap.regression, epochs=2),
        ),
        curriculum=dataclasses.replace(cfg.curriculum, window=5),
        exploration=dataclasses.replace(cfg.exploration, frozen_episodes=2, learning_starts=16),
        calibration=dataclasses.replace(cfg.calibration, episodes=2),
    )


def test_train_with_set_records_the_fields_in_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import tactinsert.training

    monkeypatch.setattr(tactinsert.training, "get_config", _tiny_fake)
    out = tmp_path / "run"
    argv = ["train", "--config", "rl_ft", "--out", str(out), "--no-progress"]
    assert main(argv + ["--set", "network.lstm_hidden=12", "--set", "td3.gamma=0.5"]) == 0
    saved = C.TrainConfig.from_dict(json.loads((out / "config.json").read_text()))
    asked = _tiny_fake("rl_ft")
    asked = dataclasses.replace(
        asked,
        name="rl_ft_variant",
        network=dataclasses.replace(asked.network, lstm_hidden=12),
        td3=dataclasses.replace(asked.td3, gamma=0.5),
    )
    assert saved == asked


# -- --physics --------------------------------------------------------------------------------
def test_physics_reads_numbers_fractions_and_the_cone() -> None:
    ph = _overrides.physics(["timestep=1/480", "cone=pyramidal", "k_shear=2500"])
    assert ph == dataclasses.replace(
        GraspPhysics(), timestep=1.0 / 480.0, cone="pyramidal", k_shear=2500.0
    )
    assert _overrides.physics([]) is None


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--config", "rl_ft_quick"],
        ["evaluate", "zero", "--objects", "cuboid", "--trials", "1"],
        ["probe", "--attempts", "8", "--objects", "cuboid"],
    ],
    ids=["train", "evaluate", "probe"],
)
@pytest.mark.parametrize(
    ("item", "named"),
    [
        ("timestep=1/100", "--physics timestep: expected at most 1/240 s"),
        ("timestep=0", "--physics timestep: expected a number > 0"),
        ("k_shear=-1", "--physics k_shear: expected a number > 0"),
        ("grip_friction=nan", "--physics grip_friction: expected a finite number"),
        ("cone=square", "--physics cone: expected elliptic or pyramidal"),
        ("mass=1", "--physics mass: GraspPhysics has no field 'mass'"),
    ],
)
def test_a_bad_physics_value_exits_2_naming_the_key(
    argv: list[str], item: str, named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert named in _refused(argv + ["--physics", item, "--out", str(out)], capsys)
    assert not out.exists()


def test_train_physics_is_refused_on_the_fake_env(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["train", "--config", "rl_ft_quick", "--fake-env", "--physics", "timestep=1/480"]
    assert "--physics: the fake env has no physics" in _refused(
        argv + ["--out", str(tmp_path)], capsys
    )


def test_a_training_physics_read_back_from_json_builds_its_env() -> None:
    from tactinsert.training.trainer import make_env

    ph = dataclasses.replace(GraspPhysics(), timestep=1.0 / 480.0, cone="pyramidal")
    cfg = C.get_config("rl_ft")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, kwargs={"physics": ph}))
    again = C.TrainConfig.from_dict(json.loads(cfg.to_json()))  # as a resumed run reads it
    assert isinstance(again.env.kwargs["physics"], dict)
    env = make_env(again, "hole")
    try:
        assert env.unwrapped.config.physics == ph
    finally:
        env.close()


def test_evaluate_with_physics_runs_on_it_and_says_so(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    argv = ["evaluate", "zero", "--objects", "cuboid", "--trials", "1", "--no-progress"]
    assert main(argv + ["--physics", "timestep=1/480", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"]["env_kwargs"]["physics"]["timestep"] == 1.0 / 480.0
    assert summary["policy"] == "zero [physics timestep=1/480]"


def test_probe_with_physics_records_it(tmp_path: Path) -> None:
    out = tmp_path / "probe"
    argv = ["probe", "--attempts", "8", "--objects", "cuboid", "--net-epochs", "0"]
    assert main(argv + ["--physics", "cone=pyramidal", "--out", str(out), "--no-progress"]) == 0
    physics = json.loads((out / "probe.json").read_text())["config"]["physics"]
    assert physics == dataclasses.asdict(dataclasses.replace(GraspPhysics(), cone="pyramidal"))


# -- evaluate --yaw-sweep-deg / --xy-bound ----------------------------------------------------
class _Still:
    """A policy that never moves, with a search of its own to be replaced."""

    obs_mode = "flow"

    def __init__(self) -> None:
        from tactinsert.agents import XYBound, YawSweep

        self.sweep = YawSweep(math.radians(1.0))
        self.bound = XYBound(0.001)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(3, dtype=np.float32)


def test_with_search_turns_through_the_sweep_pattern_in_place_of_the_policys_own() -> None:
    step = 2.0
    pol = WithSearch(_Still(), step, 0.0)
    assert pol.policy.sweep.step == 0.0 and pol.policy.bound.radius == 0.0
    unit_yaw = math.radians(10.0)  # the env's rad per unit yaw action
    for _ in range(2):  # the pattern starts again at each trial
        pol.reset(0)
        turns = [float(pol.act(np.zeros(1))[2]) * unit_yaw for _ in range(5)]
        # the documented offsets from the start, in steps: 0, +1, -1, +2, -2, then 0 again
        offsets = np.cumsum([0.0, *turns])[1:]
        # float32 actions of magnitude <= 1, summed over 5 turns: atol = 5 * eps32 * unit_yaw
        np.testing.assert_allclose(
            np.degrees(offsets),
            [step, -step, 2 * step, -2 * step, 0.0],
            atol=math.degrees(5 * np.finfo(np.float32).eps * unit_yaw),
        )


def test_evaluate_with_search_is_named_and_filed_apart(tmp_path: Path) -> None:
    argv = ["evaluate", "zero", "--objects", "cuboid", "--trials", "1", "--no-progress"]
    out = tmp_path / "eval"
    assert main(argv + ["--yaw-sweep-deg", "2.5", "--xy-bound", "6", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"] == "zero + yaw sweep 2.5 deg + x, y bound 6 mm"


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--yaw-sweep-deg", "3"], "--yaw-sweep-deg: expected a number in [0, 2.5]"),
        (["--yaw-sweep-deg", "-1"], "argument --yaw-sweep-deg: expected a finite number >= 0"),
        (["--xy-bound", "-1"], "argument --xy-bound: expected a finite number >= 0"),
        (["--xy-bound", "inf"], "argument --xy-bound: expected a finite number >= 0"),
    ],
)
def test_a_bad_search_value_exits_2_naming_the_flag(
    flags: list[str], named: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "evaluate",
        "zero",
        "--objects",
        "cuboid",
        "--trials",
        "1",
        "--out",
        str(tmp_path / "e"),
    ]
    assert named in _refused(argv + flags, capsys)


# -- evaluate --failures ----------------------------------------------------------------------
def test_failures_counts_how_the_trials_ended(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # final errors past the episode's bounds (12 mm in x, y; 15 deg in theta) name the axis
    rows = [
        ("cuboid", "success", 0.0, 0.0, 0.0),
        ("cuboid", "max_attempts", 0.004, 0.0, 0.1),
        ("cuboid", "diverged", 0.013, 0.0, 0.0),
        ("cuboid", "diverged", 0.0, 0.0, math.radians(16.0)),
        ("cylinder", "diverged", -0.013, 0.013, 0.0),
        ("cylinder", "success", 0.0, 0.0, 0.0),
    ]
    folder = tmp_path / "eval"
    folder.mkdir()
    with open(folder / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "object", "outcome", "x_final", "y_final", "theta_final"])
        w.writerows(("p", *r) for r in rows)
    capsys.readouterr()
    assert main(["evaluate", str(folder), "--failures"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        f"{folder} (6 trials of p): success 2, diverged:theta 1, diverged:x 1, diverged:x+y 1, "
        "max_attempts 1"
    )
    assert (
        lines[1].split()
        == "cuboid diverged:theta 1, diverged:x 1, max_attempts 1, success 1".split()
    )
    assert lines[2].split() == "cylinder diverged:x+y 1, success 1".split()


def test_failures_of_a_folder_without_trials_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["evaluate", "zero", "--failures", "--out", str(tmp_path)]) == 1
    assert f"{tmp_path / 'trials.csv'}: No such file or directory" in capsys.readouterr().err


# -- probe --calibrate-detector ---------------------------------------------------------------
def test_calibrate_detector_scores_a_collection_and_saved_ones_together(tmp_path: Path) -> None:
    from tactinsert.tactile.detector import BlockedDetector

    out = tmp_path / "det"
    argv = ["probe", "--calibrate-detector", "--attempts", "8", "--objects", "cuboid"]
    assert main(argv + ["--out", str(out), "--no-progress"]) == 0
    with np.load(out / "detector_attempts_seed0.npz") as f:
        truth = f["truth_blocked"].copy()
        assert set(f["object"]) == {"cuboid"}
    report = json.loads((out / "detector_calibration.json").read_text())
    assert report["attempts"] == truth.size <= 8
    assert report["blocked_by_truth"] == int(truth.sum())
    assert report["calibration_half"] + report["held_out_half"] == truth.size
    defaults = dataclasses.asdict(BlockedDetector())
    assert {k: report["default"][k] for k in defaults} == defaults
    assert len(report["best"]) == 5

    again = tmp_path / "again"
    data = str(out / "detector_attempts_seed0.npz")
    assert (
        main(["probe", "--calibrate-detector", "--detector-data", data, data, "--out", str(again)])
        == 0
    )
    both = json.loads((again / "detector_calibration.json").read_text())
    assert both["attempts"] == 2 * truth.size
    assert not (again / "detector_attempts_seed0.npz").exists()  # nothing collected


def test_detector_data_needs_calibrate_detector(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["probe", "--detector-data", str(tmp_path / "x.npz"), "--out", str(tmp_path / "p")]
    assert "--detector-data: only with --calibrate-detector" in _refused(argv, capsys)


def test_set_values_of_a_bad_type_are_refused_by_convert() -> None:
    with pytest.raises(UsageError, match="--set a: expected a comma-separated list"):
        _overrides.convert("[1, 2", tuple[int, ...], "--set a")

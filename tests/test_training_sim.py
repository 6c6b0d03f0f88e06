"""The trainer on the real simulated env (``tactinsert/Insertion-v0``): small smoke runs only."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from tactinsert.agents import load_policy
from tactinsert.training import read_metrics, train
from tactinsert.training.checkpoints import load_checkpoint
from test_training import tiny

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def sim(name: str, budget: int, boot: int = 12, **env_kwargs) -> object:
    cfg = tiny(name, budget=budget)
    env = dataclasses.replace(cfg.env, backend="sim", kwargs=env_kwargs)
    return dataclasses.replace(
        cfg,
        env=env,
        bootstrap=dataclasses.replace(cfg.bootstrap, attempts=boot, heldout_attempts=boot // 2),
        exploration=dataclasses.replace(cfg.exploration, learning_starts=8),
        td3=dataclasses.replace(cfg.td3, batch_size=8),
    )


def test_rl_ft_on_the_simulator(tmp_path) -> None:
    # F/T needs no tactile sensor when the blocked/inserted decision is the simulator's truth.
    cfg = sim("rl_ft", budget=15, decide_by="truth")
    run = train(cfg, tmp_path / "ft", progress=False)
    rows = read_metrics(run)
    assert rows and all(r["env"] == "hole" for r in rows)
    ck = load_checkpoint(run / "checkpoint.pt")
    assert ck["counters"]["attempts_total"] >= 15 and ck["counters"]["finished"]
    boot = json.loads((run / "bootstrap.json").read_text())
    assert boot["train_points"] + boot["validation_points"] == 12 and boot["heldout_points"] == 6
    a = load_policy(run).act(np.zeros((32, 5), np.float32))
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)


@pytest.mark.parametrize("name", ["rl_star", "rl_rgb", "rl_no_curriculum", "sl"])
def test_tactile_configs_on_the_simulator(tmp_path, name) -> None:
    cfg = sim(name, budget=4, boot=6)
    if cfg.algo == "sl":
        cfg = dataclasses.replace(
            cfg, sl=dataclasses.replace(cfg.sl, attempts_per_env=3, heldout_attempts=4)
        )
    run = train(cfg, tmp_path / name, progress=False)
    rows = read_metrics(run)
    first = {"rl_no_curriculum": "hole", "sl": "line_wall"}.get(name, "line_wall")
    assert rows and rows[0]["env"] == first
    assert load_checkpoint(run / "checkpoint.pt")["counters"]["finished"]
    if name == "sl":
        assert {r["env"] for r in rows} == {"line_wall", "corner_wall", "u_wall", "hole"}
        sl = json.loads((run / "sl.json").read_text())
        assert sl["train_points"] + sl["validation_points"] == 12


def test_resume_is_bit_for_bit_on_the_simulator(tmp_path) -> None:
    cfg = sim("rl_ft", budget=16, decide_by="truth")
    straight = train(cfg, tmp_path / "straight", progress=False)
    part = train(cfg, tmp_path / "part", budget=6, progress=False)
    assert load_checkpoint(part / "checkpoint.pt")["counters"]["attempts_total"] < 16
    resumed = train(cfg, part, budget=16, resume=True, progress=False)
    a = load_checkpoint(straight / "checkpoint.pt")
    b = load_checkpoint(resumed / "checkpoint.pt")
    assert a["counters"]["episode"] == b["counters"]["episode"]
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for k, v in a["agent"][net].items():
            assert torch.equal(v, b["agent"][net][k]), (net, k)
    keys = ("reward", "object", "attempts", "critic_loss", "actor_loss")
    assert [[r[k] for k in keys] for r in read_metrics(straight)] == [
        [r[k] for k in keys] for r in read_metrics(resumed)
    ]

"""Bad input on the command line: a refused output folder or flag value is one line naming the
path or the flag, never a traceback, and is found before any work starts (nothing is written).

The tests run as root, for whom a folder's mode bits do not stop a write; "not writable" is
therefore an output under a regular file (a real NotADirectoryError) and, for the permission
check itself, ``os.access`` answering no for one folder (what it answers a user without write
permission, or anyone on a read-only file system).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tactinsert.cli import main
from tactinsert.commands._args import cpu_count

# Each command that writes into a folder given by --out (RUN for calibrate), with arguments that
# would otherwise start real work.
FOLDER_COMMANDS: dict[str, list[str]] = {
    "render": ["render", "--out", "{out}"],
    "render --sheet": ["render", "--sheet", "--out", "{out}"],
    "track": ["track", "{tmp}/input", "--out", "{out}", "--no-progress"],
    "evaluate": ["evaluate", "zero", "--objects", "cuboid", "--trials", "2", "--out", "{out}"],
    "reproduce": ["reproduce", "--quick", "--out", "{out}", "--no-progress"],
    "train": ["train", "--config", "rl_star_quick", "--fake-env", "--out", "{out}"],
    "probe": ["probe", "--attempts", "40", "--out", "{out}", "--no-progress"],
    "bench": ["bench", "train-speed", "--fake-env", "--out", "{out}"],
    "calibrate": ["calibrate", "{out}", "--episodes", "2"],
}
# Those that need a new (or their own earlier) folder: a folder holding anything else is refused.
FRESH = ("evaluate", "reproduce", "train", "bench")


def _argv(template: list[str], out: Path, tmp: Path) -> list[str]:
    return [a.format(out=out, tmp=tmp) for a in template]


def _tree(root: Path) -> dict[str, bytes | None]:
    return {
        str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
        for p in sorted(root.rglob("*"))
    }


def _refused(argv: list[str], root: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``argv``; it fails with one line on stderr, and nothing under ``root`` changed."""
    before = _tree(root)
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc != 0, argv
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"tactinsert {argv[0]}: error: "), err
    assert _tree(root) == before  # nothing half-written
    return err


@pytest.mark.parametrize("command", FOLDER_COMMANDS)
def test_an_out_folder_that_is_a_file_is_refused(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "taken"
    out.write_bytes(b"not a folder")
    err = _refused(_argv(FOLDER_COMMANDS[command], out, tmp_path), tmp_path, capsys)
    assert str(out) in err


@pytest.mark.parametrize("command", FOLDER_COMMANDS)
def test_an_out_folder_under_a_file_is_refused(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_bytes(b"x")
    out = tmp_path / "file" / "out"
    err = _refused(_argv(FOLDER_COMMANDS[command], out, tmp_path), tmp_path, capsys)
    assert str(out) in err


@pytest.mark.parametrize("command", [c for c in FOLDER_COMMANDS if c != "calibrate"])
def test_an_out_folder_in_a_folder_without_write_permission_is_refused(
    command: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode, **kw: Path(p) != locked and access(p, mode, **kw)
    )
    out = locked / "out"
    err = _refused(_argv(FOLDER_COMMANDS[command], out, tmp_path), tmp_path, capsys)
    assert f"cannot write {out}: Permission denied ({locked} is not writable)" in err


def test_a_run_folder_without_write_permission_is_not_calibrated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode, **kw: Path(p) != run and access(p, mode, **kw)
    )
    err = _refused(["calibrate", str(run)], tmp_path, capsys)
    assert f"cannot write {run / 'policy.pt'}" in err


@pytest.mark.parametrize("command", FRESH)
def test_a_folder_holding_other_files_is_refused_where_the_output_must_be_new(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("someone else's")
    err = _refused(_argv(FOLDER_COMMANDS[command], out, tmp_path), tmp_path, capsys)
    assert str(out) in err and "not empty" in err


def test_training_from_scratch_over_a_checkpoint_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")
    (out / "checkpoint.pt").write_bytes(b"hours of training")
    err = _refused(_argv(FOLDER_COMMANDS["train"], out, tmp_path), tmp_path, capsys)
    assert str(out) in err and "--resume" in err


@pytest.mark.parametrize(
    ("argv", "why"),
    [
        (["scene", "--out", "{tmp}/folder"], "Is a directory"),
        (["scene", "--out", "{tmp}/file/scene.xml"], "Not a directory"),
    ],
)
def test_a_scene_file_that_cannot_be_written_is_refused(
    argv: list[str], why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_bytes(b"x")
    argv = _argv(argv, tmp_path, tmp_path)
    err = _refused(argv, tmp_path, capsys)
    assert f"cannot write {argv[-1]}: {why}" in err


# (arguments, the flag the message must name); each is refused with exit 2 before any work.
BAD_FLAGS: list[tuple[list[str], str]] = [
    (["render", "--seed", "-1"], "--seed"),
    (["render", "--seed", str(2**32)], "--seed"),
    (["render", "--press", "-5"], "--press"),
    (["render", "--press", "0"], "--press"),
    (["render", "--press", "1000"], "--press"),
    (["render", "--press", "nan"], "--press"),
    (["render", "--twist", "inf"], "--twist"),
    (["render", "--shift", "nan", "0"], "--shift"),
    (["render", "--pose=1,2,3"], "--pose"),
    (["render", "--pose=0,0,nan,0,0,0"], "--pose"),
    (["render", "--grasp-pose=0,0,1,0,0,0"], "--grasp-pose"),
    (["render", "--sheet", "--pose=0,0,1,0,0,0"], "--sheet"),
    (["render", "--pose=0,0,1,0,0,0", "--press", "0.5"], "--press"),
    (["render", "--pose=0,0,1,0,0,0", "--twist", "3"], "--twist"),
    (["render", "--sheet", "--shift", "1", "0"], "--sheet"),
    (["track", "in", "--out", "o", "--arrow-scale", "nan"], "--arrow-scale"),
    (["track", "in", "--out", "o", "--arrow-scale", "0"], "--arrow-scale"),
    (["track", "in", "--out", "o", "--chunk", "0"], "--chunk"),
    (["track", "in", "--out", "o", "--chunk", "1000000"], "--chunk"),
    (["evaluate", "zero", "--env-opt", "nosuch=1"], "--env-opt"),
    (["evaluate", "zero", "--env-opt", "decide_by=3"], "--env-opt"),
    (["evaluate", "zero", "--env-opt", "decide_by=nosuch"], "--env-opt"),
    (["evaluate", "zero", "--env-opt", "xy_range=0.01"], "--env-opt"),
    (["evaluate", "zero", "--env-opt", "novalue"], "--env-opt"),
    (["evaluate", "zero", "--objects", "teapot"], "--objects"),
    (["evaluate", "zero", "--trials", "0"], "--trials"),
    (["evaluate", "zero", "--seed", "-1"], "--seed"),
    (["evaluate", "zero", "--workers", "0"], "--workers"),
    (["evaluate", "zero", "--workers", str(cpu_count() + 1)], "--workers"),
    (["reproduce", "--seed", "-1"], "--seed"),
    (["reproduce", "--trials", "0"], "--trials"),
    (["reproduce", "--workers", "0"], "--workers"),
    (["reproduce", "--policies", "rl_star,nosuch"], "--policies"),
    (["train", "--config", "rl_star", "--seed", "-1"], "--seed"),
    (["train", "--config", "rl_star", "--budget", "0"], "--budget"),
    (["calibrate", "run", "--episodes", "0"], "--episodes"),
    (["calibrate", "run", "--yaw-sweep-deg", "nan"], "--yaw-sweep-deg"),
    (["calibrate", "run", "--yaw-sweep-deg", "0"], "--yaw-sweep-deg"),
    (["calibrate", "run", "--yaw-sweep-deg", "30"], "--yaw-sweep-deg"),
    (["probe", "--seed", "-1"], "--seed"),
    (["probe", "--net-seed", "-1"], "--net-seed"),
    (["probe", "--grasp-tilt-deg", "nan"], "--grasp-tilt-deg"),
    (["probe", "--grasp-x-offset-mm", "-inf"], "--grasp-x-offset-mm"),
    (["probe", "--env", "nosuch"], "--env"),
    (["probe", "--objects", "cuboid,teapot"], "--objects"),
    (["probe", "--objects", "cuboid", "--attempts", "7"], "--attempts"),
    (["bench", "td3-pendulum", "--steps", "0"], "--steps"),
    (["bench", "td3-pendulum", "--seed", "-1"], "--seed"),
    (["bench", "update-speed", "--done-fraction", "nan"], "--done-fraction"),
    (["bench", "update-speed", "--done-fraction", "1.5"], "--done-fraction"),
    (["bench", "train-speed", "--threads", "-1"], "--threads"),
    (["bench", "td3-pendulum", "--out", "o"], "--out"),
]


@pytest.mark.parametrize(("argv", "flag"), BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_a_bad_flag_value_exits_2_naming_the_flag(
    argv: list[str],
    flag: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)  # where the default output folders would go
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]  # argparse prints its usage line above
    assert f"tactinsert {argv[0]}" in last and "error:" in last and flag in last, err
    assert list(tmp_path.iterdir()) == []  # refused before any work: nothing written


def test_the_refusals_name_the_accepted_range(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["render", "--seed", "-1"]) == 2
    assert "expected an integer in [0, 4294967295]" in capsys.readouterr().err
    assert main(["render", "--press", "1000"]) == 2
    err = capsys.readouterr().err
    assert "(0, 2]" in err and "gel's thickness" in err
    assert main(["evaluate", "zero", "--env-opt", "nosuch=1"]) == 2
    err = capsys.readouterr().err
    assert "no env option 'nosuch'" in err and "decide_by (str)" in err


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tactinsert", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_no_traceback_reaches_the_terminal(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.write_bytes(b"x")
    res = _cli("evaluate", "zero", "--out", str(taken), "--no-progress", cwd=tmp_path)
    assert res.returncode == 1 and "Traceback" not in res.stderr
    assert res.stderr.strip() == (
        f"tactinsert evaluate: error: cannot write {taken}: Not a directory (it is a file)"
    )
    res = _cli("render", "--seed", "-1", cwd=tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "argument --seed: expected an integer in [0, 4294967295]" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_a_write_that_fails_during_the_work_names_its_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The checks cannot foresee everything (a folder removed or a disk filled meanwhile): the
    atomic writes report their own failures as one line naming the file."""
    from tactinsert import atomic_io

    (tmp_path / "file").write_bytes(b"x")
    target = tmp_path / "file" / "scene.xml"
    with pytest.raises(atomic_io.WriteError) as caught:
        atomic_io.write_text(target, "<mujoco/>")
    assert str(caught.value).startswith(f"cannot write {target}: ")
    # The same failure inside a command, past its check (scene looks the check up on the
    # module when it runs): one line, exit 1.
    monkeypatch.setattr(atomic_io, "check_writable", lambda path, folder: Path(path))
    err = _refused(["scene", "--out", str(target)], tmp_path, capsys)
    assert f"cannot write {target}: " in err

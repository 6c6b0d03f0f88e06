"""The command line's own surface: --version, info, and clean errors."""

from __future__ import annotations

import subprocess
import sys

from tactinsert import __version__, _native
from tactinsert.cli import main


def test_version_flag(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_info_prints_native_versions_and_threads(capsys):
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert f"tactinsert_native {_native.__version__}" in out
    assert f"native threads    {_native.num_threads()}" in out
    import mujoco
    import torch

    assert f"mujoco            {mujoco.__version__}\n" in out
    assert f"torch             {torch.__version__} (cuda available:" in out
    assert f"tactinsert        {__version__}\n" in out


def test_console_entry_point_runs():
    res = subprocess.run(
        [sys.executable, "-m", "tactinsert", "--version"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"tactinsert {__version__}"

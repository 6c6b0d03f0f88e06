"""The command line's own surface: --version, info, and clean errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tactinsert import __version__, _native
from tactinsert.cli import main


def test_version_flag(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"tactinsert {__version__}"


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


def test_sigterm_is_handled_as_ctrl_c_and_the_handler_is_restored():
    import os
    import signal

    from tactinsert.cli import sigterm_as_ctrl_c

    before = signal.getsignal(signal.SIGTERM)
    # Python's Ctrl-C handler raises; where Ctrl-C is ignored (a background job), SIGTERM
    # still raises: it is never ignored.
    for sigint in (signal.default_int_handler, signal.SIG_IGN):
        previous = signal.signal(signal.SIGINT, sigint)
        try:
            with pytest.raises(KeyboardInterrupt), sigterm_as_ctrl_c():
                os.kill(os.getpid(), signal.SIGTERM)
        finally:
            signal.signal(signal.SIGINT, previous)
        assert signal.getsignal(signal.SIGTERM) is before

    seen: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        with sigterm_as_ctrl_c():  # a SIGINT handler in place (the trainer's stop flag) is called
            os.kill(os.getpid(), signal.SIGTERM)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert seen == [signal.SIGINT]


def test_sigterm_of_a_running_command_exits_130_after_its_finally_blocks(tmp_path):
    import signal
    import textwrap

    marker = tmp_path / "finally_ran"
    script = textwrap.dedent(
        f"""
        import sys, time
        from tactinsert import cli

        def slow(args):
            try:
                print("ready", flush=True)
                time.sleep(60)
            finally:
                open({str(marker)!r}, "w").write("yes")

        cli.build_parser = lambda: _P()
        class _P:
            def parse_args(self, argv):
                import argparse
                return argparse.Namespace(func=slow, command="slow")
        sys.exit(cli.main([]))
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    # "ready" is printed inside the try block, with the SIGTERM handler already in place
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert marker.read_text() == "yes"

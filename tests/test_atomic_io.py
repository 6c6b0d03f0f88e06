"""Atomic writes leave the old file intact when writing fails half-way."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tactinsert import atomic_io


def test_write_json_roundtrip_with_numpy(tmp_path):
    p = tmp_path / "sub" / "r.json"
    atomic_io.write_json(p, {"a": np.float32(1.5), "b": np.arange(3)})
    assert json.loads(p.read_text()) == {"a": 1.5, "b": [0, 1, 2]}


def test_failed_write_keeps_old_content_and_leaves_no_temp(tmp_path):
    p = tmp_path / "ckpt.bin"
    atomic_io.write_bytes(p, b"old")

    def broken(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_io.write_with(p, broken)
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["ckpt.bin"]


def test_bad_mode_rejected(tmp_path):
    with pytest.raises(ValueError, match="mode"):
        with atomic_io.atomic_open(tmp_path / "x", "a"):
            pass


def test_written_file_has_the_usual_mode(tmp_path):
    import os
    import stat

    p = tmp_path / "r.txt"
    atomic_io.write_text(p, "x")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask


def test_uninterrupted_holds_ctrl_c_until_every_file_is_written(tmp_path):
    import os
    import signal

    a, b = tmp_path / "checkpoint", tmp_path / "policy"
    # Python's own Ctrl-C handler (a job started in the background inherits SIGINT ignored)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with atomic_io.uninterrupted():
                atomic_io.write_text(a, "new")
                os.kill(os.getpid(), signal.SIGINT)  # arrives between the two files
                atomic_io.write_text(b, "new")  # still written
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    finally:
        signal.signal(signal.SIGINT, before)
    assert a.read_text() == b.read_text() == "new"

    # An ignored Ctrl-C stays ignored
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with atomic_io.uninterrupted():
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_uninterrupted_passes_held_signals_to_the_handlers_in_place(tmp_path):
    import os
    import signal

    seen: list[int] = []
    before = {
        s: signal.signal(s, lambda n, f: seen.append(n)) for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        with atomic_io.uninterrupted():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
            assert seen == []  # held back
        assert sorted(seen) == sorted([signal.SIGTERM, signal.SIGINT])
    finally:
        for s, h in before.items():
            signal.signal(s, h)

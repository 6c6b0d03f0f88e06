"""Atomic writes: a file is either its old content or its complete new content, never half.

Every result, config and checkpoint the package writes goes through these, so that an
interrupted run (Ctrl-C, a crash, a full disk) never leaves a corrupt file behind. Files that
must agree with each other (a checkpoint and its policy) are written inside ``uninterrupted()``,
which holds Ctrl-C and SIGTERM back until the last of them is in place. Results that come one
at a time during a long job (an evaluation's trials) go to an ``AppendLog``, which keeps every
complete line through a crash. An output that cannot be written raises ``WriteError``, whose
message is one line naming the path; ``check_writable`` tells so before any work starts.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any


class WriteError(OSError):
    """An output that cannot be written; ``str()`` is ``cannot write PATH: REASON``."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


def _write_error(exc: OSError, path: Path) -> WriteError:
    if isinstance(exc, WriteError):
        return exc
    reason = exc.strerror or str(exc)
    if exc.filename is not None and str(exc.filename) != str(path):
        reason += f" ({exc.filename})"
    return WriteError(exc.errno or errno.EIO, reason, str(path))


def check_writable(path: str | os.PathLike[str], *, folder: bool) -> Path:
    """``path`` if an output can be written there (a folder if ``folder``, else a file), without
    creating anything; else WriteError: it exists as the other kind, a parent is a file, or the
    nearest existing folder above it is not writable."""
    p = Path(path)
    if p.exists():
        if folder and not p.is_dir():
            raise WriteError(errno.ENOTDIR, "Not a directory (it is a file)", str(p))
        if not folder and p.is_dir():
            raise WriteError(errno.EISDIR, "Is a directory", str(p))
        where = p if folder else p.parent
    else:
        where = next((a for a in p.absolute().parents if a.exists()), Path("/"))
        if not where.is_dir():
            raise WriteError(errno.ENOTDIR, f"Not a directory ({where} is a file)", str(p))
    if not os.access(where, os.W_OK | os.X_OK):
        raise WriteError(errno.EACCES, f"Permission denied ({where} is not writable)", str(p))
    return p


def check_fresh_folder(path: str | os.PathLike[str], keep: Sequence[str], hint: str) -> Path:
    """``check_writable(path, folder=True)``, and the folder is new, empty, or holds one of
    ``keep`` (files that mark the command's own earlier output, to resume or redo; none: it
    must be new or empty); else WriteError whose reason ends with ``hint``."""
    p = check_writable(path, folder=True)
    if p.is_dir() and not any((p / k).exists() for k in keep) and any(p.iterdir()):
        held = f"holds no {' or '.join(keep)}" if keep else "must be new or empty"
        raise WriteError(errno.ENOTEMPTY, f"the folder is not empty and {held}; {hint}", str(p))
    return p


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on a clean exit, fsync and rename it over ``path``."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode: expected 'w' or 'wb', got {mode!r}")
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise _write_error(exc, target) from exc
    in_body = False
    try:
        with os.fdopen(
            fd, mode, **({"encoding": "utf-8", "newline": ""} if mode == "w" else {})
        ) as f:
            in_body = True
            yield f
            in_body = False
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file open()'s usual mode
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not in_body:  # the body's own errors pass as they are
            raise _write_error(exc, target) from exc
        raise


def write_text(path: str | os.PathLike[str], text: str) -> None:
    """Atomically write ``text`` (UTF-8, line endings as given) to ``path``."""
    with atomic_open(path, "w") as f:
        f.write(text)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Atomically write ``data`` to ``path``."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Atomically write ``obj`` to ``path`` as indented JSON with sorted keys; numpy arrays and
    scalars become lists and numbers, paths strings."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def write_with(path: str | os.PathLike[str], writer: Callable[[IO[bytes]], None]) -> None:
    """Atomically write a file produced by ``writer(binary_file)``, e.g. ``torch.save``."""
    with atomic_open(path, "wb") as f:
        writer(f)


class AppendLog:
    """A text file that only grows by whole lines, for results that must outlive a crash as
    they come: ``append`` writes its lines in one write, flushes and fsyncs them, with Ctrl-C
    held back meanwhile; a torn last line (the process killed in the middle of a write) is cut
    off when the log is opened again. ``lines`` holds the complete lines found at opening. The
    file and its folder are made at the first append, so an open that never appends leaves
    nothing behind."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.lines: list[str] = []
        self._file: IO[bytes] | None = None
        if self.path.is_file():
            data = self.path.read_bytes()
            end = data.rfind(b"\n") + 1
            if end < len(data):
                with self.path.open("r+b") as f:
                    f.truncate(end)
            self.lines = data[:end].decode("utf-8").splitlines()

    def append(self, lines: Sequence[str]) -> None:
        """Add ``lines`` (without their newlines) to the end of the file, durably, in one write."""
        if not lines:
            return
        data = "".join(line + "\n" for line in lines).encode("utf-8")
        with uninterrupted():
            try:
                if self._file is None:
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                    self._file = self.path.open("ab")
                self._file.write(data)
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError as exc:
                raise _write_error(exc, self.path) from exc

    def close(self) -> None:
        """Close the file if an append opened it; a later append opens it again."""
        if self._file is not None:
            self._file.close()
            self._file = None


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back until the block ends, then act on them as they would have
    acted (the handlers in place before the block are called, once per signal received).
    Outside the main thread, where no handler can be installed, the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    names = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda signum, frame: held.append(signum)) for s in names}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        for s in held:
            h = previous[s]
            if callable(h):
                h(s, None)
            elif h == signal.SIG_DFL:  # what the signal would have done: Ctrl-C raises,
                if s == signal.SIGINT:  # SIGTERM ends the process
                    raise KeyboardInterrupt
                signal.raise_signal(s)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")

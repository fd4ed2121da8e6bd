"""One writer per result file: an exclusive lock of the engine's own, held for a whole run.

HDF5's file locking is optional (``HDF5_USE_FILE_LOCKING=FALSE`` turns it off), is
released whenever the file is closed between phases (the grid, the best fits, the
refinement) and says "unable to lock file" where a user needs "another run is writing
it". So a run takes ``flock(LOCK_EX)`` on ``<result>.lock`` before it reads or creates
the result and keeps it until the command ends: the kernel releases it when the
process dies, even by ``kill -9``, so a lock is never stale. The lock file holds who
took it (pid, host, start time, command), for the message a second run prints.

(``flock`` is advisory and local: two machines writing one file over NFS are not
protected; that is what a scheduler's job arrays are for.)
"""
from __future__ import annotations

import fcntl
import os
import socket
import stat
import sys
import time
from pathlib import Path


class ResultBusyError(ValueError):
    """Another run holds the result file."""


class LockPathError(ResultBusyError):
    """The lock path (or another sibling the engine writes) is there but is no regular file (a
    directory, a FIFO, a device): nothing can take the lock; refused before anything opens it."""


def kind_of(mode: int) -> str | None:
    """What a ``st_mode`` is, in words, where it is not a regular file (None for a regular file)."""
    if stat.S_ISREG(mode):
        return None
    return ("a directory" if stat.S_ISDIR(mode) else "a named pipe (FIFO)" if stat.S_ISFIFO(mode) else
            "a socket" if stat.S_ISSOCK(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "not a regular file")


def path_kind(path) -> str | None:
    """None where ``path`` is missing or a regular file (symbolic links followed), else what it is
    (:func:`kind_of`); it is looked at with ``stat`` only, never opened (opening a FIFO blocks)."""
    try:
        return kind_of(os.stat(path).st_mode)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        return f"not usable ({getattr(exc, 'strerror', None) or exc})"


def check_lock_path(result) -> None:
    """:class:`LockPathError` unless ``result``'s lock path is missing or a regular file."""
    path = lock_path(result)
    kind = path_kind(path)
    if kind:
        raise LockPathError(f"{path}, the lock file of {result}, is {kind}: no run can take the lock of "
                            f"{Path(result).name} while it is there; move it away")


def lock_path(result) -> Path:
    result = Path(result)
    return result.with_name(result.name + ".lock")


class ResultLock:
    """``with ResultLock(out):`` — exclusive for the block, or :class:`ResultBusyError` at once."""

    def __init__(self, result, argv=None):
        self.result = Path(result)
        self.path = lock_path(result)
        self.argv = sys.argv if argv is None else argv
        self.fd = None

    def __enter__(self):
        check_lock_path(self.result)      # a directory or FIFO there: one message, not EISDIR
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            if not _take(fd):     # held by a live process (beyond a probe's momentary shared lock)
                holder = _read(fd)
                os.close(fd)
                raise ResultBusyError(busy_message(self.result, holder)) from None
            # the holder we waited on may have unlinked the file we opened: lock the live one
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, (f"pid {os.getpid()} on {socket.gethostname()} since "
                              f"{time.strftime('%Y-%m-%d %H:%M:%S')}: {' '.join(map(str, self.argv))}"[:2000]
                              ).encode(errors="replace"))
                self.fd = fd
                return self
            os.close(fd)
        raise ResultBusyError(f"{self.result}: could not take its lock {self.path} (it keeps being replaced)")

    def __exit__(self, *exc):
        if self.fd is not None:
            try:
                os.unlink(self.path)        # before unlocking: a waiter then re-opens a fresh file
            except FileNotFoundError:
                pass
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
        return False


def busy_message(result, who: str | None) -> str:
    """What a run is told about a result file another run holds."""
    return (f"{result} is being written by another run ({who or 'holder unknown'}); "
            "wait for it to finish (or stop it), or choose another --out")


def holder(result) -> str | None:
    """Who holds the lock of ``result`` now (its lock file's text), or None when nobody does."""
    path = lock_path(result)
    try:       # never blocks on a FIFO; what is no regular file holds no lock (the callers refuse it)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError:
        return None
    try:
        if kind_of(os.fstat(fd).st_mode):
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return _read(fd) or "another process"
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _take(fd, tries: int = 5, wait_s: float = 0.02) -> bool:
    """``flock(LOCK_EX | LOCK_NB)``, retried briefly: :func:`holder` (``table``, ``check``, a run's
    early check) holds a shared lock for an instant, which must not make a starting run look
    refused by 'another run'."""
    for k in range(tries):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError:
            if k + 1 < tries:
                time.sleep(wait_s)
    return False


def _read(fd) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 2000).decode(errors="replace").strip()
    except OSError:
        return ""

"""No worker outlives its command: a worker process ends as soon as the runner that started it
is gone, whenever that happens (a ``kill -9`` while the workers are still starting included).

This module is the loky executor's *initializer*: it runs in each worker at its start, before
the worker takes its first task, and is kept light (standard library only) so that it runs
within milliseconds of the worker's interpreter starting, not after the engine's imports.

Two guards, because neither alone covers every moment:

- the operating system's parent-death signal (Linux ``prctl(PR_SET_PDEATHSIG)``): the kernel
  signals the worker when its parent dies. It is sent when the *thread* that started the
  worker ends, too (loky starts workers from whichever thread submits first, or from its
  manager thread), so the signal is not a kill: it is SIGUSR1, whose handler ends the worker
  only when the runner is really gone;
- a watchdog thread polling the parent's pid (every platform; and a worker whose runner died
  before the signal was armed is caught by the check made right after arming it).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

#: how often the watchdog looks at its parent (s)
POLL_S = 0.5

_GUARDED: list = []        # the runner pid this process guards against (set once per process)


def is_alive(pid: int) -> bool:
    """True while a process ``pid`` exists (another user's included)."""
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:       # alive, another user's
        return True


def _orphaned(runner_pid: int) -> bool:
    return os.getppid() != runner_pid or not is_alive(runner_pid)


def _on_parent_death(signum, frame):
    if _GUARDED and _orphaned(_GUARDED[0]):
        os._exit(1)
    # else: the thread that started this worker ended, the runner lives on: nothing to do


def _arm_parent_death_signal() -> bool:
    """``prctl(PR_SET_PDEATHSIG, SIGUSR1)`` on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGUSR1), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(runner_pid: int):
    while True:
        time.sleep(POLL_S)
        if _orphaned(runner_pid):
            os._exit(1)


def guard_worker(runner_pid: int) -> None:
    """In a worker process started by the runner ``runner_pid``: end this process as soon as
    the runner is gone. Once per process; nothing in the runner itself (a one-job run computes
    in-process) nor in a thread that is not the main one (a dask worker's)."""
    if _GUARDED or os.getpid() == runner_pid or threading.current_thread() is not threading.main_thread():
        return
    _GUARDED.append(runner_pid)
    # Ctrl-C in a terminal reaches the workers too: only the runner decides when to stop. (A
    # worker started from the runner's start-up thread was born with SIGINT blocked, so that a
    # Ctrl-C while it imported printed nothing; ignored now, it is unblocked.)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGUSR1, _on_parent_death)
    _arm_parent_death_signal()
    if _orphaned(runner_pid):      # the runner died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch, args=(runner_pid,), name="rheosweep-orphan-watch", daemon=True).start()

"""Worker processes die with the process that started them.

A spawned pool worker blocks on its call queue, whose pipe it holds both ends of, so when the parent
is killed (SIGKILL: no clean-up runs) nothing ever wakes it: it and the resource tracker (which
waits for every holder of its pipe to exit) would stay under PID 1 forever. `die_with_parent()`,
called first thing in every pool initializer (datagen's and eval's), guards against that twice:

- on Linux, `prctl(PR_SET_PDEATHSIG, SIGKILL)`: the kernel kills the worker the moment its parent
  dies. (The signal follows the *thread* that started the worker; lcdp's pools are started and fed
  from the main thread, so that is the process.)
- everywhere, a daemon thread that polls `os.getppid()` and ends the worker once it changes.

Both check the parent first, so a worker whose parent was killed while it was still starting exits at
once. With the workers gone, the resource tracker reads end-of-file and exits by itself.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1
POLL_S = 0.5
ORPHAN_EXIT = 70


def _parent_pid() -> int | None:
    parent = multiprocessing.parent_process()
    return parent.pid if parent is not None else None


def _set_pdeathsig() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int, poll_s: float) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(ORPHAN_EXIT)
        threading.Event().wait(poll_s)


def die_with_parent(parent: int | None = None, poll_s: float = POLL_S) -> None:
    """Make this (worker) process end when `parent` (default: the process that spawned it) does."""
    parent = parent or _parent_pid() or os.getppid()
    _set_pdeathsig()
    if os.getppid() != parent:  # the parent died before the guard was set
        os._exit(ORPHAN_EXIT)
    threading.Thread(target=_watch, args=(parent, poll_s), name="lcdp-parent-watch", daemon=True).start()

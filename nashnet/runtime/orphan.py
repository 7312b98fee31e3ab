"""No orphans: a child of ``nashnet run`` exits within a second or so once its launcher is gone.

The launcher puts its pid in ``NASHNET_PARENT_PID`` for every child it spawns. The children run
in process groups of their own (so that a Ctrl-C reaches the launcher only), which also means
nothing stops them when the launcher is killed with SIGKILL: they would wait for a start, or step,
until their own timeouts. A daemon thread here polls ``getppid()``: when the process has been
re-parented, the launcher died, and the child stops itself with SIGTERM (the recorder closes its
MCAP on it; players and the jammer just end), then hard-exits if that did not work.

Processes started by hand (containers, other hosts) have no such variable and are not watched.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

ENV = "NASHNET_PARENT_PID"
POLL_S = 0.25
GRACE_S = 3.0  # after SIGTERM, before a hard exit


def watch(what: str) -> threading.Thread | None:
    """Start watching the launcher named by ``NASHNET_PARENT_PID``; None if there is none."""
    from .. import settings

    parent = settings.get().parent_pid
    if parent is None:
        return None
    if os.getppid() != parent:  # already gone before we got here
        _leave(what, parent)
    t = threading.Thread(target=_poll, args=(what, parent), name="orphan-watch", daemon=True)
    t.start()
    return t


def _poll(what: str, parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(POLL_S)
    _leave(what, parent)


def _leave(what: str, parent: int) -> None:
    print(f"nashnet {what}: the launcher (pid {parent}) is gone: stopping", file=sys.stderr, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(GRACE_S)
    os._exit(1)

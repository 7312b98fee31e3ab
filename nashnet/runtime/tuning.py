"""How a nashnet process asks the OS and Zenoh to run it: set once, before its first Zenoh session.

A lockstep run on one machine is CPU-bound and every step crosses every process: what costs is
not the algorithm but wake-ups, context switches and cold caches (bench/bench_floor.py measures
each of these A/B). Three settings, all per process and all overridable:

- One Zenoh RX thread (``ZENOH_RUNTIME``, Zenoh's own variable; its default is two). Subscriber
  callbacks run on the RX threads, and a nashnet process does all its work there under one lock
  and the GIL: with two threads, a put (which releases the GIL) hands the GIL to the other
  thread and then waits to get it back. A py-spy sample of the jammer put a third of its
  callback time in that wait. An empty ZENOH_RUNTIME counts as unset: Zenoh hangs on it.
- Zenoh's acceptor and network runtimes handed over to that RX runtime. A link's socket belongs
  to the reactor of the runtime that accepted or connected it, so by default every message that
  arrives wakes that runtime's thread (``acc-0`` or ``net-0``, about once per message in
  bench/thread_cpu.py), which then wakes ``rx-0`` to read it: two wake-ups per message. Handed
  over, ``rx-0`` waits on the sockets itself, a faster lockstep step through the jammer
  (bench_floor.py --ab-env; CHANGELOG.md). Not TX: handed over too, it was slower on the floor
  tool (docs/performance.md).
- ``SCHED_BATCH`` for lockstep runs (``NASHNET_SCHED=normal`` keeps the default policy). The
  kernel then lets a running callback finish instead of preempting it for every thread that
  wakes up (a put wakes the process's own TX thread at once): a player's RX thread is
  preempted about half as often (bench/thread_cpu.py; CHANGELOG.md). Needs no
  privilege. Realtime runs keep the normal policy: their ticks must wake on time.

Two more keep a process's resident set down (docs/performance.md, "Memory and links at scale"):

- No Zenoh shared memory (``NASHNET_SHM=on`` keeps Zenoh's default). With it on, the first
  message over 3 KB (every player's final report) makes Zenoh map and fill a 16 MB pool in each
  process; nashnet's hot messages are all far smaller, and across hosts it never applies.
- At most two glibc malloc arenas (``MALLOC_ARENA_MAX`` in the environment wins). Each thread
  that allocates gets an arena of its own by default, and a Zenoh process runs several.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os

RUNTIME_ENV = "ZENOH_RUNTIME"
ONE_RX_THREAD = "(rx: (worker_threads: 1), acc: (handover: rx), net: (handover: rx))"
SCHED_ENV = "NASHNET_SCHED"
ARENA_ENV = "MALLOC_ARENA_MAX"
ARENAS = 2
_M_ARENA_MAX = -8  # glibc's mallopt parameter number (malloc.h)


def one_rx_thread() -> None:
    """One Zenoh RX thread for this process, which also waits on its sockets, unless
    ZENOH_RUNTIME already says otherwise."""
    if not os.environ.get(RUNTIME_ENV):
        os.environ[RUNTIME_ENV] = ONE_RX_THREAD


def batch_scheduling() -> bool:
    """SCHED_BATCH for this thread and every thread it starts later (Zenoh's among them);
    False where the OS has no such policy or NASHNET_SCHED=normal."""
    from .. import settings

    if settings.get().sched == "normal" or not hasattr(os, "SCHED_BATCH"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError:
        return False
    return True


def few_arenas() -> bool:
    """At most ARENAS malloc arenas for this process (glibc only), unless MALLOC_ARENA_MAX is
    set (glibc then read it at start). Must run before the threads that would take new ones."""
    if os.environ.get(ARENA_ENV):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_ARENA_MAX, ARENAS))
    except (OSError, AttributeError):  # not glibc
        return False


def session_config(conf) -> None:
    """Settings of this process's ``zenoh.Config`` (see the module docstring): shared memory off
    unless NASHNET_SHM=on."""
    from .. import settings

    if settings.get().shm != "on":
        conf.insert_json5("transport/shared_memory/enabled", "false")


_SET_FOR: list = []  # the modes before_session has run for in this process


def before_session(mode: str | None) -> None:
    """Everything above, for a process about to open its Zenoh session; ``mode`` is the run's
    ``runtime.mode`` (None: not known, e.g. the recorder, which only ever sinks data). Once per
    process: a player host opens a session per player (find_library forks a subprocess)."""
    if mode in _SET_FOR:
        return
    _SET_FOR.append(mode)
    one_rx_thread()
    few_arenas()
    if mode != "realtime":
        batch_scheduling()

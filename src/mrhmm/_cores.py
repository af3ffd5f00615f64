"""How many processes or threads to run on this machine, and the local worker processes' manners."""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import threading
import warnings
from collections.abc import Iterator

#: at most this many local processes a core: more only share the cores (and each is a Python interpreter of ~100 MB)
PER_CORE = 4


def cores() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def local_processes(n: int, what: str = "`workers`") -> int:
    """``n`` local processes (or threads, each holding a chunk), warned about above the cores and capped at PER_CORE a
    core (1,000 processes asked for on two cores started 23 interpreters and ran 15× slower than one)."""
    have = cores()
    if n <= have:
        return n
    cap = min(n, PER_CORE * have)
    warnings.warn(f"{what} = {n} is more than the {have} cores here: {cap} share them"
                  + (f" (at most {PER_CORE} a core)" if cap < n else ""), stacklevel=3)
    return cap


def exit_with_parent(parent: int, every: float = 0.5) -> None:
    """A process pool's initializer: this worker exits once ``parent`` is no longer its parent. A pool's workers
    block on its call queue, whose pipe they hold both ends of, so a parent killed outright (kill -9, an OOM kill)
    never tells them: ``mrhmm synth --workers 2`` killed so left both workers running for good, 200 MB each. POSIX
    reparents an orphan (to init or a subreaper), which ``os.getppid`` shows; checked every ``every`` seconds by a
    daemon thread."""
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(1)

    threading.Thread(target=watch, name="mrhmm-exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def interrupts_ignored() -> Iterator[None]:
    """Ctrl-C ignored while the worker processes a pool starts now are spawned: an ignored signal stays ignored
    through exec, and Python installs its KeyboardInterrupt handler only where SIGINT is at its default, so they
    ignore it from their first instruction. A Ctrl-C at a terminal goes to the whole process group, and a worker
    still importing numpy and scipy printed its traceback (97 lines in all for ``synth --workers 2`` interrupted
    in its first seconds); the parent stops them, and a pool's initializer takes it again (``pool_worker``). Keep it
    to moments (the spawns, a clean-up that must finish): a Ctrl-C then is lost. Outside the main thread (where signals
    cannot be set) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:  # None: a handler not set from Python, which cannot be put back; Python's own then
        signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)


#: Seconds after which a Ctrl-C that came inside a compiler's callback is delivered again (``interrupts_kept``)
RESEND = 0.05


def _interrupt(signum: int, frame) -> None:
    """Python's KeyboardInterrupt, except inside llvmlite (numba compiling a kernel calls back into Python, and an
    exception raised in a ctypes callback is printed as "Exception ignored …" and dropped): there the Ctrl-C is sent
    again ``RESEND`` s later, outside it."""
    f, depth = frame, 0
    while f is not None and depth < 8:  # the callback and what it calls (numba's hook, ctypes' helpers)
        if f.f_globals.get("__name__", "").startswith("llvmlite."):
            timer = threading.Timer(RESEND, os.kill, (os.getpid(), signal.SIGINT))
            timer.daemon = True
            timer.start()
            return
        f, depth = f.f_back, depth + 1
    raise KeyboardInterrupt


@contextlib.contextmanager
def interrupts_kept() -> Iterator[None]:
    """Ctrl-C is never lost in a callback while the block runs: the first run after an install compiles numba's kernels,
    and a Ctrl-C during that was dropped with a traceback, the command running on (a fresh clone's Ctrl-C test caught
    it). Only where Python's own handler is set, in the main thread; it is put back unless the block set another
    (``cli._stopped`` ignores a second Ctrl-C while the command winds down)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    signal.signal(signal.SIGINT, _interrupt)
    try:
        yield
    finally:
        if signal.getsignal(signal.SIGINT) is _interrupt:
            signal.signal(signal.SIGINT, signal.default_int_handler)


def pool_worker(parent: int, *modules: str) -> None:
    """A local process pool's initializer: ``exit_with_parent``, the ``modules`` the pool's work needs imported, and
    Ctrl-C taken again from here on. The workers are spawned ignoring it (``interrupts_ignored``) so that their
    start-up — the imports, done by the time Ctrl-C is taken — is quiet; ignoring it for their whole life made a
    Ctrl-C wait for the chunks of work they were on (22–29 s for ``synth --takes 3000 --workers 2``, against 9 s).
    The package's import is lazy, so the work's own modules (numpy, scipy, the simulator) would otherwise come with
    the first task, after this: a fresh clone's run caught a worker's "Process SpawnProcess-2:" there."""
    exit_with_parent(parent)
    for name in modules:
        importlib.import_module(name)
    signal.signal(signal.SIGINT, signal.default_int_handler)

"""How many processes or threads to run on this machine."""

from __future__ import annotations

import os
import warnings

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

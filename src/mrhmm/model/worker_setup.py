"""Preloaded by the workers of mrhmm's LocalCluster (``distributed.cluster``): Ctrl-C is the client's.

A Ctrl-C at a terminal goes to the whole process group, so every worker process got a KeyboardInterrupt too and
printed its traceback (60–140 lines in all) while the client stopped the cluster anyway; a worker ignores SIGINT from
here on, and the client closes it (or its nanny terminates it). Its start-up before this runs is covered by its
spawning: ``distributed._spawn_workers`` starts the processes with SIGINT ignored, which they inherit; this keeps it
so whatever the start-up did.
"""

from __future__ import annotations

import signal
import threading


def dask_setup(worker) -> None:  # Dask's preload hook (the worker is not needed)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)

"""Preloaded by the workers of mrhmm's LocalCluster (``distributed.cluster``): Ctrl-C is the client's.

A Ctrl-C at a terminal goes to the whole process group, so every worker process got a KeyboardInterrupt too and
printed its traceback (60–140 lines in all) while the client stopped the cluster anyway; a worker ignores SIGINT from
here on, and the client closes it (or its nanny terminates it). Its start-up before this runs is covered by its
spawning: ``distributed._spawn_workers`` starts the processes with SIGINT ignored, which they inherit; this keeps it
so whatever the start-up did.

At the end, the workers' heartbeat races the cluster's closing: a worker whose heartbeat is in flight when the
scheduler (in the client's process) drops its connection logs "Failed to communicate with scheduler during
heartbeat" with a 40-line traceback — about one `train --workers 2` in ten, after a model written correctly (a known
Dask noise: dask/distributed#9032). On this cluster the scheduler lives in the command's own process, so a
connection it closed is its closing: that record is dropped where its error is a closed connection
(``ClosingHeartbeat``). A heartbeat that timed out (a scheduler that stopped answering) and the worker's other errors
still print.
"""

from __future__ import annotations

import logging
import signal
import threading


class ClosingHeartbeat(logging.Filter):
    """Drops the worker's "Failed to communicate with scheduler during heartbeat" record where its error is the
    connection closed by the scheduler (``CommClosedError``); see the module's text."""

    def filter(self, record: logging.LogRecord) -> bool:
        if not str(record.msg).startswith("Failed to communicate with scheduler during heartbeat"):
            return True
        from distributed.comm.core import CommClosedError

        error = record.exc_info[1] if record.exc_info else None
        return not isinstance(error, CommClosedError)


def dask_setup(worker) -> None:  # Dask's preload hook (the worker is not needed)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.getLogger("distributed.worker").addFilter(ClosingHeartbeat())

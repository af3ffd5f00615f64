"""EM on a Dask cluster (``pip install 'mrhmm[dask]'``): the E-step of every chunk of takes on the workers.

Per pass over the corpus (``train.run_em``): the model (H, var, stay) is sent to the cluster once (``put``); the
``TakeChunk``s (sent once per training, small: feature-store paths or the features themselves, labels and
regressors) are dealt in consecutive blocks, one block a worker, and each worker turns its block into one ``Stats``
(``group_statistics``: the chunks' E-steps summed in ``train.tree_sum``'s tree); the workers' Stats are summed
pairwise on the workers, so the client receives one Stats of O(model) size and the model equals the in-process one
to rounding (~1e-12 relative; tests hold it to 1e-10). The M-step runs on the client. A worker lost mid-pass takes
its tasks with it; the scheduler runs them again on another worker (``retries`` covers tasks that raised because
their worker died under them), and since every task is a pure function of its inputs the result is the same.

Workers read the corpus and the feature store by path, so on a cluster of several machines both must be on a shared
filesystem at the same path.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import warnings
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from .._cores import local_processes
from ..errors import MrhmmError
from .stream import TakeChunk, chunk_statistics
from .train import Stats, add_stats, tree_sum

#: How often a task is retried when it raised (e.g. its worker was killed while running it).
RETRIES = 3

#: glibc's allocator in the LocalCluster's workers: one arena for all threads (a task's thread would otherwise get
#: its own, whose heaps hold at most 64 MiB, and larger arrays would come from fresh mmaps whatever the threshold),
#: memory below 256 MiB from the heap, and up to 512 MiB of freed heap kept. A chunk's E-step allocates and frees
#: per-take arrays of tens of MB (``train.chains_statistics``); with Dask's MALLOC_TRIM_THRESHOLD_=65536, and also
#: with glibc's adaptive thresholds (that variable unset), a worker gave them back to the system after every chunk
#: and faulted their pages in again: at 10⁶ frames 53,000 page faults and 0.16-0.25 s of system time a pass per
#: worker, the pass 0.60-0.94 s; with these 1,300-3,500 faults, 0.01-0.04 s, the pass's median 0.47-0.62 s (``mrhmm
#: train --workers 2``, ten runs of six passes). The price: a worker's resident memory stays at the most its tasks used at once
#: (what Dask's memory monitor sees), not less. Set whatever the environment says (``cluster``); a cluster mrhmm does
#: not start (``--scheduler``) needs them in its workers' environment (README, "large corpora").
WORKER_MALLOC = {"MALLOC_ARENA_MAX": "1", "MALLOC_MMAP_THRESHOLD_": str(256 << 20), "MALLOC_TRIM_THRESHOLD_": str(512 << 20)}


@contextlib.contextmanager
def _environ(values: dict[str, str], also: Iterable[str] = ()) -> Iterator[None]:
    """os.environ with ``values`` set; on exit those variables and the ``also`` ones are as they were (others are
    left alone). Dask's nanny takes an environment variable over its configuration (so a MALLOC_TRIM_THRESHOLD_ in
    the user's shell would silently undo WORKER_MALLOC), and copies its pre-spawn variables into this process'
    environment (where later child processes would inherit them)."""
    keys = set(values) | set(also)
    saved = {k: os.environ.get(k) for k in keys}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            elif os.environ.get(k) != v:
                os.environ[k] = v


def _require():
    try:
        import distributed
    except ImportError:
        raise MrhmmError("distributed training needs Dask: pip install 'mrhmm[dask]'") from None
    return distributed


#: how long a scheduler without workers is waited for (a batch system may still be starting them)
WORKER_WAIT = 120.0
#: how long a plain-TCP port is given to say its first words: a Dask scheduler sends its handshake as soon as it
#: accepts (within a millisecond here; a busy one later: as long as Dask's client would wait for it); a web server
#: (the dashboard's port) says nothing until asked
HANDSHAKE_WAIT = 20.0


def _speaks_dask(sock: socket.socket, where: str) -> None:
    """MrhmmError unless the first 16 bytes the peer sends, within HANDSHAKE_WAIT, are the header of a Dask TCP
    message: its total length and frame count, two little-endian uint64 (``distributed.comm.tcp``), a handshake of a
    few frames and well under 1 GiB. Dask's client does not check this itself: on a web server's port (the
    dashboard's, 8787 by default) it waited for good whatever its timeout (dask/distributed#8071), and on an SSH
    port it read the banner as a length and asked for 2.82 EiB of memory."""
    sock.settimeout(HANDSHAKE_WAIT)
    head, closed = b"", False
    try:
        while len(head) < 16:
            part = sock.recv(16 - len(head))
            if not part:
                closed = True
                break
            head += part
    except (TimeoutError, OSError):
        pass
    if not head:
        said = "closes the connection without a word" if closed else f"says nothing in {HANDSHAKE_WAIT:g} s"
        raise MrhmmError(f"{where}: the port accepts connections but {said}, where a Dask scheduler greets at once; "
                         "is it another service's, the dashboard's (8787 by default; the scheduler's is 8786)?")
    size, frames = struct.unpack("<QQ", head.ljust(16, b"\0"))
    if len(head) < 16 or not 1 <= frames <= 64 or not 8 * frames <= size < 1 << 30:
        said = head.decode("ascii", "replace").strip()
        raise MrhmmError(f"{where}: the port answers, but not as a Dask scheduler does (it says {said!r})")


def _join(distributed, address: str, where: str):
    """A Client of the scheduler at ``address``; MrhmmError at once for a malformed address, a refused connection or
    a plain-TCP port that answers as something else does (``_speaks_dask``), after 20 s for one that does not
    answer, and after WORKER_WAIT for a scheduler without workers."""
    try:
        scheme, loc = distributed.comm.parse_address(address)
        if scheme in ("tcp", "tls"):
            host, port = distributed.comm.parse_host_port(loc)
            if not 0 < port < 65536:
                raise ValueError(f"port {port} is not between 1 and 65535")
            with socket.create_connection((host, port), timeout=5) as sock:  # refused at once, not after the client's 20 s
                if scheme == "tcp":  # TLS: the client speaks first, nothing to listen for
                    _speaks_dask(sock, where)
        client = distributed.Client(address, timeout="20s")
    except (ValueError, TypeError, OverflowError) as exc:
        raise MrhmmError(f"{where}: not a scheduler address Dask can use ({exc}); expected tcp://HOST:PORT") from None
    except (OSError, TimeoutError) as exc:
        raise MrhmmError(f"cannot reach {where}: {exc}") from None
    if not client.scheduler_info().get("workers"):
        warnings.warn(f"{where} has no workers yet: waiting up to {WORKER_WAIT:g} s for one", stacklevel=3)
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT)
        except (TimeoutError, OSError):
            client.close()
            raise MrhmmError(f"{where} has no workers (waited {WORKER_WAIT:g} s): start some (`dask worker {address}`), "
                             "or use a local cluster (`workers`)") from None
    return client


@contextlib.contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None) -> Iterator:
    """A ``dask.distributed.Client``: joined to the scheduler at ``scheduler`` (or, unless ``workers`` is given,
    $DASK_SCHEDULER_ADDRESS), else on a LocalCluster of ``workers`` single-threaded worker processes (at most
    ``_cores.PER_CORE`` a core); closed (and the LocalCluster stopped) on exit."""
    distributed = _require()
    env = None if scheduler or workers else os.environ.get("DASK_SCHEDULER_ADDRESS")  # the given flag wins
    address = scheduler or env
    if address:
        with _join(distributed, address, f"the Dask scheduler at {address}" + (" (from DASK_SCHEDULER_ADDRESS)" if env else "")) as client:
            yield client
        return
    if not workers or workers < 1:
        raise MrhmmError(f"`workers` must be at least 1, got {workers}")
    workers = local_processes(workers)
    import dask

    # what the nanny copies here, and the marker by which Dask titles its child processes (distributed.proctitle)
    spawned = set(dask.config.get("distributed.nanny.pre-spawn-environ")) | {"PYTHONHASHSEED", "__DASK_PARENT_PID"}
    with contextlib.ExitStack() as stack:
        quiet = stack.enter_context(_Hushed())  # entered first, so that it ends after the cluster has closed
        stack.enter_context(_environ(WORKER_MALLOC, spawned))
        stack.enter_context(dask.config.set({f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in WORKER_MALLOC.items()}))
        lc = stack.enter_context(distributed.LocalCluster(n_workers=0, threads_per_worker=1, processes=True,
                                                          dashboard_address=":0", silence_logs=40,
                                                          preload=["mrhmm.model.worker_setup"]))
        client = stack.enter_context(distributed.Client(lc))
        procs = _spawn_workers(lc, workers)
        try:
            _wait_started(lc, client, workers)
            yield client
        except KeyboardInterrupt:
            # stopped at once: a graceful close waits for workers still starting (1.5–3.5 s after a Ctrl-C, silent);
            # their nannies' "failed to start" errors (28 lines through tornado's log) are no news after a Ctrl-C
            quiet.now()
            for p in procs:
                with contextlib.suppress(OSError, ValueError):
                    p.kill()
            raise


def _wait_started(lc, client, workers: int) -> None:
    """Until the scaled LocalCluster's ``workers`` have joined its scheduler; MrhmmError as soon as a nanny has failed
    to start its worker (waiting for the workers alone took WORKER_WAIT to notice), or after WORKER_WAIT."""
    import time

    from distributed.core import Status

    deadline = time.monotonic() + WORKER_WAIT
    while len(client.scheduler_info().get("workers", {})) < workers:
        if any(getattr(n, "status", None) == Status.failed for n in list(lc.workers.values())):
            raise MrhmmError("the local cluster's workers could not start (Dask's log above says why)")
        if time.monotonic() > deadline:
            raise MrhmmError(f"the local cluster's workers did not all start within {WORKER_WAIT:g} s")
        time.sleep(0.05)


class _Hushed(contextlib.AbstractContextManager):
    """Dask's and tornado's logs silenced from ``now()`` until this context ends, then at the levels they had when it
    began (the cluster's ``silence_logs``, entered later, restores its own level on closing: before this ends)."""

    NAMES = ("distributed", "tornado.application")

    def __enter__(self):
        import logging

        self.loggers = [logging.getLogger(n) for n in self.NAMES]
        self.levels = [lg.level for lg in self.loggers]
        self.hushed = False
        return self

    def now(self) -> None:
        import logging

        self.hushed = True
        for lg in self.loggers:
            lg.setLevel(logging.CRITICAL + 1)

    def __exit__(self, *exc):
        if self.hushed:
            for lg, level in zip(self.loggers, self.levels):
                lg.setLevel(level)


def _spawn_workers(lc, workers: int) -> set:
    """Scale the LocalCluster to ``workers`` with Ctrl-C ignored until their processes exist, and return those. The
    nannies spawn them from the event loop's thread, 25–35 ms after the scale here; they then ignore Ctrl-C from
    their first instruction (``_cores.interrupts_ignored``), where up to ~3 s of start-up (importing numpy, scipy,
    Dask) each printed its KeyboardInterrupt traceback (47–207 lines in all, at 1.5–3 s); ``worker_setup`` keeps it
    so. A Ctrl-C in those milliseconds is lost; at most 10 s are waited."""
    import multiprocessing
    import time

    from .._cores import interrupts_ignored

    before = set(multiprocessing.active_children())
    with interrupts_ignored():
        lc.scale(workers)
        deadline = time.monotonic() + 10.0
        while len(new := set(multiprocessing.active_children()) - before) < workers and time.monotonic() < deadline:
            time.sleep(0.005)
    return new


def _value(x):
    return x


def put(client, value, worker: str | None = None):
    """``value`` on the cluster as a task's result rather than scattered data: sent once, fetched by the workers that
    need it, and recomputed from the task if the worker holding it is lost (scattered data would be gone).
    ``worker``: the worker to hold it (any other may, if that one is gone)."""
    where = {"workers": [worker], "allow_other_workers": True} if worker else {}
    return client.submit(_value, value, pure=False, retries=RETRIES, **where)


def _single_threaded() -> bool:
    """Whether this task runs on a worker of one thread (mrhmm's LocalCluster's) or in no worker at all."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return True
    n = getattr(worker, "nthreads", None) or getattr(getattr(worker, "state", None), "nthreads", None)
    return n == 1


def _recorded(fn: Callable, errstate: dict, *args):
    """``fn(*args)`` under the client's numpy error state, and the warnings it gave, each once, as (text, category)
    pairs: a worker's own would be printed by the worker process in Python's two-line format, past the client's
    handling of warnings (and its progress bars). Only on a single-threaded worker: ``warnings.catch_warnings`` is not
    thread-safe, so on a worker of several threads (a cluster of one's own) the warnings stay in its log."""
    with np.errstate(**errstate):
        if not _single_threaded():
            return fn(*args), []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = fn(*args)
    return out, list(dict.fromkeys((str(w.message), w.category) for w in caught))


def map_in_order(client, fn: Callable, items: list, *args, on_result: Callable | None = None) -> list:
    """``[fn(item, *args) for item in items]`` on the workers (retried if a worker is lost), results in item order;
    ``on_result(result)`` is called as each finishes, and the warnings each task gave are given again here."""
    distributed = _require()
    shared = [put(client, a) if not isinstance(a, (str, int, float, tuple, type(None))) else a for a in args]
    n = len(items)
    futures = client.map(_recorded, [fn] * n, [np.geterr()] * n, items, *[[a] * n for a in shared], pure=False, retries=RETRIES)
    index = {f.key: k for k, f in enumerate(futures)}
    out: list = [None] * len(items)
    for fut, (result, said) in distributed.as_completed(futures, with_results=True):
        out[index[fut.key]] = result
        for text, category in said:
            warnings.warn(text, category, stacklevel=2)
        if on_result:
            on_result(result)
    return out


def tree_reduce(client, futures: list):
    """The pairwise sum of Stats futures in ``train.tree_sum``'s tree, computed on the workers; one future."""
    if not futures:
        raise MrhmmError("no takes to train on")
    level: list = list(futures)
    while len(level) > 1:
        nxt = [client.submit(add_stats, level[i], level[i + 1], pure=False, retries=RETRIES) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    return level[0]


def group_statistics(chunks: list[TakeChunk], step: str, model: tuple | None, want_sq: bool) -> Stats:
    """The Stats of several chunks held by one worker, summed there in ``train.tree_sum``'s tree."""
    return tree_sum(chunk_statistics(c, step, model, want_sq) for c in chunks)


class ChunkPass:
    """``train.Pass`` on a Dask cluster: the chunks sent once, the model once per pass (module docstring).

    The chunks are dealt in consecutive blocks, one block a worker, and each pass is one task a worker (its block's
    E-steps summed where the chunks are) plus the tree of sums across workers: a task per chunk cost more in
    scheduling and transfers than the E-step of a 65,536-frame chunk takes (measured: 0.50 s an EM iteration at
    10⁶ frames on two workers, where the E-steps alone were 0.22 s a worker); left to the scheduler, the chunks
    were also dealt unevenly (one worker held twice the other's). A lost worker's block is recomputed elsewhere."""

    def __init__(self, client, chunks: list[TakeChunk]):
        self.client = client
        workers = sorted(client.scheduler_info().get("workers", {})) or [None]
        bounds = np.linspace(0, len(chunks), len(workers) + 1).round().astype(int)
        self.blocks = [(w, [put(client, c, w) for c in chunks[a:b]]) for w, a, b in zip(workers, bounds[:-1], bounds[1:]) if b > a]

    def __call__(self, step: str, model: tuple | None, want_sq: bool) -> Stats:
        m = put(self.client, model) if model is not None else None
        parts = [self.client.submit(group_statistics, block, step, m, want_sq, pure=False, retries=RETRIES,
                                    **({"workers": [w], "allow_other_workers": True} if w else {}))
                 for w, block in self.blocks]
        return tree_reduce(self.client, parts).result()

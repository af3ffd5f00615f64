"""Streaming training data: the corpus in chunks of consecutive takes, each a unit of work for one process.

Preparation (once per training, ``prepare_chunk``): every take's static features come from the feature store (or
from memory), their summaries are taken (frame counts, the observations' mean and squared deviations, the largest
Euler jump) and the chunk's observations [c | Δc | Δ²c] of all its labelled segments are packed into one ``.npy``
in the store (keyed by the chunk's takes, labels and layout: a warm run only hashes the BVH files), or kept in
memory when there is no store. EM (``chunk_statistics``): each pass over the corpus memory-maps a chunk's packed
observations, runs the kernels and returns the chunk's ``train.Stats``; the pages are released when the chunk is
done, so a process holds one chunk at a time: memory is O(chunk + model), whatever the corpus size.
"""

from __future__ import annotations

import hashlib
import mmap
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..io.labels import Segment
from ..motion.features import Representation, deltas
from .store import FORMAT, FeatureStore, content_hash, discard, feature_key, mean_rotations, read_entry
from .train import Stats, TrainConfig, TrainingChains, build_segments, chains_statistics, check_magnitudes, equal_split


class _TakeLabels(NamedTuple):
    name: str
    segments: tuple[Segment, ...]


class _Labels(NamedTuple):
    """What ``build_segments`` and ``equal_split`` read of a corpus: every take's name and labelled segments, and
    the corpus' primitives."""

    takes: tuple[_TakeLabels, ...]
    primitives: tuple[str, ...]


class FeatureSummary(NamedTuple):
    """What training needs of a take's features besides the features: frame count n, the mean (3D,) and the sum of
    squared deviations m2 (3D,) of its observations (for the global variance), and its largest frame-to-frame
    Euler jump as (degrees, frame, column) ((-1, -1, -1) where there are no frames)."""

    n: int
    mean: np.ndarray
    m2: np.ndarray
    jump: tuple[float, int, int]
    lo: np.ndarray  # (D,) the smallest and largest static values (Model.static_range)
    hi: np.ndarray


def summarise(static: np.ndarray, obs: np.ndarray | None = None) -> FeatureSummary:
    """The FeatureSummary of one take's static features (T, D) (and its observations, if already computed)."""
    obs = deltas(np.asarray(static)) if obs is None else obs
    mean = obs.mean(axis=0)
    jumps = np.abs(np.diff(static[:, :-3], axis=0))
    jump = (-1.0, -1, -1)
    if jumps.size:
        f, k = np.unravel_index(int(np.argmax(jumps)), jumps.shape)
        jump = (float(jumps[f, k]), int(f), int(k))
    st = np.asarray(static)
    lo, hi = (st.min(axis=0), st.max(axis=0)) if len(st) else (np.full(st.shape[1], np.inf), np.full(st.shape[1], -np.inf))
    return FeatureSummary(len(obs), mean, ((obs - mean) ** 2).sum(axis=0), jump, lo, hi)


def merge_summaries(parts: list[FeatureSummary]) -> FeatureSummary:
    """The summary of all frames of several takes, merged pairwise in order (Chan et al.):
    n = n_a + n_b, δ = m_b − m_a, mean = m_a + δ n_b / n, M2 = M2_a + M2_b + δ² n_a n_b / n; jump: the largest."""
    n, mean, m2 = 0, np.zeros_like(parts[0].mean), np.zeros_like(parts[0].m2)
    for p in parts:
        if p.n == 0:
            continue
        tot = n + p.n
        delta = p.mean - mean
        mean = mean + delta * (p.n / tot)
        m2 = m2 + p.m2 + delta**2 * (n * p.n / tot)
        n = tot
    return FeatureSummary(n, mean, m2, max((p.jump for p in parts), default=(-1.0, -1, -1)),
                          np.min([p.lo for p in parts], axis=0), np.max([p.hi for p in parts], axis=0))


@dataclass(frozen=True, eq=False)
class TakeChunk:
    """Takes [start, stop) of a corpus as one unit of work that a process can do on its own.

    takes: per take (name, BVH path, frames, or its static features (T, D) when the corpus is in memory);
    labels: per take its name and segments; xi (n, k): the takes' regressors; chain0, seg0: the chunk's first chain
    position and first segment in the corpus-wide layout; obs: the packed observations of its segments once
    prepared (the path of its packed .npy in the store, or the array itself).
    """

    start: int
    stop: int
    takes: tuple
    labels: _Labels
    xi: np.ndarray
    chain0: int
    seg0: int
    primitives: tuple[str, ...]
    counts: tuple[int, ...]  # states per primitive
    mode: str
    obs: str | np.ndarray | None = None
    obs_dim: int = 0  # D of the static features: the packed observations are (N, 3D)

    @cached_property
    def layout(self) -> TrainingChains:
        """The chunk's segments without observations (obs (N, 0)), local take indices 0..n−1; built once per process
        (a Python loop over the takes' labels costs more than the E-step of their frames)."""
        empty = [np.zeros((t[2], 0)) for t in self.takes]
        return build_segments(self.labels, empty, self.primitives, self.counts, self.mode)

    def chains(self) -> TrainingChains:
        """The chunk's segments with their observations (memory-mapped from the packed file)."""
        seg = self.layout
        obs = read_npy(self.obs, (int(seg.bounds[-1]), 3 * self.obs_dim)) if isinstance(self.obs, str) else self.obs
        return replace(seg, obs=obs)


def make_chunks(corpus, layout: TrainingChains, xi: np.ndarray, cfg: TrainConfig, counts: tuple[int, ...], chunk_frames: int,
                statics: list[np.ndarray] | None = None) -> list[TakeChunk]:
    """Consecutive takes grouped into at most K = ⌈N / ``chunk_frames``⌉ chunks of about equal frames (N: the
    corpus' frames): a chunk ends at the first take where it reaches R / (K − j) frames, R the frames not in the j
    chunks before it (so a long take is followed by chunks of the rest's equal shares, not by a string of short ones),
    and never before a stretch of frameless takes that ends the corpus. A chunk holds at most ``chunk_frames`` frames
    plus the take that crosses it. Equal chunks share a pass evenly among threads and workers (at 10⁶ frames,
    16 chunks of 62,500 instead of 15 of 65,536 and one of 17,000)."""
    labels = [_TakeLabels(t.name, t.segments) for t in corpus.takes]
    # absolute paths: a Dask worker may run in another working directory (os.path.abspath is lexical, no system call)
    takes = [(t.name, os.path.abspath(t.bvh_path), t.motion.n_frames, None if statics is None else statics[n])
             for n, t in enumerate(corpus.takes)]
    total = sum(n_frames for _, _, n_frames, _ in takes)
    count = max(1, -(-total // chunk_frames))
    chunks, start, done, frames = [], 0, 0, 0  # done: frames in the chunks so far; frames: in this one
    for n, t in enumerate(corpus.takes):
        frames += t.motion.n_frames
        rest = total - done  # this chunk's and the later chunks' frames
        if (frames * (count - len(chunks)) >= rest and frames < rest) or n == len(corpus.takes) - 1:
            seg0 = int(np.searchsorted(layout.take, start))
            chunks.append(TakeChunk(start, n + 1, tuple(takes[start : n + 1]), _Labels(tuple(labels[start : n + 1]), corpus.primitives),
                                    xi[start : n + 1], int(layout.chain[seg0]) if seg0 < len(layout.take) else len(layout.states),
                                    seg0, corpus.primitives, tuple(counts), cfg.mode))
            start, done, frames = n + 1, done + frames, 0
    return chunks


def _npy_header(shape: tuple[int, ...]) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


def read_npy(path: str, shape: tuple[int, ...]) -> np.ndarray:
    """A float64 C-order .npy of ``shape`` as ``FeatureStore.write`` wrote it, memory-mapped: one open and one mmap
    (numpy's loader opens the file three times and parses its header with ``ast``); any other file is refused. For
    the E-step's every pass: the entry's checksum was checked once, when its chunk was prepared (``read_entry``)."""
    header = _npy_header(shape)
    with open(path, "rb") as fh:
        if fh.read(len(header)) != header:
            raise OSError(f"{path}: its header is not that of float64 {shape}")
        n = int(np.prod(shape))
        if n == 0:
            return np.zeros(shape)
        # MAP_POPULATE (Linux) maps the pages in one go instead of one page fault per 4 KiB as the E-step reads them
        mm = mmap.mmap(fh.fileno(), 0, flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0), prot=mmap.PROT_READ)
    return np.frombuffer(mm, dtype="<f8", count=n, offset=len(header)).reshape(shape)


def chunk_key(chunk: TakeChunk, feature_key: str, hashes: list[str]) -> str:
    """What a chunk's packed observations depend on: its takes' BVH content hashes, their labels, the chain layout
    (primitives, states, mode) and the features' key."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((FORMAT, feature_key, hashes, [[(s.start, s.end, s.name) for s in t.segments] for t in chunk.labels.takes],
                   chunk.primitives, chunk.counts, chunk.mode)).encode())
    return h.hexdigest()


def prepare_chunk(chunk: TakeChunk, store_root: str | None, rep: Representation, joints: tuple[str, ...] | None,
                  index: int = 0) -> tuple[TakeChunk, FeatureSummary, list[tuple[float, int, int]], int]:
    """The chunk with its observations packed, the summary of all its frames, each take's largest Euler jump, and
    how many takes' features were computed now. Runs in-process or on a worker.

    With a store the packed observations and the summary are kept in it too (``STORE/<key>/chunks/``, keyed by
    ``chunk_key``), so a warm run reads neither the takes' BVH frames nor their entries, only hashes the files;
    without one they stay in memory.
    """
    store = FeatureStore(Path(store_root)) if store_root else None
    slim = tuple((name, bvh, n_frames, None) for name, bvh, n_frames, _ in chunk.takes)
    hashes = [content_hash(bvh) for _, bvh, _, static in chunk.takes] if store else []
    if store:
        fkey = feature_key(rep, joints)
        folder = store.root / fkey / "chunks"
        key = chunk_key(chunk, fkey, hashes)
        obs_path, sum_path = folder / f"{key}.npy", folder / f"{key}.summary.npy"
        cached = _read_chunk(obs_path, sum_path, chunk, rep.dim)
        if cached is not None:
            return replace(chunk, takes=slim, obs=str(obs_path), obs_dim=rep.dim), cached[0], cached[1], 0
    obs, summaries, computed = [], [], 0
    for (name, bvh, n_frames, static), h in zip(chunk.takes, hashes or [None] * len(chunk.takes)):
        if static is None:
            static, _, new = store.statics(bvh, n_frames, rep, joints, name, h)
            computed += new
        check_magnitudes([bvh], [static], rep.column_names())
        o = deltas(np.asarray(static))
        summaries.append(summarise(static, o))
        obs.append(o)
    # C order: the encoders give Fortran-ordered features, and the E-step kernel compiled for F-ordered frames ran 3×
    # slower (rows are read frame by frame)
    packed = np.ascontiguousarray(build_segments(chunk.labels, obs, chunk.primitives, chunk.counts, chunk.mode).obs)
    merged, jumps = merge_summaries(summaries), [x.jump for x in summaries]
    if store is None:
        return replace(chunk, takes=slim, obs=packed, obs_dim=rep.dim), merged, jumps, computed
    folder.mkdir(parents=True, exist_ok=True)
    store.write(obs_path, packed)
    store.write(sum_path, np.concatenate([[merged.n], merged.mean, merged.m2, merged.lo, merged.hi, np.array(jumps, dtype=float).ravel()]))
    return replace(chunk, takes=slim, obs=str(obs_path), obs_dim=rep.dim), merged, jumps, computed


def _read_chunk(obs_path: Path, sum_path: Path, chunk: TakeChunk, dim: int):
    """A chunk's cached (summary, jumps), or None if missing; a corrupt entry is reported and removed."""
    if not (os.path.lexists(obs_path) and os.path.lexists(sum_path)):  # none, or a writer between its two renames (another
        return None  # process filling the store): recomputed and written again, the one there left alone
    n_obs = int(chunk.layout.bounds[-1])
    n_takes = len(chunk.takes)
    where = obs_path
    try:
        for path in (obs_path, sum_path):
            if not path.is_file():
                where = path
                raise ValueError("it is missing" if not os.path.lexists(path) else "it is not a file")
        obs = read_entry(obs_path)  # its checksum: a value corrupted inside the entry is found (a NaN made the E-step
        if obs.shape != (n_obs, 3 * dim):  # blame the first take: "no state path fits the frames")
            raise ValueError(f"holds {obs.shape}, expected {(n_obs, 3 * dim)}")
        where = sum_path
        v = read_entry(sum_path)
        if v.shape != (1 + 8 * dim + 3 * n_takes,):
            raise ValueError(f"holds {v.shape}, expected {(1 + 8 * dim + 3 * n_takes,)}")
        if not np.isfinite(v).all():
            raise ValueError("it holds a non-finite number")
    except (ValueError, OSError, EOFError) as exc:
        warnings.warn(f"{where}: corrupt feature-store chunk entry ({exc}); recomputing it", stacklevel=3)
        discard(obs_path)
        discard(sum_path)
        return None
    d3, e = 3 * dim, 1 + 6 * dim
    jumps = [(float(a), int(b), int(c)) for a, b, c in v[e + 2 * dim :].reshape(n_takes, 3)]
    return FeatureSummary(int(v[0]), v[1 : 1 + d3], v[1 + d3 : e], max(jumps, default=(-1.0, -1, -1)),
                          v[e : e + dim], v[e + dim : e + 2 * dim]), jumps


def take_moments(chunk: TakeChunk, store_root: str, n_joints: int, joints: tuple[str, ...] | None) -> np.ndarray:
    """Σ over the chunk's takes of their rotation moments (J, 4, 4) (``model.store``), through the store."""
    store = FeatureStore(Path(store_root))
    total = np.zeros((n_joints, 4, 4))
    for name, bvh, _, _ in chunk.takes:
        total += store.moments(bvh, n_joints, joints, name)
    return total


def prepared_chunks(n_takes: int, chunks: list[TakeChunk], rep: Representation | None, kind: str, first, joints,
                    store: FeatureStore | None, client=None, feature_progress=None
                    ) -> tuple[Representation, list[TakeChunk], list[FeatureSummary], list[tuple[float, int, int]]]:
    """The representation (``rep``, or fitted here through the store), the chunks prepared (``prepare_chunk``), each
    chunk's summary and every take's largest Euler jump, on the Dask ``client``'s workers if given (they read the BVH files and the store by path). ``first``: the first take's motion, prepared."""
    from ..motion.features import fit_representation

    root = str(store.root) if store else None
    n = n_takes
    if rep is None and kind == "euler":
        rep = fit_representation(kind, [first])
    if client is None:
        if rep is None:
            rep = Representation("rotvec", first.skeleton, mean_rotations(sum(take_moments(c, root, first.skeleton.n_joints, joints) for c in chunks)))
        done, count = [], 0
        for i, c in enumerate(chunks):
            done.append(prepare_chunk(c, root, rep, joints, i))
            count += c.stop - c.start
            if feature_progress:
                feature_progress(count, n)
    else:
        from .distributed import map_in_order

        if rep is None:
            parts = map_in_order(client, take_moments, chunks, root, first.skeleton.n_joints, joints)
            rep = Representation("rotvec", first.skeleton, mean_rotations(sum(parts)))
        count = [0]

        def tick(result):
            count[0] += result[0].stop - result[0].start
            if feature_progress:
                feature_progress(count[0], n)

        # the tasks' warnings (a corrupt store entry…) are given again here, in the client's process
        done = map_in_order(client, _prepare_task, list(enumerate(chunks)), root, rep, joints, on_result=tick)
    return rep, [d[0] for d in done], [d[1] for d in done], [j for d in done for j in d[2]]


def _prepare_task(item: tuple[int, TakeChunk], root, rep, joints):
    """``prepare_chunk`` on a worker."""
    index, chunk = item
    return prepare_chunk(chunk, root, rep, joints, index)


#: The default threads at most: each holds a chunk (``CHUNK_FRAMES`` frames' observations and per-take sums: a second
#: thread took the 10⁶-frame training from 0.54 to 0.75 GiB), so memory is O(threads × chunk); and past a few threads
#: the serial Python between the kernels caps the gain (two gave 1.46×).
MAX_DEFAULT_THREADS = 4


def default_threads() -> int:
    """The cores this process may run on (its CPU affinity, else the machine's count), at most MAX_DEFAULT_THREADS."""
    from .._cores import cores

    return max(1, min(cores(), MAX_DEFAULT_THREADS))


def chunk_passes(chunks: list[TakeChunk], step: str, model: tuple | None, want_sq: bool, threads: int = 1) -> Iterator[Stats]:
    """``chunk_statistics`` of every chunk, in chunk order, computed by ``threads`` threads: the kernels release the
    GIL and BLAS runs one thread each, so two threads on two cores do the E-step 1.27–1.49× as fast as one at
    10⁶ frames (the Python glue between kernels, and the radial model's BLAS products, stay serial). In chunk order, so ``train.tree_sum`` adds the same numbers in
    the same tree whatever the thread count; at most ``threads`` chunks are held at once. An exception (a Ctrl-C in
    the caller's thread) cancels the chunks not started and waits for the running ones (one chunk's E-step each);
    a consumer that stops early must close the generator (``contextlib.closing``: ``train.fit_streamed`` does), so
    that its threads stop and BLAS gets its threads back at once, not when the generator is collected."""
    if threads <= 1 or len(chunks) <= 1:
        for c in chunks:
            yield chunk_statistics(c, step, model, want_sq)
        return
    import contextvars
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from .._blas import one_blas_thread

    pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mrhmm-e-step")
    try:
        with one_blas_thread():  # threads × BLAS threads would oversubscribe the cores
            running: deque = deque()
            for c in chunks:  # keep ``threads`` chunks in flight, hand results back in order
                # in a copy of the caller's context: numpy's error state (the CLI's errstate) holds in the threads too
                running.append(pool.submit(contextvars.copy_context().run, chunk_statistics, c, step, model, want_sq))
                if len(running) >= threads:
                    yield running.popleft().result()
            while running:
                yield running.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def chunk_statistics(chunk: TakeChunk, step: str, model: tuple | None, want_sq: bool) -> Stats:
    """``train.chains_statistics`` of one prepared chunk; for 'hard', of the equal-split alignment."""
    seg = chunk.chains()
    n_total = int(sum(chunk.counts))
    pos = equal_split(seg, chunk.counts, chunk.mode, chunk.labels) if step == "hard" else None
    return chains_statistics(seg, chunk.xi, n_total, step, model, want_sq, pos, chunk.chain0, chunk.seg0)

"""Scale: streaming EM, the feature store, Dask, parallel synth, progress off a terminal, interrupted training.

The oracle for streaming and distribution is the whole-corpus EM (one chunk: every take in one E-step, as mrhmm
trained before streaming): every path must give the same model to 1e-10.
"""

from __future__ import annotations

import filecmp
import io
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mrhmm import Corpus, TrainConfig, train
from mrhmm.errors import MrhmmError
from mrhmm.io.bvh import format_bvh, read_bvh
from mrhmm.model.store import FeatureStore, content_hash, mean_rotations, prepare_motion, rotation_moments

FIELDS = ("H", "var", "stay", "dur_H", "dur_var", "dur_ctx_H", "dur_ctx_var", "log_likelihood", "static_range")
WHOLE = 1 << 40  # chunk_frames: every take in one chunk


def assert_same_model(a, b, rtol=1e-10):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        scale = max(float(np.max(np.abs(y))), 1e-300) if y.size else 1.0
        assert float(np.max(np.abs(x - y), initial=0.0)) <= rtol * scale, name


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory):
    from mrhmm.sim import write_corpus

    return write_corpus(tmp_path_factory.mktemp("scale") / "corpus", n_takes=12, seed=3)


PAPER = TrainConfig().paper()
CONFIGS = [replace(PAPER, iterations=6), replace(PAPER, mode="embedded", iterations=4), replace(PAPER, kmeans=2, iterations=3),
           replace(PAPER, representation="rotvec", iterations=3), TrainConfig(regression=False, iterations=3),
           TrainConfig(iterations=4)]


@pytest.mark.parametrize("cfg", CONFIGS, ids=["isolated", "embedded", "kmeans", "rotvec", "plain", "default-rbf"])
def test_streaming_equals_whole_corpus_em(corpus_dir, cfg):
    corpus = Corpus.load(corpus_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole = train(corpus, cfg, chunk_frames=WHOLE)
        one_take_chunks = train(corpus, cfg, chunk_frames=1, threads=1)
        few = train(corpus, cfg, chunk_frames=300, threads=3)  # chunks in three threads (``stream.chunk_passes``)
    assert len(whole.log_likelihood) == len(one_take_chunks.log_likelihood)
    assert_same_model(one_take_chunks, whole)
    assert_same_model(few, whole)


def test_threads_are_checked_and_an_error_in_a_thread_reaches_the_caller(corpus_dir, monkeypatch, tmp_path):
    """``threads`` must be a whole number ≥ 1 (the CLI's --threads too); a chunk's E-step that raises in a thread
    raises in the caller, and the chunks not started are cancelled (no thread keeps running after train returns)."""
    import threading
    from contextlib import redirect_stderr

    from mrhmm import ModelError
    from mrhmm.cli import main
    from mrhmm.model import stream

    corpus = Corpus.load(corpus_dir)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ModelError, match="`threads` must be"):
            train(corpus, PAPER, threads=bad)
    err = io.StringIO()
    with redirect_stderr(err):
        assert main(["train", str(corpus_dir), "-o", str(tmp_path / "m.npz"), "--threads", "0"]) == 2
    assert "--threads must be a whole number of at least 1, got 0" in err.getvalue()  # the library's check, as a flag
    calls = []

    def broken(chunk, step, model, want_sq):
        calls.append(chunk.start)
        if len(calls) == 2:
            raise RuntimeError("E-step failed")
        time.sleep(0.05)
        return real(chunk, step, model, want_sq)

    real = stream.chunk_statistics
    monkeypatch.setattr(stream, "chunk_statistics", broken)
    with pytest.raises(RuntimeError, match="E-step failed"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(corpus, replace(PAPER, iterations=1), chunk_frames=1, threads=2)
    assert len(calls) < len(corpus.takes)  # the rest were cancelled
    assert not [t for t in threading.enumerate() if t.name.startswith("mrhmm-e-step")]


def test_an_error_while_summing_stops_the_threads_at_once(corpus_dir, monkeypatch):
    """An exception in the caller between chunks (in the sums: where a Ctrl-C usually lands) closes the pass even
    while the traceback is alive (pytest's ``excinfo`` holds it, as IPython's ``sys.last_traceback`` would): no
    E-step thread keeps running and BLAS has its threads back."""
    import threading

    from threadpoolctl import threadpool_info

    from mrhmm.model import train as train_module

    corpus = Corpus.load(corpus_dir)
    blas_before = [d["num_threads"] for d in threadpool_info()]
    real = train_module.add_stats
    calls = []

    def failing(a, b):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(a, b)

    monkeypatch.setattr(train_module, "add_stats", failing)
    with pytest.raises(KeyboardInterrupt) as excinfo, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(corpus, replace(PAPER, iterations=1), chunk_frames=1, threads=2)
    assert excinfo.value is not None
    assert not [t for t in threading.enumerate() if t.name.startswith("mrhmm-e-step")]
    assert [d["num_threads"] for d in threadpool_info()] == blas_before


def test_the_threads_see_the_callers_numpy_error_state(monkeypatch):
    """numpy's error state is per context: the E-step's threads run in a copy of the caller's (the CLI ignores
    floating-point warnings for the whole command; a thread of its own would warn)."""
    from mrhmm.model import stream

    seen = []
    monkeypatch.setattr(stream, "chunk_statistics", lambda c, *a: seen.append(np.geterr()["divide"]) or c)
    with np.errstate(divide="ignore"):
        out = list(stream.chunk_passes([1, 2, 3, 4], "em", None, False, threads=2))
    assert out == [1, 2, 3, 4] and seen == ["ignore"] * 4


def test_rotvec_reference_is_scipys_mean(corpus_dir):
    corpus = Corpus.load(corpus_dir)
    motions = [prepare_motion(t.motion, None) for t in corpus.takes]
    ours = mean_rotations(sum(rotation_moments(m) for m in motions))
    skel = motions[0].skeleton
    from mrhmm.motion.skeleton import euler_to_matrix

    ang = np.concatenate([m.values[:, 3:] for m in motions])
    for j in range(skel.n_joints):
        ref = Rotation.from_matrix(euler_to_matrix(ang[:, 3 * j : 3 * j + 3], skel.rotation_order(j))).mean()
        assert (Rotation.from_quat(ours[j]).inv() * ref).magnitude() < 1e-9


def copy_corpus(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        if f.is_file():
            (dst / f.name).write_bytes(f.read_bytes())
    return dst


def trained_copy(src: Path, tmp_path: Path, cfg: TrainConfig):
    """A copy of the corpus at ``src`` in ``tmp_path / "c"`` and its model, trained quietly from the headers through
    the feature store in 500-frame chunks (so the store holds its chunk entries): (folder, model)."""
    folder = copy_corpus(src, tmp_path / "c")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return folder, train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)


def test_feature_store_warm_stale_and_corrupt(corpus_dir, tmp_path):
    folder = copy_corpus(corpus_dir, tmp_path / "c")
    cfg = TrainConfig(iterations=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = train(Corpus.load(folder), cfg, chunk_frames=WHOLE)
    lazy = Corpus.load(folder, motions=False)
    assert not lazy.takes[0].motion.has_values and lazy.n_frames == Corpus.load(folder).n_frames
    counts = []

    def run():
        seen = []
        model = train(Corpus.load(folder, motions=False), cfg, feature_progress=lambda k, n: seen.append(k), chunk_frames=500)
        counts.append(len(seen))
        return model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cold = run()
    assert_same_model(cold, reference)
    store = FeatureStore.beside(folder)
    entries = sorted(store.root.glob("*/*[0-9a-f].npy"))  # one per take
    chunk_entries = sorted(store.root.glob("*/chunks/*.npy"))  # packed chunks and their summaries
    assert len(entries) == len(lazy.takes) and chunk_entries
    mtimes = {p: p.stat().st_mtime_ns for p in entries + chunk_entries}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a warm store recomputes nothing and warns of nothing but gimbal lock
        warnings.filterwarnings("ignore", ".*gimbal lock")
        warm = run()
    assert_same_model(warm, reference)
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert isinstance(np.load(entries[0], mmap_mode="r"), np.memmap)

    # stale: take 1's BVH changes; its entry (and its chunk's) is recomputed from the new file, the others are not
    take = lazy.takes[1]
    m = read_bvh(take.bvh_path)
    take.bvh_path.write_text(format_bvh(replace(m, values=m.values + np.r_[1.5, np.zeros(m.values.shape[1] - 1)])))  # edited elsewhere
    old_entry = store.entry(content_hash(corpus_dir / take.bvh_path.name), entries[0].parent.name)
    assert old_entry.is_file()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        moved = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
        expected = train(Corpus.load(folder), cfg, chunk_frames=WHOLE)
    assert_same_model(moved, expected)
    assert not np.allclose(moved.H, reference.H)
    new_entry = store.entry(content_hash(take.bvh_path), entries[0].parent.name)
    assert new_entry.is_file() and new_entry != old_entry
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes  # nothing rewritten: take 1 and its chunk got new entries
    assert len(list(store.root.glob("*/*[0-9a-f].npy"))) == len(entries) + 1

    # corrupt: a truncated chunk entry, then truncated take entries (their chunks gone), are recomputed with a warning
    chunk = min(store.root.glob("*/chunks/*[0-9a-f].npy"))
    chunk.write_bytes(chunk.read_bytes()[:200])
    with pytest.warns(UserWarning, match="corrupt feature-store chunk entry") as record:
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
    assert any(str(chunk) in str(w.message) for w in record)
    assert_same_model(again, expected)
    chunk.unlink()  # a folder where a chunk entry should be: recomputed too (it was fatal)
    chunk.mkdir()
    with pytest.warns(UserWarning, match="corrupt feature-store chunk entry .*it is not a file") as record:
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
    assert any(str(chunk) in str(w.message) for w in record) and chunk.is_file()
    assert_same_model(again, expected)
    # a NaN, a value far past its features' range, a value a little off inside it, one flipped bit, in a chunk's
    # packed observations (the NaN made the E-step blame the first take: "no state path fits the frames"; the others
    # trained on it; before the checksum, the last two went unseen)
    for row, col, change in ((3, 7, lambda v: np.nan), (40, 2, lambda v: 1e6), (5, 1, lambda v: v * 1.001),
                             (9, 4, lambda v: np.frombuffer((np.float64(v).view(np.uint64) ^ np.uint64(1)).tobytes())[0])):
        packed = np.load(chunk, mmap_mode="r+")
        packed[row, col] = change(packed[row, col])
        packed.flush()
        del packed
        with pytest.warns(UserWarning, match="corrupt feature-store chunk entry \\(its checksum does not match") as record:
            again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
        assert any(str(chunk) in str(w.message) for w in record)
        assert_same_model(again, expected)
        assert np.isfinite(np.load(chunk)).all()
    victim, other = entries[2], entries[3]
    victim.write_bytes(victim.read_bytes()[:100])
    np.save(other, np.zeros((3, 3)))  # a plain .npy: no trailer
    for p in store.root.glob("*/chunks/*"):
        p.unlink()
    with pytest.warns(UserWarning, match="corrupt feature-store entry") as record:
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
    assert {str(victim), str(other)} <= {str(w.message).split(":")[0] for w in record}
    assert_same_model(again, expected)
    assert np.load(victim).shape[1] == np.load(other).shape[1] == again.representation.dim and np.load(other).shape[0] > 3
    # an entry that is a folder, one that holds a NaN: recomputed too (the folder was fatal, the NaN blamed on the BVH)
    victim.unlink()
    victim.mkdir()
    (victim / "x").touch()
    bad = np.load(other)
    bad[1, 2] = np.nan
    store.write(other, bad)  # written with a NaN, its checksum right (by an older mrhmm, say): the value check finds it
    for p in store.root.glob("*/chunks/*"):
        p.unlink()
    with pytest.warns(UserWarning, match="corrupt feature-store entry") as record:
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
    said = {str(w.message).split(":")[0]: str(w.message) for w in record}
    assert "it is not a file" in said[str(victim)] and "not finite" in said[str(other)]
    assert_same_model(again, expected)
    assert victim.is_file() and np.isfinite(np.load(other)).all()


def test_a_read_only_corpus_keeps_its_feature_store_in_the_users_cache(corpus_dir, tmp_path, monkeypatch):
    """A corpus one may only read (a shared dataset): training refused ("cannot make the feature store there");
    the store now goes to ``$XDG_CACHE_HOME/mrhmm/features/KEY``, said once by a warning, warm on the next run, and
    the model is the same. (The folder's permission is what os.access says: root passes every permission check.)"""
    import mrhmm.model.store as store_module

    folder = copy_corpus(corpus_dir, tmp_path / "c")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    real = os.access
    inside = lambda p: Path(p).absolute() == folder or folder in Path(p).absolute().parents
    monkeypatch.setattr(store_module.os, "access", lambda p, mode, **kw: real(p, mode, **kw) and not inside(p))
    cfg = TrainConfig(iterations=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = train(Corpus.load(folder), cfg)
    with pytest.warns(UserWarning, match="the corpus folder cannot be written"):
        store = FeatureStore.for_corpus(folder)
    assert store.root.parent == tmp_path / "cache" / "mrhmm" / "features" and len(store.root.name) == 16
    for run in ("cold", "warm"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            model = train(Corpus.load(folder, motions=False), cfg)
        said = [str(w.message) for w in caught if "cannot be written" in str(w.message)]
        assert len(said) == 1 and str(store.root) in said[0], (run, said)
        assert_same_model(model, reference)
        assert not (folder / ".mrhmm").exists() and len(list(store.root.glob("*/*[0-9a-f].npy"))) == len(Corpus.load(folder).takes)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # ignored (the XDG rule): ~/.cache
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    with pytest.warns(UserWarning, match="cannot be written"):
        assert FeatureStore.for_corpus(folder).root.parent == tmp_path / "home" / ".cache" / "mrhmm" / "features"
    monkeypatch.setattr(store_module.os, "access", real)
    assert FeatureStore.for_corpus(folder) == FeatureStore.beside(folder)  # writable: beside it, as always


def test_feature_store_keys_joints_and_representation(corpus_dir, tmp_path):
    folder = copy_corpus(corpus_dir, tmp_path / "c")
    store = tmp_path / "store"
    corpus = Corpus.load(folder, motions=False)
    from mrhmm.sim.body import NAMES

    joints = tuple(n for n in NAMES if n not in ("LeftHand", "RightHand", "LeftFoot", "RightFoot", "Head"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = train(corpus, TrainConfig(iterations=3), feature_store=store, joints=joints)
        full = train(corpus, TrainConfig(iterations=3), feature_store=store)
        rv = train(corpus, TrainConfig(iterations=3, representation="rotvec"), feature_store=store)
        in_memory = train(Corpus.load(folder).map_motions(lambda m: m.select_joints(list(joints))), TrainConfig(iterations=3))
    assert sel.representation.skeleton.n_joints == len(joints) < full.representation.skeleton.n_joints
    assert_same_model(sel, in_memory)
    assert rv.representation.kind == "rotvec"
    assert len([p for p in store.iterdir() if any(p.glob("*[0-9a-f].npy"))]) == 3  # one key per (representation, joints)
    assert not (folder / ".mrhmm").exists()


dask = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    from mrhmm.model.distributed import cluster

    with cluster(workers=2) as c:
        yield c


def test_dask_equals_in_process(corpus_dir, client, tmp_path):
    corpus = Corpus.load(corpus_dir, motions=False)
    store = tmp_path / "store"
    for cfg in (TrainConfig(iterations=4), TrainConfig(kmeans=2, iterations=2, mode="embedded")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reference = train(Corpus.load(corpus_dir), cfg, chunk_frames=WHOLE)
            remote = train(corpus, cfg, client=client, feature_store=store, chunk_frames=400)
        assert_same_model(remote, reference)
    assert len(client.scheduler_info()["workers"]) == 2


def _churn(takes: tuple[int, ...]) -> int:
    """Page faults of a chunk E-step's allocations (three per-take arrays of takes × 18 states × 180 values, freed when
    the chunk is done) for chunks of ``takes[2:]`` takes, after two chunks of ``takes[:2]``. numpy's huge-page advice
    is turned off, so that each fresh page faults (with it the count depends on where mmaps fall)."""
    import resource

    from numpy._core.multiarray import _set_madvise_hugepage

    _set_madvise_hugepage(False)

    def once(n):
        a = np.ones((n, 18, 180))
        b, c = np.ones_like(a), np.ones_like(a)
        return float(a[0, 0, 0] + b[-1, -1, -1] + c[1, 1, 1])

    # this thread's faults only (Linux): the worker's other threads (its event loop, heartbeats, profiler, a previous
    # test's data being freed) fault pages of their own, ~3,000 once in a full run of the suite
    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    once(takes[0]), once(takes[1])
    before = resource.getrusage(who).ru_minflt
    for n in takes[2:]:
        once(n)
    return resource.getrusage(who).ru_minflt - before


@pytest.mark.skipif(sys.platform != "linux", reason="glibc's allocator settings")
@pytest.mark.parametrize("takes", [600, 3000], ids=["15 MB arrays", "78 MB arrays"])
def test_a_worker_reuses_freed_memory_instead_of_faulting_it_in_again(client, takes):
    """In a task (a worker's executor thread, where the E-step runs), memory freed by one chunk is reused by the next
    (``distributed.WORKER_MALLOC``): 0-1 page faults in five chunks, where Dask's default faulted ~55,000 for 15 MB
    arrays (a quarter of an E-step pass's time) and a thread's own arena every page of arrays over 64 MiB."""
    sizes = (takes, takes - 40, takes - 30, takes - 10, takes - 20, takes - 5, takes - 25)
    pages = 3 * takes * 18 * 180 * 8 // os.sysconf("SC_PAGE_SIZE")  # one chunk's arrays
    for worker in sorted(client.scheduler_info()["workers"]):
        # the fewest of three tries: with one arena (MALLOC_ARENA_MAX=1) another thread of the worker allocating
        # meanwhile (a previous test's data arriving) can take the freed block once — 3,702 faults, seen once in a full
        # run beside a browser test's load — where Dask's default faults every page every time
        faults = min(client.submit(_churn, sizes, pure=False, workers=[worker]).result() for _ in range(3))
        assert faults < pages // 10, f"{worker}: {faults} page faults in five chunks (one chunk's arrays are {pages} pages)"


def test_the_local_cluster_sets_its_allocator_whatever_the_environment_and_restores_it(monkeypatch):
    """A MALLOC_TRIM_THRESHOLD_ in the user's shell (Dask's docs suggest 65536) would win over Dask's configuration and
    undo WORKER_MALLOC; the cluster sets its own, and the client's environment is as it was afterwards (Dask's
    nanny copies its variables into it)."""
    from mrhmm.model.distributed import WORKER_MALLOC, cluster

    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("MALLOC_ARENA_MAX", raising=False)
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:1")  # `workers` given: a local cluster, not this
    before = dict(os.environ)
    with cluster(workers=1) as c:
        seen = list(c.run(lambda: {k: os.environ.get(k) for k in WORKER_MALLOC}).values())
        os.environ["MRHMM_TEST_SET_MEANWHILE"] = "1"  # the caller's own changes meanwhile stay
    assert seen == [WORKER_MALLOC]
    assert os.environ.pop("MRHMM_TEST_SET_MEANWHILE") == "1"
    assert dict(os.environ) == before


def test_a_scheduler_that_cannot_serve_is_said_at_once(monkeypatch):
    """A malformed address, a port out of range or refused: a clear MrhmmError at once (not Dask's ValueError as an
    internal error, nor a 20 s timeout); a scheduler without workers: waited for, then refused (it hung forever)."""
    import distributed

    from mrhmm.model import distributed as dist

    for address, message in (("garbage", "not a scheduler address Dask can use .*missing port"),
                             ("foo://bar:12", "unknown address scheme"),
                             ("tcp://127.0.0.1:99999", "port 99999 is not between 1 and 65535"),
                             ("tcp://127.0.0.1:1", "cannot reach the Dask scheduler at tcp://127.0.0.1:1: .*[Rr]efused")):
        t = time.perf_counter()
        with pytest.raises(MrhmmError, match=message), dist.cluster(scheduler=address):
            pass
        assert time.perf_counter() - t < 10.0, address
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:1")
    with pytest.raises(MrhmmError, match=r"\(from DASK_SCHEDULER_ADDRESS\)"), dist.cluster():
        pass
    monkeypatch.setattr(dist, "WORKER_WAIT", 1.0)
    with distributed.LocalCluster(n_workers=0, dashboard_address=":0", silence_logs=40) as lc, \
            pytest.warns(UserWarning, match="has no workers yet"), \
            pytest.raises(MrhmmError, match="has no workers \\(waited 1 s\\)"), dist.cluster(scheduler=lc.scheduler_address):
        pass


def test_a_port_that_is_not_a_schedulers_is_said_at_once(monkeypatch):
    """A web server's port (the dashboard's, the common slip) and an SSH server's: one MrhmmError naming the address,
    quickly (Dask's client waited for good on the first, dask/distributed#8071, and asked for 2.82 EiB on the second)."""
    import socket
    import threading

    from mrhmm.model import distributed as dist

    monkeypatch.setattr(dist, "HANDSHAKE_WAIT", 1.0)
    for greeting, message in ((None, "accepts connections but says nothing in 1 s.*the dashboard's"),
                              (b"SSH-2.0-OpenSSH_9.2p1\r\n", "answers, but not as a Dask scheduler does \\(it says 'SSH-2.0-OpenSSH_'\\)")):
        server = socket.create_server(("127.0.0.1", 0))
        port = server.getsockname()[1]
        held = []

        def serve(server=server, greeting=greeting, held=held):
            conn, _ = server.accept()  # a web server waits for its request; this one holds the connection open
            held.append(conn)
            if greeting:
                conn.sendall(greeting)

        threading.Thread(target=serve, daemon=True).start()
        t = time.perf_counter()
        try:
            with pytest.raises(MrhmmError, match=f"the Dask scheduler at tcp://127.0.0.1:{port}: .*{message}"), \
                    dist.cluster(scheduler=f"tcp://127.0.0.1:{port}"):
                pass
        finally:
            server.close()
            for conn in held:
                conn.close()
        assert time.perf_counter() - t < 5.0


def test_a_local_worker_that_cannot_start_is_said_at_once(monkeypatch, tmp_path):
    """A worker whose start fails (here a preload that raises; a broken install): one MrhmmError within seconds,
    where waiting for the workers took its full two minutes to notice."""
    import distributed

    from mrhmm.model import distributed as dist

    bad = tmp_path / "badpreload.py"
    bad.write_text("raise RuntimeError('this worker cannot start')\n")
    made = distributed.LocalCluster

    def local_cluster(*args, **kwargs):
        kwargs["preload"] = [*kwargs.get("preload", []), str(bad)]
        kwargs["silence_logs"] = 60  # the nanny's own traceback: not this test's output
        return made(*args, **kwargs)

    monkeypatch.setattr(distributed, "LocalCluster", local_cluster)
    t = time.perf_counter()
    with pytest.raises(MrhmmError, match="the local cluster's workers could not start"), dist.cluster(workers=1):
        pass
    assert time.perf_counter() - t < 30.0


def test_local_processes_are_capped_at_a_few_a_core(monkeypatch):
    from mrhmm import _cores

    monkeypatch.setattr(_cores, "cores", lambda: 2)
    assert _cores.local_processes(2) == 2
    with pytest.warns(UserWarning, match="`workers` = 5 is more than the 2 cores here: 5 share them$"):
        assert _cores.local_processes(5) == 5
    with pytest.warns(UserWarning, match="1000 is more than the 2 cores here: 8 share them \\(at most 4 a core\\)"):
        assert _cores.local_processes(1000) == 8


def test_dask_survives_a_lost_worker(corpus_dir, client, tmp_path):
    """A worker killed while the E-step runs: its tasks run again elsewhere and the model is the same."""
    import threading

    corpus = Corpus.load(corpus_dir)
    cfg = TrainConfig(iterations=8, tol=-1e30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = train(corpus, cfg)
    pids = client.run(os.getpid)
    victim = min(pids.values())
    killed = []

    def kill(it, ll):
        if it == 2 and not killed:
            os.kill(victim, signal.SIGKILL)
            killed.append(it)

    def watchdog():  # the nanny restarts the worker; wait for two again so later tests have their cluster
        client.wait_for_workers(2, timeout=60)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        remote = train(corpus, cfg, client=client, chunk_frames=200, progress=kill)
    assert killed
    assert_same_model(remote, reference)
    t = threading.Thread(target=watchdog)
    t.start()
    t.join(70)


def run_cli(args, **kw):
    return subprocess.run([sys.executable, "-m", "mrhmm.cli", *args], capture_output=True, text=True, check=False, **kw)


@pytest.mark.parametrize("where", [("--workers", "2"), ("--threads", "2", "--chunk-frames", "200")], ids=["workers", "threads"])
def test_interrupted_train_keeps_the_old_model(corpus_dir, tmp_path, where):
    """Ctrl-C during EM on a local cluster, or in-process with the chunks in two threads: exit 130, "interrupted",
    the old model file as it was and no temporary file."""
    folder = copy_corpus(corpus_dir, tmp_path / "c")
    model = tmp_path / "model.npz"
    assert run_cli(["train", str(folder), "-o", str(model), "--iterations", "1", "--no-baseline"]).returncode == 0
    old = model.read_bytes()
    shutil.rmtree(folder / ".mrhmm")  # the interrupted run starts cold: its chunk entries say when EM begins
    # the paper's configuration: no leave-one-take-out search in-process first (with 100,000 iterations a search
    # never ends, and the interrupt would not reach the cluster's EM)
    # a Ctrl-C as at a terminal even when this suite runs in the background: a shell starts background jobs with SIGINT
    # ignored, which the child would inherit (and Python keep), so the child sets Python's handler first (in the child,
    # not by a preexec_fn, which is unsafe in a process with threads — this one has the cluster fixture's)
    cli = "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); from mrhmm.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-c", cli, "train", str(folder), "-o", str(model), *where,
                             "--basis", "linear", "--states", "3", "--ridge", "1e-3", "--iterations", "100000", "--tol=-1e30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    store = folder / ".mrhmm" / "features"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not list(store.glob("*/chunks/*.summary.npy")) and proc.poll() is None:
        time.sleep(0.1)  # the chunks are packed: EM starts
    assert list(store.glob("*/chunks/*.summary.npy")), "EM never started"
    time.sleep(1.0)
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # to its whole process group, as a terminal does: the cluster's workers too
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # seen when the suite ran in a background shell, before the handler above:
        proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack, so that a hang shows where it is
        _, err = proc.communicate(timeout=60)
        pytest.fail(f"train did not stop within 120 s of Ctrl-C; its stderr ends: {err[-6000:]}")
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err  # the workers' own KeyboardInterrupts printed 60–140 lines
    assert model.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c", "model.npz"]  # no temporary file left


def test_ctrl_c_while_the_local_clusters_workers_start_prints_one_line(corpus_dir, tmp_path):
    """Ctrl-C to the process group while the workers are still importing (before any preload runs): "mrhmm:
    interrupted" alone and at once — each worker printed its KeyboardInterrupt traceback (47–207 lines), and once
    they ignored it, closing the cluster waited 1.5–3.5 s for them and logged their nannies' failure (28 lines)."""
    import psutil

    folder = copy_corpus(corpus_dir, tmp_path / "c")
    cli = "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); from mrhmm.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", cli, "train", str(folder), "-o", str(tmp_path / "m.npz"), "--workers", "2",
                             "--basis", "linear", "--states", "3", "--ridge", "1e-3"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    parent = psutil.Process(proc.pid)

    def workers():
        n = 0
        for p in parent.children():
            try:
                n += "spawn_main" in " ".join(p.cmdline())
            except psutil.Error:
                pass
        return n

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and workers() < 2:
        time.sleep(0.02)
    assert proc.poll() is None and workers() == 2, "the workers never started"
    time.sleep(0.3)  # importing: numpy, scipy, Dask
    t = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.strip() == "mrhmm: interrupted", err[-3000:]
    assert time.monotonic() - t < 5.0  # 0.3–0.5 s here; a graceful close waited 1.5–3.5 s for workers still starting
    assert not (tmp_path / "m.npz").exists()


def test_cli_train_workers_and_progress_quiet_off_a_terminal(corpus_dir, tmp_path):
    folder = copy_corpus(corpus_dir, tmp_path / "c")
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    r1 = run_cli(["train", str(folder), "-o", str(a), "--iterations", "3", "--no-baseline"])
    r2 = run_cli(["train", str(folder), "-o", str(b), "--iterations", "3", "--no-baseline", "--workers", "2"])
    assert r1.returncode == 0 and r2.returncode == 0, r1.stderr + r2.stderr
    for r in (r1, r2):  # off a terminal: no progress bars, only the warnings (each once)
        lines = [ln for ln in r.stderr.splitlines() if ln]
        assert all(ln.startswith("mrhmm: warning:") for ln in lines), "STDERR<<" + r.stderr + ">>"
        assert len(set(lines)) == len(lines)
    from mrhmm import Model

    assert_same_model(Model.load(b), Model.load(a))


def test_progress_bar_draws_on_a_terminal_only(monkeypatch):
    from mrhmm._progress import counter, progress_bar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    for stream, drawn in ((io.StringIO(), False), (Tty(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        with progress_bar(5, "work", "take") as bar:
            tick = counter(bar)
            for k in range(1, 6):
                tick(k, 5)
        assert ("5/5" in stream.getvalue()) is drawn


def test_a_bar_on_a_terminal_that_reports_no_size_is_drawn(monkeypatch):
    """A pseudo-terminal never sized (``script`` without one, some CI runners) reports 0 × 0: tqdm drew no bar at all
    (blank lines); it gets 80 × 24."""
    import select

    from mrhmm._progress import progress_bar

    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "w") as tty:
            assert os.get_terminal_size(tty.fileno()).columns == 0
            monkeypatch.setattr(sys, "stderr", tty)
            with progress_bar(3, "work", "take") as bar:
                bar.update(3)
            tty.flush()
            out = b""
            while select.select([master], [], [], 1.0)[0]:
                out += os.read(master, 65536)
    finally:
        os.close(master)
    assert b"3/3" in out


def test_a_lazy_bar_is_drawn_from_its_first_update_only(monkeypatch):
    """`train`'s features bar and `evaluate`'s folds bar: nothing on the terminal while the work before them runs (the
    basis search stood as "features 0/60" for seconds, an `--unseen-only` run showed a folds bar no fold moved)."""
    from mrhmm._progress import LazyBar, counter

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", Tty())
    with LazyBar(5, "folds", "fold") as never:
        pass
    assert never.bar is None and sys.stderr.getvalue() == ""
    with LazyBar(5, "work", "take") as bar:
        tick = counter(bar)
        assert sys.stderr.getvalue() == ""
        for k in range(1, 6):
            tick(k, 5)
    assert "5/5" in sys.stderr.getvalue()


def test_parallel_synth_writes_the_same_corpus(tmp_path):
    from mrhmm.sim import write_corpus

    one = write_corpus(tmp_path / "one", n_takes=6, seed=5)
    seen = []
    two = write_corpus(tmp_path / "two", n_takes=6, seed=5, workers=2, progress=lambda k, n: seen.append((k, n)))
    names = sorted(p.name for p in one.iterdir())
    assert names == sorted(p.name for p in two.iterdir())
    _, mismatch, errors = filecmp.cmpfiles(one, two, names, shallow=False)
    assert not mismatch and not errors
    assert seen == [(k, 6) for k in range(1, 7)]


def test_evaluate_on_the_cluster_equals_in_process(corpus_dir, client, monkeypatch):
    """The folds and the unseen balls on the cluster's workers: every method's every mean as in-process, and the
    folds' progress told. A method appended to the registry (``experiment.METHODS``, as the README shows) is
    evaluated there too: the workers' own registry knows only the built-in methods, so the run computed every ball
    and then failed in its summary with KeyError: 'mean take' (a researcher's pass)."""
    from mrhmm.eval import experiment

    mine = experiment.Method("unconstrained, mine", lambda tr, c: experiment._generated(tr.fitted["unconstrained, mine"], c).motion,
                             fit=lambda tr: tr.mr)  # what ``fit`` returned travels to the workers with the training set
    monkeypatch.setattr(experiment, "METHODS", [*experiment.METHODS, mine])
    # three takes whose folds' and balls' catches are all within reach: ~2 s an evaluation (takes 0-3 had a ball out
    # of reach, whose search and aimed solve made this test 38 s of the suite's 8.5 min). The aim then runs on no
    # worker here; off the main thread it runs in the viewer's browser test (a main-thread-only call in it fails that)
    corpus = Corpus.load(corpus_dir).subset([0, 1, 2])
    cfg = TrainConfig(iterations=2)
    seen = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        here = experiment.evaluate(corpus, cfg, n_balls=1)
        there = experiment.evaluate(corpus, cfg, n_balls=1, client=client, progress=lambda k, n: seen.append(k))
    assert seen == [1, 2, 3]
    assert [c["case"] for c in there["loto"]["cases"]] == [c["case"] for c in here["loto"]["cases"]]
    for table in (("loto",), ("unseen", "inside"), ("unseen", "outside")):
        ours, theirs = here, there
        for key in table:
            ours, theirs = ours[key], theirs[key]
        assert set(theirs["mean"]) == set(ours["mean"]) and "unconstrained, mine" in ours["mean"]
        for method, row in ours["mean"].items():
            for key, value in row.items():
                if isinstance(value, float):
                    assert theirs["mean"][method][key] == pytest.approx(value, rel=1e-9, abs=1e-9), (table, method, key)
    mean = there["unseen"]["inside"]["mean"]
    assert mean["unconstrained, mine"]["position_rmse"] == pytest.approx(mean["MRHMM unconstrained"]["position_rmse"], rel=1e-12)


def test_a_chunk_of_unlabelled_takes_is_skipped(corpus_dir, tmp_path):
    """Takes without labels train no state (their frames still count in the factor scaling and the variance floor);
    a chunk made only of them (here the last two takes, one chunk a take) has no segments and adds nothing: the
    model is the whole-corpus one."""
    import csv

    c = copy_corpus(corpus_dir, tmp_path / "c")
    rows = list(csv.reader((c / "takes.csv").read_text().splitlines()))
    for r in rows[-2:]:
        r[2] = ""
    with open(c / "takes.csv", "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)
    corpus = Corpus.load(c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one_take_chunks = train(corpus, TrainConfig(iterations=3), chunk_frames=1)
        whole = train(corpus, TrainConfig(iterations=3), chunk_frames=WHOLE)
    assert_same_model(one_take_chunks, whole)


def test_a_corrupt_entry_found_on_a_worker_is_reported_to_the_client(corpus_dir, client, tmp_path):
    """The workers prepare the chunks; a corrupt store entry one of them finds is warned of in the client's process
    (not only in the worker's log), and the model is still the in-process one."""
    cfg = TrainConfig(iterations=3)
    folder, expected = trained_copy(corpus_dir, tmp_path, cfg)
    chunk = min(FeatureStore.beside(folder).root.glob("*/chunks/*[0-9a-f].npy"))
    chunk.write_bytes(chunk.read_bytes()[:200])
    with pytest.warns(UserWarning, match="corrupt feature-store chunk entry") as record:
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500, client=client)
    assert any(str(chunk) in str(w.message) for w in record)
    assert_same_model(again, expected)


def test_the_cli_default_chunk_size_is_trainings():
    from mrhmm import cli
    from mrhmm.model import train as training

    assert cli.CHUNK_FRAMES == training.CHUNK_FRAMES


def test_chunks_are_consecutive_equal_and_no_larger_than_asked(rng):
    """``stream.make_chunks`` on random corpora (frameless takes, single long takes, any chunk size): the chunks cover
    the takes in order, there are at most ⌈N / chunk_frames⌉, a chunk without its last take (with frames) is under chunk_frames,
    only a frameless corpus has a frameless chunk, and takes of one length L make chunks within 2 L of each other."""
    from types import SimpleNamespace as NS

    from mrhmm.model.stream import make_chunks

    def chunks_of(frames, cf):
        takes = [NS(name=f"t{i}", bvh_path=f"/x/{i}.bvh", motion=NS(n_frames=f), segments=()) for i, f in enumerate(frames)]
        layout = NS(take=np.arange(len(frames)), chain=np.arange(len(frames)), states=np.zeros(len(frames), int))
        out = make_chunks(NS(takes=takes, primitives=("a",)), layout, np.ones((len(frames), 1)), NS(mode="isolated"), (1,), cf)
        return [[t[2] for t in c.takes] for c in out], [(c.start, c.stop) for c in out]

    for trial in range(400):
        n = int(rng.integers(1, 40))
        frames = [int(f) for f in rng.integers(0, 300, n)] if trial % 4 else [int(rng.integers(50, 150))] * n
        if trial % 7 == 0:
            frames[int(rng.integers(n))] = 5000
        if trial % 5 == 0:
            frames += [0] * int(rng.integers(1, 4))
        cf = int(rng.choice([1, 37, 200, 1000, 10**9]))
        parts, spans = chunks_of(frames, cf)
        N = sum(frames)
        assert [s for s, _ in spans] == [0] + [e for _, e in spans[:-1]] and spans[-1][1] == len(frames)
        assert len(parts) <= max(1, -(-N // cf)), (frames, cf, parts)
        bodies = [np.trim_zeros(np.array(p), "b")[:-1] for p in parts]  # a chunk without its last take (and frameless ones after it)
        assert all(b.sum() < cf for b in bodies), (frames, cf, parts)
        assert N == 0 or all(sum(p) > 0 for p in parts), (frames, cf, parts)
        if trial % 4 == 0 and trial % 7 and trial % 5:
            sizes = [sum(p) for p in parts]
            assert max(sizes) - min(sizes) <= 2 * frames[0], (frames, cf, sizes)


def test_a_killed_writes_temporaries_are_cleared_once_stale(tmp_path):
    """A write killed mid-way leaves its temporary file (a packed chunk's is ~94 MB); the next training clears those a
    day old, and leaves a fresh one (another process' write in progress, on a shared filesystem). Only the store's
    own: `--feature-store DIR` named a folder of the user's, and their hidden `.draft.tmp` a day old went (the third
    adversarial pass of 2026-12-24)."""
    store = FeatureStore(tmp_path / "store")
    key = "0123456789abcdef"
    (store.root / key / "chunks").mkdir(parents=True)
    stale = store.root / key / ".00ff.npy.123-0000beef.tmp"
    fresh = store.root / key / "chunks" / ".0def.summary.npy.456-0000cafe.tmp"
    stale_chunk = store.root / key / "chunks" / ".0def.npy.456-0000cafe.tmp"
    yours = [store.root / "sub" / ".draft.tmp", store.root / key / ".notes.tmp", store.root / "sub" / ".00ff.npy.1-0000beef.tmp"]
    for p in (stale, fresh, stale_chunk, *yours):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    for p in (stale, stale_chunk, *yours):
        os.utime(p, (time.time() - 2 * 86400,) * 2)
    keep = store.root / key / "abc.npy"  # an entry, however old, is not a temporary
    keep.write_bytes(b"z")
    os.utime(keep, (time.time() - 9 * 86400,) * 2)
    store.check()
    assert not stale.exists() and not stale_chunk.exists() and fresh.exists() and keep.exists()
    assert all(p.exists() for p in yours)


def test_a_chunk_entry_half_written_by_another_process_is_left_to_it(corpus_dir, tmp_path):
    """A chunk entry is two files, renamed one after the other; a process that found the observations but not yet the
    summary (another process between its two renames) took it for corrupt, warned and deleted the file the writer was
    about to map (the review of 2026-12-24's last session). Now such an entry is only recomputed, in silence."""
    cfg = TrainConfig(iterations=2)
    folder, first = trained_copy(corpus_dir, tmp_path, cfg)
    summary = min(FeatureStore.beside(folder).root.glob("*/chunks/*.summary.npy"))
    obs = summary.with_name(summary.name.replace(".summary", ""))
    summary.unlink()  # as between the writer's two renames
    before = obs.stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = train(Corpus.load(folder, motions=False), cfg, chunk_frames=500)
    assert_same_model(again, first)
    assert summary.is_file() and obs.is_file() and obs.stat().st_mtime_ns >= before


def test_the_local_workers_drop_only_the_heartbeat_their_closing_breaks(client):
    """`train --workers 2` printed, about one run in ten, a worker's "Failed to communicate with scheduler during
    heartbeat" and a 40-line traceback after writing its model (the scheduler, in the client's process, closing
    first). The local cluster's workers carry a filter on their logger that drops that record where its error is the
    closed connection; a heartbeat that timed out, and the worker's other errors, still print."""
    import logging

    from distributed.comm.core import CommClosedError

    from mrhmm.model.worker_setup import ClosingHeartbeat

    def filters():
        return [type(f).__name__ for f in logging.getLogger("distributed.worker").filters]

    on_workers = client.run(filters)
    assert len(on_workers) == 2 and all(v == ["ClosingHeartbeat"] for v in on_workers.values())  # every worker's
    assert "ClosingHeartbeat" not in filters()  # not in the client's own process

    def record(msg, error=None):
        return logging.LogRecord("distributed.worker", logging.ERROR, __file__, 1, msg, None,
                                 (type(error), error, None) if error else None)

    heartbeat = "Failed to communicate with scheduler during heartbeat."
    drop = ClosingHeartbeat()
    assert not drop.filter(record(heartbeat, CommClosedError("in <TCP (closed)>: Stream is closed")))
    assert drop.filter(record(heartbeat, OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")))
    assert drop.filter(record("Compute Failed")) and drop.filter(record("Worker stream died during communication: %s"))

"""The feature store: each take's static features computed once, kept beside the corpus, memory-mapped when read.

An entry is one ``.npy`` file of a take's static vectors c (T, D) float64 (``motion.features``), at

    ROOT/<key>/<content hash>.npy

where the content hash is BLAKE2b-128 of the BVH file's bytes and ``key`` (``feature_key``) hashes everything else
the features depend on: the store format, the representation (kind, skeleton layout, and for 'rotvec' the
reference rotations) and the joint selection. A BVH file that changed has another content hash, so its old entry
is never read again (stale entries are recomputed); an entry that cannot be read, or whose shape or type is not
that of the take, is recomputed with a warning. Every entry ends in an 8-byte trailer, ``MRC1`` and the CRC-32
(zlib's) of the bytes before it, the .npy header and data: ``read_entry`` checks it, so a value corrupted inside a
well-formed entry (a flipped bit, a bad disk block) is found too and the entry recomputed with a warning (CRC-32
runs at ~5 GB/s here: 0.3 s a warm run of 10⁶ frames, whose packed observations are 1.4 GB). numpy's loader reads
an entry as the .npy it begins with. Entries are written to a temporary file and renamed (without fsync: an entry
a crash left unwritten fails that check), and several processes may fill one store at once: each writes whole
files and the last rename wins.

For 'rotvec' the reference rotations are the chordal mean of every joint's rotation over the corpus:
    q̄_j = the unit eigenvector of the largest eigenvalue of K_j = Σ_takes Σ_t q_tj q_tjᵀ   (4×4)
(what ``scipy.spatial.transform.Rotation.mean`` computes), so each take's K (J, 4, 4) is stored too
(``<hash>.moments.npy``, keyed by the joint selection only) and the mean is a sum over takes.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import mmap
import os
import re
import secrets
import shutil
import time
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import MrhmmError, os_reason
from ..io.bvh import read_bvh
from ..motion.features import Representation
from ..motion.motion import Motion
from ..motion.skeleton import euler_to_matrix

#: Bump when the encoding changes, so that old entries are not read as new ones (3: the CRC-32 trailer).
FORMAT = 3
#: an entry's last 8 bytes: this, then the CRC-32 of everything before them, little-endian
TRAILER_MAGIC = b"MRC1"
#: The store's folder inside a corpus folder.
DEFAULT_DIR = ".mrhmm/features"


#: hashes already computed in this process, by (path, size, modification time in ns): `mrhmm train` trains the
#: model and then its plain-HMM baseline on the same files, and hashed every BVH file twice (1 GB at 10⁶ frames)
_HASHES: dict[tuple[str, int, int], str] = {}


def content_hash(path: str | Path) -> str:
    """BLAKE2b-128 of a file's bytes, as 32 hex digits (remembered while the file's size and mtime stay the same)."""
    with open(path, "rb") as fh:
        st = os.fstat(fh.fileno())
        key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
        if key in _HASHES:
            return _HASHES[key]
        h = hashlib.blake2b(digest_size=16)
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    if len(_HASHES) > 100_000:
        _HASHES.clear()
    _HASHES[key] = h.hexdigest()
    return _HASHES[key]


def _digest(*parts: object) -> str:
    h = hashlib.blake2b(digest_size=8)
    for p in parts:
        h.update(p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def feature_key(rep: Representation, joints: tuple[str, ...] | None) -> str:
    """16 hex digits naming what the features depend on besides the BVH file (module docstring)."""
    skel = rep.skeleton
    ref = rep.reference if rep.reference is not None else np.zeros(0)
    return _digest(FORMAT, rep.kind, skel.names, skel.parents, skel.channels, np.ascontiguousarray(ref, dtype=float), joints)


def prepare_motion(motion: Motion, joints: tuple[str, ...] | None) -> Motion:
    """A motion in mrhmm's layout reduced to ``joints`` (all joints if None)."""
    return motion.select_joints(list(joints)) if joints else motion.normalized()


def rotation_moments(motion: Motion) -> np.ndarray:
    """K_j = Σ_t q_tj q_tjᵀ (J, 4, 4) of a motion in mrhmm's layout, q in scipy's (x, y, z, w) order."""
    skel = motion.skeleton
    ang = motion.values[:, 3:]
    out = np.empty((skel.n_joints, 4, 4))
    for j in range(skel.n_joints):
        q = Rotation.from_matrix(euler_to_matrix(ang[:, 3 * j : 3 * j + 3], skel.rotation_order(j))).as_quat()
        out[j] = q.T @ q
    return out


def mean_rotations(moments: np.ndarray) -> np.ndarray:
    """The chordal mean quaternion of every joint (J, 4) from summed moments (J, 4, 4)."""
    return np.array([np.linalg.eigh(K)[1][:, -1] for K in moments])


def read_entry(path: str | Path) -> np.ndarray:
    """A store entry memory-mapped (read-only), its trailer's CRC-32 checked; ValueError saying what is wrong with it
    (too short, no trailer, a checksum that does not match, a header that is not a float64 C-order .npy's, a length
    that is not its header's). numpy's header parser (a literal, never a pickle) reads the header."""
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size < len(TRAILER_MAGIC) + 4 + 10:  # a trailer and the .npy magic at least
            raise ValueError(f"it is {size} bytes, too short for an entry")
        # MAP_POPULATE (Linux): the pages in one go, where the checksum would fault them in 4 KiB at a time
        mm = mmap.mmap(fh.fileno(), 0, flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0), prot=mmap.PROT_READ)
    tail = mm[-8:]
    if tail[:4] != TRAILER_MAGIC:
        raise ValueError("it has no checksum trailer (cut short?)")
    with memoryview(mm) as view:
        if zlib.crc32(view[:-8]) != int.from_bytes(tail[4:], "little"):
            raise ValueError("its checksum does not match its contents (corrupted on disk?)")
    head = io.BytesIO(mm[: min(size - 8, 1 << 16)])
    try:
        version = np.lib.format.read_magic(head)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(head)
    except (ValueError, SyntaxError) as exc:
        raise ValueError(f"its header is not a .npy header ({str(exc)[:80]})") from None
    n = int(np.prod(shape))
    if dtype != np.dtype("<f8") or fortran:
        raise ValueError(f"it is not a float64 C-order .npy file (it holds {dtype}{', Fortran order' if fortran else ''})")
    if head.tell() + 8 * n != size - 8:
        raise ValueError(f"its length does not match its header ({size - 8 - head.tell()} bytes of data for {shape})")
    return np.frombuffer(mm, dtype="<f8", count=n, offset=head.tell()).reshape(shape)


def discard(path: Path) -> None:
    """Remove a corrupt store entry, whatever is there (a file, a symlink, a folder): the store is mrhmm's own cache,
    its entries named by hash."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _can_make(folder: Path) -> bool:
    """Whether ``folder`` is a folder one may write into, or could be made as one (its nearest existing ancestor)."""
    from .._outputs import nearest_existing, writable_folder

    folder = nearest_existing(folder.absolute())
    return folder.is_dir() and writable_folder(folder)


#: a store's temporary file older than this (seconds) is a write that never finished (``FeatureStore.check``)
STALE_SECONDS = 86400.0
_OWN_TMP = re.compile(r"\.[0-9a-f]+(?:\.moments|\.summary)?\.npy\.\d+-[0-9a-f]{8}\.tmp")  # ``write``'s temporaries
_KEY = re.compile(r"[0-9a-f]{16}")  # ``feature_key``'s (and the moments') folders


@dataclass(frozen=True)
class FeatureStore:
    """A folder of feature entries (module docstring); ``beside(corpus_root)`` is the default place."""

    root: Path

    @classmethod
    def beside(cls, corpus_root: str | Path) -> FeatureStore:
        return cls(Path(corpus_root) / DEFAULT_DIR)

    @classmethod
    def for_corpus(cls, corpus_root: str | Path) -> FeatureStore:
        """The default store of a corpus: beside it (``beside``) where that can be written; for a corpus one may only
        read (a shared dataset, a read-only disk: "cannot make the feature store there" before), the user's cache,
        ``$XDG_CACHE_HOME/mrhmm/features/KEY`` (``~/.cache``), KEY the first 16 hex digits of the SHA-256 of the
        corpus folder's real path, so that the next run finds it warm; said by a UserWarning. Beside it where neither
        can be written (``check`` then says so)."""
        here = cls.beside(corpus_root)
        if _can_make(here.root):
            return here
        cache = os.environ.get("XDG_CACHE_HOME", "")
        if not os.path.isabs(cache):  # unset, or relative: to be ignored (the XDG rule)
            cache = os.path.join(os.path.expanduser("~"), ".cache")
        if not os.path.isabs(cache):  # no home to speak of: not a .cache in the working folder
            return here
        base = Path(cache) / "mrhmm" / "features"
        key = hashlib.sha256(os.path.realpath(corpus_root).encode("utf-8", "surrogateescape")).hexdigest()[:16]
        if not _can_make(base / key):
            return here
        warnings.warn(f"{corpus_root}: the corpus folder cannot be written, so its feature store is in {base / key} "
                      "(feature_store=, --feature-store to choose another place)", stacklevel=3)
        return cls(base / key)

    def entry(self, bvh_hash: str, key: str, what: str = "") -> Path:
        return self.root / key / f"{bvh_hash}{what}.npy"

    def check(self) -> None:
        """MrhmmError now, before any work, if the store cannot be made where it is asked for (below a file, say); and
        the temporary files of writes that never finished (a process killed) removed once a day old — a fresher one
        may be another process' write in progress (a cluster's, on a shared filesystem)."""
        try:
            if self.root.exists() and not self.root.is_dir():
                raise NotADirectoryError(0, "a file is there")
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MrhmmError(f"{self.root}: cannot make the feature store there ({os_reason(exc)}); "
                             "choose another place for it (feature_store=, --feature-store)") from None
        old = time.time() - STALE_SECONDS
        for tmp in (*self.root.glob("*/.*.tmp"), *self.root.glob("*/chunks/.*.tmp")):
            # only ``write``'s own, in a key's folder: a store given as --feature-store may be a folder of yours
            key = tmp.parent.parent.name if tmp.parent.name == "chunks" else tmp.parent.name
            if not (_OWN_TMP.fullmatch(tmp.name) and _KEY.fullmatch(key)):
                continue
            with contextlib.suppress(OSError):  # gone meanwhile, or a store one may only read
                if tmp.lstat().st_mtime < old:
                    tmp.unlink()

    def _read(self, path: Path, shape: tuple[int, ...], take: str) -> np.ndarray | None:
        """The memory-mapped entry, None if it is missing; a corrupt one (not a file, not a float64 .npy of ``shape``,
        a value not finite or beyond the training's 1e9 limit) is reported and removed."""
        if not os.path.lexists(path):
            return None
        try:
            if not path.is_file():
                raise ValueError("it is not a file")
            arr = read_entry(path)
            if arr.shape != shape:
                raise ValueError(f"holds {arr.shape}, expected {shape}")
            if arr.size and not float(np.abs(arr).max()) < 1e9:  # NaN compares False too; train.check_magnitudes' limit
                raise ValueError("it holds a value that is not finite or beyond 1e9")
            return arr
        except (ValueError, OSError, EOFError) as exc:
            warnings.warn(f"{path}: corrupt feature-store entry for take {take!r} ({exc}); recomputing it", stacklevel=3)
            discard(path)
            return None

    def write(self, path: Path, arr: np.ndarray) -> None:
        """Write a float64 entry, the .npy and its trailer (module docstring): a temporary file beside it, renamed
        over it; no fsync, as entries are checked when read. Not through ``_atomic.staged``: its output rule and crash
        recovery scan the folder on every write (quadratic in a store of 10,000 entries), and this cache is mrhmm's
        own, never a user's file. The checksum is of the header as written and of the array's own memory (no copy)."""
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            arr = np.ascontiguousarray(arr, dtype="<f8")
            with open(tmp, "w+b") as fh:
                np.save(fh, arr, allow_pickle=False)
                fh.flush()
                header_length = fh.tell() - arr.nbytes
                fh.seek(0)
                crc = zlib.crc32(fh.read(header_length))
                fh.seek(0, os.SEEK_END)
                crc = zlib.crc32(memoryview(arr).cast("B"), crc) if arr.size else crc
                fh.write(TRAILER_MAGIC + crc.to_bytes(4, "little"))
            os.replace(tmp, path)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            if not isinstance(exc, OSError):
                raise
            raise MrhmmError(f"{self.root}: cannot write the feature store ({os_reason(exc)}); "
                             "choose another place for it (feature_store=, --feature-store)") from None

    def statics(self, bvh_path: str | Path, n_frames: int, rep: Representation, joints: tuple[str, ...] | None,
                take: str = "", bvh_hash: str | None = None) -> tuple[np.ndarray, Path, bool]:
        """A take's static features (T, D) memory-mapped from the store, the entry's path, and whether they were
        computed now (the entry was missing, stale or corrupt)."""
        h = bvh_hash or content_hash(bvh_path)
        path = self.entry(h, feature_key(rep, joints))
        got = self._read(path, (n_frames, rep.dim), take)
        if got is not None:
            return got, path, False
        c = rep.encode(prepare_motion(read_bvh(bvh_path, warn=False), joints))
        if c.shape[0] != n_frames:
            raise MrhmmError(f"{bvh_path}: {c.shape[0]} frames, but the corpus was loaded with {n_frames}; it changed while training")
        self.write(path, c)
        return c, path, True

    def moments(self, bvh_path: str | Path, n_joints: int, joints: tuple[str, ...] | None, take: str = "",
                bvh_hash: str | None = None) -> np.ndarray:
        """A take's rotation moments (J, 4, 4) (module docstring), from the store or computed and stored now."""
        h = bvh_hash or content_hash(bvh_path)
        path = self.entry(h, _digest(FORMAT, "moments", joints), ".moments")
        got = self._read(path, (n_joints, 4, 4), take)
        if got is not None:
            return np.array(got)
        K = rotation_moments(prepare_motion(read_bvh(bvh_path, warn=False), joints))
        self.write(path, K)
        return K

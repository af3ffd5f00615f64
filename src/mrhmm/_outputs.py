"""The one rule for every file mrhmm writes (issue #13); ``_atomic`` applies it to every write.

An output never silently replaces

* an input of the same run (the command's model, corpus, BVH, labels, ball JSON),
* a file that belongs to a corpus (``takes.csv``, ``corpus.toml``, a take's BVH, labels or ball JSON),
  unless the run's job is to update that corpus (``corpus factors``, ``align --apply``),
* a file of another kind (a model written over a BVH, a BVH over a model, anything over a text file),
* a folder.

Such a write is refused with one line naming the file, unless ``force`` is set (``--force`` on the
command line; ``with mrhmm.writing(force=True)`` in Python), and then a backup ``NAME.bak`` (``.bak.1``, …)
is kept. Replacing an earlier output of the same kind (a generated BVH by a new one, a model by a
model) needs nothing. The rule is held in a context variable, so the CLI declares a command's inputs
once and every writer below it sees them.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import errno
import io
import os
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import MrhmmError


class OutputError(MrhmmError):
    """An output that would replace a file the rule protects; ``force`` overrides it."""

    param = "force"


@dataclass(frozen=True)
class Policy:
    """What the current run may replace: its inputs (absolute paths), ``force``, the corpora it updates
    (roots, resolved) and whether those updates keep backups."""

    inputs: frozenset[str] = frozenset()
    force: bool = False
    updates: frozenset[str] = frozenset()
    backup_updates: bool = True


_POLICY: contextvars.ContextVar[Policy] = contextvars.ContextVar("mrhmm_output_policy", default=Policy())  # noqa: B039 (frozen)


def policy() -> Policy:
    return _POLICY.get()


def _key(path: str | os.PathLike[str]) -> str:
    """A path's identity for comparisons: absolute with symlinks resolved."""
    return os.path.realpath(path)


@contextlib.contextmanager
def writing(inputs: Iterable[str | os.PathLike[str]] = (), force: bool = False) -> Iterator[Policy]:
    """Writes inside this block treat ``inputs`` (files, or corpus folders: all their files) as inputs of
    the run, and replace protected files (keeping a backup) when ``force`` is set."""
    keys: set[str] = set()
    for p in inputs:
        p = Path(p)
        if p.is_dir():
            keys |= corpus_files(p)
        elif p.exists():
            keys.add(_key(p))
    old = _POLICY.get()
    token = _POLICY.set(replace(old, inputs=old.inputs | keys, force=force or old.force))
    try:
        yield _POLICY.get()
    finally:
        _POLICY.reset(token)


@contextlib.contextmanager
def updating(corpus_root: str | os.PathLike[str], backup: bool = True) -> Iterator[None]:
    """Writes inside this block may replace the files of the corpus at ``corpus_root`` (the run's job is to
    update it); a backup of each replaced file is kept unless ``backup`` is False (a corpus mrhmm generated)."""
    old = _POLICY.get()
    token = _POLICY.set(replace(old, updates=old.updates | {_key(corpus_root)}, backup_updates=backup))
    try:
        yield
    finally:
        _POLICY.reset(token)


# --------------------------------------------------------------------------------------------- corpora

_MAX_INDEX_BYTES = 16 << 20


def corpus_files(root: str | os.PathLike[str]) -> set[str]:
    """takes.csv, corpus.toml and every file takes.csv names (resolved paths); empty if ``root`` holds no corpus.

    Read leniently (this is a guard, not the loader): a malformed row names nothing.
    """
    root = Path(root)
    index = root / "takes.csv"
    if not index.is_file():
        return set()
    # one takes.csv, unchanged, is read once: the rule asks of every output, and a 2,000-take index takes 90 ms
    st = _stat_key(index)
    stamp = None if st is None else (_key(index), *st)
    if stamp is not None and stamp in _INDEXES:
        return set(_INDEXES[stamp])
    out = {_key(index), _key(root / "corpus.toml")}
    try:
        if st is None or st[2] > _MAX_INDEX_BYTES:  # st[2]: its size
            return out
        rows = list(csv.reader(io.StringIO(index.read_text(encoding="utf-8-sig", errors="replace"))))
    except (OSError, csv.Error):
        return out
    for row in rows[1:]:
        cells = [c.strip() for c in row[:3]]
        if len(cells) < 2:
            continue
        for rel in cells[1:3]:
            if rel:
                out.add(_key(root / rel))
        if cells[1]:
            bvh = root / cells[1]
            out.add(_key(bvh.with_suffix(".ball.json")))
    if stamp is not None:
        if len(_INDEXES) >= 64:
            _INDEXES.clear()
        _INDEXES[stamp] = frozenset(out)
    return out


#: corpus_files' answers by takes.csv's path and ``_stat_key`` (device, inode, size, mtime, ctime)
_INDEXES: dict[tuple, frozenset[str]] = {}


def corpus_of(path: str | os.PathLike[str], levels: int = 3) -> Path | None:
    """The corpus folder (``path``'s folder or up to ``levels`` above) that counts ``path`` among its files."""
    key = _key(path)
    for parent in list(Path(key).parents)[:levels]:
        if key in corpus_files(parent):
            return parent
    return None


# --------------------------------------------------------------------------------------------- kinds

_SUFFIX_KIND = {".npz": "model", ".bvh": "BVH", ".lab": "label", ".json": "JSON", ".csv": "CSV", ".toml": "TOML",
                ".md": "markdown", ".png": "PNG", ".gif": "GIF", ".mp4": "MP4"}
_TEXT_KINDS = {"label", "JSON", "CSV", "TOML", "markdown"}  # known by their names only


def kind_of(head: bytes, name: str | os.PathLike[str]) -> str | None:
    """What a file holds, from its first bytes (binary formats, BVH) or else its name; None for an empty file."""
    if not head:
        return None
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        return "model"
    if head.startswith(b"\x89PNG"):
        return "PNG"
    if head.startswith(b"GIF8"):
        return "GIF"
    if head[4:8] == b"ftyp":
        return "MP4"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n")[:9].upper() == b"HIERARCHY":
        return "BVH"
    kind = _SUFFIX_KIND.get(Path(name).suffix.lower(), "text")
    # a .bvh, .npz, .png… without its signature is something else (a text file named so): not ours to replace
    return kind if kind in _TEXT_KINDS else "text"


#: Keys by which a JSON file is one mrhmm writes: a generation's OUT.json, a take's ball, an evaluation's metrics
#: (with its leave-one-take-out part, or its unseen balls alone: ``--unseen-only``).
_OUR_JSON_ROLES = (("a generation's", {"factors", "frames", "state_durations"}), ("a take's ball", {"positions", "contact_frame"}),
                   ("an evaluation's metrics", {"loto", "corpus"}), ("an evaluation's metrics", {"unseen", "corpus", "methods"}))
GENERATION_JSON, METRICS_JSON = _OUR_JSON_ROLES[0][0], _OUR_JSON_ROLES[2][0]
_MAX_JSON_SNIFF = 64 << 20
#: How a markdown file mrhmm writes begins: an evaluation's report.md (``eval.report``)
OUR_MARKDOWN = b"# mrhmm evaluation: "
#: How the corpus.toml files mrhmm writes begin (``corpus import``'s, ``synth``'s)
OUR_TOML = (b"# imported by `mrhmm corpus import`", b"# A simulated capture session written by `mrhmm synth`")


def kind_of_file(path: str | os.PathLike[str]) -> str | None:
    """kind_of for a file; a JSON file is 'mrhmm JSON' only if it has the keys of one mrhmm writes, a markdown file
    'mrhmm markdown' only if it begins as mrhmm's report does, a TOML file 'mrhmm TOML' only if it begins as the
    corpus.toml mrhmm writes do (any other, your notes or settings, is not replaced unasked); a ZIP file is a 'model'
    only if it is one of mrhmm's (``is_model``): another .npz of yours, a .docx, a .zip is a 'ZIP' file."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
            kind = kind_of(head, path)
            if kind == "model":
                return "model" if is_model(path) else "ZIP"
            if kind == "markdown":
                return "mrhmm markdown" if head.startswith(OUR_MARKDOWN) else "markdown"
            if kind == "TOML":
                return "mrhmm TOML" if head.startswith(OUR_TOML) else "TOML"
            if kind == "JSON":
                return "mrhmm JSON" if json_role(path) is not None else "JSON"
            return kind
    except (OSError, ValueError, RecursionError):
        return "JSON" if Path(path).suffix.lower() == ".json" else None


_MAX_META = 16 << 20
#: what reading a ZIP member can raise where the member is damaged
_DAMAGED = (OSError, ValueError, EOFError, RuntimeError, NotImplementedError, zlib.error)


def is_model(path: str | os.PathLike[str]) -> bool:
    """Whether a ZIP file is a model mrhmm saved: it holds ``meta.npy``, a string (no pickle) of JSON whose "format"
    is "mrhmm-model" (``Model.save``). Every .npz, .docx or .zip begins as a model does (PK\\3\\4): before, `train -o`
    replaced any of them without a word."""
    import json
    import zipfile

    import numpy as np

    try:
        with zipfile.ZipFile(path) as z:
            info = z.getinfo("meta.npy")
            if info.file_size > _MAX_META:
                return False
            try:
                with z.open(info) as fh:
                    meta = np.load(io.BytesIO(fh.read()), allow_pickle=False)
            except _DAMAGED:  # a damaged member (zlib's error, an unknown compression, encryption…): a damaged model of
                return True  # mrhmm's, which has a member of that name, and which train -o has always replaced
        data = json.loads(str(meta[()]))
    except (*_DAMAGED, KeyError, RecursionError, IndexError, TypeError):  # a sniff: it is not one of ours (no meta.npy, …)
        return False
    return isinstance(data, dict) and data.get("format") == "mrhmm-model"


def json_role(path: str | os.PathLike[str]) -> str | None:
    """Which JSON of mrhmm's a file is ("a generation's", "a take's ball", "an evaluation's metrics"), by its keys;
    None for any other file (or one too large to sniff)."""
    try:
        if os.path.getsize(path) > _MAX_JSON_SNIFF:
            return None
        import json

        with open(path, "rb") as fh:
            data = json.loads(fh.read().decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(data, dict):
        return None
    return next((role for role, keys in _OUR_JSON_ROLES if keys <= data.keys()), None)


def expected_kind(path: str | os.PathLike[str]) -> str | None:
    """The kind an output named ``path`` will have (None: known only once written)."""
    kind = _SUFFIX_KIND.get(Path(path).suffix.lower())
    return f"mrhmm {kind}" if kind in ("JSON", "markdown", "TOML") else kind


# --------------------------------------------------------------------------------------------- the check


def protection(target: str | os.PathLike[str], new_kind: str | None = None, new_role: str | None = None) -> tuple[str | None, bool]:
    """Why ``target`` may not be replaced under the current policy (None if it may) and whether replacing it
    must keep a backup. ``new_role``: which JSON of mrhmm's the new file is (``json_role``, known once it is written):
    one of another role (a generation's over an evaluation's metrics.json) is another kind of file."""
    p = _POLICY.get()
    key = _key(target)
    root = corpus_of(target)
    if root is not None and _key(root) in p.updates:
        return None, p.backup_updates
    if key in p.inputs:
        return "is an input of this command", True
    if root is not None:
        what = "its index" if Path(key).name == "takes.csv" else "its settings" if Path(key).name == "corpus.toml" else "a take's file"
        return f"belongs to the corpus in {root} ({what})", True
    old = kind_of_file(target)
    if new_kind is not None and old is not None and old != new_kind:
        if new_kind in ("mrhmm JSON", "mrhmm markdown", "mrhmm TOML") and old == new_kind.split()[1]:
            return f"holds {old} that mrhmm did not write", True
        return f"holds {_a(old)} file, not {_a(new_kind)}", True
    if new_role is not None and old == "mrhmm JSON":
        have = json_role(target)
        if have is not None and have != new_role:
            return f"holds {have} JSON, not {new_role}", True
    if written_here(target):  # this process's own earlier output, unchanged: replaced like a generation's
        return None, False
    return None, (old in ("BVH", "label") and not generated_here(target)) or (old in IMAGE_KINDS and not marked(target))


#: what this process wrote, by real path: (device, inode, size, mtime, ctime) as each file stood once renamed into place
_WRITTEN: dict[str, tuple[int, int, int, int, int]] = {}


def _stat_key(path: str | os.PathLike[str]) -> tuple[int, int, int, int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns  # ctime: no tool can set it back


def note_written(path: str | os.PathLike[str], inode: tuple[int, int]) -> None:
    """Record ``path`` as written by this process (``_atomic.staged``, after its rename), if it is still the file
    renamed there (``inode``: the temporary's device and inode; another program may have replaced it since)."""
    key = _stat_key(path)
    if key is not None and key[:2] == inode:
        _WRITTEN[_key(path)] = key


def written_here(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is, unchanged, a file this process wrote: ``mrhmm.write_bvh`` in a loop replaced its own last
    output with a backup each time (a BVH without mrhmm's JSON beside counts as yours), 36,000 of them an hour at 10 Hz.
    A file from another run, or one changed since (its inode, size, mtime or ctime differs: an edit in place with its
    mtime put back still changes the ctime), is not."""
    key = _WRITTEN.get(_key(path))
    return key is not None and key == _stat_key(path)


def generated_here(path: str | os.PathLike[str]) -> bool:
    """Whether a BVH or label file is an earlier mrhmm output: its OUT.json beside it is a generation's, or its
    NAME.ball.json a simulated take's (``synth``'s takes beyond a smaller corpus it replaced, left in the folder).

    Anything else of the same kind (a capture of yours, hand labels) is replaced without a word only by a new
    output of that kind, and then keeps a backup.
    """
    p = Path(path)
    return any(is_file(js) and kind_of_file(js) == "mrhmm JSON" for js in (p.with_suffix(".json"), p.with_suffix(".ball.json")))


def is_file(path: Path) -> bool:
    """``path.is_file()``, and False for a name too long to be a file's (a file beside a name near the limit,
    one suffix longer: ``NAME.ball.json`` beside a 250-byte ``NAME.bvh`` stopped `generate` and `render` with
    "File name too long")."""
    try:
        return path.is_file()
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            return False
        raise


# --------------------------------------------------------------------------------------------- images

IMAGE_KINDS = ("PNG", "GIF", "MP4")
#: The mark in every image mrhmm renders: PNG ``tEXt`` Software, a GIF comment, an MP4's comment metadata. A PNG, GIF
#: or MP4 without it (a figure of yours, a render of another tool) is replaced by a render only with a backup.
IMAGE_MARK = b"mrhmm"
_PNG_KEY = b"Software\x00"
_MAX_MOOV = 64 << 20
#: ffmpeg's ``-metadata comment=mrhmm`` in an MP4: the ©cmt atom (size, name) around one data atom (size, name, type 1:
#: UTF-8, locale 0) that holds the text and nothing else — a title or comment that merely contains the word is not it
_MP4_COMMENT = ((24 + len(IMAGE_MARK)).to_bytes(4, "big") + b"\xa9cmt" + (16 + len(IMAGE_MARK)).to_bytes(4, "big") + b"data"
                + (1).to_bytes(4, "big") + (0).to_bytes(4, "big") + IMAGE_MARK)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def mark_image(path: str | os.PathLike[str]) -> None:
    """Put IMAGE_MARK into the PNG or GIF at ``path`` (a temporary about to be renamed; an MP4 carries it from
    ffmpeg's ``-metadata comment=``): a PNG ``tEXt`` chunk right after IHDR (signature 8 bytes + IHDR 25), a GIF
    Comment Extension (0x21 0xFE, one sub-block, 0x00) right after the global colour table (header 6 + screen
    descriptor 7 + 3·2^(n+1) bytes where its flag is set). Both are places the formats allow any such block."""
    data = Path(path).read_bytes()
    if data.startswith(b"\x89PNG"):
        data = data[:33] + _png_chunk(b"tEXt", _PNG_KEY + IMAGE_MARK) + data[33:]
    elif data.startswith(b"GIF8"):
        flags = data[10]
        at = 13 + (3 * 2 ** ((flags & 7) + 1) if flags & 0x80 else 0)
        data = data[:at] + b"\x21\xfe" + bytes([len(IMAGE_MARK)]) + IMAGE_MARK + b"\x00" + data[at:]
    else:
        return
    Path(path).write_bytes(data)


def marked(path: str | os.PathLike[str]) -> bool:
    """Whether the PNG, GIF or MP4 at ``path`` carries IMAGE_MARK where mrhmm puts it (see mark_image): a PNG's chunks
    before IDAT, a GIF's blocks before its first image, an MP4's ``moov`` box (wherever it is in the file)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
            if head.startswith(b"\x89PNG"):
                fh.seek(8)
                while True:
                    size, kind = int.from_bytes(fh.read(4), "big"), fh.read(4)
                    if len(kind) < 4 or kind == b"IDAT":
                        return False
                    body = fh.read(size)
                    if kind == b"tEXt" and body == _PNG_KEY + IMAGE_MARK:
                        return True
                    fh.seek(4, os.SEEK_CUR)  # the CRC
            if head.startswith(b"GIF8"):
                if len(head) < 13:  # not even a screen descriptor: no mark
                    return False
                flags = head[10]
                fh.seek(13 + (3 * 2 ** ((flags & 7) + 1) if flags & 0x80 else 0))
                while fh.read(1) == b"\x21":  # extensions, up to the first image descriptor
                    label, blocks = fh.read(1), b""
                    while (n := fh.read(1)) and n != b"\x00":
                        blocks += fh.read(n[0])
                    if label == b"\xfe" and blocks == IMAGE_MARK:
                        return True
                return False
            if head[4:8] == b"ftyp":
                end, at = os.fstat(fh.fileno()).st_size, 0
                while at + 8 <= end:
                    fh.seek(at)
                    box = fh.read(16)
                    size, kind = int.from_bytes(box[:4], "big"), box[4:8]
                    head_len = 8
                    if size == 1:  # a 64-bit size follows
                        size, head_len = int.from_bytes(box[8:16], "big"), 16
                    elif size == 0:  # to the end of the file
                        size = end - at
                    if size < head_len:
                        return False
                    if kind == b"moov":  # its metadata's comment atom, exactly: ©cmt holding one 'data' of IMAGE_MARK
                        fh.seek(at + head_len)
                        return _MP4_COMMENT in fh.read(min(size - head_len, _MAX_MOOV))
                    at += size
    except OSError:
        pass
    return False


def _a(kind: str) -> str:
    return ("an " if kind == "MP4" else "a ") + kind


def nearest_existing(path: Path) -> Path:
    """``path``, or its nearest ancestor that exists (where an output's missing folders would be made)."""
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def writable_folder(folder: str | os.PathLike[str]) -> bool:
    """Whether this process may make files in ``folder``: by its effective ids and capabilities (faccessat with
    AT_EACCESS), not access()'s real ids, which refused a process that can write there (CAP_DAC_OVERRIDE in a
    container, a setuid wrapper)."""
    effective = os.access in os.supports_effective_ids
    return os.access(folder, os.W_OK | os.X_OK, effective_ids=effective)


def check(targets: Sequence[str | os.PathLike[str]], kinds: Sequence[str | None] | None = None,
          roles: Sequence[str | None] | None = None) -> list[Path]:
    """Apply the rule to the outputs ``targets`` before anything is written (kinds default to the suffix's; ``roles``,
    which JSON of mrhmm's each will be, where the caller knows: ``protection``).

    Raises OutputError for the first protected file unless ``force`` is set; returns the existing targets
    whose replacement keeps a backup.
    """
    backups: list[Path] = []
    seen: set[str] = set()
    for k, t in enumerate(targets):
        t = Path(t)
        key = _key(t)
        if key in seen:
            raise OutputError(f"{t}: named twice among the outputs of this command")
        seen.add(key)
        if t.is_dir():
            raise OutputError(f"{t}: is a folder; give a file name")
        parent = nearest_existing(t.parent)
        if not parent.is_dir():
            raise OutputError(f"{t}: cannot write: {parent} is a file, not a folder")
        if not writable_folder(parent):  # found before the work, not after a training's minutes
            raise OutputError(f"{t}: cannot write: {parent} is not writable (permission denied, or a read-only disk)")
        if not os.path.lexists(t):
            continue
        if not t.is_file() and not (t.is_symlink() and not t.exists()):
            raise OutputError(f"{t}: is not a regular file (a device, pipe or socket); not replaced")
        kind = kinds[k] if kinds is not None else expected_kind(t)
        reason, backup = protection(t, kind, roles[k] if roles is not None else None)
        if reason is not None and not _POLICY.get().force:
            raise OutputError(f"{t}: {reason}; not replaced (use `force` to replace it, keeping a backup)")
        if backup:
            backups.append(t)
    return backups


def check_folder(folder: str | os.PathLike[str]) -> None:
    """An output folder must not be an existing file."""
    f = Path(folder)
    if f.exists() and not f.is_dir():
        raise OutputError(f"{f}: is a file, not a folder; give a folder name")

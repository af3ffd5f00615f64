"""All-or-nothing file writes, the one writer of the package; every write first passes ``_outputs.check``.

A set of outputs (one file, or BVH + labels + JSON, or a whole corpus) is written to temporaries beside their
targets (``.NAME.mrhmm-PID-XXXXXXXX.tmpSUFFIX``, NAME cut where that would be too long a name), synced, then renamed
over the targets, ``corpus.toml`` and ``takes.csv`` last. For more than one file a journal
(``.mrhmm-commit-PID-XXXXXXXX.json``, listing the renames) is written first, into every folder the set writes into,
so that a run killed in the middle of its renames is finished by the next mrhmm that looks at any of them
(``recover``), and one killed between its journal's copies is dropped: a reader sees the old set or the new one,
never a mix.
Temporaries left by a killed run are removed by that same look. New files get the umask's mode, a
replaced file keeps its own; a backup (``NAME.bak``, ``.bak.1``, …, never overwritten) is kept where the
rule asks for one.

``write_files`` for contents in memory, ``staged`` / ``atomic_path`` for writers that want a file name
(imageio, matplotlib), ``atomic_write`` for a file object, ``write_text_atomic`` for text.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import re
import secrets
import shutil
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO

from . import _outputs
from ._cores import interrupts_ignored
from .errors import NAME_MAX, MrhmmError, os_reason

_TMP = re.compile(r"\.mrhmm-(\d+)-[0-9a-f]{8}\.tmp")
_JOURNAL = re.compile(r"^\.mrhmm-commit-(\d+)-[0-9a-f]{8}\.json$")
_LAST = {"corpus.toml": 1, "takes.csv": 2}  # renamed last: a corpus exists once takes.csv does


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still runs: it exists and is not a zombie (killed, its parent not yet reaping it: a
    supervisor or container init that reaps late left its temporaries and journal unrecovered by the next run)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rpartition(b")")[2].split()[:1] != [b"Z"]  # the state after "pid (comm)"
    except (OSError, IndexError):
        return True  # no /proc (not Linux): alive, as before


_steps = 0


def _step() -> None:
    """Test hook for the kill -9 tests: MRHMM_TEST_KILL_AT=N kills this process at the N-th commit step
    (each temporary written, the journal, each rename)."""
    global _steps
    at = os.environ.get("MRHMM_TEST_KILL_AT")
    if at:
        _steps += 1
        if _steps == int(at):
            os.kill(os.getpid(), signal.SIGKILL)


def _write_error(target: Path, exc: OSError) -> MrhmmError:
    return MrhmmError(f"{target}: cannot write: {os_reason(exc)}")


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


_RECOVERED: contextvars.ContextVar[frozenset[str]] = contextvars.ContextVar("mrhmm_recovered", default=frozenset())


@contextlib.contextmanager
def recovered(folder: str | os.PathLike[str]) -> Iterator[None]:
    """``recover(folder)`` once for every write into it in this block (a batch of many motions into one folder: each
    write listed the whole folder, quadratic in the motions). Only this run writes there meanwhile: what another run
    killed in it leaves is finished by the next command, as always."""
    recover(folder)
    token = _RECOVERED.set(_RECOVERED.get() | {os.path.realpath(folder)})
    try:
        yield
    finally:
        _RECOVERED.reset(token)


def recover(folder: str | os.PathLike[str]) -> None:
    """Finish the commits that a killed mrhmm left in ``folder`` and remove its orphan temporaries.

    Quiet where the folder cannot be read or written (nothing to do there, or nothing we may do).
    """
    folder = Path(folder)
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for name in names:
        m = _JOURNAL.match(name)
        if m and not _alive(int(m.group(1))):
            journal = folder / name
            with contextlib.suppress(OSError, ValueError, TypeError):
                pairs = [(Path(tmp), Path(target)) for tmp, target in json.loads(journal.read_text(encoding="utf-8"))]
                # A set into several folders has this journal in each, all written before its first rename. It is
                # replayed where its renames may have begun: every copy is there (or cannot be looked at: a folder
                # unreadable now), or a temporary is gone from a folder that holds its copy (only a rename takes one
                # from there). Otherwise it was killed between its copies: its temporaries are removed (the old set).
                folders = {t.parent for _, t in pairs}
                held = {f for f in folders if _has(f / name)}
                started = any(t.parent in held and not os.path.lexists(tmp) for tmp, t in pairs)
                replay = held == folders or started
                for tmp, target in pairs:
                    if _ours(tmp, target, m.group(1)) and os.path.isfile(tmp) and not os.path.islink(tmp):
                        if replay:
                            os.replace(tmp, target)
                        else:
                            os.unlink(tmp)
                _fsync_dir(folder)
                journal.unlink()
    try:  # listed again: a journal written since the first listing (a run that died just then), or one whose replay
        journaled = {m.group(1) for n in os.listdir(folder) if (m := _JOURNAL.match(n))}  # failed part way, still
    except OSError:  # needs its run's temporaries: they are left for the look that finishes it
        return
    for name in names:
        m = _TMP.search(name)
        if name.startswith(".") and m and m.group(1) not in journaled and not _alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                os.unlink(folder / name)


def _has(path: Path) -> bool:
    """Whether ``path`` exists, counting one that cannot be looked at (a folder unreadable now) as there."""
    try:
        os.stat(path)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    return True


def _ours(tmp: Path, target: Path, pid: str) -> bool:
    """Whether a journal entry is one mrhmm writes: the temporary beside its target, named after it by the same
    process (``_temporary_name``). A journal planted in a folder (say, a downloaded corpus) cannot move anything
    anywhere else."""
    tail = tmp.name[-(len(f".mrhmm-{pid}-") + 12 + len(target.suffix)):]  # as the writer made it, for this target
    return (tmp.parent == target.parent and re.fullmatch(rf"\.mrhmm-{pid}-[0-9a-f]{{8}}\.tmp{re.escape(target.suffix)}", tail) is not None
            and tmp.name == _temporary_name(target.name, tail, _name_max(target.parent)) and not os.path.isdir(target))


def _name_max(folder: Path) -> int:
    """The longest file name (bytes) a temporary in ``folder`` may have: the file system's, at most NAME_MAX (255, as
    Linux's and macOS's; vfat says 1530 bytes for its 255 characters)."""
    try:
        limit = os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):  # not asked (no pathconf), or it cannot say
        return NAME_MAX
    return min(limit, NAME_MAX) if limit > 0 else NAME_MAX


def _temporary_name(name: str, tail: str, limit: int) -> str:
    """``.NAME`` and ``tail`` (``.mrhmm-PID-XXXXXXXX.tmpSUFFIX``); where that is longer than ``limit`` bytes, NAME cut
    by characters and marked with 8 hex digits of its hash, so that the temporary still names its one target: an
    output name within ~30 bytes of the limit, which the file system takes, was refused ("File name too long") for
    what its temporary adds."""
    whole = f".{name}{tail}"
    if len(os.fsencode(whole)) <= limit:
        return whole
    mark = "~" + hashlib.sha256(os.fsencode(name)).hexdigest()[:8]
    cut = name
    while cut and len(os.fsencode(f".{cut}{mark}{tail}")) > limit:
        cut = cut[:-1]
    return f".{cut}{mark}{tail}"


@contextlib.contextmanager
def _folder_lock(folder: str) -> Iterator[None]:
    """An exclusive lock on a folder (flock on the folder itself, no lock file) while a commit renames into it,
    so that two runs writing the same outputs at once do not interleave their renames into a mixed set."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def backup_path(path: Path) -> Path:
    """The first free name of NAME.bak, NAME.bak.1, NAME.bak.2, …"""
    backup = path.with_name(path.name + ".bak")
    n = 0
    while os.path.lexists(backup):
        n += 1
        backup = path.with_name(f"{path.name}.bak.{n}")
    return backup


def keep_backup(path: Path) -> Path:
    """Keep the current ``path`` as its first free NAME.bak[.N] (a hard link where possible, so that the old
    file itself is kept; created exclusively, so two runs never share a backup). Returns the backup."""
    while True:
        backup = backup_path(path)
        try:
            os.link(path, backup, follow_symlinks=True)
            return backup
        except FileExistsError:
            continue
        except OSError:
            pass
        try:
            with open(path, "rb") as src, open(backup, "xb") as dst:
                shutil.copyfileobj(src, dst)
            shutil.copystat(path, backup)
            return backup
        except FileExistsError:
            continue


_last_backups: list[Path] = []


def last_backups() -> list[Path]:
    """The backups kept by the last ``write_files`` / ``staged`` commit of this process."""
    return list(_last_backups)


#: Above this many files, ``staged`` syncs them with one os.sync() instead of an fsync each.
SYNC_ALL = 64


@contextlib.contextmanager
def staged(targets: Sequence[str | os.PathLike[str]], kinds: Sequence[str | None] | None = None) -> Iterator[list[Path]]:
    """Temporaries for ``targets``: write them in the block; on leaving it they all replace their targets
    (or, on an error, none does and the temporaries are removed). The output rule is applied first
    (``_outputs.check``) and again, by content, once the temporaries are written.

    The temporaries reach the disk before any is renamed: one fsync each, or for more than ``SYNC_ALL`` files one
    ``os.sync()`` (an fsync costs ~6 ms here: the 30,000 files of a 10,000-take ``mrhmm synth`` took minutes)."""
    targets = [Path(t) for t in targets]
    for folder in {t.parent for t in targets}:
        if os.path.realpath(folder) not in _RECOVERED.get():
            recover(folder)
    backups = _outputs.check(targets, kinds)
    tmps: list[Path] = []
    journal: list[Path] | None = None  # the commit's journal, one copy in each folder it writes into
    renamed = 0
    # the folders this write makes, removed again (if still empty) when it fails: once per folder, not per target (a
    # 10,000-take corpus' 30,000 files looked at every ancestor of theirs: 1.2 s)
    made = {f for folder in {t.parent for t in targets} for f in (folder, *folder.parents) if not f.exists()}
    limits: dict[Path, int] = {}  # the longest name, per folder (a corpus' 30,000 files are in one)
    try:
        for t in targets:
            try:
                t.parent.mkdir(parents=True, exist_ok=True)
                if t.parent not in limits:
                    limits[t.parent] = _name_max(t.parent)
                tmp = t.with_name(_temporary_name(t.name, f".mrhmm-{os.getpid()}-{secrets.token_hex(4)}.tmp{t.suffix}", limits[t.parent]))
                tmps.append(tmp)  # before it exists: a Ctrl-C between its creation and the append left it behind
                os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))  # the umask applies
            except OSError as exc:
                raise _write_error(t, exc) from None
        try:
            yield list(tmps)
        except OSError as exc:
            where = next((t for t, tmp in zip(targets, tmps) if exc.filename and str(tmp) in str(exc.filename)), targets[0])
            raise _write_error(where, exc) from None
        for t, tmp in zip(targets, tmps):
            if os.path.lexists(t):  # the rule by content: a file of another kind (a model saved as walk.bvh over a BVH:
                kind = _outputs.kind_of_file(tmp)  # its name said BVH over BVH, a backup only)
                reason, _ = _outputs.protection(t, kind, _outputs.json_role(tmp) if kind == "mrhmm JSON" else None)
                if reason is not None:
                    if not _outputs.policy().force:
                        raise _outputs.OutputError(f"{t}: {reason}; not replaced (use `force` to replace it, keeping a backup)")
                    if t not in backups:
                        backups.append(t)
            try:
                if len(targets) <= SYNC_ALL:
                    with open(tmp, "rb+") as fh:  # the writer may have closed the file without syncing it
                        os.fsync(fh.fileno())
                if os.path.exists(t):
                    os.chmod(tmp, os.stat(t).st_mode & 0o7777)
            except OSError as exc:
                raise _write_error(t, exc) from None
            _step()
        if len(targets) > SYNC_ALL:
            os.sync()
        order = sorted(range(len(targets)), key=lambda i: _LAST.get(targets[i].name, 0))
        with contextlib.ExitStack() as commit:  # one commit per folder at a time
            for folder in sorted({os.path.abspath(t.parent) for t in targets}):
                commit.enter_context(_folder_lock(folder))
            _last_backups.clear()
            for t in backups:
                try:
                    _last_backups.append(keep_backup(t))
                except OSError as exc:
                    raise MrhmmError(f"{t}: cannot keep a backup: {os_reason(exc)}") from None
            if len(targets) > 1:  # the journal in every folder of the commit, before any rename: a look at any of them
                # finishes it all (with it in one folder only, a look at another removed that folder's temporaries as
                # orphans first, and the journal then renamed the rest: a mixed set; ``recover``)
                name = f".mrhmm-commit-{os.getpid()}-{secrets.token_hex(4)}.json"
                pairs = [[os.path.abspath(tmps[i]), os.path.abspath(targets[i])] for i in order]
                journal = []
                for folder in sorted({t.parent for t in targets}):
                    jtmp = folder / f".{name}.mrhmm-{os.getpid()}-{secrets.token_hex(4)}.tmp"
                    try:
                        with open(jtmp, "w", encoding="utf-8") as fh:
                            json.dump(pairs, fh)
                            fh.flush()
                            os.fsync(fh.fileno())
                        os.replace(jtmp, folder / name)
                        journal.append(folder / name)
                        _fsync_dir(folder)
                    except OSError as exc:
                        with contextlib.suppress(OSError):
                            os.unlink(jtmp)
                        for j in journal:
                            with contextlib.suppress(OSError):
                                j.unlink()
                        journal = None
                        raise _write_error(targets[order[-1]], exc) from None
                _step()
            for i in order:
                renamed += 1  # before: a Ctrl-C just after a rename must leave the journal for the next look to finish
                try:
                    st = os.stat(tmps[i])
                    os.replace(tmps[i], targets[i])
                except OSError as exc:
                    renamed -= 1
                    raise _write_error(targets[i], exc) from None
                _outputs.note_written(targets[i], (st.st_dev, st.st_ino))
                _step()
            for folder in {t.parent for t in targets}:
                _fsync_dir(folder)
            for j in journal or ():
                with contextlib.suppress(OSError):
                    j.unlink()
    except BaseException:
        if journal is None or renamed == 0:
            with interrupts_ignored():  # a second Ctrl-C (a terminal's, `timeout`'s) left hundreds of them
                for tmp in tmps:
                    with contextlib.suppress(OSError):
                        os.unlink(tmp)
                for j in journal or ():
                    with contextlib.suppress(OSError):
                        j.unlink()
                for folder in sorted(made, key=lambda f: len(f.parts), reverse=True):  # an empty -o folder of a
                    with contextlib.suppress(OSError):  # failed batch, import or evaluation was left behind
                        folder.rmdir()
        raise


Content = str | bytes | Callable[[Path], None]


def write_files(files: Mapping[str | os.PathLike[str], Content]) -> list[Path]:
    """Write every file (text as UTF-8 with '\\n' line ends, bytes as they are, or a callable that writes the
    temporary path it is given) all-or-nothing; returns the targets."""
    targets = [Path(p) for p in files]
    with staged(targets) as tmps:
        for tmp, content in zip(tmps, files.values()):
            try:
                if callable(content):
                    content(tmp)
                elif isinstance(content, bytes):
                    tmp.write_bytes(content)
                else:
                    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                        fh.write(content)
            except OSError as exc:  # a write's error has no file name: staged then named the first target, not this one
                if exc.filename is None:
                    exc.filename = str(tmp)
                raise
    return targets


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` with the same suffix; on success it replaces ``path``, on error it is
    removed. The suffix is kept because writers such as imageio choose the format by it."""
    with staged([path]) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **kwargs: object) -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success it replaces ``path``, on error it is removed."""
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:  # type: ignore[call-overload]
        yield fh


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    write_files({path: text})

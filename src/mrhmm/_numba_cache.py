"""Where numba caches the compiled kernels: a read-only install must still start (issue #13).

numba (``@njit(cache=True)``) caches beside the source (``__pycache__``) or in the user's cache folder
(``$XDG_CACHE_HOME/numba``, ``~/.cache/numba``), or in ``NUMBA_CACHE_DIR`` where that is set, and raises at import
when it cannot write there ("cannot cache function …: no locator available", a 30-line traceback). Imported before
any kernel: when neither default place is writable and ``NUMBA_CACHE_DIR`` is unset, the cache goes to a per-user
folder (mode 0700, ours) in the temporary directory, and so does a cache ``NUMBA_CACHE_DIR`` names where that
cannot be written (a file, ``/proc/…``: the variable is replaced for this process, silently — a warning at import
would be two lines before the command's own output). Where that folder is another user's (anyone can make
``/tmp/mrhmm-numba-cache-UID`` first on a shared machine) or cannot be made, a fresh private folder of this run's
(``mkdtemp``, removed at exit; the kernels are then compiled again by every run, a few seconds).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

from ._outputs import nearest_existing

_KERNEL_DIRS = ("generation", "model", "motion")


def _writable(folder: Path) -> bool:
    """Whether ``folder`` (or, if it does not exist, its nearest existing parent) accepts a new file."""
    try:
        folder = nearest_existing(folder)
        if not folder.is_dir():  # a file there, or not even the root
            return False
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:  # not even allowed to look
        return False


def cache_usable() -> bool:
    """Whether numba can cache the kernels where it would look by itself."""
    here = Path(__file__).resolve().parent
    if all(_writable(here / d / "__pycache__") for d in _KERNEL_DIRS):
        return True
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return _writable(Path(base) / "numba")


def configure() -> None:
    given = os.environ.get("NUMBA_CACHE_DIR")
    if (_writable(Path(given)) if given else cache_usable()):
        return
    folder = _private_folder()
    if folder is not None:
        os.environ["NUMBA_CACHE_DIR"] = str(folder)


def _private_folder() -> Path | None:
    """The per-user cache folder in the temporary directory, if it is ours and writable; else a fresh one of this
    process's own; None where the temporary directory takes neither (numba's own error is then the honest one)."""
    uid = os.getuid() if hasattr(os, "getuid") else None
    folder = Path(tempfile.gettempdir()) / f"mrhmm-numba-cache-{uid if uid is not None else 'user'}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        if _writable(folder) and (uid is None or folder.stat().st_uid == uid):  # not a folder another user planted
            return folder
    except OSError:
        pass
    try:
        fresh = Path(tempfile.mkdtemp(prefix="mrhmm-numba-cache-"))
    except OSError:
        return None
    atexit.register(shutil.rmtree, fresh, True)
    return fresh


configure()

"""Where numba caches the compiled kernels: a read-only install must still start (issue #13).

numba (``@njit(cache=True)``) caches beside the source (``__pycache__``) or in the user's cache folder
(``$XDG_CACHE_HOME/numba``, ``~/.cache/numba``), and raises at import when it can write to neither (a
read-only install run by a user whose HOME is not writable). Imported before any kernel: when neither
place is writable and ``NUMBA_CACHE_DIR`` is unset, the cache goes to a per-user folder (mode 0700, ours)
in the temporary directory.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

_KERNEL_DIRS = ("generation", "model", "motion")


def _writable(folder: Path) -> bool:
    """Whether ``folder`` (or, if it does not exist, its nearest existing parent) accepts a new file."""
    try:
        while not folder.exists():
            if folder.parent == folder:
                return False
            folder = folder.parent
        if not folder.is_dir():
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
    if os.environ.get("NUMBA_CACHE_DIR") or cache_usable():
        return
    uid = os.getuid() if hasattr(os, "getuid") else None
    folder = Path(tempfile.gettempdir()) / f"mrhmm-numba-cache-{uid if uid is not None else 'user'}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        if _writable(folder) and (uid is None or folder.stat().st_uid == uid):  # not a folder another user planted
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            return
    except OSError:
        pass  # no writable temporary directory either: numba's own error is the honest one


configure()

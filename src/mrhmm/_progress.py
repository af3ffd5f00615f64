"""A one-line progress bar on stderr: redrawn in place on a terminal, a line per step elsewhere (logs, CI)."""

from __future__ import annotations

import sys


def show_progress(what: str, k: int, n: int, extra: str = "", every_step: bool = True) -> None:
    """Draw step k of n. Off a terminal, print every step (or only the last, with ``every_step=False``)."""
    tty = sys.stderr.isatty()
    if not tty and not every_step and k < n:
        return
    bar = "#" * round(20 * k / max(n, 1))
    line = f"{what} [{bar:<20}] {k}/{n}{extra}"
    if tty:
        print("\r" + line, end="\n" if k == n else "", file=sys.stderr, flush=True)
    else:
        print(line, file=sys.stderr, flush=True)

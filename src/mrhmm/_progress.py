"""Progress bars for long-running commands: tqdm on stderr, drawn only when stderr is a terminal (quiet in logs/CI)."""

from __future__ import annotations

import sys
from collections.abc import Callable

from tqdm import tqdm


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, delay: float = 0.0) -> tqdm:
    """A tqdm bar on stderr; disabled when ``enabled`` is False or stderr is not a terminal (tqdm's disable=None).
    total None: a count without an end; delay: drawn only once this many seconds have passed (quick work stays quiet)."""
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None if enabled else True, dynamic_ncols=True,
                leave=True, mininterval=0.2, delay=delay)


def counter(bar: tqdm) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``bar`` to ``done``."""

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    return update

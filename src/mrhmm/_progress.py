"""Progress bars for long-running commands: tqdm on stderr, drawn only when stderr is a terminal (quiet in logs/CI)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Self

from tqdm import tqdm


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, delay: float = 0.0) -> tqdm:
    """A tqdm bar on stderr; disabled when ``enabled`` is False or stderr is not a terminal (tqdm's disable=None).
    total None: a count without an end; delay: drawn only once this many seconds have passed (quick work stays quiet)."""
    try:  # a terminal that reports no size (a pseudo-terminal never sized) got no bar at all: 80 × 24 then
        size = os.get_terminal_size(sys.stderr.fileno())
        sized = size.columns > 0 and size.lines > 0
    except (AttributeError, OSError, ValueError):  # not a terminal (tqdm stays quiet), or a stream without a descriptor
        sized = True
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None if enabled else True, dynamic_ncols=sized,
                ncols=None if sized else 80, nrows=None if sized else 24, leave=True, mininterval=0.2, delay=delay)


def counter(bar: tqdm | LazyBar) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback that moves ``bar`` to ``done``."""

    def update(done: int, total: int) -> None:
        nonlocal bar
        if isinstance(bar, LazyBar):
            bar = bar.get()
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    return update


class LazyBar:
    """A ``progress_bar`` made at its first update: work before that (the basis search before the features are read, a
    leave-one-take-out that does not run) neither shows as 0 % of it nor counts in its rate. A context manager, as tqdm."""

    def __init__(self, total: int | None, desc: str, unit: str = "it", enabled: bool = True, delay: float = 0.0) -> None:
        self._args = (total, desc, unit, enabled, delay)
        self.bar: tqdm | None = None

    def get(self) -> tqdm:
        if self.bar is None:
            self.bar = progress_bar(*self._args)
        return self.bar

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

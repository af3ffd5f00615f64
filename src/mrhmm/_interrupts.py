"""Whether a Ctrl-C is behind an exception: the package's import and the command both ask."""

from __future__ import annotations


def interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is ``exc`` or behind it (its cause or context, at any depth): a Ctrl-C inside a
    compiled kernel surfaces as numba's SystemError, one inside a C extension's start-up as its ImportError
    ("initialization failed", scipy's), each caused by it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False

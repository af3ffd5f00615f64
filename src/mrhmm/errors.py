"""The project's own error type: every bad input ends as one of these, never a traceback."""

from __future__ import annotations

import errno
import os


class MrhmmError(Exception):
    """An error a user can act on: the message names the file, the line or frame, and what was expected."""


class BvhError(MrhmmError):
    """A BVH file that cannot be read or does not fit what was asked of it."""


class LabelError(MrhmmError):
    """An HTK label file that is malformed or does not fit its motion."""


class CorpusError(MrhmmError):
    """A corpus folder (takes.csv, corpus.toml, the files they name) that is inconsistent."""


class ModelError(MrhmmError):
    """A model file that is truncated, corrupted, or from an unknown format version; or training that cannot proceed."""


class FactorError(MrhmmError):
    """Factor values that are unknown, non-numeric, or too far outside the training range."""


class Cancelled(Exception):
    """A computation stopped because its caller set the ``cancel`` event it was given (not an error in the input:
    the viewer's answer for a slider position the user has already left)."""


def check_whole(value: object, name: str, low: int, high: int | None = None) -> None:
    """MrhmmError naming parameter ``name`` unless ``value`` is a whole number (an int or numpy's, not a bool) from
    ``low`` (to ``high``)."""
    import numbers

    ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not ok or value < low or (high is not None and value > high):  # type: ignore[operator]
        raise MrhmmError(f"`{name}` must be a whole number " + (f"from {low} to {high:,}" if high is not None else f"≥ {low}")
                         + f", got {value!r}")


#: The longest file name (bytes) Linux's and macOS's file systems take: what ``os_reason`` measures a name against,
#: and the most ``_atomic`` lets a temporary's name be.
NAME_MAX = 255


def os_reason(exc: OSError) -> str:
    """What an OSError says (its strerror), and for a name too long how long against the limit: "File name too long"
    alone left a user guessing which name and by how much (a ``NAME.json`` beside a 255-byte ``NAME.bvh`` is 256)."""
    text = exc.strerror or str(exc)
    if exc.errno == errno.ENAMETOOLONG and isinstance(exc.filename, (str, bytes, os.PathLike)):
        path = os.fsencode(exc.filename)
        name = os.path.basename(path)
        if len(name) > NAME_MAX:
            text += f" (that name is {len(name)} bytes; at most {NAME_MAX})"
        elif len(path) >= 4096:
            text += f" (that path is {len(path)} bytes; at most 4095)"
    return text

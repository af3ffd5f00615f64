"""Numbers written in text files and on the command line: ASCII decimal, as every other tool reads them.

Python's ``float()`` also takes what no CSV, BVH or label file means as a number: ``1_000`` (a digit separator
of Python's source: 1000), digits of other scripts (``'١٢'``, Arabic-Indic: 12.0) and whitespace inside the
cell's padding rules. numpy's ``loadtxt``, which reads a BVH's motion lines, refuses both, so a number the
header took was one its frames would not. ``decimal`` takes the grammar

    [+-] (digits [. [digits]] | . digits) [(e|E) [+-] digits]   or   [+-] (inf | infinity | nan), any case,

with spaces around it (any of Unicode's), and refuses anything else; ``inf`` and ``nan`` are read, so that the caller's check says
"not finite", which is what is wrong with them. ``whole`` does the same for int(), ``[+-] digits`` (a frame, a
count, a size: int() too took '1_0' and '٣').
"""

from __future__ import annotations

import re

# spaces around the number: any of Unicode's (a non-breaking one pasted from a web page; float() and numpy take it too);
# the number itself: ASCII (the scoped (?a:…) makes \d the ten digits)
_WHOLE = re.compile(r"\s*(?a:[+-]?\d+)\s*")
_DECIMAL = re.compile(r"\s*(?a:[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|inf|infinity|nan))\s*", re.IGNORECASE)


def decimal(text: str) -> float:
    """``text`` as a float if it is an ASCII decimal number (the module's grammar), else ValueError."""
    if not isinstance(text, str) or not _DECIMAL.fullmatch(text):
        raise ValueError(f"not a decimal number: {text!r}")
    return float(text)


def whole(text: str) -> int:
    """``text`` as an int if it is ASCII digits with an optional sign, else ValueError."""
    if not isinstance(text, str) or not _WHOLE.fullmatch(text):
        raise ValueError(f"not a whole number: {text!r}")
    return int(text)


def number(text: str) -> float:
    """``decimal`` for argparse (``type=number``): its name is what argparse says, "invalid number value: '1_0'"."""
    return decimal(text)


def whole_number(text: str) -> int:
    """``whole`` for argparse (``type=whole_number``): "invalid whole number value: '1_0'"."""
    return whole(text)


whole_number.__name__ = "whole number"  # argparse names the type by it

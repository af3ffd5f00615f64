"""Numbers in text: ``io.numbers.decimal`` reads a word exactly where numpy's text parser (``np.loadtxt``, which reads a
BVH's frames) does, and the same value; Python's float() also took '1_000' and other scripts' digits."""

import io
import itertools
import warnings

import numpy as np
import pytest

from mrhmm.io.numbers import decimal, whole


def loadtxt_reads(word: str):
    """numpy's C parser on one word: its float, or None where it refuses it (the oracle)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return float(np.loadtxt(io.StringIO(word + " 0"), dtype=float, comments=None)[0])
    except ValueError:
        return None


def ours(word: str):
    try:
        return decimal(word)
    except ValueError:
        return None


def same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and (a == b or (np.isnan(a) and np.isnan(b))))


@pytest.mark.parametrize("word", ["1", "-1.5", "+2", ".5", "5.", "1e3", "1E-3", "-inf", "nan", "Infinity", "0.0083333",
                                  "1_000", "١٢", "１", "0x10", "1e", "e3", "--1", "1.2.3", "1,5", "+", ".",
                                  "\xa01", "\u20031.5\u2003", " 2 "])  # a non-breaking space around it, pasted from a page
def test_decimal_reads_what_numpy_reads(word):
    assert same(ours(word), loadtxt_reads(word)), (word, ours(word), loadtxt_reads(word))


def test_decimal_agrees_with_numpy_on_every_short_word():
    """Every word of up to 4 characters over digits, signs, point, exponent, underscore and a letter: accepted by
    both or neither, with the same value (brute force: 11⁴ + … words)."""
    alphabet = "19+-.eE_x"
    for n in range(1, 5):
        for chars in itertools.product(alphabet, repeat=n):
            word = "".join(chars)
            assert same(ours(word), loadtxt_reads(word)), (word, ours(word), loadtxt_reads(word))


def test_python_float_alone_would_not_do():
    assert float("1_000") == 1000.0 and float("١٢") == 12.0  # what the readers took before
    for word in ("1_000", "١٢"):
        with pytest.raises(ValueError):
            decimal(word)


def test_whole_reads_signed_ascii_digits_only():
    """Brute force over short words: ``whole`` takes a word iff it is an optional sign and ASCII digits (spaces
    around it), as int() reads it; int() itself also takes '1_0' and '٣'."""
    for n in range(1, 5):
        for chars in itertools.product("19+-_ ٣", repeat=n):
            word = "".join(chars)
            core = word.strip()
            digits = core[1:] if core[:1] in "+-" else core
            expect = int(core) if digits and digits.isascii() and digits.isdigit() else None
            try:
                got = whole(word)
            except ValueError:
                got = None
            assert got == expect, (word, got, expect)
    assert int("1_0") == 10 and int("٣") == 3

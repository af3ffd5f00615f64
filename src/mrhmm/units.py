"""What a factor value means: each factor's declared unit, a length ('cm', 'mm', 'm') or a speed ('cm/s', 'm/s', …).

A corpus declares its factors' units in corpus.toml's ``[factor_units]`` table; training stores them in the model, and
everything that shows a factor value names its unit. A factor without a declared unit has the unit '' (a plain number).
"""

from __future__ import annotations

from collections.abc import Sequence

from .errors import MrhmmError

#: Centimetres in one unit of length.
LENGTH_CM = {"mm": 0.1, "cm": 1.0, "m": 100.0}


def cm_per(unit: str) -> float | None:
    """Centimetres (per second, for a speed) in one ``unit``; None for '' or a unit that is not a length or speed."""
    length, _, per = unit.partition("/")
    if per not in ("", "s") or length not in LENGTH_CM:
        return None
    return LENGTH_CM[length]


def check_unit(unit: object, where: str) -> str:
    """``unit`` if it is '' or a known length or speed; MrhmmError naming ``where`` otherwise."""
    if not isinstance(unit, str) or (unit and cm_per(unit) is None):
        known = ", ".join([*LENGTH_CM, *(f"{u}/s" for u in LENGTH_CM)])
        raise MrhmmError(f"{where}: unit {unit!r} is not one mrhmm knows ({known}, or '' for a plain number)")
    return unit


def with_unit(text: str, unit: str) -> str:
    """'12.5 cm' (or '12.5' for a plain number)."""
    return f"{text} {unit}" if unit else text


def labelled(names: Sequence[str], units: Sequence[str]) -> list[str]:
    """'catch_x (cm)' for each factor ('name' alone for a plain number)."""
    return [f"{n} ({u})" if u else n for n, u in zip(names, units)]


def length_unit(unit_cm: float) -> str:
    """A motion's length unit as said: 'cm', or '5.6444 cm' (a CMU import's)."""
    return "cm" if unit_cm == 1.0 else f"{unit_cm:g} cm"


def length_text(value: float, unit_cm: float | None, digits: int = 4) -> str:
    """A distance in a motion's length unit as said: '4.2 cm', '86.79 length units of 5.6444 cm (489.9 cm)', or
    '86.79 length units' where the unit is not known."""
    if unit_cm is None:
        return f"{value:.{digits}g} length units"
    if unit_cm == 1.0:
        return f"{value:.{digits}g} cm"
    return f"{value:.{digits}g} length units of {unit_cm:g} cm ({value * unit_cm:.{digits}g} cm)"

"""Many generations from one table: a CSV of factor values, one motion a row (`mrhmm generate MODEL --batch T.csv`)."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import FactorError, MrhmmError
from ..io.corpus import PLAIN_NAME_RULE, file_key, plain_name
from ..io.numbers import decimal
from ..model.model import Model
from .generate import planned_frames

MAX_ROWS = 100_000
NAME = "name"  # the optional column that names each row's files (else row0001, row0002, …)


@dataclass(frozen=True)
class BatchRow:
    """One row of a factor table: the name its files take, the factors it gives (the others at their training
    mean) and where it was read (``FILE: line N``)."""

    name: str
    factors: dict[str, float]
    where: str


def read_factor_table(path: str | Path, factor_names: tuple[str, ...]) -> list[BatchRow]:
    """A CSV whose header names some of ``factor_names`` (in the model's units, as ``mrhmm info`` lists them) and
    optionally ``name``; one row a generation. FactorError naming the file, the line and the column for an unknown
    column, a value that is not a finite number, a name that is not a plain file name or is taken twice, or more than
    MAX_ROWS rows."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise FactorError(f"{path}: not UTF-8 text") from None
    reader = csv.reader(io.StringIO(text))
    try:
        rows = [(reader.line_num, r) for r in reader if any(c.strip() for c in r)]
    except csv.Error as exc:
        raise FactorError(f"{path}: line {reader.line_num}: {exc}") from None
    if not rows:
        raise FactorError(f"{path}: empty; expected a header naming factors ({', '.join(factor_names)}) and one row a motion")
    line, header = rows[0]
    header = [h.strip() for h in header]
    naming = NAME not in factor_names  # a model whose factor is called 'name' reads that column as the factor
    for k, h in enumerate(header):
        if not (h == NAME and naming) and h not in factor_names:
            what = f"column {k + 1} has no name" if not h else f"column {h!r} is not a factor of the model"
            raise FactorError(f"{path}: line {line}: {what}; its factors are {', '.join(factor_names)} (and '{NAME}' names a row)")
        if header.count(h) > 1:
            raise FactorError(f"{path}: line {line}: column {h!r} given twice")
    if len(rows) - 1 > MAX_ROWS:
        raise FactorError(f"{path}: {len(rows) - 1} rows; at most {MAX_ROWS:,} generations a table")
    out: list[BatchRow] = []
    seen: dict[str, int] = {}
    for k, (line, cells) in enumerate(rows[1:], start=1):
        where = f"{path}: line {line}"
        if len(cells) != len(header):
            raise FactorError(f"{where}: {len(cells)} cells for the header's {len(header)} columns")
        factors, name = {}, f"row{k:04d}"
        for h, cell in zip(header, cells):
            cell = cell.strip()
            if h == NAME and naming:
                name = cell or name  # an empty cell: the row's number, as without the column
                continue
            try:
                value = decimal(cell)
            except ValueError:
                raise FactorError(f"{where}: {h}: expected a number, got {cell[:40]!r}") from None
            if not math.isfinite(value):
                raise FactorError(f"{where}: {h}: expected a finite number, got {cell[:40]!r}")
            factors[h] = value
        if not plain_name(name):
            raise FactorError(f"{where}: name {name!r} is not a plain file name ({PLAIN_NAME_RULE})")
        key = file_key(name)  # NAME.bvh and name.bvh are one file on some file systems
        if key in seen:
            raise FactorError(f"{where}: name {name!r} is taken by line {seen[key]} already")
        seen[key] = line
        out.append(BatchRow(name, factors, where))
    if not out:
        raise FactorError(f"{path}: a header and no rows; one row a motion")
    return out


def check_rows(model: Model, rows: list[BatchRow], allow_extrapolation: bool = False, frames: int | None = None,
               sequence: str | tuple[str, ...] | None = None, pin_frames: tuple[int, ...] = ()) -> None:
    """Every row checked as ``generate`` checks one motion before any is made, so that a bad row is refused naming
    its line, with nothing written: its factors (far outside the training range), its motion's length
    (``planned_frames``: the duration plan, at most MAX_FRAMES, ``frames`` and ``sequence`` as given) and the frames of
    the pins given for every row (``pin_frames``), which must lie inside it."""
    for row in rows:
        try:
            n = planned_frames(model, row.factors, frames, sequence, allow_extrapolation)
            late = [f for f in pin_frames if f >= n]
            if late:
                raise FactorError(f"a pin at frame {late[0]} is outside this row's motion of {n} frames (0 .. {n - 1})")
        except MrhmmError as exc:
            raise FactorError(f"{row.where} ({row.name}): {exc}") from None

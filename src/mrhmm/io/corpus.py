"""A corpus folder: ``takes.csv`` (take, bvh, labels, factor columns…), BVH files, HTK labels, ``corpus.toml``."""

from __future__ import annotations

import csv
import errno
import io
import os
import tomllib
import unicodedata
import warnings
from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .._atomic import recover, write_text_atomic
from ..errors import CorpusError, LabelError, MrhmmError, os_reason
from ..motion.motion import Motion
from ..units import check_unit, with_unit
from .bvh import read_bvh, read_bvh_header
from .labels import Segment, read_lab
from .numbers import decimal

HEADER = ("take", "bvh", "labels")
MAX_FACTOR = 1e9  # |factor| larger than this overflows the regression's moments


@dataclass(frozen=True, eq=False)
class Take:
    """One recorded performance: its motion, its labelled primitives, its factor vector (m,)."""

    name: str
    motion: Motion
    segments: tuple[Segment, ...]
    factors: np.ndarray
    bvh_path: Path
    lab_path: Path | None

    @property
    def sequence(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.segments)

    @property
    def labelled(self) -> slice:
        """The frames its labels cover, first label to last (labels may leave a head or a tail of a take unlabelled:
        training uses what they cover, and so does every comparison with what a method generates); all if unlabelled."""
        return slice(self.segments[0].start, self.segments[-1].end) if self.segments else slice(0, self.motion.n_frames)

    def load_motion(self) -> Motion:
        """The take's motion with its frames: ``motion`` itself, or read from ``bvh_path`` if the corpus was loaded
        with ``motions=False`` (then ``motion`` is header-only: its values have shape (F, 0))."""
        return self.motion if self.motion.has_values else read_bvh(self.bvh_path, warn=False)


@dataclass(frozen=True, eq=False)
class Corpus:
    """Takes sharing one skeleton layout and frame rate; ``factor_names`` name the columns of every take's factors."""

    root: Path
    takes: tuple[Take, ...]
    factor_names: tuple[str, ...]
    meta: dict = field(default_factory=dict)

    @property
    def skeleton(self):
        return self.takes[0].motion.skeleton

    @property
    def frame_time(self) -> float:
        return self.takes[0].motion.frame_time

    @property
    def factors(self) -> np.ndarray:
        """(N, m) factor matrix, one row per take."""
        return np.array([t.factors for t in self.takes], dtype=float).reshape(len(self.takes), len(self.factor_names))

    @property
    def n_frames(self) -> int:
        return sum(t.motion.n_frames for t in self.takes)

    def primitive_counts(self) -> Counter:
        return Counter(s.name for t in self.takes for s in t.segments)

    @cached_property
    def primitives(self) -> tuple[str, ...]:
        """Primitive names: corpus.toml's ``primitives`` list if it has one, else in order of first appearance
        (computed once: training asks hundreds of times, and a 10,000-take corpus' scan takes 5 ms)."""
        if isinstance(self.meta.get("primitives"), list):
            return tuple(str(p) for p in self.meta["primitives"])
        seen: dict[str, None] = {}
        for t in self.takes:
            for s in t.segments:
                seen.setdefault(s.name, None)
        return tuple(seen)

    def most_common_sequence(self) -> tuple[str, ...]:
        return Counter(t.sequence for t in self.takes if t.segments).most_common(1)[0][0]

    def subset(self, keep: list[int]) -> Corpus:
        """A corpus of the takes at the given indices."""
        return Corpus(self.root, tuple(self.takes[i] for i in keep), self.factor_names, self.meta)

    def moving_joints(self) -> list[str]:
        """``--joints moving`` for this corpus: the joints that move in any of its takes (``motion.joints.moving_joints``,
        as ``corpus import --joints moving`` decides over its files; a still take does not decide alone). A corpus
        loaded with ``motions=False`` reads every take's frames for it."""
        from ..motion.joints import moving_joints

        return moving_joints([t.load_motion() for t in self.takes])

    def map_motions(self, fn) -> Corpus:
        """The same corpus with every take's motion transformed by ``fn`` (frame counts must not change)."""
        takes = []
        for t in self.takes:
            m = fn(t.load_motion())
            if m.n_frames != t.motion.n_frames:
                raise CorpusError(f"{t.bvh_path}: a motion transform changed the frame count")
            takes.append(Take(t.name, m, t.segments, t.factors, t.bvh_path, t.lab_path))
        return Corpus(self.root, tuple(takes), self.factor_names, self.meta)

    @property
    def factor_units(self) -> tuple[str, ...]:
        """Each factor's declared unit (corpus.toml's ``[factor_units]``; '' where none is declared)."""
        units = self.meta.get("factor_units", {})
        return tuple(units.get(n, "") for n in self.factor_names)

    def describe(self) -> str:
        """A human summary: takes, frames, primitives, the most common sequence, factor ranges (with units), metadata."""
        counts = self.primitive_counts()
        lines = [
            f"corpus       {self.root}",
            f"takes        {len(self.takes)}, {self.n_frames} frames at {1 / self.frame_time:.4g} fps ({self.n_frames * self.frame_time:.1f} s)",
            f"skeleton     {self.skeleton.n_joints} joints from {self.takes[0].bvh_path.name}",
            "primitives   " + (", ".join(f"{p} ×{counts[p]}" for p in self.primitives) or "(no labels)"),
        ]
        if any(t.segments for t in self.takes):
            lines.append("sequence     " + " ".join(self.most_common_sequence()) + " (most common)")
        f = self.factors
        for k, (name, unit) in enumerate(zip(self.factor_names, self.factor_units)):
            lines.append(f"factor       {name:<10} {with_unit(f'{f[:, k].min():.4g} .. {f[:, k].max():.4g}', unit)}"
                         f"  (mean {f[:, k].mean():.4g})")
        unlabelled = [t.name for t in self.takes if not t.segments]
        if unlabelled:
            lines.append(f"unlabelled   {', '.join(unlabelled)}")
        # synth's record of what it wrote, said where the corpus no longer holds it (a take removed since)
        record = {"takes": len(self.takes), "frames": self.n_frames} if self.meta.get("generator") == "mrhmm.synth" else {}
        for key, val in self.meta.items():
            if isinstance(val, list) and val and all(isinstance(v, dict) for v in val):  # [[sources]]: a line, not a dump
                lines.append(f"meta         {key}: {len(val)} (corpus.toml [[{key}]])")
            elif isinstance(val, dict) and val and all(isinstance(v, str) for v in val.values()):  # rename, factor_units
                lines.append(f"meta         {key} = " + ", ".join(f"{k} → {v}" if key == "rename" else f"{k}: {v}" for k, v in val.items()))
            elif not isinstance(val, dict):
                now = record.get(key)
                stale = f" (when written; the corpus has {now} now)" if isinstance(val, int) and now is not None and val != now else ""
                lines.append(f"meta         {key} = {str(val).lower() if isinstance(val, bool) else val}{stale}")
        return "\n".join(lines)

    @classmethod
    def load(cls, folder: str | Path, primitives: set[str] | None = None, motions: bool = True) -> Corpus:
        """Read and validate a corpus folder.

        Parameters
        ----------
        folder : str or Path
            A folder with takes.csv (``take,bvh,labels,<factor columns…>``), the BVH and label files it names,
            and optionally corpus.toml (units, notes, ``primitives``).
        primitives : set of str, optional
            The primitive names allowed in the labels (intersected with corpus.toml's list, if any).
        motions : bool
            False: read only each BVH file's header (skeleton, frame count, frame time); the takes' motions are
            header-only and ``Take.load_motion`` reads the frames when needed, so a large corpus is never in memory
            at once (training reads its features through the feature store, ``mrhmm.model.store``).

        Returns
        -------
        Corpus
            Takes in file order, their factors (N, m) as ``Corpus.factors``, the factor names, corpus.toml's contents.

        Raises
        ------
        CorpusError, BvhError, LabelError
            One line naming the file and the line (or frame) and what was expected.
        """
        if not isinstance(folder, (str, os.PathLike)):  # Corpus.load(5): pathlib's TypeError, naming nothing
            raise CorpusError(f"Corpus.load needs a folder's path, got {type(folder).__name__} {str(folder)[:60]!r}")
        root = Path(folder)
        csv_path = root / "takes.csv"
        if not root.is_dir():
            raise CorpusError(f"{root}: not a folder (a corpus is a folder with takes.csv)")
        if not csv_path.is_file():
            raise CorpusError(f"{csv_path}: missing (a corpus folder needs takes.csv with columns take,bvh,labels,<factors…>)")
        recover(root)  # finish (or undo) a write that a killed mrhmm left here
        meta = _read_meta(root / "corpus.toml")
        if "primitives" in meta:
            listed = set(meta["primitives"])
            primitives = listed if primitives is None else primitives & listed
        rows = _read_rows(csv_path)
        header, body = rows[0][1], rows[1:]
        factor_names = tuple(header[3:])
        if "" in factor_names:
            k = factor_names.index("") + 4
            raise CorpusError(f"{csv_path}: line {rows[0][0]}: column {k} has no name"
                              + (" (a comma at the end of the header?)" if k == len(header) else ""))
        if len(set(factor_names)) != len(factor_names):
            raise CorpusError(f"{csv_path}: line 1: factor columns must have distinct names")
        if not body:
            raise CorpusError(f"{csv_path}: no takes (only a header line)")
        takes: list[Take] = []
        names: set[str] = set()  # a scan of the takes so far was quadratic: seconds for 10,000 takes
        resolved: dict = {}  # folders' real paths (``_inside``)
        for line_no, row in body:
            name = row[0].strip()
            if name and name in names:
                raise CorpusError(f"{csv_path}: line {line_no}: take {name!r} appears twice")
            names.add(name)
            takes.append(_read_take(root, f"{csv_path}: line {line_no}", header, row, primitives, meta.get("allow_outside") is True,
                                    motions, resolved))
        check_one_layout([(t.motion, t.bvh_path) for t in takes])
        _warn_repeated_files(csv_path, takes)
        if not motions:
            takes = _share_skeletons(takes)
        return cls(root, tuple(takes), factor_names, meta)


def _warn_repeated_files(csv_path: Path, takes: list[Take]) -> None:
    """Warn where two takes name the same BVH file and the same labels (a row copied and not edited: one recording
    counted twice, under two sets of factors); the same BVH under other labels is a long capture's several catches."""
    first: dict[tuple[str, str | None], str] = {}
    for t in takes:
        key = (os.path.normpath(t.bvh_path), os.path.normpath(t.lab_path) if t.lab_path is not None else None)  # no resolve(): 0.4 s a 1,000 takes
        if key in first:
            warnings.warn(f"{csv_path}: takes {first[key]!r} and {t.name!r} name the same BVH file and labels "
                          f"({t.bvh_path.name}): one recording counted twice", stacklevel=4)
        else:
            first[key] = t.name


def _read_meta(toml_path: Path) -> dict:
    """corpus.toml's contents ({} if there is none); a ``primitives`` entry must be a non-empty list of names."""
    if not toml_path.is_file():
        return {}
    try:
        meta = tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CorpusError(f"{toml_path}: not valid TOML: {exc}") from None
    listed = meta.get("primitives")
    if listed is not None and not (isinstance(listed, list) and listed and all(isinstance(p, str) and p for p in listed)):
        raise CorpusError(f"{toml_path}: 'primitives' must be a non-empty list of names")
    check_meta(meta, toml_path)
    return meta


def check_meta(meta: dict, toml_path: Path) -> None:
    """The corpus.toml settings mrhmm uses have the right types and ranges."""
    if "unit_cm" in meta:
        u = meta["unit_cm"]
        if isinstance(u, bool) or not isinstance(u, (int, float)) or not (np.isfinite(u) and 1e-6 <= u <= 1e6):
            raise CorpusError(f"{toml_path}: unit_cm must be a positive number of centimetres per unit (1e-6 to 1e6), got {u!r}")
    if "allow_outside" in meta and not isinstance(meta["allow_outside"], bool):
        raise CorpusError(f"{toml_path}: allow_outside must be true or false, got {meta['allow_outside']!r}")
    for table, value in meta.items():  # a top-level setting appended below a [table] (import's [[sources]] come last)
        for entry in value if isinstance(value, list) else [value]:
            if isinstance(entry, dict) and "allow_outside" in entry and "allow_outside" not in meta:
                brackets = f"[[{table}]]" if isinstance(value, list) else f"[{table}]"
                warnings.warn(f"{toml_path}: allow_outside is inside the {brackets} table, where it means nothing; "
                              "put it at the top of the file, before any [table]", stacklevel=3)
    if "factor_units" in meta:
        units = meta["factor_units"]
        if not isinstance(units, dict):
            raise CorpusError(f"{toml_path}: [factor_units] must be a table of factor = \"unit\"")
        for name, unit in units.items():
            try:
                check_unit(unit, f"{toml_path}: [factor_units] {name}")
            except MrhmmError as exc:
                raise CorpusError(str(exc)) from None


PLAIN_NAME_RULE = "no '/', '\\', leading '.', control characters, at most 200 bytes in UTF-8"


def plain_name(name: str) -> bool:
    """Whether ``name`` can be a file name of its own in a folder (PLAIN_NAME_RULE): a take's, a generated motion's."""
    return bool(name) and not ("/" in name or "\\" in name or name.startswith(".")
                               or len(name.encode("utf-8", "surrogatepass")) > 200  # a file name holds 255 bytes, and
                               or any(ord(c) < 32 or ord(c) == 127 for c in name))  # mrhmm's temporaries add ~40


def file_key(name: str) -> str:
    """What makes two names one file somewhere: 'NAME.bvh' and 'name.bvh' on a case-insensitive file system
    (macOS's and Windows' default), 'é' composed and decomposed on a normalising one (macOS). Lower case, character by
    character, as those systems fold it: casefold() also made 'straße' 'strasse', two files there."""
    return unicodedata.normalize("NFC", name).lower()


def check_take_name(name: str, where: str) -> None:
    """A take name is a name: it becomes a file name (``<take>.lab``), so no separators, no '..', no control
    characters, no leading dot."""
    if not name:
        raise CorpusError(f"{where}: empty take name")
    if not plain_name(name):
        raise CorpusError(f"{where}: take name {name!r} is not a plain name ({PLAIN_NAME_RULE})")


def _inside(root: Path, rel: str, where: str, what: str, allow_outside: bool, resolved: dict | None = None) -> Path:
    """``root / rel``, refused unless it resolves (symlinks followed) inside the corpus folder. ``resolved``: the
    real paths of folders already resolved in this load (a file that is not a symlink, named by a plain name, is
    its folder's real path / its name; resolving every component of every take's two paths cost 0.4 s a thousand takes)."""
    path = root / rel
    if rel:
        try:
            os.stat(path)
        except OSError as exc:  # ELOOP: a symlink loop, on every Python (3.13's resolve() no longer raises on one)
            if exc.errno == errno.ELOOP:
                raise CorpusError(f"{where}: {what} {rel!r} cannot be followed: a symlink loop") from None
    if allow_outside or not rel:
        return path
    resolved = {} if resolved is None else resolved

    def real_folder(folder: Path) -> Path:
        if folder not in resolved:
            resolved[folder] = folder.resolve()
        return resolved[folder]

    try:
        base = real_folder(root)
        real = path.resolve() if path.name in ("", ".", "..") or path.is_symlink() else real_folder(path.parent) / path.name
    except (RuntimeError, OSError) as exc:  # Python 3.11's resolve() raises RuntimeError on a symlink loop
        raise CorpusError(f"{where}: {what} {rel!r} cannot be followed: "
                          + ("a symlink loop" if isinstance(exc, RuntimeError) else os_reason(exc))) from None
    if real != base and base not in real.parents:
        raise CorpusError(f"{where}: {what} {rel!r} is outside the corpus folder {root} "
                          "(set allow_outside = true at the top of corpus.toml, before any [table], to allow it)")
    return path


def _read_take(root: Path, where: str, header: list[str], row: list[str], primitives: set[str] | None,
               allow_outside: bool = False, motions: bool = True, resolved: dict | None = None) -> Take:
    """One row of takes.csv (``where`` names its file and line): the take's factors, its BVH and its labels, which
    must lie inside the corpus folder unless ``allow_outside``."""
    if len(row) != len(header):
        raise CorpusError(f"{where}: {len(row)} columns, expected {len(header)} ({','.join(header)})")
    name, bvh_rel, lab_rel = (c.strip() for c in row[:3])
    check_take_name(name, where)
    factors = []
    for fname, cell in zip(header[3:], row[3:]):
        try:
            val = decimal(cell)
        except ValueError:
            raise CorpusError(f"{where}: factor {fname} = {cell.strip()!r} is not a number") from None
        if not np.isfinite(val):
            raise CorpusError(f"{where}: factor {fname} = {cell.strip()!r} is not finite")
        if abs(val) > MAX_FACTOR:
            raise CorpusError(f"{where}: factor {fname} = {cell.strip()!r} is beyond ±{MAX_FACTOR:g}")
        factors.append(val)
    bvh_path = _inside(root, bvh_rel, where, "BVH file", allow_outside, resolved)
    if not bvh_rel or not bvh_path.is_file():
        raise CorpusError(f"{where}: BVH file {bvh_rel!r} not found in {root}")
    motion = _read_motion(bvh_path) if motions else read_bvh_header(bvh_path)
    segs: list[Segment] = []
    lab_path = None
    if lab_rel:
        lab_path = _inside(root, lab_rel, where, "label file", allow_outside, resolved)
        if not lab_path.is_file():
            raise CorpusError(f"{where}: label file {lab_rel!r} not found in {root}")
        try:
            segs = read_lab(lab_path, motion.frame_time, motion.n_frames, primitives)
        except LabelError:
            if not motions:  # the header's frame count may be what is wrong: a broken BVH is blamed, as `info` does
                _read_motion(bvh_path)
            raise
    return Take(name, motion, tuple(segs), np.array(factors), bvh_path, lab_path)


def _share_skeletons(takes: list[Take]) -> list[Take]:
    """Header-only takes whose skeleton equals the first one's (offsets too) share that Skeleton object, so that a
    large corpus costs a few hundred bytes a take."""
    from dataclasses import replace

    first = takes[0].motion.skeleton
    out = []
    for t in takes:
        s = t.motion.skeleton
        if s is not first and np.array_equal(s.offsets, first.offsets) and np.array_equal(s.end_offsets, first.end_offsets) \
                and s.end_parents == first.end_parents:
            t = replace(t, motion=replace(t.motion, skeleton=first))
        out.append(t)
    return out


def check_one_layout(motions: Sequence[tuple[Motion, str | Path]], note: str = "") -> None:
    """Every motion (with the file it is named by) has the first one's skeleton layout and frame time; ``note`` says
    what the layouts were compared after (import's ``--joints``)."""
    first, first_path = motions[0]
    for m, path in motions[1:]:
        if not m.skeleton.same_layout(first.skeleton):
            raise CorpusError(f"{path}: its skeleton (joints, hierarchy, channel orders{note}) differs from {first_path}'s: "
                              f"{first.skeleton.layout_difference(m.skeleton)}; a corpus needs one skeleton layout")
        if not np.isclose(m.frame_time, first.frame_time, rtol=1e-4):
            raise CorpusError(f"{path}: frame time {m.frame_time} s differs from {first_path}'s {first.frame_time} s; "
                              "a corpus has one frame rate (`mrhmm corpus import --fps N` resamples every take to N fps)")


def _read_motion(path: Path) -> Motion:
    return read_bvh(path, warn=False)


def _read_rows(csv_path: Path) -> list[tuple[int, list[str]]]:
    """(line number, cells) for the header and every non-blank row."""
    try:
        text = csv_path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise CorpusError(f"{csv_path}: not UTF-8 text") from None
    rows: list[tuple[int, list[str]]] = []
    reader = csv.reader(io.StringIO(text))
    try:
        for row in reader:
            if any(c.strip() for c in row):
                rows.append((reader.line_num, row))
    except csv.Error as exc:
        raise CorpusError(f"{csv_path}: line {reader.line_num}: {exc}") from None
    if not rows:
        raise CorpusError(f"{csv_path}: empty (expected a header take,bvh,labels,<factors…>)")
    got = tuple(c.strip() for c in rows[0][1][:3])
    if got != HEADER:
        raise CorpusError(f"{csv_path}: line {rows[0][0]}: the header must start with take,bvh,labels; found {','.join(rows[0][1])}")
    rows[0] = (rows[0][0], [c.strip() for c in rows[0][1]])
    return rows


def format_takes_csv(rows: list[tuple[str, str, str, list[float]]], factor_names: list[str], exact: Collection[str] = ()) -> str:
    """The text of a ``takes.csv``; factors must be finite (mrhmm would refuse to read anything else). Factors are
    written to six digits (computed ones: a synthetic take's, the hands'), those named in ``exact`` to the last digit
    that tells the float apart (a value read from takes.csv and written back is the value it was)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(HEADER) + list(factor_names))
    for take, bvh, lab, factors in rows:
        bad = [f"{n} = {v}" for n, v in zip(factor_names, factors) if not (np.isfinite(v) and abs(v) <= MAX_FACTOR)]
        if bad:
            raise CorpusError(f"take {take!r}: factor {bad[0]} is not finite or beyond ±{MAX_FACTOR:g}; takes.csv not written")
        w.writerow([take, bvh, lab] + [repr(float(v)) if n in exact else f"{v:.6g}" for n, v in zip(factor_names, factors)])
    return buf.getvalue()


def write_takes_csv(path: Path, rows: list[tuple[str, str, str, list[float]]], factor_names: list[str]) -> None:
    """Write ``takes.csv`` atomically."""
    write_text_atomic(path, format_takes_csv(rows, factor_names))

"""Bringing a user's own mocap in: build a corpus folder from BVH files, and derive catch factors from the hands."""

from __future__ import annotations

import hashlib
import json
import os
import re
import tomllib
import warnings
from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from .. import _outputs
from .._atomic import last_backups, write_files
from ..errors import BvhError, CorpusError, os_reason
from ..motion.joints import moving_joints, rename_joints
from ..motion.motion import Motion
from ..motion.orient import UP_ROTATIONS, orientation_warnings, sampled, size_warnings, to_y_up
from ..motion.resample import check_fps, resample
from .bvh import bvh_text, format_bvh, parse_bvh
from .corpus import Corpus, check_one_layout, check_take_name, file_key, format_takes_csv
from .labels import format_lab, read_lab


def import_corpus(files: str | Path | list[str | Path], out_dir: str | Path, labels: str | Path | list[str | Path] | None = None,
                  joints: str | None = None, drop_first: bool = False, unit_cm: float = 1.0, up: str = "y",
                  rename: Mapping[str, str] | None = None, strip_namespace: bool = False, fps: float | None = None) -> Path:
    """Write a corpus folder from BVH files (reduced to ``joints``: 'moving' or 'A,B,…'), with optional labels.

    ``files``: BVH paths (one path alone is one file). ``labels``: one label file per BVH, in order ('' leaves that
    take unlabelled, for ``align`` to label).
    A file may be given as ``FILE:START-END`` to import only frames START..END (inclusive) as a take of
    its own (one capture holding several catches). ``drop_first`` drops frame 0 (the T-pose of CMU
    conversions); given labels are for the imported frames. The BVHs are written in mrhmm's layout,
    in their own channel orders.

    Captures made another way than mrhmm's (Y up, CMU's joint names): ``up`` names the files' up axis ('z' for
    Blender's and 3ds Max's exports; the body is turned to Y up, :func:`mrhmm.motion.orient.to_y_up`); a file that
    does not stand along +Y once turned, or whose height is not a person's, is warned about. ``rename`` maps the files' joint names to new ones, and
    ``strip_namespace`` then drops each name's 'namespace:' (Mixamo's 'mixamorig:LeftHand' → 'LeftHand');
    ``joints`` names the joints as renamed. ``fps`` resamples every take to that frame rate
    (:func:`mrhmm.motion.resample.resample`: files at different rates make one corpus; pieces and ``drop_first``
    count the file's own frames, labels are in seconds). Each choice is kept in corpus.toml.
    """
    out = Path(out_dir)
    if isinstance(files, (str, os.PathLike)):  # one file, not its characters one by one
        files = [files]
    if isinstance(labels, (str, os.PathLike)):
        labels = [labels]
    pieces = [parse_piece(str(f)) for f in files]
    paths = [p for p, _ in pieces]
    if not paths:
        raise CorpusError("no BVH files to import")
    if labels is not None and len(labels) != len(paths):
        raise CorpusError(f"{len(labels)} label files for {len(paths)} BVH files; give one per BVH, in the same order")
    if (out / "takes.csv").exists():
        raise CorpusError(f"{out}: already holds a corpus (takes.csv); import into a new folder")
    _outputs.check_folder(out)
    if not (isinstance(unit_cm, (int, float)) and np.isfinite(unit_cm) and 1e-6 <= unit_cm <= 1e6):
        raise CorpusError(f"`unit_cm` must be a positive number of centimetres per BVH unit (1e-6 to 1e6), got {unit_cm}")
    if up not in UP_ROTATIONS:
        raise CorpusError(f"`up` must be one of {', '.join(UP_ROTATIONS)} (the files' up axis), got {up!r}")
    if fps is not None:
        check_fps(fps)
    rename = dict(rename or {})
    motions = []
    parsed: dict[str, Motion] = {}  # a file cut into pieces is read once (20 pieces of a 108 MB capture read it 20 times: 38 s)
    digests: dict[str, str] = {}  # and hashed once, by its real path
    for p, span in pieces:
        key = os.path.realpath(p)
        if key not in parsed:  # mrhmm's layout before any slice, so that its refusals name the file's own frames
            try:  # read once: the SHA-256 corpus.toml records is of the bytes parsed (a file changed between two reads)
                data = Path(p).read_bytes()
            except OSError as exc:
                raise BvhError(f"{p}: cannot read: {os_reason(exc)}") from None
            parsed[key] = parse_bvh(bvh_text(data), str(p)).normalized()
            digests[key] = hashlib.sha256(data).hexdigest()
        m = parsed[key]
        a, b = span if span is not None else (0, m.n_frames - 1)  # the file's own frames, inclusive
        if span is not None and b >= m.n_frames:
            raise CorpusError(f"{p}: frames {a}-{b} asked for, but the file has {m.n_frames} frames (0-{m.n_frames - 1})")
        if drop_first and a == 0 and m.n_frames:  # frame 0 (the T-pose) is dropped wherever it falls in a piece
            if b < 1:
                raise CorpusError(f"{p}: `drop_first` drops frame 0, which is all of "
                                  + (f"the piece {a}-{b}" if span is not None else f"the file ({m.n_frames} frame)"))
            a = 1
        if (a, b) != (0, m.n_frames - 1):
            m = m.slice(a, b + 1)
        if m.n_frames == 0:
            raise CorpusError(f"{p}: no frames to import")
        if fps is not None:
            m = resample(m, fps)
        motions.append(rename_joints(m, rename, strip_namespace) if rename or strip_namespace else m)
    # every label file is read and checked before anything is written, so a bad one leaves no half corpus
    segments = [read_lab(Path(lab), m.frame_time, m.n_frames) if str(lab) else None  # '': this take unlabelled
                for lab, m in zip(labels, motions)] if labels is not None else None
    keep = None
    if joints:
        if joints == "moving":  # decided over every file: one layout first, else which joints move is not defined
            check_one_layout(list(zip(motions, paths)), ", before --joints moving")
            keep = moving_joints(motions)
        else:
            keep = [j.strip() for j in joints.split(",") if j.strip()]
        if not keep:
            raise CorpusError(f"`joints` {joints!r} names no joints; give 'moving' or a comma-separated list")
    names = [p.stem.strip() + (f"_{span[0]}" if span else "") for p, span in pieces]  # takes.csv's cells are read stripped
    seen: dict[str, tuple[str, str]] = {}
    for spec, name in zip(files, names):  # by file_key: 'Walk' and 'walk' write one file on a case-insensitive system
        if file_key(name) in seen:
            first, other = seen[file_key(name)]
            what = f"take {name!r}" if other == name else f"takes {other!r} and {name!r}, one file name on some file systems"
            raise CorpusError(f"{first} and {spec} both make {what} (a take is named after its file, and a piece "
                              "after its first frame too); rename one of the files, or start the pieces at different frames")
        seen[file_key(name)] = (str(spec), name)
    for p, name in zip(paths, names):
        check_take_name(name, str(p))
    try:
        reduced = [to_y_up(m.select_joints(keep) if keep else m, up) for m in motions]
    except BvhError as exc:
        if keep and (rename or strip_namespace) and "no joints named" in str(exc):  # the file's names, not the new ones
            raise CorpusError(f"{exc}; `joints` names the joints as `rename` and `strip_namespace` leave them") from None
        raise
    check_one_layout(list(zip(reduced, paths)), ", after --joints" if keep else "")  # said of the files given, before writing
    # the catch's floor and gravity are along Y: a Z-up export imported as it is, or turned the wrong way, would be wrong
    whole = [to_y_up(sampled(m), up) for m in motions] if keep else reduced  # the whole body: --joints may keep a few
    turns = [orientation_warnings(m, up) for m in whole]
    said = [ws for ws in turns if ws]
    notes = [said[0][0] + (f" ({len(said)} of the {len(reduced)} files)" if len(said) > 1 else "")] if said else []
    standing = [m for m, ws in zip(whole, turns) if not ws]
    notes += size_warnings(standing, float(unit_cm))  # a mm file read as cm, mm and m files together
    files: dict[Path, str] = {}
    rows = []
    for k, (m, name) in enumerate(zip(reduced, names)):
        files[out / f"{name}.bvh"] = format_bvh(m)
        lab = ""
        if segments is not None and segments[k] is not None:
            files[out / f"{name}.lab"] = format_lab(segments[k], m.frame_time)
            lab = f"{name}.lab"
        rows.append((name, f"{name}.bvh", lab, []))
    files[out / "takes.csv"] = format_takes_csv(rows, [])
    files[out / "corpus.toml"] = "\n".join([
        "# imported by `mrhmm corpus import`",
        f"unit_cm = {float(unit_cm)!r}  # the BVH files' length unit, in centimetres (factors declare theirs in [factor_units])",
        f"joints = {toml_string(joints or 'all', '`joints`')}",
        f"drop_first = {str(drop_first).lower()}",
        f"up = {toml_string(up, '`up`')}  # the files' up axis, turned to Y",
        *([f"fps = {float(fps)!r}  # every take resampled to this frame rate"] if fps is not None else []),
        *(["strip_namespace = true"] if strip_namespace else []),
        *([f"rename = {{ {', '.join(f'{toml_string(a, RENAME)} = {toml_string(b, RENAME)}' for a, b in rename.items())} }}"]
          if rename else []),
        "",
        *source_tables(pieces, out, digests),
    ])
    try:  # what is written reads back (a name TOML cannot hold was written, and the corpus could not be loaded)
        tomllib.loads(files[out / "corpus.toml"])
    except tomllib.TOMLDecodeError as exc:
        raise CorpusError(f"{out / 'corpus.toml'}: would not be valid TOML ({exc}); nothing written") from None
    _outputs.check(list(files))  # a refusal first, alone: the notes are for a corpus that is written
    for text in notes:
        warnings.warn(text, stacklevel=2)
    write_files(files)  # all or nothing; takes.csv last
    return out


def source_tables(pieces: list[tuple[Path, tuple[int, int] | None]], out: Path, digests: dict[str, str]) -> list[str]:
    """corpus.toml's ``[[sources]]``: each imported file by its path relative to the corpus folder (never the absolute
    path of the machine it ran on), its name, SHA-256 (``digests``, by ``os.path.realpath``: of the bytes import parsed)
    and the frames taken, so a copied corpus still says where it came from.
    """
    lines = []
    for p, span in pieces:
        rel = Path(os.path.relpath(p.resolve(), out.resolve())).as_posix()
        lines += ["[[sources]]  # relative to this folder", f"path = {toml_string(rel, str(p))}", f"name = {toml_string(p.name, str(p))}",
                  f'sha256 = "{digests[os.path.realpath(p)]}"']
        if span is not None:
            lines.append(f'frames = "{span[0]}-{span[1]}"')
        lines.append("")
    return lines


RENAME = "`rename`"


def toml_string(text: str, where: str) -> str:
    """``text`` as a TOML basic string: JSON's escapes for the quote, the backslash and the control characters (each a
    TOML escape too), DEL escaped as TOML requires, every other character as itself — not JSON's ASCII escapes, whose
    surrogate pairs for a character beyond U+FFFF (an emoji) TOML refuses. CorpusError naming ``where`` for text that is
    not Unicode (a file name in another encoding, read with surrogate escapes)."""
    if any(0xD800 <= ord(c) <= 0xDFFF for c in text):
        raise CorpusError(f"{where}: {text!r} is not valid Unicode (a file name in another encoding?); rename it")
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def parse_piece(spec: str) -> tuple[Path, tuple[int, int] | None]:
    """'FILE' or 'FILE:START-END' (frames, inclusive; ASCII digits). A tail of digits and dashes that is not
    START-END ('take.bvh:5-', ':-5', ':1-2-3') is refused by name, unless the whole spec is a file's name."""
    head, sep, tail = spec.rpartition(":")
    if not sep or not re.fullmatch(r"[0-9-]+", tail) or "-" not in tail or os.path.isfile(spec):
        return Path(spec), None
    m = re.fullmatch(r"([0-9]+)-([0-9]+)", tail)
    if m is None:
        raise CorpusError(f"{spec}: a piece is FILE:START-END, two frame numbers (e.g. {head or 'take.bvh'}:0-120), got {tail!r}")
    a, b = int(m.group(1)), int(m.group(2))
    if b < a:
        raise CorpusError(f"{spec}: the frame range must run forward (START-END)")
    return Path(head), (a, b)


def write_takes_rows(corpus: Corpus, rows: list[tuple[str, str, str, list[float]]], names: tuple[str, ...] | None = None,
                     extra: dict[Path, str] | None = None, meta: dict[Path, str] | None = None,
                     exact: Collection[str] | None = None) -> Path:
    """Rewrite takes.csv with these rows (and factor columns), together with ``extra`` files (all or nothing),
    keeping the old takes.csv as takes.csv.bak (takes.csv.bak.1, .2, … when earlier backups exist: none is
    ever overwritten). Returns the backup's path. The factors named in ``exact`` (default: the corpus's own, as read)
    are written back to their last digit, the others to six."""
    path = corpus.root / "takes.csv"
    files = dict(extra or {})
    _outputs.check(list(files))  # only takes.csv is this update's to replace
    files.update(meta or {})  # corpus.toml, updated as this corpus's own file (like takes.csv)
    names = corpus.factor_names if names is None else names
    kept = set(corpus.factor_names) if exact is None else exact
    files[path] = format_takes_csv(rows, list(names), exact=kept)
    with _outputs.updating(corpus.root):
        write_files(files)
    return next(b for b in last_backups() if b.name.startswith("takes.csv.bak"))


def write_factors(corpus: Corpus, factors: np.ndarray, names: tuple[str, ...], units: tuple[str, ...] | None = None) -> Path:
    """Rewrite takes.csv with these factor columns (and, with ``units``, corpus.toml's ``[factor_units]``), keeping a
    backup of the old files; returns takes.csv's backup's path. The corpus's other factor columns (a subject, a
    session of yours) stay after them, as they were, with their units."""
    others = [k for k, n in enumerate(corpus.factor_names) if n not in names]
    kept = tuple(corpus.factor_names[k] for k in others)
    factors = np.hstack([factors, corpus.factors[:, others]]) if others else factors
    rows = [(t.name, _rel(corpus, t.bvh_path), _rel(corpus, t.lab_path) if t.lab_path else "", f.tolist())
            for t, f in zip(corpus.takes, factors)]
    toml = corpus.root / "corpus.toml"
    all_units = None if units is None else tuple(units) + tuple(corpus.factor_units[k] for k in others)
    meta = {toml: with_factor_units(toml.read_text(encoding="utf-8") if toml.is_file() else "", names + kept, all_units)} \
        if all_units else None
    return write_takes_rows(corpus, rows, names + kept, meta=meta, exact=set(kept))


def with_factor_units(toml_text: str, names: tuple[str, ...], units: tuple[str, ...]) -> str:
    """corpus.toml's text with its ``[factor_units]`` table (replaced if there was one: its header may carry spaces
    and a comment) declaring these units; CorpusError if the result would not be TOML mrhmm reads back."""
    lines, skip = [], False
    for line in toml_text.splitlines():
        if line.strip().startswith("["):  # a table's header ends the one before
            skip = re.fullmatch(r"\s*\[\s*factor_units\s*\]\s*(#.*)?", line) is not None
        if not skip:
            lines.append(line)
    body = "\n".join(lines).rstrip("\n")
    table = "\n".join(["[factor_units]"] + [f"{n} = {toml_string(u, f'factor {n}')}" for n, u in zip(names, units)])
    text = (body + "\n\n" if body else "") + table + "\n"
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # what it could not see through (a [factor_units] written inline, …)
        raise CorpusError(f"corpus.toml: its [factor_units] cannot be rewritten ({exc}); edit it by hand, then run again") from None
    return text


def _rel(corpus: Corpus, path: Path) -> str:
    """A take file's name as takes.csv gives it (relative to the corpus folder where it is inside it)."""
    try:
        return str(path.relative_to(corpus.root))
    except ValueError:
        return str(path)

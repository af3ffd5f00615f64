"""BVH motion files: reading (any channel order per joint, any whitespace) and writing (DESIGN.md §3 layout)."""

from __future__ import annotations

import io
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from .._atomic import write_text_atomic
from ..errors import BvhError, os_reason
from ..motion.motion import Motion
from ..motion.skeleton import POSITIONS, ROTATIONS, Skeleton
from .numbers import decimal

_CHANNEL_NAMES = {c.lower(): c for c in ROTATIONS + POSITIONS}
MAX_DEPTH = 200  # joints nested deeper than any skeleton (and than Python's recursion allows)
#: Seconds per frame at most (1 fps): a larger Frame Time is a frame rate written in its place (30 for 1/30).
MAX_FRAME_TIME = 1.0


# --------------------------------------------------------------------------------------------- reading


def _words(line: str) -> list[str]:
    return line.replace("{", " { ").replace("}", " } ").split()


def _is_motion(line: str) -> bool:
    """Whether the line's first word (``_words``: braces apart) is MOTION, in any case. Only the first
    whitespace-separated token is looked at, up to its first brace: a header is hundreds of lines, and padding
    and splitting each whole line cost more than the rest of reading a 10,000-take corpus."""
    if line.lstrip()[:1] not in ("m", "M"):  # what uppercases to MOTION starts with m or M (and is not empty)
        return False
    first = line.split(None, 1)[0]
    cut = [i for i in (first.find("{"), first.find("}")) if i >= 0]
    return (first[: min(cut)] if cut else first).upper() == "MOTION"


def _tokens(lines: list[str], path: str) -> tuple[list[tuple[str, int]], int]:
    """Hierarchy tokens with 1-based line numbers, and the index of the MOTION line."""
    toks: list[tuple[str, int]] = []
    for i, line in enumerate(lines):
        words = _words(line)
        if words and words[0].upper() == "MOTION":
            return toks, i
        toks.extend((w, i + 1) for w in words)
    if not toks or toks[0][0].lstrip("\ufeff").upper() != "HIERARCHY":  # not a BVH at all (an image, a CSV, …)
        shown = repr(toks[0][0][:20]).replace("\ufffd", "\\ufffd") if toks else ""  # bytes not UTF-8 as escapes, not �
        first = f"begins {shown} at line {toks[0][1]}" if toks else "is empty"
        raise BvhError(f"{path}: not a BVH file: it {first}, where a BVH begins HIERARCHY")
    raise BvhError(f"{path}: no MOTION section (the file ends at line {len(lines)}: truncated?)")


_KEYWORDS = {"ROOT", "JOINT", "END", "SITE", "OFFSET", "CHANNELS", "MOTION", "{", "}"}


def _name_with_a_space(toks: list[tuple[str, int]], pos: int, name: str, line: int, path: str) -> None:
    """BvhError where a joint's name goes on in words before its '{' (Blender writes a bone "Left Hand" so): the name
    line's further tokens, up to a '{' on it or on the next line, none of them a BVH keyword, a number or a comment's
    start (then the line is broken otherwise, and ``take("{")``'s "expected '{'" says so)."""
    words, k = [], pos
    while k < len(toks) and toks[k][1] == line and toks[k][0] != "{":
        words.append(toks[k][0])
        k += 1
    if not words or k >= len(toks) or toks[k][0] != "{":
        return
    for w in words:
        try:
            decimal(w)
            return
        except ValueError:
            if w.upper() in _KEYWORDS or w.startswith(("#", "//")):  # a keyword, or what reads as a comment
                return
    full = " ".join([name, *words])
    raise BvhError(f"{path}: line {line}: joint name {full!r} has a space; a BVH name is one word (rename the bone, e.g. to "
                   f"{full.replace(' ', '_')!r}, and export again)")


def _parse_hierarchy(toks: list[tuple[str, int]], path: str) -> Skeleton:
    pos = 0

    def take(expect: str | None = None) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            last = toks[-1][1] if toks else 1
            raise BvhError(f"{path}: line {last}: the hierarchy ends early" + (f"; expected {expect!r}" if expect else ""))
        tok = toks[pos]
        pos += 1
        if expect is not None and tok[0].upper() != expect.upper():
            raise BvhError(f"{path}: line {tok[1]}: expected {expect!r}, found {tok[0]!r}")
        return tok

    def number() -> float:
        tok, line = take()
        try:
            val = decimal(tok)
        except ValueError:
            raise BvhError(f"{path}: line {line}: expected a number, found {tok!r}") from None
        if not np.isfinite(val):
            raise BvhError(f"{path}: line {line}: offset {tok!r} is not finite")
        return val

    names: list[str] = []
    lines: dict[str, int] = {}  # each joint name's line
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_parents: list[int] = []
    end_offsets: list[list[float]] = []

    def joint(parent: int, depth: int = 0) -> None:
        name, name_line = take()
        if "\ufffd" in name:  # the reader's replacement for bytes that are not UTF-8: the name would change silently
            raise BvhError(f"{path}: line {name_line}: joint name {name!r} is not UTF-8 text (a Latin-1 file?); save the "
                           "file as UTF-8 (iconv -f latin1 -t utf-8)")
        if depth > MAX_DEPTH:
            raise BvhError(f"{path}: line {name_line}: joints nested more than {MAX_DEPTH} deep")
        _name_with_a_space(toks, pos, name, name_line, path)
        take("{")
        take("OFFSET")
        off = [number(), number(), number()]
        me = len(names)
        if name in lines:
            raise BvhError(f"{path}: line {name_line}: joint name {name!r} is used already (line {lines[name]}); joint "
                           "names must be unique")
        lines[name] = name_line
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        chans: tuple[str, ...] = ()
        if pos < len(toks) and toks[pos][0].upper() == "CHANNELS":
            take()
            n_tok, n_line = take()
            if not (n_tok.isascii() and n_tok.isdigit() and int(n_tok) <= 6):
                raise BvhError(f"{path}: line {n_line}: expected a channel count (0 to 6), found {n_tok!r}")
            got = []
            for _ in range(int(n_tok)):
                c, c_line = take()
                if c.lower() not in _CHANNEL_NAMES:
                    raise BvhError(
                        f"{path}: line {c_line}: joint {name!r} declares {n_tok} channels but {c!r} is not a "
                        "channel name (expected Xposition..Zrotation)"
                    )
                got.append(_CHANNEL_NAMES[c.lower()])
            if len(set(got)) != len(got):
                raise BvhError(f"{path}: line {n_line}: joint {name!r} repeats a channel: {' '.join(got)}")
            chans = tuple(got)
        channels.append(chans)
        while True:
            tok, t_line = take()
            if tok == "}":
                return
            key = tok.upper()
            if key == "JOINT":
                joint(me, depth + 1)
            elif key == "END":
                take("Site")
                take("{")
                take("OFFSET")
                end_parents.append(me)
                end_offsets.append([number(), number(), number()])
                take("}")
            else:
                raise BvhError(f"{path}: line {t_line}: expected JOINT, End Site or '}}' in joint {name!r}, found {tok!r}")

    take("HIERARCHY")
    take("ROOT")
    joint(-1)
    if pos != len(toks):
        tok, line = toks[pos]
        raise BvhError(f"{path}: line {line}: only one ROOT is supported; found {tok!r} after the first hierarchy")
    return Skeleton(
        names=tuple(names),
        parents=tuple(parents),
        offsets=np.array(offsets, dtype=float),
        channels=tuple(channels),
        end_parents=tuple(end_parents),
        end_offsets=np.array(end_offsets, dtype=float).reshape(-1, 3),
    )


def _skeleton(toks: list[tuple[str, int]], path: str) -> Skeleton:
    """The hierarchy, with a skeleton's own errors (a repeated joint name…) naming the file."""
    try:
        return _parse_hierarchy(toks, path)
    except BvhError as exc:
        if str(exc).startswith(path):
            raise
        raise BvhError(f"{path}: {exc}") from None


def _header_value(line: str, key: str, path: str, line_no: int) -> str:
    head, sep, rest = line.partition(":")
    if not sep or " ".join(head.split()).lower() != key.lower() or not rest.strip():
        raise BvhError(f"{path}: line {line_no}: expected '{key}: <value>', found {line.strip()!r}")
    return rest.strip()


#: skeletons already parsed, by their HIERARCHY text: the takes of a corpus share one header, and parsing it cost
#: 1.5 ms a file (13 s of reading a 9,000-take corpus's headers); a few distinct skeletons at most are kept
_SKELETONS: dict[str, Skeleton] = {}


def _parse_header(lines: list[str], path: str, m_idx: int | None = None) -> tuple[Skeleton, int, float, str, list[tuple[int, str]]]:
    """The skeleton, frame count, frame time (and its spelling) and the numbered non-blank lines after Frame Time;
    ``m_idx``: the MOTION line's index, if the caller found it."""
    if m_idx is None:
        m_idx = next((i for i, ln in enumerate(lines) if _is_motion(ln)), None)
    key = "\n".join(lines[:m_idx]) if m_idx is not None else None
    skel = _SKELETONS.get(key)
    if skel is None:
        toks, m_idx = _tokens(lines, path)  # the same MOTION rule; without one it raises, naming the file
        skel = _skeleton(toks, path)
        if len(_SKELETONS) > 16:
            _SKELETONS.clear()
        _SKELETONS[key] = skel
    # each file its own arrays (the cached skeleton is never handed out): changing one motion's offsets in place
    # changes no other file's
    skel = replace(skel, offsets=skel.offsets.copy(), end_offsets=skel.end_offsets.copy())
    rest = [(i, ln) for i, ln in enumerate(lines[m_idx + 1 :], start=m_idx + 2) if ln.strip()]
    if len(rest) < 2:
        raise BvhError(f"{path}: line {m_idx + 1}: MOTION must be followed by 'Frames:' and 'Frame Time:' lines")
    n_text = _header_value(rest[0][1], "Frames", path, rest[0][0])
    if not (n_text.isascii() and n_text.isdigit()):
        raise BvhError(f"{path}: line {rest[0][0]}: expected a whole number of frames, found {n_text!r}")
    n_frames = int(n_text)
    ft_text = _header_value(rest[1][1], "Frame Time", path, rest[1][0])
    try:
        frame_time = decimal(ft_text)
    except ValueError:
        raise BvhError(f"{path}: line {rest[1][0]}: expected a frame time in seconds, found {ft_text!r}") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BvhError(f"{path}: line {rest[1][0]}: the frame time must be positive, found {ft_text!r}")
    if frame_time > MAX_FRAME_TIME:  # a frame rate written where the seconds per frame go
        hint = f" (a frame rate? {frame_time:g} fps is {1 / frame_time:.7f})" if frame_time >= 2 else ""
        raise BvhError(f"{path}: line {rest[1][0]}: Frame Time is seconds per frame, at most {MAX_FRAME_TIME:g}; found "
                       f"{ft_text!r}{hint}")
    return skel, n_frames, frame_time, ft_text, rest[2:]


def bvh_text(data: bytes) -> str:
    """A BVH file's bytes as the readers take its text: UTF-8 (a BOM dropped; bytes that are not UTF-8 as U+FFFD, which
    the joint-name check names) with universal newlines (CRLF and CR as LF), as ``open`` in text mode reads it."""
    return data.decode("utf-8-sig", errors="replace").replace("\r\n", "\n").replace("\r", "\n")


def parse_bvh(text: str, path: str = "<string>") -> Motion:
    """Parse BVH text into a Motion.

    Parameters
    ----------
    text : str
        The whole file: HIERARCHY (any channel order per joint, any whitespace) and MOTION.
    path : str
        Named in error messages with the line number.

    Returns
    -------
    Motion
        The skeleton as written and ``values`` (F, C): every frame's channel values in file order.

    Raises
    ------
    BvhError
        One line naming ``path``, the line and what was expected.
    """
    skel, n_frames, frame_time, ft_text, data = _parse_header(text.removeprefix("\ufeff").splitlines(), path)  # a BOM: no text
    n_ch = skel.n_channels
    fast = _frames_fast(data, n_frames, n_ch)
    if fast is not None:
        return Motion(skel, fast, frame_time, ft_text, path)
    words = [ln.split() for _, ln in data]
    counts = np.array([len(w) for w in words], dtype=int)
    if len(data) != n_frames or np.any(counts != n_ch):
        total = int(counts.sum())
        if total != n_frames * n_ch:
            bad = next((k for k, c in enumerate(counts) if c != n_ch), None)
            where = f"line {data[bad][0]} (frame {bad}) has {counts[bad]} values" if bad is not None else ""
            raise BvhError(
                f"{path}: the header says {n_frames} frames of {n_ch} channels, but the data holds "
                f"{len(data)} lines and {total} values" + (f"; {where}, expected {n_ch}" if where else "")
                + (" (truncated?)" if total < n_frames * n_ch else "")
            )
    flat = [w for ws in words for w in ws]
    try:  # numpy's text parser, as the fast path's: np.array(words, dtype=float) is Python's float(), which takes '1_0'
        if not flat:  # no frames (or no channels): nothing to parse, and loadtxt warns of no data
            values = np.zeros((n_frames, n_ch))
        else:
            values = np.loadtxt(io.StringIO("\n".join(" ".join(flat[f * n_ch : (f + 1) * n_ch]) for f in range(n_frames))),
                                dtype=float, comments=None, ndmin=2).reshape(n_frames, n_ch)
    except ValueError:
        k = next(k for k, w in enumerate(flat) if not _is_float(w))
        frame = k // max(n_ch, 1)
        line = data[frame][0] if len(data) == n_frames else data[int(np.searchsorted(np.cumsum(counts), k, side="right"))][0]
        raise BvhError(f"{path}: line {line}: frame {frame}, channel {k % n_ch}: {flat[k]!r} is not a number") from None
    bad = ~np.isfinite(values)
    if bad.any():
        f, c = map(int, np.argwhere(bad)[0])
        raise BvhError(f"{path}: frame {f}, channel {c} ({_channel_label(skel, c)}): value {values[f, c]} is not finite")
    return Motion(skel, values, frame_time, ft_text, path)


def _frames_fast(data: list[tuple[int, str]], n_frames: int, n_ch: int) -> np.ndarray | None:
    """The frame values (F, C) parsed in C by numpy, or None where anything is off (a line of another length, a
    word that is not a number, a non-finite value): the careful parse then finds and names it."""
    if len(data) != n_frames or n_ch == 0 or n_frames == 0:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            values = np.loadtxt(io.StringIO("\n".join(ln for _, ln in data)), dtype=float, comments=None, ndmin=2)
    except ValueError:
        return None
    if values.shape != (n_frames, n_ch) or not np.isfinite(values).all():
        return None
    return values


def _is_float(word: str) -> bool:
    try:
        decimal(word)
    except ValueError:
        return False
    return True


def _channel_label(skel: Skeleton, c: int) -> str:
    j = int(np.searchsorted(skel.channel_starts, c, side="right") - 1)
    return f"{skel.names[j]} {skel.channels[j][c - skel.channel_starts[j]]}"


def read_bvh(path: str | Path, warn: bool = True) -> Motion:
    """Read a BVH file (see :func:`parse_bvh`).

    Parameters
    ----------
    path : str or Path
    warn : bool
        Report a non-zero root OFFSET and position channels below the root as warnings (both are read as
        Blender does: the position channels replace the OFFSET). Corpus loading, which normalises every
        take anyway, reads with ``warn=False``.

    Returns
    -------
    Motion
        ``values`` (F, C) in the file's channel order and units, angles in degrees.
    """
    p = str(path)
    try:
        text = bvh_text(Path(path).read_bytes())
    except OSError as exc:
        raise BvhError(f"{p}: cannot read: {os_reason(exc)}") from None
    motion = parse_bvh(text, p)
    skel = motion.skeleton
    if not warn:
        return motion
    if np.any(skel.offsets[0] != 0):
        warnings.warn(f"{p}: ROOT OFFSET {skel.offsets[0].tolist()} is not zero; its position channels replace it", stacklevel=2)
    below = [skel.names[j] for j in range(1, skel.n_joints) if any(c in POSITIONS for c in skel.channels[j])]
    if below:
        warnings.warn(f"{p}: position channels below the root ({', '.join(below)}) replace those joints' OFFSETs", stacklevel=2)
    return motion


def read_bvh_header(path: str | Path) -> Motion:
    """The skeleton, frame count and frame time of a BVH file without reading its frames.

    Returns
    -------
    Motion
        Header-only: ``values`` has shape (F, 0) (``Motion.has_values`` is False). Enough for labels, layout checks
        and frame counts; :func:`read_bvh` reads (and checks) the frames when they are needed.
    """
    p = str(path)
    lines: list[str] = []
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            after, m_idx = None, None  # non-blank lines still to read once MOTION is seen: 'Frames:' and 'Frame Time:'
            for line in fh:
                lines.append(line.rstrip("\r\n"))
                if after is None and _is_motion(line):
                    after, m_idx = 2, len(lines) - 1
                elif after is not None and line.strip():
                    after -= 1
                    if after == 0:
                        break
    except OSError as exc:
        raise BvhError(f"{p}: cannot read: {os_reason(exc)}") from None
    skel, n_frames, frame_time, ft_text, _ = _parse_header(lines, p, m_idx)
    return Motion(skel, np.zeros((n_frames, 0)), frame_time, ft_text, p)


# --------------------------------------------------------------------------------------------- writing


def format_bvh(motion: Motion, precision: int = 6) -> str:
    """BVH text in mrhmm's layout (DESIGN.md §3: root OFFSET 0, positions on the root only, three rotation
    channels per joint in its own order), values with ``precision`` decimals."""
    m = motion.normalized()
    skel = m.skeleton
    out = io.StringIO()
    out.write("HIERARCHY\n")
    ends: dict[int, list[int]] = {}
    for e, p in enumerate(skel.end_parents):
        ends.setdefault(p, []).append(e)

    def fmt(v: np.ndarray) -> str:
        return " ".join(f"{x:.{precision}f}" for x in v)

    def write_joint(j: int, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if j == 0 else "JOINT"
        out.write(f"{pad}{kind} {skel.names[j]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {fmt(skel.offsets[j])}\n")
        out.write(f"{pad}\tCHANNELS {len(skel.channels[j])} {' '.join(skel.channels[j])}\n")
        for k in skel.children(j):
            write_joint(k, depth + 1)
        for e in ends.get(j, []):
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {fmt(skel.end_offsets[e])}\n{pad}\t}}\n")
        out.write(f"{pad}}}\n")

    write_joint(0, 0)
    ft = motion.frame_time_text if motion.frame_time_text is not None else f"{motion.frame_time:.7f}"
    out.write(f"MOTION\nFrames: {m.n_frames}\nFrame Time: {ft}\n")
    if m.n_frames:
        np.savetxt(out, m.values, fmt=f"%.{precision}f", delimiter=" ")
    return out.getvalue()


def write_bvh(motion: Motion, path: str | Path, precision: int = 6) -> None:
    """Write ``motion`` to ``path`` atomically in mrhmm's layout (:func:`format_bvh`)."""
    write_text_atomic(path, format_bvh(motion, precision))

"""HTK label files (``start end name`` per line, times in 100 ns units) and their frame ranges."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .._atomic import write_text_atomic
from ..errors import LabelError, os_reason

UNITS_PER_SECOND = 10_000_000


@dataclass(frozen=True)
class Segment:
    """A labelled run of frames [start, end) named by its primitive."""

    start: int
    end: int
    name: str

    @property
    def length(self) -> int:
        return self.end - self.start


def parse_lab(text: str, path: str = "<string>") -> list[tuple[int, int, str]]:
    """(start, end, name) triples in 100 ns units; extra fields after the name (HTK scores) are ignored."""
    out = []
    for i, line in enumerate(text.removeprefix("\ufeff").splitlines(), start=1):  # a BOM (Notepad's UTF-8) is no text
        words = line.split()
        if not words:
            continue
        if len(words) < 3:
            raise LabelError(f"{path}: line {i}: expected 'start end name', found {line.strip()!r}")
        if not all(w.lstrip("-").isascii() and w.lstrip("-").isdigit() and len(w) <= 18 for w in words[:2]):
            raise LabelError(f"{path}: line {i}: start and end must be whole numbers of 100 ns "
                             f"(at most 17 digits), found {line.strip()[:80]!r}")
        start, end = int(words[0]), int(words[1])
        out.append((start, end, words[2]))
    if not out:
        raise LabelError(f"{path}: no labels (expected lines 'start end name')")
    return out


def to_segments(
    entries: list[tuple[int, int, str]], frame_time: float, n_frames: int, path: str = "<labels>",
    primitives: set[str] | None = None,
) -> list[Segment]:
    """Frame ranges of label entries, validated: sorted, contiguous, non-empty, inside [0, n_frames).

    A time t (100 ns) maps to frame round(t / (frame_time * 1e7)); an end that rounds to one frame
    past the motion (a label ending at the file's duration) is clipped.
    """
    unit = frame_time * UNITS_PER_SECOND
    segs: list[Segment] = []
    for k, (s, e, name) in enumerate(entries, start=1):
        fs, fe = round(s / unit), round(e / unit)
        where = f"{path}: label {k} ({name} {s} {e})"
        if primitives is not None and name not in primitives:
            raise LabelError(f"{where}: unknown primitive {name!r}; expected one of {', '.join(sorted(primitives))}")
        if s < 0 or fs < 0:
            raise LabelError(f"{where}: starts before the motion")
        if fe <= fs:
            raise LabelError(f"{where}: covers no frame (end must be after start by at least one frame, {unit:.0f} units)")
        if fe == n_frames + 1 and k == len(entries):  # the last label ending one frame late (at the file's duration
            fe = n_frames  # counted from the first frame's end, as some tools write it): clipped, as documented
        if fe > n_frames:
            raise LabelError(f"{where}: ends at frame {fe}, past the motion's {n_frames} frames")
        if segs and fs != segs[-1].end:
            kind = "overlaps" if fs < segs[-1].end else "leaves a gap after"
            raise LabelError(f"{where}: {kind} the previous label (which ends at frame {segs[-1].end}; labels must be sorted and contiguous)")
        segs.append(Segment(fs, fe, name))
    return segs


def read_lab(path: str | Path, frame_time: float, n_frames: int, primitives: set[str] | None = None) -> list[Segment]:
    """Read and validate an HTK label file (``start end name`` per line, 100 ns units).

    Parameters
    ----------
    path : str or Path
    frame_time : float
        Seconds per frame of the motion the labels belong to.
    n_frames : int
        The motion's frame count: the labels must cover [0, n_frames) in order, without gaps or overlaps.
    primitives : set of str, optional
        The names allowed.

    Returns
    -------
    list of Segment
        Frame ranges [start, end) with their primitive names.

    Raises
    ------
    LabelError
        One line naming the file, the label, the frame and the rule broken.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise LabelError(f"{path}: cannot read: {os_reason(exc)}") from None
    except UnicodeDecodeError:
        raise LabelError(f"{path}: not a text file (expected UTF-8 'start end name' lines)") from None
    return to_segments(parse_lab(text, str(path)), frame_time, n_frames, str(path), primitives)


def format_lab(segments: list[Segment], frame_time: float) -> str:
    """HTK label text (``start end name`` in 100 ns units) for frame segments at ``frame_time`` seconds per frame."""
    unit = frame_time * UNITS_PER_SECOND
    return "".join(f"{round(s.start * unit)} {round(s.end * unit)} {s.name}\n" for s in segments)


def write_lab(segments: list[Segment], frame_time: float, path: str | Path) -> None:
    """Write an HTK label file atomically (:func:`format_lab`)."""
    write_text_atomic(path, format_lab(segments, frame_time))


def frame_labels(segments: list[Segment], n_frames: int) -> list[str | None]:
    """The primitive name of every frame (None where unlabelled)."""
    names: list[str | None] = [None] * n_frames
    for s in segments:
        names[s.start : s.end] = [s.name] * s.length
    return names

"""BVH motion files: reading (any channel order per joint, any whitespace), writing, joint selection."""

from __future__ import annotations

import io
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .._atomic import write_text_atomic
from ..errors import BvhError
from ..motion.skeleton import POSITIONS, ROTATIONS, Skeleton, forward_kinematics, local_transforms

_CHANNEL_NAMES = {c.lower(): c for c in ROTATIONS + POSITIONS}
_DIGIT_PARENT = re.compile(r"(hand|wrist|foot|ankle)$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class Motion:
    """A skeleton and its channel values.

    values: (F, C) channel values per frame in the skeleton's channel order (degrees, file units).
    frame_time: seconds per frame; frame_time_text: the file's own spelling, written back unchanged.
    """

    skeleton: Skeleton
    values: np.ndarray
    frame_time: float
    frame_time_text: str | None = None
    source: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def positions(self) -> np.ndarray:
        """World positions of all joints for all frames, (F, J, 3)."""
        return forward_kinematics(self.skeleton, self.values)[0]

    def end_site_positions(self) -> np.ndarray:
        """World positions of all End Sites for all frames, (F, E, 3)."""
        return forward_kinematics(self.skeleton, self.values)[1]

    def channel(self, joint: str, name: str) -> np.ndarray:
        """One channel's values over time, (F,)."""
        j = self.skeleton.index(joint)
        chans = self.skeleton.channels[j]
        if name not in chans:
            raise BvhError(f"joint {joint!r} has no channel {name}; it has {' '.join(chans)}")
        return self.values[:, self.skeleton.channel_starts[j] + chans.index(name)]

    def slice(self, start: int, stop: int) -> Motion:
        """Frames [start, stop)."""
        return replace(self, values=self.values[start:stop].copy())

    def normalized(self) -> Motion:
        """The same motion in mrhmm's layout (DESIGN.md §3).

        ROOT OFFSET 0 0 0 with X/Y/Z position channels first, then three rotation channels on every
        joint in its own order (missing axes appended with zero angle). Non-root position channels
        must be constant; they are folded into the OFFSET.
        """
        skel = self.skeleton
        starts = skel.channel_starts
        cols: list[np.ndarray] = []
        channels: list[tuple[str, ...]] = []
        offsets = skel.offsets.copy()
        _, trans = local_transforms(skel, self.values)
        for j, chans in enumerate(skel.channels):
            block = self.values[:, starts[j] : starts[j + 1]]
            order = skel.rotation_order(j)
            order += "".join(a for a in "ZXY" if a not in order)
            angles = np.zeros((self.n_frames, 3))
            for k, c in enumerate(chans):
                if c in ROTATIONS:
                    angles[:, order.index(c[0])] = block[:, k]
            rot_names = tuple(f"{a}rotation" for a in order)
            if j == 0:
                cols.append(trans[:, 0])
                channels.append(POSITIONS + rot_names)
                offsets[0] = 0.0
            else:
                if any(c in POSITIONS for c in chans):
                    spread = np.ptp(trans[:, j], axis=0) if self.n_frames else np.zeros(3)
                    if np.any(spread > 1e-9):
                        raise BvhError(
                            f"{self.source or 'motion'}: joint {skel.names[j]!r} has position channels that change "
                            "over time; mrhmm's layout keeps translations on the root only"
                        )
                    if self.n_frames:
                        offsets[j] = trans[0, j]
                channels.append(rot_names)
            cols.append(angles)
        new_skel = replace(skel, offsets=offsets, channels=tuple(channels))
        return replace(self, skeleton=new_skel, values=np.concatenate(cols, axis=1))

    def select_joints(self, keep: list[str]) -> Motion:
        """Keep only the named joints (the root always), folding removed joints into their kept descendants.

        A removed joint must not rotate over time (its constant rotation and offset are folded into its
        children, so world positions of kept joints are unchanged). A kept joint that loses all its
        children gets an End Site where its first removed child was, so its bone can still be drawn.
        """
        m = self.normalized()
        skel = m.skeleton
        keep_set = set(keep) | {skel.names[0]}
        unknown = sorted(keep_set - set(skel.names))
        if unknown:
            raise BvhError(f"{self.source or 'motion'}: no joints named {', '.join(unknown)}")
        rot, trans = local_transforms(skel, m.values)
        # acc[j]: transform from the nearest kept ancestor's frame to joint j's frame (rotation, offset).
        acc_r = np.empty_like(rot)
        acc_t = np.empty_like(trans)
        new_index: dict[int, int] = {}
        names: list[str] = []
        parents: list[int] = []
        offsets: list[np.ndarray] = []
        channels: list[tuple[str, ...]] = []
        cols: list[np.ndarray] = []
        end_parents: list[int] = []
        end_offsets: list[np.ndarray] = []
        starts = skel.channel_starts
        kept_parent: dict[int, int] = {}
        for j, p in enumerate(skel.parents):
            if p < 0 or skel.names[p] in keep_set:
                base_r, base_t = np.broadcast_to(np.eye(3), rot[:, j].shape), np.zeros_like(trans[:, j])
                anchor = p
            else:
                base_r, base_t, anchor = acc_r[:, p], acc_t[:, p], kept_parent[p]
            acc_t[:, j] = base_t + np.einsum("fab,fb->fa", base_r, trans[:, j])
            acc_r[:, j] = base_r @ rot[:, j]
            kept_parent[j] = anchor
            if skel.names[j] in keep_set:
                r_pre = base_r
                if not np.allclose(r_pre, np.eye(3), atol=1e-9):
                    if m.n_frames and not np.allclose(r_pre, r_pre[:1], atol=1e-6):
                        raise BvhError(f"{self.source or 'motion'}: cannot remove a rotating joint above {skel.names[j]!r}")
                new_index[j] = len(names)
                names.append(skel.names[j])
                parents.append(-1 if anchor < 0 else new_index[anchor])
                offsets.append(acc_t[0, j].copy() if m.n_frames else skel.offsets[j])
                channels.append(skel.channels[j])
                block = m.values[:, starts[j] : starts[j + 1]].copy()
                if not np.allclose(r_pre, np.eye(3), atol=1e-9):
                    order = skel.rotation_order(j)
                    block[:, 3 * (j == 0) :] = Rotation.from_matrix(acc_r[:, j]).as_euler(order, degrees=True)
                if j == 0:
                    offsets[-1] = skel.offsets[0]
                cols.append(block)
                acc_r[:, j] = np.eye(3)
                acc_t[:, j] = 0.0
        for e, p in enumerate(skel.end_parents):
            if skel.names[p] in keep_set:
                end_parents.append(new_index[p])
                end_offsets.append(skel.end_offsets[e])
        for j, p in enumerate(skel.parents):
            if p >= 0 and skel.names[j] not in keep_set and skel.names[p] in keep_set:
                kp = new_index[p]
                if kp not in parents[1:] and kp not in end_parents:
                    end_parents.append(kp)
                    end_offsets.append(trans[0, j] if m.n_frames else skel.offsets[j])
        by_parent = [int(i) for i in np.argsort(end_parents, kind="stable")]
        new_skel = Skeleton(
            names=tuple(names),
            parents=tuple(parents),
            offsets=np.array(offsets, dtype=float).reshape(-1, 3),
            channels=tuple(channels),
            end_parents=tuple(int(end_parents[i]) for i in by_parent),
            end_offsets=np.array([end_offsets[i] for i in by_parent], dtype=float).reshape(-1, 3),
        )
        return replace(m, skeleton=new_skel, values=np.concatenate(cols, axis=1))

    def moving_joints(self, tol_degrees: float = 0.5) -> list[str]:
        """Joints whose rotation changes over the motion, without the digits.

        The digits are the descendants of joints named ...Hand/Wrist/Foot/Ankle (fingers, thumbs, toes),
        whose captured angles are mostly noise in real mocap. The root is always included; fixed joints
        in between are folded away by :meth:`select_joints`. For the CMU files this gives the 19 body joints.
        """
        m = self.normalized()
        skel = m.skeleton
        starts = skel.channel_starts
        digit = [False] * skel.n_joints
        for j, p in enumerate(skel.parents):
            digit[j] = p >= 0 and (digit[p] or bool(_DIGIT_PARENT.search(skel.names[p])))
        keep = {0}
        for j in range(1, skel.n_joints):
            ang = m.values[:, starts[j] : starts[j + 1]]
            if not digit[j] and ang.size and np.ptp(ang, axis=0).max() > tol_degrees:
                keep.add(j)
        return [skel.names[j] for j in range(skel.n_joints) if j in keep]


# --------------------------------------------------------------------------------------------- reading


def _tokens(lines: list[str], path: str) -> tuple[list[tuple[str, int]], int]:
    """Hierarchy tokens with 1-based line numbers, and the index of the MOTION line."""
    toks: list[tuple[str, int]] = []
    for i, line in enumerate(lines):
        words = line.replace("{", " { ").replace("}", " } ").split()
        if words and words[0].upper() == "MOTION":
            return toks, i
        toks.extend((w, i + 1) for w in words)
    raise BvhError(f"{path}: no MOTION section (the file ends at line {len(lines)}: truncated?)")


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
            val = float(tok)
        except ValueError:
            raise BvhError(f"{path}: line {line}: expected a number, found {tok!r}") from None
        if not np.isfinite(val):
            raise BvhError(f"{path}: line {line}: offset {tok!r} is not finite")
        return val

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_parents: list[int] = []
    end_offsets: list[list[float]] = []

    def joint(parent: int) -> None:
        name, _line = take()
        take("{")
        take("OFFSET")
        off = [number(), number(), number()]
        me = len(names)
        names.append(name)
        parents.append(parent)
        offsets.append(off)
        chans: tuple[str, ...] = ()
        if pos < len(toks) and toks[pos][0].upper() == "CHANNELS":
            take()
            n_tok, n_line = take()
            if not n_tok.isdigit():
                raise BvhError(f"{path}: line {n_line}: expected a channel count, found {n_tok!r}")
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
                joint(me)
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


def _header_value(line: str, key: str, path: str, line_no: int) -> str:
    head, sep, rest = line.partition(":")
    if not sep or " ".join(head.split()).lower() != key.lower() or not rest.strip():
        raise BvhError(f"{path}: line {line_no}: expected '{key}: <value>', found {line.strip()!r}")
    return rest.strip()


def parse_bvh(text: str, path: str = "<string>") -> Motion:
    """Parse BVH text into a Motion; errors name ``path`` and the line."""
    lines = text.splitlines()
    toks, m_idx = _tokens(lines, path)
    skel = _parse_hierarchy(toks, path)
    rest = [(i, ln) for i, ln in enumerate(lines[m_idx + 1 :], start=m_idx + 2) if ln.strip()]
    if len(rest) < 2:
        raise BvhError(f"{path}: line {m_idx + 1}: MOTION must be followed by 'Frames:' and 'Frame Time:' lines")
    n_text = _header_value(rest[0][1], "Frames", path, rest[0][0])
    if not n_text.isdigit():
        raise BvhError(f"{path}: line {rest[0][0]}: expected a whole number of frames, found {n_text!r}")
    n_frames = int(n_text)
    ft_text = _header_value(rest[1][1], "Frame Time", path, rest[1][0])
    try:
        frame_time = float(ft_text)
    except ValueError:
        raise BvhError(f"{path}: line {rest[1][0]}: expected a frame time in seconds, found {ft_text!r}") from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BvhError(f"{path}: line {rest[1][0]}: the frame time must be positive, found {ft_text!r}")
    n_ch = skel.n_channels
    data = rest[2:]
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
    try:
        values = np.array(flat, dtype=float).reshape(n_frames, n_ch)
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


def _is_float(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _channel_label(skel: Skeleton, c: int) -> str:
    j = int(np.searchsorted(skel.channel_starts, c, side="right") - 1)
    return f"{skel.names[j]} {skel.channels[j][c - skel.channel_starts[j]]}"


def read_bvh(path: str | Path) -> Motion:
    """Read a BVH file. Warns on a non-zero root OFFSET and on position channels below the root."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BvhError(f"{p}: cannot read: {exc.strerror or exc}") from None
    motion = parse_bvh(text, p)
    skel = motion.skeleton
    if np.any(skel.offsets[0] != 0):
        warnings.warn(f"{p}: ROOT OFFSET {skel.offsets[0].tolist()} is not zero; its position channels replace it", stacklevel=2)
    below = [skel.names[j] for j in range(1, skel.n_joints) if any(c in POSITIONS for c in skel.channels[j])]
    if below:
        warnings.warn(f"{p}: position channels below the root ({', '.join(below)}) replace those joints' OFFSETs", stacklevel=2)
    return motion


# --------------------------------------------------------------------------------------------- writing


def format_bvh(motion: Motion, precision: int = 6) -> str:
    """BVH text in mrhmm's layout (DESIGN.md §3), values with ``precision`` decimals."""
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
    """Write ``motion`` to ``path`` atomically in mrhmm's layout."""
    write_text_atomic(path, format_bvh(motion, precision))

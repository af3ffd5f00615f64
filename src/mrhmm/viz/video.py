"""Scenes to files: PNG (one frame or a contact sheet), GIF, or MP4 (h264, yuv420p) through imageio-ffmpeg's ffmpeg."""

from __future__ import annotations

import contextlib
import math
import os
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from .._outputs import IMAGE_MARK, mark_image
from .._progress import counter, progress_bar
from ..catch.factors import CONTACT_PRIMITIVE
from ..errors import MrhmmError
from ..motion.motion import Motion, frame_rate
from .raycast import contact_sheet, iter_frames, render_frames
from .scene import Scene

#: a GIF plays at most this many frames a second: its delays are whole hundredths of a second, and browsers play a
#: delay of 0 or 1 at 10 fps (120 fps was written as 0: a capture at a twelfth of its speed; 30 fps as 3, 11 % fast)
GIF_MAX_FPS = 50


def write_images(images: Iterable[np.ndarray], path: str | Path, fps: float) -> Path:
    """PNG (the first image), GIF or MP4 (h264, yuv420p) at ``fps``, written atomically. ``images``: (N, H, W, 3) or
    images (H, W, 3) one at a time (an MP4 is encoded as they come; a GIF's encoder takes them all at once). A GIF
    keeps every k-th frame for k = ⌈fps / GIF_MAX_FPS⌉, each held for the whole hundredths of a second that keep
    frame j at round(100 j k / fps) (30 fps: 3, 4, 3, 3, 4, 3, …), so that it plays at the motion's speed."""
    import imageio.v2 as imageio

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".png", ".gif", ".mp4"):
        raise MrhmmError(f"{path}: unsupported output; use .mp4, .gif or .png")
    with atomic_path(path) as tmp:
        if ext == ".png":
            imageio.imwrite(tmp, next(iter(images)))
        elif ext == ".gif":  # Pillow itself: imageio's GIF writer flushed again when collected, after a full disk's
            from PIL import Image  # error, and printed a traceback under mrhmm's one line

            step = max(1, math.ceil(fps / GIF_MAX_FPS - 1e-9))  # every step-th frame: a GIF's delays are whole
            frames = [Image.fromarray(np.asarray(img)) for img in list(images)[::step]]  # hundredths of a second
            edges = np.round(np.arange(len(frames) + 1) * 100.0 * step / fps).astype(int)  # each frame's start, 1/100 s
            frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=(10 * np.diff(edges)).tolist(), loop=0)
        else:
            _write_mp4(images, tmp, fps)
        mark_image(tmp)  # mrhmm's own: a later render replaces it without a backup, a figure of yours keeps one
    return path


def _write_mp4(images: Iterable[np.ndarray], tmp: Path, fps: float) -> None:
    """H.264 frames into ``tmp``, checked: ffmpeg that fails to finish the file (a full disk at its trailer) exits
    with an error imageio does not raise, and a file no player opens was renamed over the target as written. An
    encoder that stops part way raised imageio's IOError with ffmpeg's command line and the temporary's name. Either
    is an OSError here, which the atomic write reports as "OUT: cannot write: …" (naming the output, not the
    temporary), its cause the disk's where it is full."""
    import errno
    import shutil
    import subprocess

    import imageio.v2 as imageio
    import imageio_ffmpeg

    def failed(why: str = "") -> OSError:
        with contextlib.suppress(OSError):
            if shutil.disk_usage(tmp.parent).free < 4 * 2**20:
                return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return OSError(errno.EIO, "the video encoder (ffmpeg) could not finish the file" + (f" ({why})" if why else ""))

    try:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=2,
                                ffmpeg_log_level="quiet",
                                output_params=["-metadata", f"comment={IMAGE_MARK.decode()}"]) as w:
            for img in images:
                w.append_data(img)
    except OSError:  # imageio's IOError: ffmpeg gone (its pipe broken)
        raise failed() from None
    # "file:" and the absolute path: ffmpeg reads "2026-12-25T10:30.mp4" as a protocol's name before its colon
    check = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", "file:" + os.path.abspath(tmp), "-map", "0:v:0",
                            "-c", "copy", "-f", "null", "-"], capture_output=True, check=False)  # reads the packets, decodes nothing
    if check.returncode != 0:
        said = check.stderr.decode(errors="replace").strip().splitlines()
        raise failed(said[-1].strip()[:200] if said else "")


def _check_memory(frames: int, size: tuple[int, int], source: str | None) -> None:
    """A GIF's frames are all held before they are encoded (F × H × W × 3 bytes): refused up front, naming what it needs,
    where that is more than 80 % of this machine's memory (108,000 frames at 640x480 need 100 GB: the run went on
    for hours, then the kernel killed it)."""
    need = frames * size[0] * size[1] * 3
    try:
        have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX: no check
        return
    if need > 0.8 * have:
        raise MrhmmError(f"{source or 'motion'}: rendering {frames} frames at {size[0]}x{size[1]} holds {need / 2**30:.1f} GiB "
                         f"of images, more than this machine's {have / 2**30:.1f} GiB allow; render an MP4 (encoded frame by frame), fewer "
                         "frames or a smaller `size`")


def render(scene: Scene, out: str | Path, compare: Motion | None = None, size: tuple[int, int] = (640, 480),
           sheet: int | None = None, view: tuple[float, float, float | None, float] | None = None, progress: bool = False) -> Path:
    """Render a scene to ``out`` (.mp4, .gif, or .png: a contact sheet of ``sheet`` evenly spaced frames, the
    nearest one to the contact frame (the first of ``keep``) moved onto it; or the middle frame)."""
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif", ".png"):
        raise MrhmmError(f"{out}: unsupported output; use .mp4, .gif or .png")
    m = scene.motion
    if m.n_frames == 0:
        raise MrhmmError(f"{m.source or 'motion'}: no frames to render")
    if compare is not None:  # the ghost is drawn frame by frame beside the motion
        if not np.isclose(compare.frame_time, m.frame_time, rtol=1e-4):
            raise MrhmmError(f"`compare` {compare.source or ''}: {frame_rate(compare.frame_time):g} fps, {m.source or 'the motion'} "
                             f"{frame_rate(m.frame_time):g}; the ghost is drawn frame by frame, so give one at the same rate")
        if compare.n_frames != m.n_frames:
            warnings.warn(f"`compare` {compare.source or ''}: {compare.n_frames} frames against {m.source or 'the motion'}'s "
                          f"{m.n_frames}; the ghost is drawn frame by frame"
                          + (", and gone after its last" if compare.n_frames < m.n_frames else ""), stacklevel=2)
    if out.suffix.lower() == ".png":
        n = sheet or 1
        frames = [round(x) for x in np.linspace(0, m.n_frames - 1, n)] if n > 1 else [m.n_frames // 2]
        if n > 1 and scene.labels and CONTACT_PRIMITIVE in scene.labels:  # show the moment of contact in its slot
            contact = scene.labels.index(CONTACT_PRIMITIVE)
            frames[int(np.argmin([abs(f - contact) for f in frames]))] = contact
        imgs = render_frames(m, scene.ball, scene.ball_radius, scene.labels, compare, None, size, frames, view=view)
        return write_images(contact_sheet(imgs)[None], out, frame_rate(m.frame_time))
    if out.suffix.lower() == ".gif":  # Pillow's GIF encoder takes every frame at once
        _check_memory(m.n_frames, size, m.source)
    with progress_bar(m.n_frames, f"rendering {out.name}", "frame", progress) as bar:
        tick = counter(bar)

        def frames() -> Iterator[np.ndarray]:  # to the encoder as they are drawn: an MP4 of any length in a frame's memory
            for k, img in enumerate(iter_frames(m, scene.ball, scene.ball_radius, scene.labels, compare, None, size, view=view)):
                yield img
                tick(k + 1, m.n_frames)

        return write_images(frames(), out, frame_rate(m.frame_time))  # 30 for 0.0333333 s: 1 / it gave the MP4 a time base of 999991

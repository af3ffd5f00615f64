"""Rendering: the camera model, occlusion, a golden image, and video files that decode."""

import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from mrhmm import parse_bvh
from mrhmm.cli import main
from mrhmm.viz.raycast import Camera, Canvas, draw_sphere, render_frames
from mrhmm.viz.scene import Scene
from mrhmm.viz.video import render

GOLDEN = Path(__file__).parent / "golden" / "tiny.png"
TINY = """HIERARCHY
ROOT Hips
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 JOINT LeftLeg
 {
  OFFSET 10 0 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  End Site
  {
   OFFSET 0 -90 0
  }
 }
 JOINT Spine
 {
  OFFSET 0 10 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  JOINT RightArm
  {
   OFFSET -15 50 0
   CHANNELS 3 Zrotation Xrotation Yrotation
   End Site
   {
    OFFSET -50 0 0
   }
  }
 }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0 0 0 0 -30 0 0
0 92 0 0 10 0 5 0 0 0 0 0 -10 0 0
0 94 0 0 20 0 10 0 0 0 0 0 10 0 0
"""


def blank(cam):
    return Canvas(np.zeros((cam.height, cam.width, 3)), np.full((cam.height, cam.width), np.inf))


def test_sphere_lands_where_the_camera_predicts():
    cam = Camera(np.array([0.0, 0.0, 10.0]), np.zeros(3), fov=40.0, width=200, height=150)
    centre = np.array([1.0, 0.5, 0.0])
    (c, r), depth = cam.project(centre)
    # pinhole: focal = (H/2)/tan(fov/2); the camera looks down −Z with +X to the right of the image
    f = 75 / np.tan(np.radians(20))
    assert np.isclose(depth, 10.0) and np.isclose(c, 100 + f * 0.1) and np.isclose(r, 75 - f * 0.05)
    canvas = blank(cam)
    draw_sphere(canvas, cam, cam.rays(), centre, 0.1, np.array([1.0, 0.0, 0.0]))
    hit = np.argwhere(np.isfinite(canvas.depth))
    np.testing.assert_allclose(hit.mean(axis=0), [r - 0.5, c - 0.5], atol=0.6)
    assert np.isclose(canvas.depth[int(r), int(c)], np.linalg.norm(cam.eye - centre) - 0.1, atol=0.01)  # distance along the ray


def test_nearer_sphere_hides_farther_one():
    cam = Camera(np.array([0.0, 0.0, 10.0]), np.zeros(3), width=64, height=48)
    rays = cam.rays()
    for order in ((0, 1), (1, 0)):  # the drawing order must not matter
        canvas = blank(cam)
        spheres = [(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])), (np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 1.0]))]
        for k in order:
            draw_sphere(canvas, cam, rays, spheres[k][0], 0.5, spheres[k][1])
        centre = canvas.colour[24, 32]
        assert centre[2] > 0.5 and centre[0] == 0.0  # blue (the nearer one) wins
        assert np.isclose(canvas.depth[24, 32], 7.0 - 0.5, atol=0.02)


def test_golden_image():
    motion = parse_bvh(TINY)
    img = render_frames(motion, size=(48, 36), frames=[1], captions=False)[0]
    # the reference was written once by this renderer (iio.imwrite(GOLDEN, img)) and checked by eye
    golden = iio.imread(GOLDEN)
    diff = np.abs(img.astype(int) - golden.astype(int))
    assert img.shape == golden.shape and (diff > 2).mean() < 0.01


def test_mp4_gif_and_sheet_decode(tmp_path):
    motion = parse_bvh(TINY)
    ball = np.array([[0.0, 150.0, 60.0], [np.nan] * 3, [0.0, 140.0, 40.0]])
    scene = Scene(motion, ["a", "b", "b"], ball, 8.0)
    mp4 = render(scene, tmp_path / "m.mp4", size=(64, 48))
    frames = np.stack(list(iio.imiter(mp4)))
    assert frames.shape[:3] == (3, 48, 64)
    gif = np.stack(list(iio.imiter(render(scene, tmp_path / "m.gif", size=(64, 48)))))
    assert gif.shape[0] == 3 and gif.shape[1:3] == (48, 64)
    sheet = iio.imread(render(scene, tmp_path / "s.png", size=(40, 50), sheet=3))
    assert sheet.shape[:2] == (50, 3 * 40 + 2 * 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.gif", "m.mp4", "s.png"]  # no temp files left


def test_an_mp4_runs_at_the_files_frame_rate(tmp_path):
    """A Frame Time of 0.0333333 s is 30 fps: the MP4's stream at 30 frames a second on a time base that counts whole
    frames (15360 ticks a second). At 1 / 0.0333333 = 30.00003 fps its time base was 999991 ticks a second."""
    import re
    import subprocess

    import imageio_ffmpeg

    mp4 = render(Scene(parse_bvh(TINY), None, None, None), tmp_path / "m.mp4", size=(64, 48))
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(mp4)], check=False, capture_output=True, text=True)  # "-i" alone exits 1
    stream = next(line for line in probe.stderr.splitlines() if "Video:" in line)
    tbn = float(re.search(r"([\d.]+)(k?) tbn", stream).group(1))  # "15360 tbn", "999991.00 tbn"
    assert " 30 fps" in stream and tbn.is_integer() and tbn % 30 == 0, stream


def test_a_video_the_encoder_could_not_finish_is_refused_and_the_old_one_kept(tmp_path, monkeypatch, capfd):
    """ffmpeg that fails at the file's trailer (a full disk) exits with an error imageio does not raise: the file
    no player opens was renamed over the target and reported written. Now it is checked, refused in one line naming
    the output (the disk's cause where it is full), the old file kept; a GIF's full disk no longer prints imageio's
    traceback beside mrhmm's line."""
    import gc
    import shutil
    from collections import namedtuple

    import imageio.v2 as imageio
    from PIL import Image

    from mrhmm.errors import MrhmmError

    scene = Scene(parse_bvh(TINY), None, None, None)
    out = tmp_path / "m.mp4"
    render(scene, out, size=(64, 48))
    old = out.read_bytes()
    real = imageio.get_writer

    class Truncated:  # the writer as ffmpeg leaves it when its trailer cannot be written
        def __init__(self, tmp, **kw):
            self.tmp, self.w = tmp, real(tmp, **kw)

        def __enter__(self):
            return self.w

        def __exit__(self, *exc):
            self.w.close()
            with open(self.tmp, "r+b") as fh:
                fh.truncate(1000)

    monkeypatch.setattr(imageio, "get_writer", Truncated)
    with pytest.raises(MrhmmError, match=re.escape(f"{out}: cannot write: the video encoder (ffmpeg) could not finish the file")):
        render(scene, out, size=(64, 48))
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**9, 10**9, 0))
    with pytest.raises(MrhmmError, match=re.escape(f"{out}: cannot write: No space left on device")):
        render(scene, out, size=(64, 48))
    assert out.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == ["m.mp4"]

    def full(self, fp, *a, **k):
        with open(fp, "wb") as fh:
            fh.write(b"GIF89a")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Image.Image, "save", full)
    capfd.readouterr()
    with pytest.raises(MrhmmError, match=re.escape(f"{tmp_path / 'm.gif'}: cannot write: No space left on device")):
        render(scene, tmp_path / "m.gif", size=(64, 48))
    gc.collect()
    assert "Traceback" not in capfd.readouterr().err and sorted(p.name for p in tmp_path.iterdir()) == ["m.mp4"]


def test_an_mp4_named_like_a_protocol_is_written(tmp_path, monkeypatch):
    """ffmpeg reads "2026-12-25T10:30.mp4" (letters, digits, '-' before a colon) as a protocol's name: the check of
    the written file, given that name relative, refused a good video ("could not finish the file")."""
    monkeypatch.chdir(tmp_path)
    out = render(Scene(parse_bvh(TINY), None, None, None), "2026-12-25T10:30.mp4", size=(64, 48))
    assert len(list(iio.imiter(tmp_path / out))) == 3


def test_a_gif_plays_at_the_motions_speed(tmp_path):
    """A GIF's delays are whole hundredths of a second: 30 fps as 3, 4, 3, … (its mean 1/30 s; one delay of 3 for
    all played 11 % fast), and 120 fps every 3rd frame at 2 and 3 (a delay of 0, as written before, plays at 10 fps
    in browsers: the motion at a twelfth of its speed). The GIF lasts as long as the frames it keeps."""
    from PIL import Image

    from mrhmm.viz.video import write_images

    rng = np.random.default_rng(0)
    for fps, frames, kept in ((30.0, 31, 31), (120.0, 121, 41), (24.0, 25, 25)):
        images = rng.integers(0, 255, (frames, 8, 8, 3), dtype=np.uint8)  # all different: none merged
        gif = write_images(images, tmp_path / f"m{fps:g}.gif", fps)
        with Image.open(gif) as im:
            delays = []
            for k in range(im.n_frames):
                im.seek(k)
                delays.append(im.info["duration"])
        assert len(delays) == kept and min(delays) >= 20 and all(d % 10 == 0 for d in delays)
        step = -(-frames // kept)  # every step-th frame kept, each for step / fps
        assert sum(delays) == pytest.approx(1000 * kept * step / fps, abs=10)


def test_render_command(tmp_path, capsys):
    bvh = tmp_path / "t.bvh"
    bvh.write_text(TINY)
    assert main(["render", str(bvh), "-o", str(tmp_path / "t.png"), "--sheet", "2", "--size", "40x30"]) == 0
    assert (tmp_path / "t.png").exists()
    assert main(["render", str(bvh), "-o", str(tmp_path / "t.avi")]) == 2
    empty = tmp_path / "empty.bvh"
    empty.write_text(TINY.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.04\n")
    assert main(["render", str(empty), "-o", str(tmp_path / "e.png")]) == 2
    assert "no frames to render" in capsys.readouterr().err
    assert main(["render", str(bvh), "-o", str(tmp_path / "t.png"), "--size", "big"]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err


def test_ball_of_a_corpus_take_from_its_factors(tmp_path):
    from mrhmm.sim import write_corpus
    from mrhmm.viz.scene import load_scene

    d = write_corpus(tmp_path / "c", n_takes=1, seed=3)
    (d / "take01.ball.json").unlink()  # only the factors in takes.csv are left
    scene = load_scene(d / "take01.bvh")
    keep = next(k for k, name in enumerate(scene.labels) if name == "keep")
    from mrhmm import Corpus

    np.testing.assert_allclose(scene.ball[keep], Corpus.load(d).takes[0].factors[:3], atol=1e-9)


def test_a_picture_of_yours_replaced_by_a_render_keeps_a_backup(tmp_path, capsys):
    """Every PNG, GIF and MP4 mrhmm renders carries its mark (a PNG Software text, a GIF comment, an MP4 comment): a
    render over an earlier render replaces it as its own output, a picture of yours (no mark: a figure, another tool's
    render) keeps a backup. Before, yours was replaced without one."""
    import imageio.v2 as iio

    from mrhmm._outputs import marked

    bvh = tmp_path / "t.bvh"
    bvh.write_text(TINY)
    for ext in ("png", "gif", "mp4"):
        out = tmp_path / f"t.{ext}"
        assert main(["render", str(bvh), "-o", str(out), "--size", "40x30"]) == 0
        assert marked(out)
        assert main(["render", str(bvh), "-o", str(out), "--size", "48x36"]) == 0  # its own: no backup
        assert not (tmp_path / f"t.{ext}.bak").exists()
        yours = tmp_path / f"yours.{ext}"
        frames = np.zeros((4, 16, 16, 3), dtype=np.uint8)
        if ext == "png":
            iio.imwrite(yours, frames[0])
        elif ext == "gif":
            iio.mimsave(yours, list(frames), duration=100, loop=0)
        else:
            iio.mimsave(yours, list(frames), fps=10, macro_block_size=1)
        mine = yours.read_bytes()
        assert not marked(yours)
        assert main(["render", str(bvh), "-o", str(yours), "--size", "40x30"]) == 0
        assert (tmp_path / f"yours.{ext}.bak").read_bytes() == mine and marked(yours)
    capsys.readouterr()


def test_only_mrhmms_own_mark_counts(tmp_path):
    """An MP4 whose title merely mentions mrhmm is not mrhmm's (the mark is the comment atom holding exactly 'mrhmm'),
    and a GIF too short to hold a screen descriptor is no mark, not an internal error (the second adversarial pass)."""
    import subprocess

    import imageio_ffmpeg

    from mrhmm._outputs import marked

    mine = tmp_path / "mine.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "lavfi", "-i", "testsrc=size=64x48:rate=5",
                    "-t", "1", "-metadata", "title=my notes on mrhmm", "-pix_fmt", "yuv420p", str(mine)], check=True, timeout=120)
    assert b"mrhmm" in mine.read_bytes() and not marked(mine)
    (tmp_path / "t.gif").write_bytes(b"GIF89a\x01")
    assert not marked(tmp_path / "t.gif")

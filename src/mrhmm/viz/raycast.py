"""Headless ray-casting: spheres (joints, ball) and cylinders (bones) over a floor, seen by a pinhole camera.

Perspective pinhole camera, z-buffer, Lambert shading, a gridded floor with soft blob shadows. Every
primitive is ray-tested only inside its screen-space bounding box, so a 640×480 frame costs a few
milliseconds. ``render_frames`` turns a motion into images (N, H, W, 3); ``viz.video`` writes them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from ..motion.motion import Motion
from ..motion.skeleton import forward_kinematics

LIGHT = np.array([0.4, 0.85, 0.35]) / np.linalg.norm([0.4, 0.85, 0.35])
BACKGROUND = np.array([0.93, 0.94, 0.96])
LEFT, RIGHT, CENTRE = np.array([0.20, 0.45, 0.85]), np.array([0.85, 0.35, 0.25]), np.array([0.55, 0.57, 0.62])
BALL_COLOUR = np.array([0.95, 0.75, 0.10])
GHOST_COLOUR = np.array([0.30, 0.75, 0.40])


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: eye and target (world), vertical field of view (degrees), image size (pixels)."""

    eye: np.ndarray
    target: np.ndarray
    fov: float = 40.0
    width: int = 640
    height: int = 480

    @property
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors; world Y is up."""
        fwd = self.target - self.eye
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right = right / np.linalg.norm(right)
        return right, np.cross(right, fwd), fwd

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.height / np.tan(np.radians(self.fov) / 2)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (..., 2) as (column, row) and depth along the view axis (...)."""
        right, up, fwd = self.basis
        rel = points - self.eye
        depth = rel @ fwd
        safe = np.where(depth > 1e-6, depth, 1e-6)
        col = self.width / 2 + self.focal * (rel @ right) / safe
        row = self.height / 2 - self.focal * (rel @ up) / safe
        return np.stack([col, row], axis=-1), depth

    def rays(self) -> np.ndarray:
        """Unit ray directions (H, W, 3) through pixel centres."""
        right, up, fwd = self.basis
        cols = (np.arange(self.width) + 0.5 - self.width / 2) / self.focal
        rows = (self.height / 2 - np.arange(self.height) - 0.5) / self.focal
        d = fwd + cols[None, :, None] * right + rows[:, None, None] * up
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def auto_camera(points: np.ndarray, width: int = 640, height: int = 480, azimuth: float = 35.0, elevation: float = 12.0,
                distance: float | None = None, fov: float = 40.0) -> Camera:
    """A camera framing all ``points`` (N, 3): azimuth 0 looks at the performer's front (from +Z), degrees."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = (lo + hi) / 2
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1.0)  # points that all coincide (a one-point skeleton): 1 unit
    aspect = width / height
    half = np.radians(fov) / 2
    if distance is None:
        distance = 0.9 * radius / np.sin(min(half, np.arctan(np.tan(half) * aspect)))
    az, el = np.radians(azimuth), np.radians(elevation)
    eye = target + distance * np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    return Camera(eye, target, fov, width, height)


@dataclass
class Canvas:
    """One frame being drawn: colour (H, W, 3) in [0, 1] and depth (H, W)."""

    colour: np.ndarray
    depth: np.ndarray


def _bbox(cam: Camera, centre: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
    """Conservative pixel bounds (r0, r1, c0, c1) of a sphere, or None if it is behind the camera or off screen."""
    (c, r), depth = cam.project(centre)
    if depth <= radius:
        return None
    half = cam.focal * radius / np.sqrt(max(depth**2 - radius**2, 1e-9)) + 1.5
    r0, r1 = max(int(r - half), 0), min(int(r + half) + 1, cam.height)
    c0, c1 = max(int(c - half), 0), min(int(c + half) + 1, cam.width)
    return (r0, r1, c0, c1) if r0 < r1 and c0 < c1 else None


def _shade(normal: np.ndarray, colour: np.ndarray) -> np.ndarray:
    lambert = np.clip(normal @ LIGHT, 0.0, 1.0)
    return colour * (0.35 + 0.65 * lambert[..., None])


def _draw(canvas: Canvas, region: tuple, t: np.ndarray, normal: np.ndarray, colour: np.ndarray, alpha: float) -> None:
    r0, r1, c0, c1 = region
    depth = canvas.depth[r0:r1, c0:c1]
    hit = np.isfinite(t) & (t < depth)
    if not hit.any():
        return
    shaded = _shade(normal, colour)
    if alpha >= 1.0:
        depth[hit] = t[hit]
        canvas.colour[r0:r1, c0:c1][hit] = shaded[hit]
    else:
        col = canvas.colour[r0:r1, c0:c1]
        col[hit] = (1 - alpha) * col[hit] + alpha * shaded[hit]


def draw_sphere(canvas: Canvas, cam: Camera, rays: np.ndarray, centre: np.ndarray, radius: float, colour: np.ndarray,
                alpha: float = 1.0) -> None:
    """Ray–sphere: t = −b − √(b² − c), b = d·(o − p), c = |o − p|² − r²."""
    region = _bbox(cam, centre, radius)
    if region is None:
        return
    r0, r1, c0, c1 = region
    d = rays[r0:r1, c0:c1]
    oc = cam.eye - centre
    b = d @ oc
    disc = b * b - (oc @ oc - radius * radius)
    with np.errstate(invalid="ignore"):
        t = np.where(disc >= 0, -b - np.sqrt(disc), np.inf)
    t = np.where(t > 0, t, np.inf)
    normal = (cam.eye + np.where(np.isfinite(t), t, 0.0)[..., None] * d - centre) / radius
    _draw(canvas, region, t, normal, colour, alpha)


def draw_cylinder(canvas: Canvas, cam: Camera, rays: np.ndarray, p0: np.ndarray, p1: np.ndarray, radius: float,
                  colour: np.ndarray, alpha: float = 1.0) -> None:
    """Ray–finite cylinder about the axis p0→p1 (no caps: joints' spheres cover the ends)."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return
    a = axis / length
    boxes = [b for b in (_bbox(cam, p0, radius), _bbox(cam, p1, radius)) if b is not None]
    if len(boxes) < 2:
        return
    region = (min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes), max(b[3] for b in boxes))
    r0, r1, c0, c1 = region
    d = rays[r0:r1, c0:c1]
    o = cam.eye - p0
    dp = d - (d @ a)[..., None] * a
    op = o - (o @ a) * a
    A = np.einsum("...i,...i->...", dp, dp)
    B = dp @ op
    C = op @ op - radius * radius
    disc = B * B - A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where((disc >= 0) & (A > 1e-12), (-B - np.sqrt(disc)) / A, np.inf)
    s = o @ a + t * (d @ a)
    t = np.where((t > 0) & (s >= 0) & (s <= length), t, np.inf)
    finite = np.isfinite(t)
    p = cam.eye + np.where(finite, t, 0.0)[..., None] * d
    normal = (p - p0 - np.where(finite, s, 0.0)[..., None] * a) / radius
    _draw(canvas, region, t, normal, colour, alpha)


def floor_layer(cam: Camera, rays: np.ndarray, height: float, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour (H, W, 3), depth (H, W) and hit points (H, W, 3) of the floor plane y = height, with grid lines."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (height - cam.eye[1]) / rays[..., 1]
    t = np.where((t > 0) & np.isfinite(t), t, np.inf)
    p = cam.eye + np.where(np.isfinite(t), t, 0.0)[..., None] * rays
    fade = np.exp(-np.linalg.norm(p - cam.target * [1, 0, 1], axis=-1) / (12 * spacing))
    gx = np.abs((p[..., 0] / spacing + 0.5) % 1 - 0.5)
    gz = np.abs((p[..., 2] / spacing + 0.5) % 1 - 0.5)
    line = (np.minimum(gx, gz) < 0.02).astype(float)
    base = np.array([0.80, 0.81, 0.83]) - 0.18 * line[..., None]
    colour = np.where(np.isfinite(t)[..., None], fade[..., None] * base + (1 - fade[..., None]) * BACKGROUND, BACKGROUND)
    return colour, t, p


@dataclass(frozen=True, eq=False)
class Figure:
    """What to draw for one motion: joint positions (F, J, 3), End Sites (F, E, 3), bones, colours, sizes."""

    joints: np.ndarray
    ends: np.ndarray
    bones: list[tuple[int, int]]
    colours: list[np.ndarray]
    radius: float

    @classmethod
    def of(cls, motion: Motion) -> Figure:
        sk = motion.skeleton
        joints, ends, _ = forward_kinematics(sk, motion.values)
        names = list(sk.names) + [f"{sk.names[p]}End" for p in sk.end_parents]
        colours = [LEFT if n.lower().startswith(("left", "l_")) or n.startswith("L") and n[1:2].isupper() else
                   RIGHT if n.lower().startswith(("right", "r_")) or n.startswith("R") and n[1:2].isupper() else CENTRE
                   for n in names]
        J = sk.n_joints
        bones = [(p, j) for j, p in enumerate(sk.parents) if p >= 0] + [(p, J + e) for e, p in enumerate(sk.end_parents)]
        height = max(float(np.ptp(np.concatenate([joints[0], ends[0]])[:, 1])), 1e-6)  # the body's height in frame 0
        return cls(joints, ends, bones, colours, 0.028 * height)

    def points(self, f: int) -> np.ndarray:
        return np.concatenate([self.joints[f], self.ends[f]])


def draw_figure(canvas: Canvas, cam: Camera, rays: np.ndarray, fig: Figure, f: int, alpha: float = 1.0,
                colour: np.ndarray | None = None) -> None:
    """Frame f of a figure: a sphere per joint and End Site, a cylinder per bone (one colour and alpha for a ghost)."""
    pts = fig.points(f)
    n_joints = fig.joints.shape[1]
    for k, p in enumerate(pts):
        r = fig.radius * (1.0 if k < n_joints else 0.7)
        draw_sphere(canvas, cam, rays, p, r, fig.colours[k] if colour is None else colour, alpha)
    for a, b in fig.bones:
        draw_cylinder(canvas, cam, rays, pts[a], pts[b], 0.55 * fig.radius, fig.colours[b] if colour is None else colour, alpha)


def draw_shadows(canvas: Canvas, cam: Camera, floor_p: np.ndarray, floor_t: np.ndarray, points: np.ndarray, sigma: float,
                 floor_y: float) -> None:
    """Soft blob shadows on the floor below ``points`` (N, 3), fading with height."""
    for p in points:
        if not np.all(np.isfinite(p)):
            continue
        h = max(p[1] - floor_y, 0.0)
        s = sigma * (1 + h / (20 * sigma))
        strength = 0.35 * np.exp(-h / (40 * sigma))
        region = _bbox(cam, np.array([p[0], floor_y, p[2]]), 3 * s)
        if region is None:
            continue
        r0, r1, c0, c1 = region
        q = floor_p[r0:r1, c0:c1]
        d2 = (q[..., 0] - p[0]) ** 2 + (q[..., 2] - p[2]) ** 2
        dark = 1 - strength * np.exp(-d2 / (2 * s * s))
        visible = (floor_t[r0:r1, c0:c1] <= canvas.depth[r0:r1, c0:c1]) & np.isfinite(floor_t[r0:r1, c0:c1])
        canvas.colour[r0:r1, c0:c1][visible] *= dark[visible][:, None]


@functools.lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    """The image with ``text`` written in its top-left corner."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((10, 8), text, fill=(30, 30, 40), font=_font(max(12, img.shape[0] // 28)))
    return np.asarray(im)


def render_frames(motion: Motion, ball: np.ndarray | None = None, ball_radius: float | None = None,
                  labels: list[str | None] | None = None, compare: Motion | None = None, camera: Camera | None = None,
                  size: tuple[int, int] = (640, 480), frames: list[int] | None = None, captions: bool = True,
                  progress: Callable[[int, int], None] | None = None, view: tuple[float, float, float | None, float] | None = None,
                  ) -> np.ndarray:
    """Images (N, H, W, 3) uint8 of the given frames (default all): ``iter_frames``' images held together;
    ``progress(done, total)`` after each."""
    frames = list(range(motion.n_frames)) if frames is None else list(frames)
    out = None
    for k, img in enumerate(iter_frames(motion, ball, ball_radius, labels, compare, camera, size, frames, captions, view)):
        if out is None:
            out = np.empty((len(frames),) + img.shape, dtype=np.uint8)
        out[k] = img
        if progress:
            progress(k + 1, len(frames))
    return out if out is not None else np.empty((0, size[1], size[0], 3), dtype=np.uint8)


def iter_frames(motion: Motion, ball: np.ndarray | None = None, ball_radius: float | None = None,
                labels: list[str | None] | None = None, compare: Motion | None = None, camera: Camera | None = None,
                size: tuple[int, int] = (640, 480), frames: list[int] | None = None, captions: bool = True,
                view: tuple[float, float, float | None, float] | None = None) -> Iterator[np.ndarray]:
    """The images (H, W, 3) uint8 of the given frames (default all), one at a time (an encoder takes them as they
    come: a video of any length in one frame's memory): the body, the ball (F, 3; NaN = hidden), a ghost."""
    fig = Figure.of(motion)
    ghost = Figure.of(compare) if compare is not None else None
    n = motion.n_frames
    frames = list(range(n)) if frames is None else frames
    if camera is None:
        body = np.concatenate([fig.joints.reshape(-1, 3), fig.ends.reshape(-1, 3)] + ([ghost.joints.reshape(-1, 3)] if ghost else []))
        if ball is not None:  # the ball where it is near the body (held, or about to be caught)
            near = ball[np.all(np.isfinite(ball), axis=1)]
            lo, hi = body.min(axis=0), body.max(axis=0)
            margin = 0.25 * (hi - lo).max()
            body = np.concatenate([body, near[np.all((near > lo - margin) & (near < hi + margin), axis=1)]])
        az, el, dist, fov = view or (35.0, 12.0, None, 40.0)
        camera = auto_camera(body, size[0], size[1], az, el, dist, fov)
    rays = camera.rays()
    floor_y = float(min(fig.joints[..., 1].min(), fig.ends[..., 1].min() if fig.ends.size else np.inf))
    floor_c, floor_t, floor_p = floor_layer(camera, rays, floor_y, spacing=14 * fig.radius)
    r_ball = ball_radius if ball_radius is not None else 2.2 * fig.radius
    for f in frames:
        canvas = Canvas(floor_c.copy(), floor_t.copy())
        shadow_pts = fig.points(f)
        draw_figure(canvas, camera, rays, fig, f)
        if ball is not None and np.all(np.isfinite(ball[f])):
            shadow_pts = np.concatenate([shadow_pts, ball[f][None]])
            draw_sphere(canvas, camera, rays, ball[f], r_ball, BALL_COLOUR)
        draw_shadows(canvas, camera, floor_p, floor_t, shadow_pts, 1.2 * fig.radius, floor_y)
        if ghost is not None and f < ghost.joints.shape[0]:
            draw_figure(canvas, camera, rays, ghost, f, alpha=0.45, colour=GHOST_COLOUR)
        img = (np.clip(canvas.colour, 0, 1) * 255 + 0.5).astype(np.uint8)
        if captions:
            lab = labels[f] if labels is not None and f < len(labels) and labels[f] else ""
            img = _caption(img, f"frame {f:4d}  {lab}")
        yield img


#: White pixels between a contact sheet's tiles
SHEET_GAP = 4


def contact_sheet(images: np.ndarray, gap: int = SHEET_GAP) -> np.ndarray:
    """Images (N, H, W, 3) side by side in one row, separated by ``gap`` white pixels."""
    n, h, w, _ = images.shape
    sheet = np.full((h, n * w + (n - 1) * gap, 3), 255, dtype=np.uint8)
    for k, img in enumerate(images):
        sheet[:, k * (w + gap) : k * (w + gap) + w] = img
    return sheet

"""A simulated capture session: factors drawn over a realistic catch region, one performance per take, written as a corpus."""

from __future__ import annotations

import contextlib
import csv
import json
import multiprocessing
import os
import re
import warnings
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from .. import _outputs
from .._atomic import recover, staged
from .._cores import cores, interrupts_ignored, local_processes, pool_worker
from ..catch.factors import FACTOR_NAMES, FACTOR_UNITS
from ..errors import MrhmmError, check_whole
from ..io.bvh import format_bvh
from ..io.corpus import format_takes_csv
from ..io.labels import format_lab
from .performer import BALL_RADIUS, GRAVITY, Performance, Style, perform, phase_frames

#: The catch region (cm, in the performer's frame: X to their left, Y up, Z in front) and ball speeds (cm/s, as the
#: performer takes them; the corpus's factors give the velocity in m/s).
REGION = {"catch_x": (-50.0, 50.0), "catch_y": (70.0, 180.0), "catch_z": (30.0, 65.0), "speed": (300.0, 1200.0)}
#: Frame rates the simulated session supports (below 5 fps the phases no longer fit whole frames).
MIN_FPS, MAX_FPS = 5.0, 240.0
#: Where the thrower releases the ball: lateral and height ranges (cm); the distance follows from the speed.
THROWER = {"x": (-80.0, 80.0), "y": (130.0, 190.0)}


def flight_time(speed: float, style: Style, fps: float) -> float:
    """Seconds from the thrower's release to contact for a take of this style (the performer reacts after ``style.reaction``)."""
    n = phase_frames(speed, style, fps)
    t_r = n[0] / fps
    return sum(n[:3]) / fps - t_r * style.wait / (style.wait + style.reaction)


def draw_ball(rng: np.random.Generator, style: Style, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """A catch position and a velocity consistent with a throw from a plausible thrower position.

    With flight time T, arrival velocity v = (p − q)/T + ½ g T for a thrower at q: q's lateral position
    and height are drawn, and its distance is solved so that |v| is the drawn speed.
    """
    while True:
        p = np.array([rng.uniform(*REGION[k]) for k in ("catch_x", "catch_y", "catch_z")])
        speed = rng.uniform(*REGION["speed"])
        t = flight_time(speed, style, fps)
        q_x, q_y = rng.uniform(*THROWER["x"]), rng.uniform(*THROWER["y"])
        v_xy = np.array([(p[0] - q_x) / t, (p[1] - q_y) / t + 0.5 * GRAVITY[1] * t])
        rest = speed**2 - float(v_xy @ v_xy)
        if rest > (0.5 * speed) ** 2:
            return p, np.array([v_xy[0], v_xy[1], -np.sqrt(rest)])


#: The most takes one session simulates (a 10⁶-frame corpus is about 9,200 takes at 30 fps).
MAX_TAKES = 100_000


def _check(n_takes: int, seed: int, fps: float, workers: int = 1) -> None:
    check_whole(n_takes, "takes", 1, MAX_TAKES)
    check_whole(seed, "seed", 0)
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise MrhmmError(f"`fps` must be from {MIN_FPS:g} to {MAX_FPS:g} frames per second, got {fps}")
    check_whole(workers, "workers", 1)


def _candidates(rng: np.random.Generator, count: int, fps: float) -> list[tuple[np.ndarray, np.ndarray, Style]]:
    """The next ``count`` (catch, velocity, style) draws from ``rng``, in the order the session makes them."""
    out = []
    for _ in range(count):
        style = Style.random(rng)
        p, v = draw_ball(rng, style, fps)
        out.append((p, v, style))
    return out


def corpus_factors(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """The simulated corpus's factors (6,) in its declared units FACTOR_UNITS (cm, m/s) from a ball in cm and cm/s."""
    return np.concatenate([np.asarray(position, dtype=float), np.asarray(velocity, dtype=float) / 100.0])


def _perform(args: tuple[np.ndarray, np.ndarray, Style, float]) -> Performance:
    p, v, style, fps = args
    return perform(p, v, style, fps)


def performances(n_takes: int, seed: int, fps: float = 30.0, workers: int = 1) -> Iterator[Performance]:
    """The session's performances one at a time, in order, each take's source its name; with ``workers`` > 1 the
    takes are performed in that many processes. Candidates are drawn from one generator in order and the first
    ``n_takes`` the performer reached are kept, so the takes are the same whatever ``workers`` is."""
    _check(n_takes, seed, fps, workers)
    # more processes than cores are warned about (quoting the number asked for) only where that many would run
    workers = min(local_processes(workers), n_takes) if min(workers, n_takes) > cores() else min(workers, n_takes)
    rng = np.random.default_rng(seed)
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=pool_worker,
                               initargs=(os.getpid(), __name__)) if workers > 1 else None  # this module: what _perform needs
    done = 0
    try:
        while done < n_takes:
            need = n_takes - done
            batch = _candidates(rng, need + need // 20 + 2 if pool else 1, fps)  # a few spare for balls not reached
            jobs = [(p, v, style, fps) for p, v, style in batch]
            if pool:  # the first map starts the workers (one a submit): they are spawned ignoring Ctrl-C (``_cores``)
                with interrupts_ignored() if not done else contextlib.nullcontext():
                    results = pool.map(_perform, jobs, chunksize=max(1, len(jobs) // (8 * workers)))
            else:
                results = map(_perform, jobs)
            for perf in results:
                if perf.reached and done < n_takes:
                    done += 1
                    yield replace(perf, motion=replace(perf.motion, source=f"take{done:02d}"))
    except BaseException:  # a Ctrl-C, an error, the consumer gone: the work in the workers is not wanted
        if pool:  # stopped at once (a shutdown waits for the chunks they are on and have queued: 7–19 s)
            for proc in set(multiprocessing.active_children()) - before:
                with contextlib.suppress(OSError, ValueError):
                    proc.kill()
        raise
    finally:
        if pool:
            pool.shutdown(cancel_futures=True)


def simulate_takes(n_takes: int, seed: int, fps: float = 30.0, workers: int = 1) -> list[Performance]:
    """``n_takes`` performances with random styles; balls the performer could not reach exactly are drawn again."""
    return list(performances(n_takes, seed, fps, workers))


def ground_truth(factors: np.ndarray | Mapping[str, float], frames: int | None = None, fps: float = 30.0) -> Performance:
    """The mean performer's noise-free catch for factors [catch_x, catch_y, catch_z (cm), vel_x, vel_y, vel_z (m/s)],
    given in that order or as a mapping by those names (every one of them)."""
    if isinstance(factors, Mapping):
        missing = [n for n in FACTOR_NAMES if n not in factors]
        unknown = [n for n in factors if n not in FACTOR_NAMES]
        if missing or unknown:
            raise MrhmmError(f"ground truth needs the 6 factors {', '.join(FACTOR_NAMES)}; "
                             + (f"missing {', '.join(missing)}" if missing else f"unknown {', '.join(map(str, unknown))}"))
        factors = [factors[n] for n in FACTOR_NAMES]
    f = np.asarray(factors, dtype=float)
    if f.shape != (6,):
        raise MrhmmError(f"ground truth needs the 6 factors {', '.join(FACTOR_NAMES)}; got {f.shape[0] if f.ndim == 1 else f.shape} values")
    return perform(f[:3], f[3:] * 100.0, Style(), fps, frames)


def ball_json(perf: Performance) -> str:
    """A take's ``NAME.ball.json``: the ball's radius, contact and release frames and its centre per frame (mm-rounded)."""
    return json.dumps({"radius": BALL_RADIUS, "contact_frame": perf.contact_frame, "release_frame": perf.release_frame,
                       "positions": np.round(perf.ball, 3).tolist()})


def write_corpus(out_dir: str | Path, n_takes: int = 14, seed: int = 0, fps: float = 30.0, workers: int = 1,
                 progress: Callable[[int, int], None] | None = None) -> Path:
    """Write a complete corpus (BVH, .lab, takes.csv, corpus.toml, ball.json per take) to ``out_dir``, all or nothing.

    A corpus that ``mrhmm synth`` wrote before is replaced as an earlier output (its takes beyond the new count are
    left, with a warning naming them); any other corpus there is
    protected by the output rule (``mrhmm._outputs``). ``workers`` > 1 performs the takes in that many processes
    (the corpus is the same); ``progress(done, n_takes)`` is called after every take. Each take is written to its
    temporary files as it is performed, so memory does not grow with the number of takes.
    """
    _check(n_takes, seed, fps, workers)
    out = Path(out_dir)
    if out.is_dir():
        recover(out)  # a run killed there (kill -9) left its temporaries: a folder of them alone is no corpus to protect
    if out.exists() and any(out.iterdir()) and not (out / "takes.csv").is_file():
        raise MrhmmError(f"{out}: exists and is not a corpus folder; refusing to write into it")
    names = [f"take{k:02d}" for k in range(1, n_takes + 1)]
    targets = [out / f"{n}{ext}" for n in names for ext in (".bvh", ".lab", ".ball.json")] + [out / "takes.csv", out / "corpus.toml"]
    ours = _synthetic(out)
    earlier = _earlier_takes(out) if ours else []
    created = not os.path.lexists(out)
    try:
        _write(out, names, targets, ours, n_takes, seed, fps, workers, progress)
    except BaseException:
        with contextlib.suppress(OSError):  # an interrupted or failed run into a new folder leaves no empty folder
            if created and out.is_dir() and not any(out.iterdir()):
                out.rmdir()
        raise
    new = set(targets)
    left = sorted({p.name.split(".")[0] for p in earlier if p not in new})
    if left:  # kept, not removed: a run killed after its commit could not finish a removal, and they may be yours now
        which = f"take {left[0]} is" if len(left) == 1 else f"{len(left)} takes ({left[0]} … {left[-1]}) are"
        warnings.warn(f"{out}: the earlier corpus's {which} left in the folder, listed nowhere in the new one of {n_takes}; "
                      "delete their .bvh, .lab and .ball.json files if you do not need them", stacklevel=2)
    return out


def _earlier_takes(out: Path) -> list[Path]:
    """The take files of the corpus ``mrhmm synth`` wrote in ``out`` before, as its takes.csv lists them: only
    synth's own names (``takeNN.bvh``, ``.lab``, ``.ball.json``, and the ``takeNN.aligned.lab`` that ``align --apply``
    writes beside a ``.lab`` there), regular files."""
    try:
        with open(out / "takes.csv", encoding="utf-8", newline="") as fh:
            rows = list(csv.reader(fh))[1:]
    except (OSError, UnicodeDecodeError, csv.Error):
        return []
    files = []
    for row in rows:
        if row and re.fullmatch(r"take\d+", row[0]) and row[1:2] == [f"{row[0]}.bvh"] and \
                row[2:3] in ([f"{row[0]}.lab"], [f"{row[0]}.aligned.lab"]):
            files += [out / f"{row[0]}{ext}" for ext in (".bvh", ".lab", ".aligned.lab", ".ball.json")]
    return [p for p in files if p.is_file() and not p.is_symlink()]


def _write(out: Path, names: list[str], targets: list[Path], ours: bool, n_takes: int, seed: int, fps: float, workers: int,
           progress: Callable[[int, int], None] | None) -> Path:
    """``write_corpus``'s writing, once its checks have passed."""
    with _outputs.updating(out, backup=False) if ours else contextlib.nullcontext(), staged(targets) as tmps:
        tmp = dict(zip(targets, tmps))

        def put(path: Path, text: str) -> None:
            with open(tmp[path], "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)

        rows = []
        frames = 0
        for k, perf in enumerate(performances(n_takes, seed, fps, workers), start=1):
            name = names[k - 1]
            put(out / f"{name}.bvh", format_bvh(perf.motion))
            put(out / f"{name}.lab", format_lab(list(perf.segments), perf.motion.frame_time))
            put(out / f"{name}.ball.json", ball_json(perf))
            rows.append((name, f"{name}.bvh", f"{name}.lab", corpus_factors(perf.catch_position, perf.catch_velocity).tolist()))
            frames += perf.motion.n_frames
            if progress:
                progress(k, n_takes)
        put(out / "takes.csv", format_takes_csv(rows, list(FACTOR_NAMES)))
        f = np.array([r[3] for r in rows])
        ranges = "\n".join(f"{n} = [{f[:, k].min():.4g}, {f[:, k].max():.4g}]" for k, n in enumerate(FACTOR_NAMES))
        units = "\n".join(f'{n} = "{u}"' for n, u in zip(FACTOR_NAMES, FACTOR_UNITS))
        region = "\n".join(f"{k} = [{lo / 100 if k == 'speed' else lo:g}, {hi / 100 if k == 'speed' else hi:g}]"
                           for k, (lo, hi) in REGION.items())  # in the factors' units: speed in m/s
        put(out / "corpus.toml", f'''# A simulated capture session written by `mrhmm synth`.
generator = "mrhmm.synth"
seed = {seed}
takes = {n_takes}
frames = {frames}
fps = {fps:g}
units = "cm"
up_axis = "Y"
forward_axis = "Z"
ball_radius_cm = {BALL_RADIUS:g}
factors = "catch position (ball centre at the contact frame, the first frame of keep) and ball velocity there"

[factor_units]
{units}

[region]  # where the balls were drawn from: the catch point in cm, the speed in m/s (as vel_x, vel_y, vel_z)
{region}

[factor_ranges]
{ranges}

[mean_style]
{chr(10).join(f"{k} = {v!r}" for k, v in asdict(Style()).items())}
''')
    return out


def _synthetic(folder: Path) -> bool:
    """Whether ``folder`` holds a corpus that ``mrhmm synth`` wrote (its corpus.toml says so)."""
    import tomllib

    try:
        return tomllib.loads((folder / "corpus.toml").read_text(encoding="utf-8")).get("generator") == "mrhmm.synth"
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False

"""The ``mrhmm`` command: a thin layer over the Python API. Errors print one line and exit with status 2.

This module imports only the standard library and mrhmm's light modules (not numpy, nor a stage of the pipeline:
the body's kernels are numba's ~0.5 s); each command imports what it needs inside ``main``, where a Ctrl-C is
"mrhmm: interrupted". So ``--version`` and ``--help`` import no more, and ``python -m mrhmm.cli``, which runs this
module after the package's import and outside its guard, has no heavy import here to be interrupted in.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from ._atomic import recover, write_files
from ._interrupts import interrupted
from ._outputs import GENERATION_JSON, METRICS_JSON, check_folder, kind_of_file, writing
from ._outputs import check as check_outputs
from .errors import MrhmmError, os_reason
from .io.numbers import decimal, number, whole, whole_number
from .units import cm_per, length_text, with_unit


def _segments_text(segments) -> str:
    """Primitives with their frame ranges, e.g. 'stay[0-13] prep[14-21]'."""
    return " ".join(f"{s.name}[{s.start}-{s.end - 1}]" for s in segments)


def _info(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if path.is_dir():
        from .io.corpus import Corpus

        print(Corpus.load(path).describe())
    elif path.suffix.lower() == ".npz" or kind_of_file(path) in ("model", "ZIP"):  # by its name, or its bytes (-o model)
        from .model.model import Model

        print(Model.load(path).describe())
    elif path.is_file():
        from .io.bvh import read_bvh

        with warnings.catch_warnings(record=True) as caught:
            _every_warning()
            motion = read_bvh(path)
        print(motion.describe())
        from .catch.hands import missing_joints_note
        from .motion.orient import body_span, orientation_warnings, size_warnings

        layout = motion.normalized()  # what mrhmm cannot take is said after the description, as the one-line error
        if motion.has_values and motion.n_frames:
            x, y, z = body_span(layout)
            print(f"extent       X {x:.4g}, Y {y:.4g}, Z {z:.4g} (file units; the body's median span over its frames)")
        turned = orientation_warnings(layout)  # as import says them, a unit's too (for import's default --unit-cm 1)
        sized = size_warnings([layout], 1.0) if motion.has_values and motion.n_frames and not turned else []
        notes = [*turned, *sized, missing_joints_note(motion.skeleton)]
        for w in [str(w.message) for w in caught] + [flag_text(n) for n in notes if n]:
            print(f"warning      {w}")
    else:
        raise MrhmmError(f"{path}: no such file or folder")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from ._progress import counter, progress_bar
    from .sim import write_corpus

    with progress_bar(args.takes, "synth", "take") as bar:
        out = write_corpus(args.out_dir, args.takes, args.seed, args.fps, workers=args.workers, progress=counter(bar))
    from .io.corpus import Corpus

    print(Corpus.load(out, motions=False).describe())
    return 0


class _EmBar:
    """EM progress on a tqdm bar: iteration, log-likelihood and its gain."""

    def __init__(self, total: int, desc: str, enabled: bool, after=None):
        from ._progress import progress_bar

        self.total, self.enabled, self.after = total, enabled, after
        self.bar = None if after is not None else progress_bar(total, desc, "iter", enabled)
        self.desc = desc
        self.last: float | None = None

    def __call__(self, it: int, ll: float) -> None:
        if self.bar is None:  # the bar before this one (the features) is done: close it, then draw this one
            from ._progress import progress_bar

            self.after.close()
            self.bar = progress_bar(self.total, self.desc, "iter", self.enabled)
        gain = f" ({ll - self.last:+.1f})" if self.last is not None else ""
        self.last = ll
        self.bar.set_postfix_str(f"log-likelihood {ll:.1f}{gain}", refresh=False)
        self.bar.update(it - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextlib.contextmanager
def _client(args: argparse.Namespace):
    """The Dask client of --workers N / --scheduler ADDRESS (or $DASK_SCHEDULER_ADDRESS), else None (in-process)."""
    workers, scheduler = getattr(args, "workers", None), getattr(args, "scheduler", None)
    if workers is not None and workers < 1:
        raise MrhmmError(f"--workers must be at least 1, got {workers}")
    if workers and scheduler:
        raise MrhmmError("give --workers N (a local cluster) or --scheduler ADDRESS (an existing one), not both")
    if scheduler is not None and not scheduler.strip():
        raise MrhmmError("--scheduler: an empty address; expected tcp://HOST:PORT")
    if not (workers or scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")):
        yield None
        return
    from .model.distributed import cluster

    with cluster(workers, scheduler) as client:
        yield client


def _joint_names(corpus, joints: str | None) -> tuple[str, ...] | None:
    """--joints: 'moving' (the joints that move in any take) or a comma-separated list ('' names none)."""
    if joints is None:
        return None
    names = corpus.moving_joints() if joints == "moving" else [j.strip() for j in joints.split(",") if j.strip()]
    if not names:
        raise MrhmmError(f"--joints {joints!r} names no joints; give 'moving' or a comma-separated list")
    return tuple(names)


def _states(text: str) -> int | None:
    """--states: a whole number, or 'auto' (None: chosen per primitive by leave-one-take-out)."""
    if text.strip().lower() == "auto":
        return None
    try:
        return whole(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number or 'auto', got {text!r}") from None


def _every_warning() -> None:
    """Inside a recording ``catch_warnings``: every warning, each time, except Python's ResourceWarning, which it
    ignores by default (a Ctrl-C while numba read a kernel's source left "unclosed file …/mlpg.py" among the command's
    warnings: the cold-compile interrupt test saw it in about one run in six)."""
    warnings.simplefilter("always")
    warnings.simplefilter("ignore", ResourceWarning)


@contextlib.contextmanager
def _said(caught: list):
    """On leaving (an error too: a corrupt entry recomputed before it is still news), the warnings ``caught`` so far,
    each once (the baseline repeats the model's), as one line each."""
    try:
        yield
    finally:
        for text in dict.fromkeys(str(w.message) for w in caught):
            print(f"mrhmm: warning: {flag_text(text)}", file=sys.stderr)


def _train(args: argparse.Namespace) -> int:
    from ._progress import LazyBar, counter
    from .io.corpus import Corpus
    from .model.train import TrainConfig, train

    check_outputs([args.output], ["model"])
    corpus = Corpus.load(args.corpus, motions=False)
    cfg = TrainConfig(
        n_states=args.states, iterations=args.iterations, tol=args.tol, ridge=args.ridge, var_floor=args.var_floor,
        regression=not args.no_regression, update_variances=not args.no_variances, update_transitions=not args.no_transitions,
        duration_regression=not args.no_duration_regression, mode=args.mode, representation=args.representation,
        kmeans=args.kmeans, basis=args.basis, ridge_nonlinear=args.ridge_nonlinear, rbf_width=args.rbf_width,
    )
    opts = {"feature_store": args.feature_store, "joints": _joint_names(corpus, args.joints), "chunk_frames": args.chunk_frames,
            "threads": args.threads}
    show = not args.quiet
    with _client(args) as client, warnings.catch_warnings(record=True) as caught, _said(caught):
        _every_warning()
        if client is not None and args.threads is not None:
            warnings.warn("--threads is for training in-process: on a cluster each worker runs one thread")
        with LazyBar(len(corpus.takes), "features", "take", show) as bar:
            em = _EmBar(args.iterations, "EM", show, after=bar)
            try:
                # no report callback: the model's summary printed below carries the selection's table
                model = train(corpus, cfg, progress=em, client=client, feature_progress=counter(bar), **opts)
            finally:
                em.close()
        if model.regression and not args.no_baseline:
            from dataclasses import replace

            em = _EmBar(args.iterations, "EM (plain-HMM baseline)", show)
            try:
                model = replace(model, baseline=train(corpus, cfg.plain(model.counts), progress=em, client=client, **opts))
            finally:
                em.close()
    model.save(args.output)
    print(model.describe())
    print(f"wrote {args.output}")
    return 0


def _prepare_corpus(corpus, args: argparse.Namespace):
    """Reduce every take to the joints of --joints ('moving' or a list)."""
    names = _joint_names(corpus, getattr(args, "joints", None))
    return corpus.map_motions(lambda m: m.select_joints(list(names))) if names else corpus


def _parse_factors(args: argparse.Namespace) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in args.factor or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise MrhmmError(f"--factor {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = decimal(value)
        except ValueError:
            raise MrhmmError(f"--factor {item!r}: {value!r} is not a number") from None
    from .catch.factors import FACTOR_NAMES

    for flag, values, names in (("--position", args.position, FACTOR_NAMES[:3]), ("--velocity", args.velocity, FACTOR_NAMES[3:])):
        if not values:
            continue
        both = [n for n in names if n in out]
        if both:  # which one wins would be a guess
            raise MrhmmError(f"{flag} and --factor {both[0]}=… both give {both[0]}: give one")
        bad = next((v for v in values if not math.isfinite(v)), None)
        if bad is not None:
            raise MrhmmError(f"{flag} {' '.join(f'{v:g}' for v in values)}: {bad:g} is not a finite number")
        out.update(zip(names, values))
    return out


def _parse_pins(items: list[str] | None, model) -> list:
    """--pin JOINT@FRAME=X,Y,Z (JOINT may be 'LeftHand:end', the End Site below it) as PointConstraints."""
    from .errors import BvhError
    from .generation.constrained import pin, point_row

    out = []
    for item in items or []:
        point, at, rest = item.partition("@")
        frame, eq, xyz = rest.partition("=")
        try:
            f = whole(frame)
            target = [decimal(v) for v in xyz.split(",")]
        except ValueError:
            f, target = -1, []
        if not at or not eq or f < 0 or len(target) != 3:
            raise MrhmmError(f"--pin {item!r}: expected JOINT@FRAME=X,Y,Z (FRAME a frame number from 0, X,Y,Z in the model's length unit)")
        try:
            point_row(model.representation.skeleton, point.strip())
        except BvhError as exc:
            raise MrhmmError(f"--pin {item!r}: {exc}") from None
        out.append(pin(point.strip(), f, target))
    return out


GENERATE_BAR_DELAY = 1.0  # seconds of constrained solve before `generate` draws its bar (a quick catch stays quiet)
PHASES = {"solve": "constrained generation", "reach": "out of reach: searching for the nearest motion"}  # the bar's text


def _generate(args: argparse.Namespace) -> int:
    if args.batch:
        return _generate_batch(args)
    from .catch.generate import generate_catch
    from .catch.hands import contact_distances
    from .generation.generate import output_paths, write_generation
    from .model.model import Model

    check_outputs(list(output_paths(args.output)), roles=GENERATION_ROLES)  # before any work: a wrong name, an input
    model = Model.load(args.model)
    pins = _parse_pins(args.pin, model)
    factors = _parse_factors(args)
    from ._progress import progress_bar

    # a catch out of reach takes seconds (the nearest reachable motion is searched for): a bar once the constrained
    # solve has run GENERATE_BAR_DELAY seconds (made at its first iteration, so the delay counts from there)
    bar, shown = None, None  # the bar, made at the first step, and the phase it shows

    def step(phase: str) -> None:
        nonlocal bar, shown
        if bar is None:
            bar = progress_bar(None, PHASES[phase], " step", delay=GENERATE_BAR_DELAY)
        elif phase != shown:
            bar.set_description_str(PHASES[phase], refresh=False)
        shown = phase
        bar.update()

    try:
        gen = generate_catch(model, factors, args.frames, args.sequence, args.allow_extrapolation,
                             constraints=not args.no_constraints, pins=pins, progress=step)
    finally:
        if bar is not None:
            bar.close()
    if args.contact_ik:
        print(DEPRECATED_CONTACT_IK, file=sys.stderr)
    for w in gen.warnings:
        print(f"mrhmm: warning: {flag_text(w)}", file=sys.stderr)
    paths = write_generation(gen, args.output)
    print(f"generated {gen.motion.n_frames} frames: {_segments_text(gen.segments)}")
    print("factors   " + (", ".join(f"{k}={with_unit(f'{v:.4g}', gen.factor_units.get(k, ''))}" for k, v in gen.factors.items())
                            or "(none: the model has no factors)"))
    distances = contact_distances(model, gen)
    if distances is not None:
        done, free = distances
        print(f"contact   hands {done:.2f} cm from the ball at frame {gen.contact_frame}"
              + (f" (unconstrained MLPG: {free:.2f} cm)" if free is not None else ""))
    if gen.constraints:
        print(f"constraints {len(gen.constraints)}, largest remaining distance "
              f"{length_text(float(gen.remaining.max()), gen.length_unit_cm, 2)}")
    print("wrote     " + " ".join(str(p) for p in paths))
    return 0


DEPRECATED_CONTACT_IK = ("mrhmm: warning: --contact-ik is deprecated and does nothing: the hands meet the ball by default "
                         "(constrained generation; --no-constraints turns it off)")

#: What OUT.bvh, OUT.lab and OUT.json are (the JSON a generation's: an evaluation's metrics.json is not replaced by one)
GENERATION_ROLES = (None, None, GENERATION_JSON)

#: A batch's warnings printed for at most this many rows (each row's are in its OUT.json)
BATCH_WARNED_ROWS = 5


def _generate_batch(args: argparse.Namespace) -> int:
    """`generate MODEL --batch T.csv -o DIR`: a motion a row, DIR/NAME.bvh + .lab + .json each written as it is made."""
    from ._progress import progress_bar
    from .catch.generate import generate_catch
    from .catch.hands import contact_distances
    from .generation.batch import check_rows, read_factor_table
    from .generation.generate import output_paths, write_generation
    from .model.model import Model

    if args.factor or args.position or args.velocity:
        raise MrhmmError("--batch gives the factors in its columns; --factor, --position and --velocity are for one motion")
    if args.contact_ik:
        print(DEPRECATED_CONTACT_IK, file=sys.stderr)
    out = Path(args.output)
    if out.suffix.lower() == ".bvh":
        raise MrhmmError(f"-o {args.output}: with --batch, -o is a folder for the motions (NAME.bvh, NAME.lab, NAME.json)")
    if out.exists() and not out.is_dir():
        raise MrhmmError(f"-o {args.output}: is a file; with --batch, -o is a folder")
    model = Model.load(args.model)
    rows = read_factor_table(args.batch, model.factor_names)
    check_outputs([p for r in rows for p in output_paths(out / f"{r.name}.bvh")], roles=GENERATION_ROLES * len(rows))
    pins = _parse_pins(args.pin, model)
    check_rows(model, rows, args.allow_extrapolation, args.frames, args.sequence, tuple(p.frame for p in pins))
    contacts, warned = [], 0
    from ._atomic import recovered

    with progress_bar(len(rows), f"generating into {out}", "motion") as bar, recovered(out):
        for row in rows:
            try:
                gen = generate_catch(model, row.factors, args.frames, args.sequence, args.allow_extrapolation,
                                     constraints=not args.no_constraints, pins=pins)
            except MrhmmError as exc:  # what the checks above could not see: said of its row
                raise MrhmmError(f"{row.where} ({row.name}): {exc} ({bar.n} motions before it written)") from None
            write_generation(gen, out / f"{row.name}.bvh")  # each motion's three files all or nothing
            if gen.warnings:
                warned += 1
                if warned <= BATCH_WARNED_ROWS:
                    for w in gen.warnings:
                        bar.write(f"mrhmm: warning: {row.name}: {flag_text(w)}", file=sys.stderr)
            contacts.append(contact_distances(model, gen))
            bar.update()
    if warned > BATCH_WARNED_ROWS:
        print(f"mrhmm: warning: {warned - BATCH_WARNED_ROWS} more motions have warnings (each in its NAME.json)", file=sys.stderr)
    print(f"generated {len(rows)} motion{'s' if len(rows) != 1 else ''} into {out} (NAME.bvh, NAME.lab, NAME.json each)")
    if contacts and all(c is not None for c in contacts):
        import numpy as np

        done = np.array([c[0] for c in contacts])
        free = np.array([c[1] for c in contacts if c[1] is not None])
        print(f"contact   hands to ball median {np.median(done):.2f} cm, largest {done.max():.2f}"
              + (f" (unconstrained MLPG: median {np.median(free):.2f}, largest {free.max():.2f})" if len(free) else ""))
    return 0


def _render(args: argparse.Namespace) -> int:
    from .io.bvh import read_bvh
    from .viz.scene import load_scene
    from .viz.video import render

    try:
        w, h = (whole(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise MrhmmError(f"--size {args.size!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if w < 16 or h < 16 or w > 4096 or h > 4096:
        raise MrhmmError(f"--size {args.size!r}: width and height must be 16 to 4096 pixels")
    if args.sheet is not None and not 1 <= args.sheet <= MAX_SHEET:
        raise MrhmmError(f"--sheet must be from 1 to {MAX_SHEET} frames, got {args.sheet}")
    from .viz.raycast import SHEET_GAP

    width = None if args.sheet is None else args.sheet * w + (args.sheet - 1) * SHEET_GAP  # the tiles and the gaps between
    if width is not None and width > MAX_SHEET_WIDTH:
        raise MrhmmError(f"--sheet {args.sheet} tiles of {w} pixels make a {width}-pixel-wide sheet; "
                         f"at most {MAX_SHEET_WIDTH} (use fewer tiles or a smaller --size)")
    if args.sheet is not None and Path(args.output).suffix.lower() != ".png":
        raise MrhmmError("--sheet makes a PNG contact sheet; give an output ending in .png")
    view = _camera(args.camera) if args.camera else None
    check_outputs([args.output])
    scene = load_scene(args.motion, args.ball)
    other = read_bvh(args.compare) if args.compare else None
    if other is not None:  # a ghost in another length unit (a cm corpus beside a CMU model's motion) drawn in the motion's
        import numpy as np

        from .viz.scene import length_unit_of, scaled

        mine, theirs = length_unit_of(args.motion), length_unit_of(args.compare)
        if mine is not None and theirs is not None and not np.isclose(mine, theirs, rtol=1e-6):
            other = scaled(other, theirs / mine)
            warnings.warn(f"--compare {args.compare} is in units of {theirs:g} cm, {args.motion} in {mine:g} cm: the ghost is "
                          f"drawn scaled by {theirs / mine:.4g} to match", stacklevel=1)
    out = render(scene, args.output, compare=other, size=(w, h), sheet=args.sheet, view=view, progress=True)
    print(f"wrote {out}")
    return 0


MAX_SHEET = 64
MAX_SHEET_WIDTH = 16384


def _camera(text: str) -> tuple[float, float, float | None, float]:
    """--camera azimuth,elevation,distance,fov: finite degrees, elevation within ±90, a positive distance or
    'auto', a field of view between 1 and 170 degrees."""
    usage = f"--camera {text!r}: expected azimuth,elevation,distance,fov (distance may be 'auto')"
    parts = [x.strip() for x in text.split(",")]
    if len(parts) != 4:
        raise MrhmmError(usage)
    try:
        az, el, dist, fov = (decimal(x) if x not in ("", "auto") else None for x in parts)
    except ValueError:
        raise MrhmmError(usage) from None
    az = 35.0 if az is None else az
    el = 12.0 if el is None else el
    fov = 40.0 if fov is None else fov
    if not all(math.isfinite(v) for v in (az, el, fov) + (() if dist is None else (dist,))):
        raise MrhmmError(f"--camera {text!r}: every value must be a finite number")
    if not -90 <= el <= 90:
        raise MrhmmError(f"--camera {text!r}: elevation must be from -90 to 90 degrees, got {el:g}")
    if dist is not None and not 0 < dist <= 1e6:
        raise MrhmmError(f"--camera {text!r}: distance must be positive (up to 1e6 scene units) or 'auto', got {dist:g}")
    if not 1 <= fov <= 170:
        raise MrhmmError(f"--camera {text!r}: the field of view must be from 1 to 170 degrees, got {fov:g}")
    return az, el, dist, fov


def _evaluate(args: argparse.Namespace) -> int:
    from ._progress import LazyBar, counter
    from .eval.experiment import check_evaluation, evaluate
    from .eval.report import output_names, table, write_report
    from .io.corpus import Corpus
    from .model.model import Model
    from .model.train import TrainConfig, train

    check_folder(args.output)
    corpus = _prepare_corpus(Corpus.load(args.corpus), args)
    check_evaluation(corpus, args.balls, args.seed, loto=not args.unseen_only)  # before the training
    simulated = corpus.meta.get("generator") == "mrhmm.synth"  # unseen balls only for a simulated corpus
    names = output_names(not args.unseen_only, simulated)
    check_outputs([Path(args.output) / name for name in names],  # before any work; its metrics.json an evaluation's
                  roles=[METRICS_JSON if name == "metrics.json" else None for name in names])
    cfg = TrainConfig()
    if args.model:
        settings = Model.load(args.model).settings
        cfg = TrainConfig(**{k: v for k, v in settings.items() if k in TrainConfig.__dataclass_fields__})
    with _client(args) as client:
        em = _EmBar(cfg.iterations, "EM (the model on all takes)", True)
        try:
            full = train(corpus, cfg, client=client, progress=em)
        finally:
            em.close()
        with LazyBar(len(corpus.takes), "folds", "fold") as bar, \
                LazyBar(args.balls + 3, "unseen balls", "ball") as balls:  # drawn from their first update: none with --unseen-only
            report = evaluate(corpus, cfg, n_balls=args.balls, seed=args.seed, model=full, loto=not args.unseen_only,
                              client=client, progress=counter(bar), ball_progress=counter(balls))
    path = write_report(report, corpus, args.output, full)
    if "loto" in report:
        print("leave one take out:")
        print(table(report["loto"]["mean"]))
    if "unseen" in report:
        print(f"\nunseen balls inside the training range ({len(report['unseen']['inside']['cases'])}):")
        print(table(report["unseen"]["inside"]["mean"]))
    print(f"\nwrote {path} and metrics.json, plots beside it")
    return 0


def _corpus_import(args: argparse.Namespace) -> int:
    from .io.importer import import_corpus

    renames = _renames(args.rename)
    out = import_corpus(args.files, args.output, args.labels, args.joints, args.drop_first, args.unit_cm, args.up,
                        renames, args.strip_namespace, args.fps)
    from .catch.hands import CATCH_JOINTS, missing_joints_note
    from .io.corpus import Corpus

    corpus = Corpus.load(out)
    note = missing_joints_note(corpus.takes[0].motion.skeleton)
    if note and args.joints:  # the file may have them, and --joints left them out
        from .io.bvh import read_bvh_header
        from .io.importer import parse_piece
        from .motion.joints import rename_joints

        first = rename_joints(read_bvh_header(parse_piece(args.files[0])[0]), renames, args.strip_namespace)
        left_out = [n for n in CATCH_JOINTS if n in first.skeleton.names and n not in corpus.takes[0].motion.skeleton.names]
        if left_out:
            note = (f"--joints leaves out {', '.join(left_out)}, which the catch layer reads (factors from the hands, the contact, "
                    "holding and feet constraints); add them to the list ('moving' keeps them)")
    if note:
        warnings.warn(f"{out}: {note}", stacklevel=1)
    print(corpus.describe())
    return 0


def _renames(specs: list[str] | None) -> dict[str, str]:
    """--rename OLD=NEW,OLD=NEW,… (repeatable) as one mapping; each entry must be OLD=NEW with both names given, each
    OLD once."""
    out: dict[str, str] = {}
    for entry in ",".join(specs or []).split(","):
        if not entry.strip():
            continue
        old, sep, new = (s.strip() for s in entry.partition("="))
        if not sep or not old or not new or "=" in new:
            raise MrhmmError(f"--rename: {entry.strip()!r} is not OLD=NEW (joint names, e.g. l_hand=LeftHand; a name "
                             "holding ',' or '=' cannot be given here: rename it in the file)")
        if old in out:
            raise MrhmmError(f"--rename: joint {old!r} is renamed twice")
        out[old] = new
    return out


def _corpus_factors(args: argparse.Namespace) -> int:
    import numpy as np

    from .catch.factors import FACTOR_NAMES, FACTOR_UNITS
    from .catch.hands import factors_from_hands
    from .io.corpus import Corpus
    from .io.importer import write_factors

    if not args.from_hands:
        raise MrhmmError("say where the factors come from: --from-hands")
    corpus = Corpus.load(args.corpus)
    # from the motion's units (corpus.toml's unit_cm cm each) to the declared FACTOR_UNITS: cm and m/s
    unit_cm = float(corpus.meta.get("unit_cm", 1.0))
    f = factors_from_hands(corpus, args.window) * np.array([unit_cm / (cm_per(u) or 1.0) for u in FACTOR_UNITS])
    backup = write_factors(corpus, f, FACTOR_NAMES, FACTOR_UNITS)  # the job of this command: takes.csv is updated, with a backup
    for t, row in zip(corpus.takes, f):
        print(f"{t.name:<20} " + " ".join(f"{n}={with_unit(f'{v:.4g}', u)}" for n, v, u in zip(FACTOR_NAMES, row, FACTOR_UNITS)))
    kept = [n for n in corpus.factor_names if n not in FACTOR_NAMES]
    print(f"wrote {corpus.root / 'takes.csv'} (the old one is {backup.name}) and corpus.toml's [factor_units]"
          + (f"; your other factor columns kept as they were, after the hands': {', '.join(kept)}" if kept else ""))
    return 0


def _align(args: argparse.Namespace) -> int:
    from .io.corpus import Corpus
    from .model.align import align_corpus, alignment_files, apply_alignment
    from .model.model import Model

    corpus = Corpus.load(args.corpus)
    model = Model.load(args.model) if args.model else None
    seq = tuple(args.sequence.split()) if args.sequence else None
    out = Path(args.output) if args.output else Path(args.corpus) / "aligned"
    check_folder(out)
    check_outputs([out / f"{t.name}.lab" for t in corpus.takes])
    results = align_corpus(corpus, model, seq, None)
    files = alignment_files(corpus, results, out)
    apply = args.apply and any(not t.segments for t in corpus.takes)  # else takes.csv stays as it is, with no new backup
    if apply:  # the aligned folder, the new labels and takes.csv, all or nothing
        done, backup = apply_alignment(corpus, results, extra=files)
    else:
        write_files(files)
    errs = [r.boundary_error for r in results if r.boundary_error is not None]
    mean_err = sum(errs) / len(errs) if errs else 0.0
    for r in results:
        err = "" if r.boundary_error is None else f"  boundary error {r.boundary_error:.2f} frames vs its labels"
        check = "".join(f"  check: {name} {n} frames, about {e:.0f} expected" for name, n, e in r.unusual)
        print(f"{r.take:<20} {_segments_text(r.segments)}{err}{check}")
    if errs:
        print(f"mean boundary error against the takes' own labels: {mean_err:.2f} frames over {len(errs)} takes")
    print(f"wrote {len(results)} label files to {out}/")
    if apply:
        print(f"labelled {len(done)} unlabelled takes in {args.corpus} (takes.csv updated; the old one is {backup.name})")
    elif args.apply:
        print(f"every take in {args.corpus} is labelled already: takes.csv unchanged")
    return 0


def _view(args: argparse.Namespace) -> int:
    from .viz.server import serve

    if not 1 <= args.port <= 65535:
        raise MrhmmError(f"--port must be from 1 to 65535, got {args.port}")
    serve(args.model, args.host, args.port)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    run_demo(Path(args.out_dir))
    return 0


#: The streamed E-step's default chunk size (mrhmm.model.train.CHUNK_FRAMES, kept here so --help imports nothing; a test holds them equal).
CHUNK_FRAMES = 1 << 16
#: The up axes `corpus import --up` takes (mrhmm.motion.orient.UP_ROTATIONS' names, kept here for the same reason: the
#: module imports the body and its kernels, numba's ~0.5 s; a test holds them equal).
UP_AXES = ("y", "z", "-z", "x", "-x", "-y")


def _cluster_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=whole_number, metavar="N", help="run on a local Dask cluster of N worker processes (mrhmm[dask])")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="join the Dask cluster at ADDRESS (default $DASK_SCHEDULER_ADDRESS); its workers read the corpus by path")


def _force_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="replace outputs that are this command's inputs, a corpus's files or files of another kind "
                        "(a backup NAME.bak is kept)")


class _Parser(argparse.ArgumentParser):
    """argparse's parser, its refusals in one line: what is wrong and where the usage is, where argparse prints the
    usage (6–12 lines) before the line that says it."""

    def error(self, message: str):  # argparse calls it for every refusal, then exits
        self.exit(2, f"{self.prog}: error: {message} (usage: {self.prog} --help)\n")


def _choices(values: Sequence[str]) -> dict:
    """An option's ``choices`` taken in any case ('Z' for --up z: the README writes Z up); a value that is no choice in
    any case is passed on as typed, for argparse's refusal to quote as given."""
    def word(text: str) -> str:
        return text.lower() if text.lower() in values else text
    return {"type": word, "choices": values}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mrhmm", description="Motion synthesis with multiple-regression HMMs.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"mrhmm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("info", help="describe a BVH file, a corpus folder or a model file")
    p.add_argument("path", help="a .bvh file, a corpus folder or a model .npz")
    p.set_defaults(func=_info)

    p = sub.add_parser("synth", help="write a simulated catch-and-throw corpus (the built-in default corpus)")
    p.add_argument("out_dir", help="corpus folder to write (created; an existing corpus there is replaced take by take)")
    p.add_argument("--takes", type=whole_number, default=14, help="number of takes (default 14, as in the paper)")
    p.add_argument("--seed", type=whole_number, default=0, help="random seed; the same seed writes the same corpus")
    p.add_argument("--fps", type=number, default=30.0, help="frame rate (default 30)")
    p.add_argument("--workers", type=whole_number, default=1, metavar="N", help="perform the takes in N processes (the corpus is the same)")
    _force_option(p)
    p.set_defaults(func=_synth)

    p = sub.add_parser("train", help="train a multiple-regression HMM on a labelled corpus")
    p.add_argument("corpus", help="corpus folder (takes.csv, BVH, labels)")
    p.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    p.add_argument("--states", type=_states, default=3, metavar="N|auto",
                   help="states on every primitive (left-to-right, no skips; default 3, the paper's), or auto: per "
                        "primitive, chosen by leave-one-take-out among 3 each and one per 3 frames of its median length")
    p.add_argument("--basis", **_choices(["auto", "linear", "quadratic", "rbf"]), default="auto",
                   help="regression basis ξ(v): auto (default: basis, ridges and width chosen by leave-one-take-out, the "
                        "table printed and stored), linear (the paper's), quadratic, or rbf (radial, centred on the takes, "
                        "one width per factor by a GP's marginal likelihood)")
    p.add_argument("--iterations", type=whole_number, default=20, help="EM iterations at most (default 20)")
    p.add_argument("--tol", type=number, default=1e-4, help="stop when the log-likelihood gains less than this per frame")
    p.add_argument("--ridge", type=number, default=None,
                   help="ridge on the linear terms, relative to occupancy (default: chosen under --basis auto, else 1e-3)")
    p.add_argument("--ridge-nonlinear", type=number, default=None,
                   help="ridge on the quadratic or radial terms (default: chosen under --basis auto, else 0.1 (quadratic) "
                        "or the marginal likelihood's (rbf))")
    p.add_argument("--rbf-width", type=number, default=None,
                   help="radial widths as a multiple of the per-factor length scales a GP's marginal likelihood gives "
                        "(default: chosen under --basis auto, else 1)")
    p.add_argument("--var-floor", type=number, default=0.01, help="variance floor as a fraction of the global variance")
    p.add_argument("--no-regression", action="store_true", help="train the plain HMM (ξ = [1]) for comparison")
    p.add_argument("--no-variances", action="store_true", help="keep the initial variances (the paper re-estimates means only)")
    p.add_argument("--no-transitions", action="store_true", help="keep the initial transition probabilities")
    p.add_argument("--no-duration-regression", action="store_true", help="duration means independent of the factors")
    p.add_argument("--mode", **_choices(["isolated", "embedded"]), default="isolated",
                   help="isolated: each labelled instance alone; embedded: whole takes, boundaries can move")
    p.add_argument("--representation", **_choices(["euler", "rotvec"]), default="euler",
                   help="rotations as the file's Euler angles (paper) or rotation vectors about each joint's mean")
    p.add_argument("--kmeans", type=whole_number, default=0, metavar="N",
                   help="refine the equal-split initialisation by up to N rounds of Viterbi segmental k-means (default 0: the paper's)")
    p.add_argument("--joints", help="'moving' or a comma-separated list: train on these joints only")
    p.add_argument("--no-baseline", action="store_true", help="do not store the plain-HMM baseline in the model file")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--feature-store", metavar="DIR",
                   help="where each take's features are cached (default CORPUS/.mrhmm/features; ~/.cache/mrhmm/features/… for a corpus that cannot be written)")
    p.add_argument("--chunk-frames", type=whole_number, default=CHUNK_FRAMES, metavar="N",
                   help=f"the most frames in a chunk of takes in the streamed E-step, give or take the take that crosses it (the corpus is cut into equal chunks; default {CHUNK_FRAMES}; memory grows with it)")
    p.add_argument("--threads", type=whole_number, metavar="N",
                   help="threads for the in-process E-step, one chunk each (default: the cores this process may use, at most 4)")
    _cluster_arguments(p)
    _force_option(p)
    p.set_defaults(func=_train)

    p = sub.add_parser("generate", help="generate a motion for given factors")
    p.add_argument("model", help="model file (.npz)")
    p.add_argument("-o", "--output", required=True,
                   help="output BVH; OUT.lab and OUT.json are written beside it (with --batch: a folder)")
    p.add_argument("--batch", metavar="TABLE.csv",
                   help="a motion a row: a CSV whose header names factors (and 'name'), written to -o DIR/NAME.bvh, …")
    p.add_argument("--factor", action="append", metavar="NAME=VALUE", help="a factor value (repeatable); others take their training mean")
    p.add_argument("--position", type=number, nargs=3, metavar=("X", "Y", "Z"),
                   help="catch position (catch_x catch_y catch_z) in the model's units: `mrhmm info MODEL` (built-in corpus: cm)")
    p.add_argument("--velocity", type=number, nargs=3, metavar=("VX", "VY", "VZ"),
                   help="ball velocity at contact (vel_x vel_y vel_z) in the model's units (built-in corpus: m/s)")
    p.add_argument("--frames", type=whole_number, help="total frames (durations scaled by the HTS rule)")
    p.add_argument("--sequence", help="primitive sequence, e.g. 'stay prep catch keep throw follow stay'")
    p.add_argument("--allow-extrapolation", action="store_true", help="generate even far outside the training range")
    p.add_argument("--no-constraints", action="store_true",
                   help="the paper's plain MLPG: no contact, holding, planted-feet or floor constraints (on by default for catch models)")
    p.add_argument("--pin", action="append", metavar="JOINT@FRAME=X,Y,Z",
                   help="a joint (or JOINT:end, its End Site) at a point at a frame (repeatable; applied with or without --no-constraints)")
    p.add_argument("--contact-ik", action="store_true", help=argparse.SUPPRESS)  # deprecated: the default does it
    _force_option(p)
    p.set_defaults(func=_generate)

    p = sub.add_parser("render", help="render a motion to MP4, GIF or a PNG contact sheet (headless)")
    p.add_argument("motion", help="BVH file (its .lab and generation .json beside it are used when present)")
    p.add_argument("-o", "--output", required=True, help="OUT.mp4, OUT.gif or OUT.png")
    p.add_argument("--ball", help="JSON with the ball's positions (a generation's OUT.json or a corpus take's .ball.json)")
    p.add_argument("--compare", help="a second BVH drawn as a translucent ghost (e.g. the ground truth)")
    p.add_argument("--sheet", type=whole_number, help="with .png: a contact sheet of N evenly spaced frames in a row")
    p.add_argument("--size", default="640x480", help="WIDTHxHEIGHT in pixels (default 640x480; per tile for --sheet)")
    p.add_argument("--camera", help="azimuth,elevation,distance,fov in degrees and scene units (distance 'auto' frames the motion)")
    _force_option(p)
    p.set_defaults(func=_render)

    p = sub.add_parser("evaluate", help="held-out takes, unseen balls and baselines: a report with tables and plots")
    p.add_argument("corpus", help="corpus folder with catch factors")
    p.add_argument("-o", "--output", required=True, help="report folder (report.md, metrics.json, PNG plots)")
    p.add_argument("--model", help="take the training settings from this model file")
    p.add_argument("--balls", type=whole_number, default=20, help="unseen balls inside the training range (simulated corpora)")
    p.add_argument("--seed", type=whole_number, default=0, help="seed for the unseen balls")
    p.add_argument("--unseen-only", action="store_true",
                   help="skip the leave-one-take-out (which retrains every method per take): unseen balls only (simulated corpora)")
    p.add_argument("--joints", help="'moving' or a comma-separated list: evaluate on these joints only")
    _cluster_arguments(p)
    _force_option(p)
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("corpus", help="build a corpus from your own BVH files, derive factors")
    csub = p.add_subparsers(dest="corpus_command", required=True, metavar="ACTION")
    q = csub.add_parser("import", help="build a corpus folder from BVH files (FILE or FILE:START-END)")
    q.add_argument("files", nargs="+", help="BVH files; FILE:START-END imports frames START..END as its own take")
    q.add_argument("-o", "--output", required=True, help="new corpus folder")
    q.add_argument("--labels", nargs="+", help="one HTK .lab per BVH, in the same order ('' leaves that take unlabelled)")
    q.add_argument("--joints", help="'moving' (the joints that move; 19 for CMU files) or a comma-separated list")
    q.add_argument("--drop-first", action="store_true", help="drop frame 0 (the T-pose of CMU conversions); FILE:START-END still counts the file's own frames")
    q.add_argument("--unit-cm", type=number, default=1.0, help="centimetres per BVH unit (CMU: 5.6444)")
    q.add_argument("--up", **_choices(UP_AXES), default="y",
                   help="the files' up axis, turned to mrhmm's Y up (Blender and 3ds Max exports: z); default y")
    q.add_argument("--fps", type=number, help="resample every take to this frame rate (files at different rates: one corpus)")
    q.add_argument("--rename", action="append", metavar="OLD=NEW,…",
                   help="rename joints (the file's names; repeatable; --joints uses the new ones)")
    q.add_argument("--strip-namespace", action="store_true",
                   help="drop a 'namespace:' from joint names, after --rename (Mixamo: mixamorig:LeftHand → LeftHand)")
    _force_option(q)
    q.set_defaults(func=_corpus_import)
    q = csub.add_parser("factors", help="write catch factors into takes.csv (a backup is kept)")
    q.add_argument("corpus", help="corpus folder")
    q.add_argument("--from-hands", action="store_true", help="catch position and velocity from the hands at contact")
    q.add_argument("--window", type=whole_number, default=3, help="frames before contact for the velocity (default 3)")
    q.set_defaults(func=_corpus_factors)

    p = sub.add_parser("align", help="label takes by forced alignment (Viterbi through the primitive models)")
    p.add_argument("corpus", help="corpus folder")
    p.add_argument("--model", help="model to align with; without it, a flat start from the sequence")
    p.add_argument("--sequence", help="primitive sequence of every take (default: its labels', or the model's)")
    p.add_argument("-o", "--output", help="folder for the .lab files (default CORPUS/aligned)")
    p.add_argument("--apply", action="store_true", help="also give the unlabelled takes these labels in takes.csv (backup kept)")
    _force_option(p)
    p.set_defaults(func=_align)

    p = sub.add_parser("view", help="serve the interactive viewer: move the ball, watch the catch, in the browser")
    p.add_argument("model", help="model file (.npz); one trained by `mrhmm train` keeps a plain-HMM ghost")
    p.add_argument("--port", type=whole_number, default=8000, help="port (default 8000)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.set_defaults(func=_view)

    p = sub.add_parser("demo", help="the reference job: simulate a corpus, train, generate an unseen catch, report")
    p.add_argument("out_dir", nargs="?", default="out/demo", help="output folder (default out/demo)")
    _force_option(p)
    p.set_defaults(func=_demo)
    return parser


#: Library parameter names (written `name` in messages) whose flag is not --name-with-dashes.
FLAGS = {"n_states": "--states", "unit_cm": "--unit-cm", "var_floor": "--var-floor", "n_balls": "--balls",
         "no_regression": "--no-regression"}
#: The arguments of each command that name its inputs (files, or corpus folders).
INPUTS = ("path", "corpus", "model", "motion", "ball", "compare", "files", "labels", "batch")


def flag_text(message: str) -> str:
    """A library message with its `parameter` names turned into the command line's flags."""
    return re.sub(r"`([a-z][a-z_]*)`", lambda m: FLAGS.get(m.group(1), "--" + m.group(1).replace("_", "-")), message)


def _inputs(args: argparse.Namespace) -> list[Path]:
    out = []
    for name in INPUTS:
        value = getattr(args, name, None)
        for v in value if isinstance(value, list) else [value]:
            if isinstance(v, str) and v:
                from .io.importer import parse_piece

                out.append(parse_piece(v)[0] if name == "files" else Path(v))
    return out


def _one_line_warnings() -> None:
    """Warnings (ours and numpy's) as one line each, without the source line, each text once: `evaluate` trains a
    model a fold, and printed "catch_z (= 45): the same in every take…" once for each of them."""
    shown: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = str(message).splitlines()[0] if str(message) else category.__name__
        if text in shown:
            return
        shown.add(text)
        print(f"mrhmm: warning: {flag_text(text)}", file=sys.stderr)

    warnings.showwarning = show


def _error(text: str) -> int:
    print(f"mrhmm: error: {flag_text(' '.join(text.split()))}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script: one line and exit status 2 for every error a user can cause."""
    from ._cores import interrupts_kept

    with interrupts_kept() if argv is None else contextlib.nullcontext():  # as the command: no Ctrl-C lost
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    """``main``'s work: the command, its errors said in one line."""
    try:
        args = build_parser().parse_args(_joined_axes(sys.argv[1:] if argv is None else list(argv)))
        _one_line_warnings()
        inputs = _inputs(args)
        for p in inputs + ([Path(args.output)] if getattr(args, "output", None) else []):
            recover(p if p.is_dir() else p.parent)  # finish or undo what a killed mrhmm left
        import numpy as np  # here, not at the top: see the module's text

        with writing(inputs, force=getattr(args, "force", False)), np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow chatter: results are checked, not warned about
            return int(args.func(args) or 0)
    except MrhmmError as exc:
        return _error(str(exc))
    except BrokenPipeError:  # `mrhmm … | head`: the reader left; what mrhmm writes to files is written already
        _reader_gone()
        return 0
    except SystemExit:  # argparse's --help and usage errors: their text is buffered, flushed at exit
        try:
            sys.stdout.flush()
        except BrokenPipeError:  # into a pipe whose reader left: Python's "Exception ignored … BrokenPipeError" otherwise
            _reader_gone()
        raise
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {os_reason(exc)}")
    except MemoryError:
        return _error("out of memory: the request is too large for this machine")
    except RecursionError:
        return _error("the input is nested too deeply")
    except KeyboardInterrupt:
        return _stopped(argv)
    except Exception as exc:  # a bug: still one line; MRHMM_TRACEBACK=1 shows where
        if interrupted(exc):  # Ctrl-C inside a compiled kernel surfaces as numba's SystemError, caused by it
            return _stopped(argv)
        if os.environ.get("MRHMM_TRACEBACK"):
            raise
        print(f"mrhmm: error: internal error ({type(exc).__name__}): {' '.join(str(exc).split())[:300]} "
              "(please report it; MRHMM_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return 1


def _joined_axes(argv: list[str]) -> list[str]:
    """``--up -z`` as ``--up=-z``: argparse takes a value that begins with '-' for an option and refused it."""
    out: list[str] = []
    for a in argv:
        if out and out[-1] == "--up" and a.startswith("-") and a.lower() in UP_AXES:
            out[-1] = f"--up={a}"
        else:
            out.append(a)
    return out


def _reader_gone() -> None:
    """stdout's reader has left: stdout pointed at /dev/null, so that the interpreter's final flush does not fail again."""
    with contextlib.suppress(OSError):
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115


def _stopped(argv: Sequence[str] | None) -> int:
    """Exit status 130 after a Ctrl-C, said in one line. Run as the command (``argv`` None) a second Ctrl-C while
    the process winds down (a cluster closing, interpreter exit) is ignored: it changes nothing asked for, and it
    made the process die by the signal (status −2) with the line already printed."""
    print("mrhmm: interrupted", file=sys.stderr)
    if argv is None:
        import signal

        with contextlib.suppress(ValueError):  # not the main thread
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    return 130


if __name__ == "__main__":
    sys.exit(main())

"""mrhmm: motion synthesis with multiple-regression hidden Markov models.

The public API is the pipeline, stage by stage (each stage is a subpackage; see the README's layout):

* files in (``mrhmm.io``): :func:`read_bvh`, :func:`parse_bvh`, :func:`write_bvh`, :func:`format_bvh`,
  :func:`read_lab`, :func:`write_lab`, :func:`format_lab`, :class:`Segment`, :class:`Corpus`, :class:`Take`
* the body (``mrhmm.motion``): :class:`Motion`
* the model (``mrhmm.model``): :class:`TrainConfig`, :func:`train`, :class:`Model`
* generation (``mrhmm.generation``): :func:`generate`, :func:`generate_detailed`, :class:`Generation`, :func:`mlpg`,
  and kinematic constraints for them: :func:`pin`, :func:`pins` (one point at many frames), :class:`PointConstraint` (``mrhmm.generation.constrained``).
  ``mrhmm.generate`` is the catch layer's: for a model whose factors are a catch, it generates under the catch's
  contact, holding, planted-feet and floor constraints unless ``constraints=False``.
* errors: :class:`MrhmmError` and its kinds; :class:`Cancelled` (a generation given a ``cancel`` event that was set)

The catch-and-throw task is its own layer, ``mrhmm.catch`` (``generate_catch``: a generation with the ball's
path); evaluation is ``mrhmm.eval``, rendering and the viewer ``mrhmm.viz``, the simulated performer ``mrhmm.sim``.

Each name is imported from its module at its first use (PEP 562: the module's ``__getattr__``) and kept here: the
whole API takes ~1 s to import (numba's kernels, scipy), which ``import mrhmm`` and the command's start
(``mrhmm --version``, ``--help``) no longer pay; a command imports what it uses.
"""

import importlib as _importlib
import os as _os
import signal as _signal
import sys as _sys
from typing import TYPE_CHECKING

from ._interrupts import interrupted as _interrupted


def _the_command() -> bool:
    """Whether this process is the ``mrhmm`` command — its script, ``python -m mrhmm`` or ``-m mrhmm.cli`` — not a
    program of yours that imports the package (``python -m yours`` too): read from the interpreter's own command line."""
    args = iter(_sys.orig_argv[1:])
    for arg in args:
        if arg == "-m":
            module = next(args, "")
            return module == "mrhmm" or module.startswith("mrhmm.")
        if arg in ("-X", "-W"):  # an option with its value apart
            next(args, None)
        elif arg == "-c" or arg == "-" or not arg.startswith("-"):  # a program given otherwise: the script's name decides
            name = _os.path.basename(arg)
            return name.removesuffix(".exe").removesuffix("-script.py") == "mrhmm"
    return False


def _run_as(module: str) -> bool:
    """Whether the interpreter was started as ``python -m module`` (``-m`` and then that name on its command line)."""
    from itertools import pairwise

    return any(a == "-m" and b == module for a, b in pairwise(_sys.orig_argv[1:]))


try:  # a Ctrl-C in these imports, at the command, is the command's "interrupted", not a traceback (later ones: main's)
    # before the kernels, whichever way leads to them (each is a module of this package, so this runs first): a read-only
    # install must start. ~50 ms, most of it _outputs, which the command imports anyway
    from . import _numba_cache  # noqa: F401

    if _the_command() and not _run_as("mrhmm.cli"):  # the command's own module as well: its import is the command's
        from . import cli as _cli  # noqa: F401  (start too; it was unguarded. `-m mrhmm.cli` runs it as __main__ itself)
except BaseException as _exc:  # a KeyboardInterrupt, or what a C extension's start-up made of one (scipy's ImportError)
    if not _interrupted(_exc):
        raise
    _handler = _signal.signal(_signal.SIGINT, _signal.SIG_IGN)  # first: a second Ctrl-C while it exits changes nothing
    if not _the_command():
        _signal.signal(_signal.SIGINT, _handler)
        raise
    print("mrhmm: interrupted", file=_sys.stderr)
    raise SystemExit(130) from None

from ._version import __version__ as __version__  # one place: pyproject.toml and the evaluation read it too

__all__ = [
    "BvhError", "Cancelled", "Corpus", "CorpusError", "FactorError", "Generation", "LabelError", "Model", "ModelError", "Motion",
    "MrhmmError", "PointConstraint", "Segment", "Take", "TrainConfig", "catch", "format_bvh", "format_lab", "generate", "generate_detailed",
    "import_corpus", "mlpg", "parse_bvh", "pin", "pins", "read_bvh", "read_lab", "rename_joints", "resample", "to_y_up", "train", "write_bvh",
    "write_generation", "write_lab", "writing",
]

#: Each module and the public names it defines, as the imports below read (a test holds the three lists the same)
_HOMES = {
    ".catch": ("catch",),  # the task layer itself, as mrhmm.catch (it builds on the stages below, which never import it)
    "._outputs": ("writing",),
    ".catch.generate": ("generate",),
    ".errors": ("BvhError", "Cancelled", "CorpusError", "FactorError", "LabelError", "ModelError", "MrhmmError"),
    ".generation.constrained": ("PointConstraint", "pin", "pins"),
    ".generation.generate": ("Generation", "generate_detailed", "write_generation"),
    ".generation.mlpg": ("mlpg",),
    ".io.bvh": ("format_bvh", "parse_bvh", "read_bvh", "write_bvh"),
    ".io.corpus": ("Corpus", "Take"),
    ".io.importer": ("import_corpus",),
    ".io.labels": ("Segment", "format_lab", "read_lab", "write_lab"),
    ".model.model": ("Model",),
    ".model.train": ("TrainConfig", "train"),
    ".motion.joints": ("rename_joints",),
    ".motion.motion": ("Motion",),
    ".motion.orient": ("to_y_up",),
    ".motion.resample": ("resample",),
}
_HOME = {name: module for module, names in _HOMES.items() for name in names}

if TYPE_CHECKING:  # the names as static tools (type checkers, editors) see them; at run time, __getattr__ imports them
    from . import catch
    from ._outputs import writing
    from .catch.generate import generate
    from .errors import BvhError, Cancelled, CorpusError, FactorError, LabelError, ModelError, MrhmmError
    from .generation.constrained import PointConstraint, pin, pins
    from .generation.generate import Generation, generate_detailed, write_generation
    from .generation.mlpg import mlpg
    from .io.bvh import format_bvh, parse_bvh, read_bvh, write_bvh
    from .io.corpus import Corpus, Take
    from .io.importer import import_corpus
    from .io.labels import Segment, format_lab, read_lab, write_lab
    from .model.model import Model
    from .model.train import TrainConfig, train
    from .motion.joints import rename_joints
    from .motion.motion import Motion
    from .motion.orient import to_y_up
    from .motion.resample import resample


def __getattr__(name: str):
    """A public name at its first use: its module imported (and what that imports), the value kept in this module's
    globals, so that the next use is a plain lookup and never comes here again."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module = _importlib.import_module(home, __name__)
    value = module if home == "." + name else getattr(module, name)  # mrhmm.catch is the module itself
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The names there are, imported or not yet (``dir(mrhmm)``, an editor's completion)."""
    return sorted({*globals(), *__all__})

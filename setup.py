"""Build hooks: the viewer's three.js goes into the sdist and the wheel, copied from the npm package at build time.

The repository does not commit three.js; `npm ci` (run by `make demo` / `make test`) installs it under
node_modules/three. `python -m build` copies the files the viewer loads, with three.js's licence and package.json,
into the sdist's `src/mrhmm/viz/three/` and from there (or from node_modules) into the wheel's `mrhmm/viz/three/`.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
VENDORED = Path("src") / "mrhmm" / "viz" / "three"  # where an sdist carries the copy
#: What the viewer's page imports (web/index.html's import map and app.js), plus the licence and version.
THREE_FILES = ("LICENSE", "package.json", "build/three.module.js", "build/three.core.js",
               "examples/jsm/controls/OrbitControls.js")


def three_source() -> Path:
    """The three.js files to copy: $MRHMM_THREE, node_modules/three, or the copy an unpacked sdist carries."""
    for c in [Path(os.environ["MRHMM_THREE"])] if os.environ.get("MRHMM_THREE") else []:
        if (c / "build" / "three.module.js").is_file():
            return c
    for c in (HERE / "node_modules" / "three", HERE / VENDORED):
        if all((c / f).is_file() for f in THREE_FILES):
            return c
    raise SystemExit("mrhmm build: three.js not found (node_modules/three): run `npm ci` first; "
                     "the wheel carries the viewer's three.js")


def copy_three(dest: Path) -> None:
    src = three_source()
    if src.resolve() == dest.resolve():
        return
    for f in THREE_FILES:
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / f, dest / f)


class BuildPy(build_py):
    """build_py that adds three.js to the built package (mrhmm/viz/three)."""

    def run(self) -> None:
        super().run()
        if not self.editable_mode:  # an editable install finds node_modules/three beside its source
            copy_three(Path(self.build_lib) / "mrhmm" / "viz" / "three")


class Sdist(sdist):
    """sdist that carries three.js (src/mrhmm/viz/three), so a wheel built from it has the viewer's files."""

    def make_release_tree(self, base_dir: str, files: list[str]) -> None:
        super().make_release_tree(base_dir, files)
        copy_three(Path(base_dir) / VENDORED)


setup(cmdclass={"build_py": BuildPy, "sdist": Sdist})

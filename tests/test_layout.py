"""The house: data flows one way through the stages, and only the task layer (and what builds on it) knows about balls."""

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "mrhmm"  # read as text: a bad import cannot stop the check
BASE = {"errors", "_atomic", "_blas", "_cores", "_outputs", "_progress", "_version", "units"}  # _outputs: the rule every writer applies; units: what a
# factor value means; _blas: one BLAS thread for small dense work; _cores: how many processes and threads to run
# what each folder may import from the package, besides BASE: the stages before it
ALLOWED = {
    "motion": set(),
    "io": {"motion"},
    "model": {"io", "motion"},
    "generation": {"model", "io", "motion", "_reference"},  # mlpg with non-standard windows takes the banded reference
    "catch": {"generation", "model", "io", "motion"},
    "sim": {"catch", "io", "motion"},
    "viz": {"catch", "generation", "model", "io", "motion"},
    "eval": {"viz", "sim", "catch", "generation", "model", "io", "motion"},
}
#: a later stage one module imports inside a function, at need, and why: train runs generation.crossval's
#: leave-one-take-out chooser of open settings (it generates the held-out takes), which registers as it is imported
AT_NEED = {"model/train.py": {"generation"}}


def package_imports(path: Path) -> set[str]:
    """The first component under mrhmm of every relative import in a module (e.g. 'catch' for ``from ..catch.x``)."""
    depth = len(path.relative_to(SRC).parts) - 1  # folders below mrhmm/
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            up = node.level - 1  # levels above the module's own folder
            parts = list(path.relative_to(SRC).parts[:-1])[: depth - up] + (node.module or "").split(".")
            parts = [p for p in parts if p]
            if parts:
                out.add(parts[0])
            else:  # from . import x at the top
                out.update(a.name for a in node.names)
    return out


@pytest.mark.parametrize("stage", sorted(ALLOWED))
def test_stages_import_only_earlier_stages(stage):
    for path in sorted((SRC / stage).rglob("*.py")):
        bad = package_imports(path) - ALLOWED[stage] - BASE - {stage} - AT_NEED.get(path.relative_to(SRC).as_posix(), set())
        assert not bad, f"{path.relative_to(SRC)} imports {sorted(bad)}"

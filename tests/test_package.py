"""The package's import: ``import mrhmm`` brings no stage of the pipeline, and each public name, imported at its first
use, is its module's own and behaves as the eager import's did."""

import ast
import subprocess
import sys
from pathlib import Path

INIT = Path(__file__).resolve().parents[1] / "src" / "mrhmm" / "__init__.py"


def test_the_names_are_one_list_three_times():
    """``__all__``, the table ``__getattr__`` imports from (``_HOMES``) and the imports static tools read (the
    ``TYPE_CHECKING`` block) name the same names from the same modules: one left out of the block is unknown to a type
    checker, one left out of the table an AttributeError at run time."""
    tree = ast.parse(INIT.read_text())
    assigned = {n.targets[0].id: ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and isinstance(n.targets[0], ast.Name) and n.targets[0].id in ("__all__", "_HOMES")}
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING")
    imported = {}
    for node in block.body:
        module = "." * node.level + (node.module or "")
        for alias in node.names:  # `from . import catch` is the subpackage: its module is .catch
            imported[alias.name] = module + alias.name if module == "." else module
    homes = {name: module for module, names in assigned["_HOMES"].items() for name in names}
    assert homes == imported
    assert sorted(homes) == sorted(assigned["__all__"]) == assigned["__all__"]


def test_import_mrhmm_brings_no_stage_and_each_name_is_its_modules_at_first_use():
    """In a fresh interpreter (here every module is imported already): ``import mrhmm`` imports none of numpy, numba,
    scipy or the stages; ``mrhmm.train`` is model.train's own function, kept in the package's globals after its first
    use; ``from mrhmm import …``, ``import *``, ``dir`` and ``help`` see every name; a name it does not have is the
    AttributeError that names the module and the name."""
    code = """
import importlib, pydoc, sys
import mrhmm
heavy = [m for m in sys.modules if m.split(".")[0] in ("numpy", "numba", "scipy") or m.startswith(("mrhmm.generation",
         "mrhmm.model", "mrhmm.motion", "mrhmm.io", "mrhmm.catch", "mrhmm.cli"))]
assert not heavy, heavy
assert "train" not in vars(mrhmm) and "train" in dir(mrhmm) and set(mrhmm.__all__) <= set(dir(mrhmm))
train = mrhmm.train
assert vars(mrhmm)["train"] is train is importlib.import_module("mrhmm.model.train").train
assert "mrhmm.generation.constrained" not in sys.modules  # train's own modules only
from mrhmm import generate, pin
assert generate is importlib.import_module("mrhmm.catch.generate").generate and mrhmm.pin is pin
assert mrhmm.catch is sys.modules["mrhmm.catch"] and mrhmm.catch.generate_catch
names = {}
exec("from mrhmm import *", names)
assert sorted(set(names) - {"__builtins__"}) == mrhmm.__all__
for name in mrhmm.__all__:
    home = mrhmm._HOME[name]
    assert getattr(mrhmm, name) is (sys.modules["mrhmm" + home] if home == "." + name else
                                    getattr(sys.modules["mrhmm" + home], name)), name
text = pydoc.render_doc(mrhmm, renderer=pydoc.plaintext)  # help(mrhmm)
assert all(name in text for name in mrhmm.__all__), [n for n in mrhmm.__all__ if n not in text]
try:
    mrhmm.nonexistent
except AttributeError as exc:
    assert str(exc) == "module 'mrhmm' has no attribute 'nonexistent'", exc
else:
    raise AssertionError("mrhmm.nonexistent was found")
print("ok")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert (proc.returncode, proc.stdout) == (0, "ok\n"), proc.stderr

"""The command line: info on BVH files and corpora, one-line errors with exit status 2."""

import pytest
from _helpers import cmu, make_corpus

from mrhmm.cli import main


def test_info_bvh(capsys):
    path = cmu("143_20")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "31 (7 End Sites)" in out and "163 at 30 fps" in out and "5.433 s" in out
    assert "ZYX: 31 joint(s)" in out and "19 joints (60 static values)" in out


def test_info_corpus(tmp_path, rng, capsys):
    d = make_corpus(tmp_path / "c", rng)
    assert main(["info", str(d)]) == 0
    out = capsys.readouterr().out
    assert "takes        3, 36 frames" in out and "a ×3" in out and "fx" in out and "0 .. 3" in out


@pytest.mark.parametrize("content", ["HIERARCHY\nROOT A\n{\n OFFSET 0 0\n", "garbage"])
def test_errors_are_one_line_exit_2(tmp_path, capsys, content):
    p = tmp_path / "bad.bvh"
    p.write_text(content)
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mrhmm: error: ") and "bad.bvh" in err and err.count("\n") == 1
    assert main(["info", str(tmp_path / "none.bvh")]) == 2


def test_own_mocap_with_moving_joints_keeps_still_hands(tmp_path, capsys):
    """`corpus import --joints moving` keeps the hands and feet even where they never rotate (mrhmm synth's hands do
    not), so that `corpus factors --from-hands` still finds them."""
    from mrhmm import Corpus
    from mrhmm.sim import write_corpus

    src = write_corpus(tmp_path / "s", n_takes=4, seed=3)
    takes = sorted(str(p) for p in src.glob("take*.bvh"))
    labels = [t[: -len(".bvh")] + ".lab" for t in takes]
    assert main(["corpus", "import", *takes, "--labels", *labels, "-o", str(tmp_path / "mine"), "--joints", "moving", "--unit-cm", "1"]) == 0
    names = Corpus.load(tmp_path / "mine").takes[0].motion.skeleton.names
    assert {"LeftHand", "RightHand", "LeftFoot", "RightFoot"} <= set(names)
    assert main(["corpus", "factors", str(tmp_path / "mine"), "--from-hands"]) == 0


def test_info_counts_only_the_labelled_takes_as_trained_on(tmp_path, capsys):
    """A corpus with labels on two takes of four: `mrhmm info` says two were trained on, of four."""
    import csv

    from mrhmm.sim import write_corpus

    src = write_corpus(tmp_path / "c", n_takes=4, seed=5)
    rows = list(csv.reader((src / "takes.csv").read_text().splitlines()))
    for r in rows[3:]:
        r[2] = ""  # no labels for the last two takes
    (src / "takes.csv").write_text("\n".join(",".join(r) for r in rows) + "\n")
    assert main(["train", str(src), "-o", str(tmp_path / "m.npz"), "--no-regression", "--iterations", "2", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["info", str(tmp_path / "m.npz")]) == 0
    assert "trained on   2 labelled takes (of 4 in the corpus" in capsys.readouterr().out


def test_generate_shows_a_bar_while_it_searches_for_a_catch_out_of_reach(builtin_model, tmp_path, monkeypatch):
    """A pin out of reach takes seconds: on a terminal `mrhmm generate` draws a progress bar (after the solve's first
    second; here at once), saying when it searches for the nearest motion (not on a plain pipe: tqdm's own check)."""
    import io
    import sys

    import mrhmm.cli

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    path = tmp_path / "m.npz"
    builtin_model.save(path)
    err = Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(mrhmm.cli, "GENERATE_BAR_DELAY", 0.0)  # not a race against this machine's speed
    assert main(["generate", str(path), "-o", str(tmp_path / "far.bvh"), "--frames", "100",
                 "--pin", "RightHand:end@30=0,400,40"]) == 0
    text = err.getvalue()
    assert "constrained generation:" in text and "out of reach: searching for the nearest motion:" in text
    assert text.index("out of reach") < text.index("cannot be met")  # the bar closed before the warnings


@pytest.mark.parametrize("who", ["mrhmm", "python -m mrhmm", "python -m mrhmm.cli", "python -m yours", "python -c"])
def test_ctrl_c_while_the_api_imports(tmp_path, rng, who):
    """Ctrl-C in the first second, while the API imports (~1 s: numba, scipy; `import mrhmm` did it all, now the
    command's or the program's first use does): the command printed Python's KeyboardInterrupt traceback; now "mrhmm:
    interrupted" and 130 as later. A program that uses mrhmm (run as a module too: its argv[0] is '-m' then, as the
    command's) still gets its KeyboardInterrupt."""
    import os
    import re
    import signal
    import subprocess
    import sys
    from pathlib import Path

    d = make_corpus(tmp_path / "c", rng)
    (tmp_path / "yours").mkdir()
    (tmp_path / "yours/__init__.py").write_text("from mrhmm import train\n")
    (tmp_path / "yours/__main__.py").write_text("")
    command = ["train", str(d), "-o", str(tmp_path / "m.npz"), "--quiet"]
    args = {"mrhmm": [str(Path(sys.executable).parent / "mrhmm"), *command],
            "python -m mrhmm": [sys.executable, "-m", "mrhmm", *command],
            "python -m mrhmm.cli": [sys.executable, "-m", "mrhmm.cli", *command],
            "python -m yours": [sys.executable, "-m", "yours"],
            "python -c": [sys.executable, "-c", "try:\n from mrhmm import train\nexcept KeyboardInterrupt:\n print('caught')"]}[who]
    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1"}  # a line as each module's import ends (or fails): train's late
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # a background runner's: the child would inherit it
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # reset to the default in the child by exec
    try:
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
    seen = []
    for line in proc.stderr:  # numpy imported: train's import (numba, scipy) is under way, and has ~0.5 s to go
        seen.append(line)
        if re.search(r"\|\s+numpy$", line):
            break
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    lines = [ln for ln in (*seen, *err.splitlines(keepends=True)) if not ln.startswith("import time:")]
    assert not any(re.search(r"\|\s+mrhmm\.model\.train$", ln) for ln in seen), "the import had ended before the Ctrl-C"
    if who.startswith(("mrhmm", "python -m mrhmm")):
        assert proc.returncode == 130 and lines == ["mrhmm: interrupted\n"], lines
    elif who == "python -m yours":
        assert proc.returncode == -signal.SIGINT and lines[-1] == "KeyboardInterrupt\n", lines
    else:
        assert proc.returncode == 0 and out == "caught\n", lines


@pytest.mark.parametrize("where", ["mrhmm._numba_cache", "mrhmm._numba_cache (no Ctrl-C)", "mrhmm.cli", "numpy", "mrhmm.catch",
                                   "mrhmm.catch (no Ctrl-C)"])
@pytest.mark.parametrize("who", ["mrhmm", "python -m mrhmm", "python -m mrhmm.cli"])
def test_ctrl_c_in_any_module_of_the_commands_start(tmp_path, who, where):
    """A Ctrl-C at any point of the command's start, made certain here by an import hook (a ``sitecustomize``), from
    the package's own import (``mrhmm._numba_cache``) to the API's that `generate` makes: in the import of
    ``mrhmm.cli``, which came after the package's guarded imports and printed a KeyboardInterrupt traceback; in numpy's,
    the command's first heavy one (made inside ``main``: under `python -m mrhmm.cli` the module's own imports run
    outside the package's guard); and as the ImportError a C extension's start-up makes of it (scipy's "initialization
    failed", caused by the KeyboardInterrupt), which the guard let through as a 40-line traceback with exit status 1 —
    in ``mrhmm.catch``, which the package imported then and `generate` imports now. An ImportError without a Ctrl-C
    behind it stays an error. ``python -m mrhmm.cli`` runs the module as __main__ without a second copy of it (runpy's
    RuntimeWarning when the package imported it first)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    if who == "python -m mrhmm.cli" and where == "mrhmm.cli":
        pytest.skip("runpy runs mrhmm.cli itself: its import is not the package's")
    genuine, where = where.endswith("(no Ctrl-C)"), where.split()[0]
    raised = "raise ImportError('initialization failed')" if genuine else {
        "mrhmm.catch": "try:\n            raise KeyboardInterrupt\n        except KeyboardInterrupt as e:\n"
                       "            raise ImportError('initialization failed') from e"}.get(where, "raise KeyboardInterrupt")
    (tmp_path / "hook").mkdir()
    (tmp_path / "hook/sitecustomize.py").write_text(f"""import sys
class Hook:
    def find_spec(self, name, path=None, target=None):
        if name != {where!r}:
            return None
        {raised}
sys.meta_path.insert(0, Hook())
""")
    command = ["generate", str(tmp_path / "m.npz"), "-o", str(tmp_path / "out.bvh")]  # the model's read after the imports
    start = {"mrhmm": [str(Path(sys.executable).parent / "mrhmm")], "python -m mrhmm": [sys.executable, "-m", "mrhmm"],
             "python -m mrhmm.cli": [sys.executable, "-W", "error", "-m", "mrhmm.cli"]}[who]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "hook"), *sys.path])}
    proc = subprocess.run([*start, *command], check=False, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    if genuine:  # an error still: its traceback in the package's guarded import, the command's one line for a bug later
        assert proc.returncode == 1 and "ImportError" in proc.stderr and "initialization failed" in proc.stderr, proc.stderr
        assert "interrupted" not in proc.stderr
    else:
        assert (proc.returncode, proc.stderr, proc.stdout) == (130, "mrhmm: interrupted\n", "")
    if who == "python -m mrhmm.cli":  # and without the hook: the version, no warning (-W error makes one fatal)
        proc = subprocess.run([*start, "--version"], check=False, capture_output=True, text=True, cwd=tmp_path, timeout=120)
        assert (proc.returncode, proc.stderr, proc.stdout) == (0, "", "mrhmm 0.1.0\n")


@pytest.mark.parametrize("what", ["--version", "--help"])
@pytest.mark.parametrize("who", ["mrhmm", "python -m mrhmm", "python -m mrhmm.cli"])
def test_the_commands_start_imports_no_stage_nor_numpy(tmp_path, who, what):
    """`mrhmm --version` and `--help` took 1.1–1.7 s, nearly all of it the package's import of the whole API (numba's
    kernels, scipy); the modules in the process at its exit (a ``sitecustomize``'s atexit) hold that they import none
    of it now, nor numpy."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "hook").mkdir()
    (tmp_path / "hook/sitecustomize.py").write_text("import atexit, sys\natexit.register(lambda: print(*sys.modules, file=sys.stderr))\n")
    start = {"mrhmm": [str(Path(sys.executable).parent / "mrhmm")], "python -m mrhmm": [sys.executable, "-m", "mrhmm"],
             "python -m mrhmm.cli": [sys.executable, "-m", "mrhmm.cli"]}[who]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "hook"), *sys.path])}
    proc = subprocess.run([*start, what], check=False, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    modules = proc.stderr.split()
    said = "mrhmm 0.1.0\n" if what == "--version" else "usage: mrhmm"
    assert proc.returncode == 0 and proc.stdout.startswith(said) and "mrhmm._numba_cache" in modules, proc.stderr
    heavy = [m for m in modules if m.split(".")[0] in ("numpy", "numba", "scipy")
             or m.startswith(("mrhmm.generation", "mrhmm.model", "mrhmm.motion", "mrhmm.catch"))]
    assert not heavy, heavy

def test_a_ctrl_c_inside_the_compilers_callback_is_sent_again_not_lost(monkeypatch):
    """numba compiling a kernel (a fresh install's first run) calls back into Python through ctypes, which prints an
    exception raised there as "Exception ignored …" and drops it: the Ctrl-C was lost and the compile broke ("internal
    error (RuntimeError): no compiled obj"). Inside llvmlite the handler sends it again a moment later instead."""
    import signal
    import time

    from mrhmm import _cores

    sent = []
    monkeypatch.setattr(_cores.os, "kill", lambda pid, sig: sent.append(sig))
    from types import SimpleNamespace

    callback = SimpleNamespace(f_globals={"__name__": "llvmlite.binding.executionengine"}, f_back=None)
    hook = SimpleNamespace(f_globals={"__name__": "numba.core.codegen"}, f_back=callback)  # what the callback calls
    _cores._interrupt(signal.SIGINT, hook)  # inside llvmlite's callback: no KeyboardInterrupt there
    time.sleep(_cores.RESEND + 0.2)
    assert sent == [signal.SIGINT]
    with pytest.raises(KeyboardInterrupt):
        _cores._interrupt(signal.SIGINT, __import__("sys")._getframe())


def test_ctrl_c_while_numba_compiles_stops_the_command(tmp_path):
    """The first run after an install compiles numba's kernels (several seconds of `train`); a Ctrl-C at any moment of
    it is "mrhmm: interrupted" and 130 (one of six such moments lost it before, and broke the compile)."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from _helpers import sigint_for_children

    from mrhmm.sim import write_corpus

    write_corpus(tmp_path / "c", n_takes=4, seed=1)
    for k, wait in enumerate((1.5, 2.5, 3.5)):
        env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / f"cache{k}")}  # cold: every kernel compiled
        with sigint_for_children():
            proc = subprocess.Popen([str(Path(sys.executable).parent / "mrhmm"), "train", str(tmp_path / "c"), "-o",
                                     str(tmp_path / "m.npz"), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    text=True, env=env)
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode in (0, 130) and "Exception ignored" not in err, err
        if proc.returncode == 130:
            assert err.strip() == "mrhmm: interrupted", err


def test_help_into_a_pipe_whose_reader_left_is_quiet():
    """`mrhmm --help | head -c0`: argparse's text waits in stdout's buffer and was flushed at exit into the closed pipe,
    so Python printed "Exception ignored … BrokenPipeError" and exited 120; now it is quiet and exits 0 (buffered, as
    at a terminal's pipe: not with PYTHONUNBUFFERED, where the write fails inside argparse, which ignores it)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([sys.executable, "-m", "mrhmm", "--help"], check=False, stdout=w, stderr=subprocess.PIPE, env=env,
                           timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 0 and p.stderr == b""


def test_generate_batch_makes_a_motion_a_row_as_generate_makes_each(builtin_model, tmp_path, capsys):
    """`generate --batch T.csv -o DIR`: each row's three files are what `generate` makes for that row alone (the same
    bytes); rows name their files (or are numbered); a bad table or a row far outside the range is one line naming the
    file and line, with nothing written; the table is an input (never an output)."""
    model = tmp_path / "m.npz"
    builtin_model.save(model)
    table = tmp_path / "balls.csv"
    table.write_text("name,catch_y,vel_z\nlow,100,-8\nhigh,150,-9.5\n")
    assert main(["generate", str(model), "--batch", str(table), "-o", str(tmp_path / "out"), "--frames", "90"]) == 0
    out = capsys.readouterr().out
    assert "generated 2 motions into" in out and "hands to ball median 0.00 cm" in out
    for name, y, vz in (("low", "100", "-8"), ("high", "150", "-9.5")):
        one = tmp_path / f"one_{name}.bvh"
        assert main(["generate", str(model), "-o", str(one), "--factor", f"catch_y={y}", "--factor", f"vel_z={vz}", "--frames", "90"]) == 0
        for ext in (".bvh", ".lab"):
            assert (tmp_path / "out" / f"{name}{ext}").read_bytes() == one.with_suffix(ext).read_bytes()
    capsys.readouterr()
    table.write_text("catch_y\n110\n120\n")
    assert main(["generate", str(model), "--batch", str(table), "-o", str(tmp_path / "numbered")]) == 0
    assert sorted(p.name for p in (tmp_path / "numbered").glob("*.bvh")) == ["row0001.bvh", "row0002.bvh"]
    for text, expect in (("catch_y,speed\n1,2\n", "line 1: column 'speed' is not a factor of the model"),
                         ("catch_y\n110\nabc\n", "line 3: catch_y: expected a number, got 'abc'"),
                         ("name,catch_y\na,110\nA,120\n", "line 3: name 'A' is taken by line 2 already"),
                         ("name,catch_y\n\u00e9,110\ne\u0301,120\n", "line 3: name 'e\u0301' is taken by line 2 already"),
                         ("name,catch_y\n../x,110\n", "name '../x' is not a plain file name"),
                         ("catch_y\n110\n900\n", "line 3 (row0002): factors far outside the training range")):
        table.write_text(text)
        assert main(["generate", str(model), "--batch", str(table), "-o", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err
        assert expect in err and err.count("\n") == 1 and "balls.csv" in err
        assert not (tmp_path / "bad").exists()
    assert main(["generate", str(model), "--batch", str(table), "-o", str(tmp_path / "x.bvh")]) == 2
    assert "with --batch, -o is a folder" in capsys.readouterr().err


def test_generate_batch_refuses_before_the_first_motion_what_a_later_row_would_fail_on(builtin_model, tmp_path, capsys):
    """The second adversarial pass: a pin past a later row's last frame, a name over 255 bytes in UTF-8, and an
    evaluation's metrics.json among the outputs were found after earlier rows were written (or, for the metrics,
    replaced without a backup); each is now refused before any motion, naming the line (or the file)."""
    model = tmp_path / "m.npz"
    builtin_model.save(model)
    table, out = tmp_path / "t.csv", tmp_path / "out"
    table.write_text("name,catch_x\nfirst,0\nsecond,30\n")
    assert main(["generate", str(model), "--batch", str(table), "-o", str(out), "--pin", "Head@400=1,2,3"]) == 2
    assert "t.csv: line 2 (first): a pin at frame 400 is outside this row's motion of" in capsys.readouterr().err
    table.write_text("name,catch_x\nfirst,0\n" + "é" * 130 + ",30\n")
    assert main(["generate", str(model), "--batch", str(table), "-o", str(out)]) == 2
    assert "t.csv: line 3: name 'éé" in capsys.readouterr().err and not out.exists()
    out.mkdir()
    (out / "metrics.json").write_text('{"loto": {}, "corpus": "c"}')
    table.write_text("name,catch_x\nmetrics,0\n")
    assert main(["generate", str(model), "--batch", str(table), "-o", str(out)]) == 2
    assert "metrics.json: holds an evaluation's metrics JSON, not a generation's" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]
    assert main(["generate", str(model), "--batch", str(table), "-o", str(out), "--force"]) == 0
    assert (out / "metrics.json.bak").read_text() == '{"loto": {}, "corpus": "c"}'


def test_the_demo_run_again_replaces_its_own_outputs_without_backups(tmp_path, capsys):
    """`make demo`'s job: the constrained catch meets the ball; run again, every output is its own earlier one (the
    ground truth's BVH and labels kept a backup every run, having no mark of mrhmm's beside them; the render's images
    now carry one)."""
    out = tmp_path / "demo"
    assert main(["demo", str(out)]) == 0
    assert "constrained (the default) 0.00 cm" in capsys.readouterr().out
    assert main(["demo", str(out)]) == 0
    capsys.readouterr()
    assert not [p.name for p in out.rglob("*.bak*")]


def test_the_command_says_each_warning_once(capsys):
    """`evaluate` trains a model a fold and printed the same training warning once for each (nine times on 8 takes)."""
    import warnings

    from mrhmm import cli

    before = warnings.showwarning
    try:
        cli._one_line_warnings()
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            for text in ("catch_z (= 45): the same in every take", "catch_z (= 45): the same in every take", "another"):
                warnings.warn(text, stacklevel=1)
    finally:
        warnings.showwarning = before
    assert capsys.readouterr().err.splitlines() == ["mrhmm: warning: catch_z (= 45): the same in every take", "mrhmm: warning: another"]


def test_info_says_where_corpus_toml_no_longer_counts_the_takes(tmp_path, capsys):
    """`synth` records its takes and frames in corpus.toml; with a take removed since, `info` says the record is old."""
    from mrhmm.sim import write_corpus

    src = write_corpus(tmp_path / "c", n_takes=3, seed=2)
    assert main(["info", str(src)]) == 0
    out = capsys.readouterr().out
    assert "meta         takes = 3\n" in out and "now)" not in out
    frames = int(next(x for x in out.splitlines() if x.startswith("meta         frames = ")).split("= ")[1])
    for ext in ("bvh", "lab", "ball.json"):
        (src / f"take03.{ext}").unlink(missing_ok=True)
    rows = (src / "takes.csv").read_text().splitlines() if (src / "takes.csv").exists() else None
    if rows is not None:
        (src / "takes.csv").write_text("\n".join(r for r in rows if not r.startswith("take03")) + "\n")
    assert main(["info", str(src)]) == 0
    out = capsys.readouterr().out
    assert "meta         takes = 3 (when written; the corpus has 2 now)" in out
    left = int(next(x for x in out.splitlines() if x.startswith("takes ")).split(", ")[1].split()[0])
    assert left < frames and f"meta         frames = {frames} (when written; the corpus has {left} now)" in out

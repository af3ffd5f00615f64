"""The package (#16): `python -m build` makes an sdist and a wheel that carry the viewer's three.js, and the wheel,
installed into a fresh virtual environment away from this checkout (no node_modules, no npm), serves the viewer."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import sysconfig
import tarfile
import time
import urllib.request
import venv
import zipfile
from pathlib import Path

import pytest

import mrhmm
from mrhmm import Corpus
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import write_corpus

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "node_modules" / "three"
SERVED = ("build/three.module.js", "build/three.core.js", "examples/jsm/controls/OrbitControls.js")
pytestmark = pytest.mark.skipif(not (THREE / "build" / "three.module.js").is_file(),
                                reason="node_modules/three is missing (npm ci installs it; make test does)")


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    """sdist and wheel built as a user would (`python -m build`: the wheel is built from the unpacked sdist)."""
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(ROOT)],
                         check=False, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return out


def test_sdist_and_wheel_carry_three_js_and_its_licence(dist):
    wheel, = dist.glob(f"mrhmm-{mrhmm.__version__}-py3-none-any.whl")  # the version comes from mrhmm.__version__
    sdist, = dist.glob(f"mrhmm-{mrhmm.__version__}.tar.gz")
    with zipfile.ZipFile(wheel) as z:
        for f in (*SERVED, "LICENSE", "package.json"):
            assert z.read(f"mrhmm/viz/three/{f}") == (THREE / f).read_bytes(), f
        names = z.namelist()
        meta = z.read(f"mrhmm-{mrhmm.__version__}.dist-info/METADATA").decode()
    assert "mrhmm/__main__.py" in names and "mrhmm/viz/web/index.html" in names and "mrhmm/py.typed" in names
    assert "License-Expression: MIT" in meta and "Classifier: Intended Audience :: Science/Research" in meta
    with tarfile.open(sdist) as t:
        assert f"mrhmm-{mrhmm.__version__}/src/mrhmm/viz/three/build/three.module.js" in t.getnames()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_installed_wheel_serves_the_viewer_without_npm(dist, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    wheel, = dist.glob("*.whl")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps", "--no-index",
                    "--disable-pip-version-check", str(wheel)], check=True, capture_output=True)
    # the dependencies (numpy, starlette, ...) from this environment, after the venv's own site-packages: mrhmm is the
    # wheel's (this environment's editable install is a .pth hook, not processed from a path added this way)
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("MRHMM_THREE", "PYTHONPATH")}
    env["PATH"] = f"{env_dir / 'bin'}:/usr/bin:/bin"

    def run(*args: str) -> str:
        done = subprocess.run(args, check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        return done.stdout

    where = run(str(py), "-c", "import mrhmm; print(mrhmm.__file__)")
    assert where.startswith(str(env_dir)), where
    assert run(str(env_dir / "bin" / "mrhmm"), "--version").strip() == f"mrhmm {mrhmm.__version__}"
    assert run(str(py), "-m", "mrhmm", "--version").strip() == f"mrhmm {mrhmm.__version__}"

    model = tmp_path / "model.npz"
    train(Corpus.load(write_corpus(tmp_path / "corpus", n_takes=4, seed=0)), TrainConfig(iterations=2)).save(model)
    port = free_port()
    server = subprocess.Popen([str(env_dir / "bin" / "mrhmm"), "view", str(model), "--port", str(port)], cwd=tmp_path,
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        base = f"http://127.0.0.1:{port}"
        for _ in range(600):
            try:
                page = urllib.request.urlopen(base + "/", timeout=5).read().decode()
                break
            except OSError:
                assert server.poll() is None, server.communicate()[1]
                time.sleep(0.1)
        else:
            pytest.fail("mrhmm view did not start listening in 60 s")
        assert "three/build/three.module.js" in page
        for f in SERVED:
            assert urllib.request.urlopen(f"{base}/vendor/three/{f}", timeout=5).read() == (THREE / f).read_bytes(), f
    finally:
        server.terminate()
        server.wait(timeout=10)

"""The viewer: API validation (422, never 500), concurrent load on loopback, and the page in headless Chromium."""

import contextlib
import os
import shutil
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from _helpers import needs_three
from starlette.testclient import TestClient

from mrhmm import parse_bvh
from mrhmm.errors import Cancelled
from mrhmm.viz.server import create_app

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def model(builtin_model):
    return builtin_model


@pytest.fixture(scope="module")
def client(model):
    return TestClient(create_app(model))


def test_model_info(client, model):
    info = client.get("/api/model").json()
    assert [f["name"] for f in info["factors"]] == list(model.factor_names)
    assert info["has_baseline"] and info["sequence"] == list(model.default_sequence)
    assert len(info["points"]) == 24 and len(info["bones"]) == 23
    assert client.get("/").status_code == 200 and "importmap" in client.get("/").text


@needs_three
def test_three_is_served(client):
    assert client.get("/vendor/three/build/three.module.js").status_code == 200
    assert client.get("/vendor/three/examples/jsm/controls/OrbitControls.js").status_code == 200


def test_generate(client):
    r = client.post("/api/generate", json={"factors": {"catch_x": 10, "catch_y": 120}, "frames": 90, "baseline": True})
    assert r.status_code == 200
    d = r.json()
    assert d["frames"] == 90 and len(d["positions"]) == 90 and len(d["positions"][0]) == 24 * 3
    assert len(d["channels"][0]) == 60 and len(d["labels"]) == 90 and len(d["ball"]) == 90
    assert d["ball"][d["contact_frame"]] == pytest.approx([10, 120, d["factors"]["catch_z"]], abs=0.01)
    assert len(d["baseline"]["positions"]) == 90 and d["warnings"] == []
    out = client.post("/api/generate", json={"factors": {"catch_x": 60}, "allow_extrapolation": True}).json()
    assert any("catch_x" in w for w in out["warnings"])
    fixed = client.post("/api/generate", json={"factors": {"catch_x": 20}}).json()  # constrained by default
    plain = client.post("/api/generate", json={"factors": {"catch_x": 20}, "constraints": False}).json()
    alias = client.post("/api/generate", json={"factors": {"catch_x": 20}, "constraints": False, "contact_ik": True}).json()
    assert plain["contact_cm"] > 1.0 and fixed["contact_cm"] < 0.01 and alias["contact_cm"] < 0.01
    assert fixed["constrained"] and not plain["constrained"] and plain["contact_unconstrained"] is None
    assert fixed["contact_unconstrained"] == pytest.approx(plain["contact_cm"], abs=1e-6)
    bvh = client.post("/api/bvh", json={"frames": 50})
    assert bvh.status_code == 200 and parse_bvh(bvh.text).n_frames == 50


@pytest.mark.parametrize(
    "body, expect",
    [
        ({"factors": {"speed": 3}}, "unknown factor 'speed'"),
        ({"factors": {"catch_x": "left"}}, "finite number"),
        ({"factors": {"catch_x": True}}, "finite number"),
        ({"factors": [1, 2]}, "'factors' must be an object"),
        ({"frames": 0}, "between 1 and 3000"),
        ({"frames": 10**7}, "between 1 and 3000"),
        ({"frames": 2.5}, "whole number"),
        ({"frames": 5}, "cannot hold"),
        ({"sequence": "stay jump"}, "unknown primitive 'jump'"),
        ({"sequence": 7}, "'sequence' must be"),
        ({"factors": {"catch_x": 900}}, "far outside"),
        ({"colour": "red"}, "unknown fields: 'colour'"),
        ({"factors": 0}, "'factors' must be an object"),  # 0, false, [] were read as no factors
        ({"factors": []}, "'factors' must be an object"),
        ([1, 2, 3], "JSON object"),
    ],
)
def test_invalid_requests_get_422(client, body, expect):
    r = client.post("/api/generate", json=body)
    assert r.status_code == 422 and expect in r.json()["error"]


def test_a_lone_surrogate_in_a_field_name_is_a_422(client):
    """JSON may escape a lone surrogate (\\ud800): the message naming the field could not be encoded, a 500 with a
    traceback in the server's log."""
    r = client.post("/api/generate", content=b'{"\\ud800": 1}', headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "unknown fields: '\\ud800'" in r.json()["error"]


def test_non_json_body(client):
    r = client.post("/api/generate", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "not valid JSON" in r.json()["error"]


@pytest.fixture(scope="module")
def live_server(model):
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(model), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    for _ in range(100):
        try:
            httpx.get(url + "/api/model", timeout=1.0)
            break
        except httpx.HTTPError:
            time.sleep(0.05)
    yield url
    server.should_exit = True
    thread.join(timeout=5)


def test_concurrent_load_on_loopback(live_server):
    """200 requests, valid and invalid mixed, from 16 threads: every answer 200 or 422, and the server stays up."""
    rng = np.random.default_rng(0)

    def one(k: int) -> int:
        body = {"factors": {"catch_x": float(rng.uniform(-30, 45)), "catch_y": float(rng.uniform(80, 170))}, "frames": 100,
                "constraints": k % 4 == 1}  # a constrained catch costs ~10× a plain one: a quarter of them, so load stays load
        if k % 5 == 0:
            body = {"factors": {"catch_x": "x"}}
        return httpx.post(live_server + "/api/generate", json=body, timeout=30.0).status_code

    t0 = time.perf_counter()
    with ThreadPoolExecutor(16) as pool:
        codes = list(pool.map(one, range(200)))
    elapsed = time.perf_counter() - t0
    assert codes.count(200) == 160 and codes.count(422) == 40
    assert httpx.get(live_server + "/api/model", timeout=5.0).status_code == 200
    assert elapsed < 60


def test_a_request_whose_client_leaves_is_cancelled(live_server, monkeypatch):
    """A client that gives up on its request (the page, when newer inputs supersede a slow answer): the server sets
    the generation's ``cancel`` event, so the solve stops instead of holding a worker for seconds."""
    import mrhmm.viz.server.app as app_module

    seen = []

    def until_cancelled(*args, cancel=None, **kwargs):  # a generation that runs until it is cancelled (20 s at most)
        seen.append(cancel.wait(20.0))
        raise Cancelled("stopped")

    monkeypatch.setattr(app_module, "generate_catch", until_cancelled)
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(live_server + "/api/generate", json={"factors": {}, "frames": 100}, timeout=httpx.Timeout(10.0, read=0.5))
    for _ in range(400):
        if seen:
            break
        time.sleep(0.05)
    assert seen == [True]


def test_a_slow_request_whose_client_waits_is_answered(live_server, monkeypatch):
    """The disconnect watch does not cancel a client that is still waiting, however long the generation takes."""
    import mrhmm.viz.server.app as app_module

    real, seen = app_module.generate_catch, []

    def slow(*args, cancel=None, **kwargs):
        seen.append(cancel.wait(1.5))  # 1.5 s of "solving", watching the event
        return real(*args, cancel=cancel, **kwargs)

    monkeypatch.setattr(app_module, "generate_catch", slow)
    r = httpx.post(live_server + "/api/generate", json={"factors": {}, "frames": 100}, timeout=30.0)
    assert r.status_code == 200 and seen == [False]


def test_a_bug_in_generation_is_a_plain_500(model, monkeypatch):
    """An unexpected error inside the worker comes out as itself (a 500; Starlette's error handling sees its type),
    not wrapped in the disconnect watch's task group."""
    import mrhmm.viz.server.app as app_module

    def broken(*args, **kwargs):
        raise ValueError("a bug")

    monkeypatch.setattr(app_module, "generate_catch", broken)
    with pytest.raises(ValueError, match="a bug"):
        TestClient(create_app(model)).post("/api/generate", json={"factors": {}})
    assert TestClient(create_app(model), raise_server_exceptions=False).post("/api/bvh", json={"factors": {}}).status_code == 500


def test_a_client_gone_during_its_upload_is_no_server_error(live_server, caplog):
    """A client that closes its connection half-way through the request body (a hostile or broken one): answered
    (499, unread) without the traceback of an "Exception in ASGI application" in the server's log."""
    host, port = live_server.removeprefix("http://").split(":")
    for _ in range(3):
        with socket.create_connection((host, int(port))) as s:
            s.sendall(f"POST /api/generate HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
                      f"Content-Length: 1000\r\n\r\n{{\"factors\": {{".encode())
    time.sleep(0.5)
    assert httpx.get(live_server + "/api/model", timeout=5.0).status_code == 200
    assert not [r for r in caplog.records if "Exception in ASGI application" in r.getMessage()]


CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]


@contextlib.contextmanager
def loaded_page(live_server, **options):
    """Headless Chromium on the viewer, its first answer shown: (page, the page's errors so far)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(**options)
        problems = []
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto(live_server + "/")
        page.wait_for_function("window.mrhmm && window.mrhmm.responses >= 1 && window.mrhmm.pending === 0", timeout=20000)
        yield page, problems
        browser.close()


@needs_three
def test_page_in_headless_chromium(live_server, tmp_path):
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "Debian's chromium is needed (make test installs it with apt-get)"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1100, "height": 650})
        problems = []
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto(live_server + "/")
        page.wait_for_function("window.mrhmm && window.mrhmm.responses >= 1", timeout=20000)
        page.wait_for_timeout(500)
        # the canvas draws something: its pixels are not all one colour
        shot = tmp_path / "page.png"
        page.locator("canvas").screenshot(path=str(shot))
        import imageio.v3 as iio

        pixels = iio.imread(shot)[..., :3].reshape(-1, 3)
        assert pixels.std(axis=0).max() > 10 and len(np.unique(pixels, axis=0)) > 50
        if os.environ.get("MRHMM_SCREENSHOT"):
            page.screenshot(path=str(DOCS / "viewer.png"))
        # pause on a frame, move a slider: a regeneration follows and the pose at that frame changes
        page.click("#play")
        page.evaluate("() => { const s = document.getElementById('scrub'); s.value = 35; s.dispatchEvent(new Event('input')); }")
        before_key = page.evaluate("window.mrhmm.poseKey")
        before = page.evaluate("window.mrhmm.responses")
        page.evaluate("""() => { const s = document.getElementById('f_catch_y'); s.value = s.min;
                                 s.dispatchEvent(new Event('input')); }""")
        # out of the arms' reach: the nearest motion's search and the aim at the oracle's reach (10-17 s here)
        page.wait_for_function(f"window.mrhmm.responses > {before} && window.mrhmm.pending === 0", timeout=60000)
        page.wait_for_timeout(100)
        assert page.evaluate("window.mrhmm.poseKey") != before_key
        # a value outside the training range shows the warning
        assert page.is_visible("#warning") and "outside the training range" in page.inner_text("#warning")
        page.evaluate("""() => { const s = document.getElementById('f_catch_y'); s.value = 120;
                                 s.dispatchEvent(new Event('input')); }""")
        page.wait_for_function("window.mrhmm.pending === 0 && document.getElementById('warning').hidden", timeout=10000)
        # dragging the catch point moves the ball: the sliders follow and the catch is generated anew
        x0, y0 = page.evaluate("window.mrhmm.markerScreen()")
        before = page.evaluate("window.mrhmm.responses")
        cx = page.evaluate("Number(document.getElementById('f_catch_x').value)")
        page.mouse.move(x0, y0)
        page.mouse.down()
        page.mouse.move(x0 - 30, y0 - 20, steps=5)
        page.mouse.up()
        page.wait_for_function(f"window.mrhmm.responses > {before} && window.mrhmm.pending === 0", timeout=10000)
        assert page.evaluate("Number(document.getElementById('f_catch_x').value)") != cx
        browser.close()
    assert problems == []


@needs_three
def test_the_page_supersedes_a_slow_answer(live_server, model, monkeypatch):
    """One request at a time: inputs that change while an answer is slow (a catch out of reach takes seconds) abort
    it — the server stops its solve — and the page then shows the answer for the inputs as they are, without waiting."""
    import mrhmm.viz.server.app as app_module

    real, outcomes = app_module.generate_catch, []
    high = float(model.factor_max[list(model.factor_names).index("catch_y")])

    def slow_when_high(model_, factors, *args, cancel=None, **kwargs):  # above the training range: 15 s unless cancelled
        if factors["catch_y"] > high and cancel.wait(15.0):
            outcomes.append("cancelled")
            raise Cancelled("stopped")
        outcomes.append("done")
        return real(model_, factors, *args, cancel=cancel, **kwargs)

    monkeypatch.setattr(app_module, "generate_catch", slow_when_high)
    with loaded_page(live_server) as (page, problems):
        set_y = "(v) => { const s = document.getElementById('f_catch_y'); s.value = v; s.dispatchEvent(new Event('input')); }"
        sent = page.evaluate("window.mrhmm.requests")
        page.evaluate(set_y, "9999")  # the slider's top: a slow request
        page.wait_for_function(f"window.mrhmm.requests === {sent + 1}", timeout=5000)
        page.evaluate(set_y, "120")
        page.wait_for_function("window.mrhmm.pending === 0", timeout=10000)  # well before the slow answer's 15 s
        shown, slider = page.evaluate("[window.mrhmm.motion.factors.catch_y, Number(document.getElementById('f_catch_y').value)]")
        assert shown == pytest.approx(slider) and slider < high
        assert page.evaluate("window.mrhmm.aborted") == 1
    assert sorted(outcomes[-2:]) == ["cancelled", "done"] and problems == []  # in either order: two threads


@needs_three
@pytest.mark.parametrize("failure", ["network", "500"])
def test_the_page_recovers_from_a_failed_answer(live_server, failure):
    """A request that fails (the network, or a server error's plain-text 500) while newer inputs wait: the page says
    so and still sends the newest inputs, and ends showing their answer."""
    with loaded_page(live_server) as (page, problems):
        page.evaluate("""(failure) => {  // the next request fails 300 ms after it is sent
            const real = window.fetch;
            let first = true;
            window.fetch = (url, options) => {
                if (!first || url !== '/api/generate') return real(url, options);
                first = false;
                return new Promise((resolve, reject) => setTimeout(() => failure === 'network'
                    ? reject(new TypeError('Failed to fetch'))
                    : resolve(new Response('Internal Server Error', { status: 500, headers: { 'Content-Type': 'text/plain' } })), 300));
            };
        }""", failure)
        set_y = "(v) => { const s = document.getElementById('f_catch_y'); s.value = v; s.dispatchEvent(new Event('input')); }"
        sent = page.evaluate("window.mrhmm.requests")
        page.evaluate(set_y, "100")
        page.wait_for_function(f"window.mrhmm.requests === {sent + 1}", timeout=5000)  # out (and to fail)
        page.evaluate(set_y, "130")
        page.wait_for_function("window.mrhmm.pending === 0", timeout=10000)
        shown, slider = page.evaluate("[window.mrhmm.motion.factors.catch_y, Number(document.getElementById('f_catch_y').value)]")
        assert shown == pytest.approx(slider) and slider > 120
    assert problems == []


@needs_three
def test_a_refused_download_is_said_not_saved(live_server):
    """The BVH download of a request the server refuses (too many frames): its message in the status line, no file."""
    with loaded_page(live_server, accept_downloads=True) as (page, problems):
        downloads = []
        page.on("download", lambda d: downloads.append(d))
        page.evaluate("() => { const s = document.getElementById('frames'); s.value = 5000; s.dispatchEvent(new Event('change')); }")
        page.wait_for_function("window.mrhmm.pending === 0", timeout=10000)
        page.click("#download")
        page.wait_for_function("document.getElementById('status').textContent.startsWith('download: ')", timeout=10000)
        assert "3000" in page.inner_text("#status") and downloads == []
    assert problems == []


@needs_three
def test_view_reports_a_busy_port(tmp_path, model, capsys):
    from mrhmm.cli import main

    path = tmp_path / "m.npz"
    model.save(path)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", str(path), "--port", str(port)]) == 2
    assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err

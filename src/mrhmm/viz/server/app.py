"""`mrhmm view`: serve the viewer page, three.js (the wheel's copy, or a checkout's npm-installed one), and a JSON API.

GET  /api/model      the model's factors (training ranges, means), primitives, skeleton points and bones
POST /api/generate   {"factors": {name: number}, "frames": int | null, "sequence": str | [str] | null,
                      "baseline": bool, "allow_extrapolation": bool, "constraints": bool (default true: contact,
                      holding, planted feet, the floor; "contact_ik" is a deprecated alias)} -> joint positions, BVH channel values,
                      labels, ball path, warnings, the hands' remaining distance from the ball (422 for bad requests)
POST /api/bvh        the same request -> the motion as a BVH file
A request whose client disconnects before its answer is cancelled (the generation stops; answered 499, unread).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import threading
from collections.abc import Callable
from pathlib import Path

import anyio
import anyio.to_thread
import numpy as np
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.requests import ClientDisconnect, Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from ...catch.ball import BALL_RADIUS_CM, path_json
from ...catch.factors import has_ball
from ...catch.generate import CatchGeneration, generate_catch
from ...catch.hands import hand_point_rows, miss_distance
from ...errors import Cancelled, MrhmmError
from ...io.bvh import format_bvh
from ...model.model import Model
from ...motion.motion import frame_rate
from ...motion.skeleton import forward_kinematics
from ...units import cm_per
from ..scene import finite_number

WEB = Path(__file__).resolve().parent.parent / "web"
MAX_FRAMES = 3000  # per request, asked for or implied by the sequence and the factors' durations
MAX_SEQUENCE = 64  # primitives per request
MAX_BODY = 64 * 1024  # bytes of request body
WORKERS = 2  # generations at once (off the event loop); more requests wait their turn
TEST_HOST = "testserver"  # the Host of Starlette's TestClient, accepted only by create_app's default


PACKAGE_THREE = Path(__file__).resolve().parent.parent / "three"  # the copy a wheel carries (setup.py puts it there)


def find_three() -> Path:
    """The three.js files the viewer serves: the package's own copy (a wheel's), else $MRHMM_THREE, else
    node_modules/three above the package's source (a checkout after `npm ci`). Never looked up from the current folder."""
    env = os.environ.get("MRHMM_THREE")
    candidates = [PACKAGE_THREE] + ([Path(env)] if env else [])
    candidates += [p / "node_modules" / "three" for p in Path(__file__).resolve().parents]
    for c in candidates:
        if (c / "build" / "three.module.js").is_file():
            return c
    raise MrhmmError("three.js not found: this mrhmm was installed without its viewer files; install the wheel "
                     "(pip install mrhmm-*.whl), or in a source checkout run `npm ci` (make demo does), or set MRHMM_THREE to a "
                     "three.js package folder (the one holding build/three.module.js: node_modules/three)")


class ThreeFiles:
    """ASGI app serving three.js's ``build/`` and ``examples/jsm/``, looked up at the first request.

    Lazy so that the page and the JSON API work (and are tested) where three.js is not installed;
    ``serve`` checks for it before it starts listening.
    """

    def __init__(self) -> None:
        self._app: Starlette | None = None

    async def __call__(self, scope, receive, send) -> None:
        if self._app is None:
            try:
                root = find_three()
            except MrhmmError as exc:
                await PlainTextResponse(str(exc), status_code=404)(scope, receive, send)
                return
            self._app = Starlette(routes=[Mount("/build", StaticFiles(directory=root / "build")),
                                          Mount("/examples/jsm", StaticFiles(directory=root / "examples" / "jsm"))])
        await self._app(scope, receive, send)


class BadRequest(Exception):
    """A request the API refuses with 422 and this message."""


class Refused(Exception):
    """A request refused before it is read: 413 (too large) or 415 (not JSON)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def parse_request(model: Model, body: object) -> dict:
    """Validate a generation request; BadRequest names what is wrong."""
    if not isinstance(body, dict):
        raise BadRequest("the request body must be a JSON object")
    unknown = set(body) - {"factors", "frames", "sequence", "baseline", "allow_extrapolation", "constraints", "contact_ik"}
    if unknown:
        raise BadRequest(f"unknown fields: {', '.join(repr(k) for k in sorted(unknown))}")  # repr: a lone surrogate is no UTF-8
    factors = body.get("factors")
    factors = {} if factors is None else factors  # 0, false or [] are no object of factors: refused, not read as none
    if not isinstance(factors, dict):
        raise BadRequest("'factors' must be an object of name: number")
    for name, value in factors.items():
        if name not in model.factor_names:
            raise BadRequest(f"unknown factor {name!r}; the model's factors are {', '.join(model.factor_names)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not finite_number(value):
            raise BadRequest(f"factor {name} must be a finite number, got {_short(value)}")
    frames = body.get("frames")
    if frames is not None:
        if isinstance(frames, bool) or not isinstance(frames, int):
            raise BadRequest(f"'frames' must be a whole number or null, got {_short(frames)}")
        if not 1 <= frames <= MAX_FRAMES:
            raise BadRequest(f"'frames' must be between 1 and {MAX_FRAMES}, got {frames}")
    seq = body.get("sequence")
    if seq is not None:
        if isinstance(seq, str):
            seq = seq.split()
        if not isinstance(seq, list) or not seq or not all(isinstance(p, str) for p in seq):
            raise BadRequest("'sequence' must be a string or a list of primitive names")
        if len(seq) > MAX_SEQUENCE:
            raise BadRequest(f"'sequence' has {len(seq)} primitives; at most {MAX_SEQUENCE} per request")
        bad = [p for p in seq if p not in model.primitives]
        if bad:
            raise BadRequest(f"unknown primitive {bad[0]!r}; the model has {', '.join(model.primitives)}")
        if frames is not None and frames < model.states_in(seq):
            raise BadRequest(f"{frames} frames cannot hold the {model.states_in(seq)} states of that sequence")
    elif frames is not None and frames < model.states_in(model.default_sequence):
        raise BadRequest(f"{frames} frames cannot hold the {model.states_in(model.default_sequence)} states of the sequence")
    for key in ("baseline", "allow_extrapolation", "constraints", "contact_ik"):
        if not isinstance(body.get(key, False), bool):
            raise BadRequest(f"'{key}' must be true or false")
    return {"factors": {k: float(v) for k, v in factors.items()}, "frames": frames, "sequence": seq,
            "baseline": body.get("baseline", False), "allow_extrapolation": body.get("allow_extrapolation", False),
            "constraints": body.get("constraints", True) or body.get("contact_ik", False)}


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _param_names(message: str) -> str:
    """Library messages name parameters as `name`: the API's request fields are the same names, quoted."""
    return re.sub(r"`([a-z][a-z_]*)`", r"'\1'", message)


def host_checker(allowed: set[str]) -> Callable[[str], bool]:
    """Whether a Host header names this server: one of ``allowed`` (lower-case names) or an IP literal, each with an
    optional port (an IPv6 literal in brackets, as RFC 3986 writes it; nothing else after them). A page whose own name
    was re-pointed at this address (DNS rebinding) sends its name and is refused."""

    def ok(header: str) -> bool:
        m = re.fullmatch(r"\[([^\]]*)\](?::[0-9]{1,5})?|([^:\[\]]*)(?::[0-9]{1,5})?", header.strip().lower())
        if m is None:  # anything after a bracketed address but its port ('[::1]evil.com'), a second colon, …
            return False
        host = m.group(1) if m.group(1) is not None else m.group(2)
        if host in allowed:
            return True
        try:
            ipaddress.ip_address(host)
        except ValueError:
            return False
        return True

    return ok


def points(gen_motion) -> np.ndarray:
    """Joint and End Site positions (F, J + E, 3)."""
    joints, ends, _ = forward_kinematics(gen_motion.skeleton, gen_motion.values)
    return np.concatenate([joints, ends], axis=1)


def motion_json(gen: CatchGeneration) -> dict:
    """The motion part of an API answer: points per frame (flattened), BVH channel values, labels, segments,
    the hands' remaining distance from the ball at contact in cm (``contact_cm``; the model's units times its
    ``unit_cm``: a CMU model's distances were 5.6× too small under that name; None without a ball) and, when the
    motion was generated under constraints, the unconstrained MLPG's distance, also in cm."""
    pts = points(gen.motion)
    rows = hand_point_rows(gen.motion.skeleton)
    miss = free = None
    if gen.ball is not None and gen.contact_frame is not None and rows is not None:
        miss = gen.length_unit_cm * miss_distance(pts[:, rows], gen.contact_frame, gen.ball[gen.contact_frame])
        if gen.unconstrained is not None:
            free = gen.length_unit_cm * miss_distance(points(gen.unconstrained)[:, rows], gen.contact_frame,
                                                      gen.ball[gen.contact_frame])
    return {
        "frames": gen.motion.n_frames,
        "positions": np.round(pts, 2).reshape(gen.motion.n_frames, -1).tolist(),
        "contact_cm": miss,
        "contact_unconstrained": free,
        "constrained": bool(gen.constraints),
        "channels": np.round(gen.motion.values, 3).tolist(),
        "labels": [s.name for s in gen.segments for _ in range(s.length)],
        "segments": [{"name": s.name, "start": s.start, "end": s.end} for s in gen.segments],
    }


async def watch_disconnect(request: Request, cancel: threading.Event) -> None:
    """Set ``cancel`` when the client disconnects (its body read already: the next ASGI message is the disconnect)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            cancel.set()
            return
        await anyio.sleep(0.05)  # anything else (no server sends more after the body): not a busy loop


def create_app(model: Model, allowed_hosts: set[str] | None = None) -> Starlette:
    """The viewer app for one model.

    Requests must name this server in their Host header (``allowed_hosts``, 'localhost' or an IP literal;
    by default also Starlette's test client); POSTs must be JSON (``Content-Type: application/json``, at
    most MAX_BODY bytes), so that another web page cannot make the viewer work blind; each generation
    is bounded (MAX_FRAMES, MAX_SEQUENCE) and runs in a worker thread, so the others are not stalled; a request
    whose client goes away (the page has newer inputs) is cancelled within a solver iteration, so that it does not
    hold a worker for the seconds an out-of-reach catch takes.
    No CORS headers are sent: other origins cannot read the answers.
    """
    host_ok = host_checker({"localhost", *(h.lower() for h in (allowed_hosts if allowed_hosts is not None else {TEST_HOST}))})
    limiter: list[anyio.CapacityLimiter] = []
    sk = model.representation.skeleton
    n_joints = sk.n_joints
    bones = [[p, j] for j, p in enumerate(sk.parents) if p >= 0] + [[p, n_joints + e] for e, p in enumerate(sk.end_parents)]
    unit_cm = model.unit_cm
    info = {
        # unit: as declared; to_motion: motion units (per second) in one unit of the factor (1 for a plain number)
        "factors": [{"name": n, "min": float(lo), "max": float(hi), "mean": float(mu), "unit": u,
                     "to_motion": (cm_per(u) or unit_cm) / unit_cm}
                    for n, lo, hi, mu, u in zip(model.factor_names, model.factor_min, model.factor_max,
                                                model.train_factors.mean(axis=0), model.factor_units)],
        "primitives": list(model.primitives),
        "sequence": list(model.default_sequence),
        "fps": frame_rate(model.frame_time),
        "points": list(sk.names) + [f"{sk.names[p]} end" for p in sk.end_parents],
        "bones": bones,
        "has_baseline": model.baseline is not None,
        "has_ball": has_ball(model.factor_names),
        "ball_radius": BALL_RADIUS_CM / unit_cm,
        "unit_cm": unit_cm,
    }

    def run(req: dict, cancel: threading.Event) -> tuple[CatchGeneration, CatchGeneration | None]:
        if cancel.is_set():  # gone while it waited for a worker
            raise Cancelled("the client has gone")
        gen = generate_catch(model, req["factors"], req["frames"], req["sequence"], req["allow_extrapolation"],
                             constraints=req["constraints"], max_frames=MAX_FRAMES, cancel=cancel)
        ghost = None
        if req["baseline"] and model.baseline is not None:
            ghost = generate_catch(model.baseline, req["factors"], gen.motion.n_frames, tuple(s.name for s in gen.segments), True,
                                   constraints=False, max_frames=MAX_FRAMES)
        return gen, ghost

    async def request_of(request: Request) -> dict:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise Refused(415, "the request body must be JSON (Content-Type: application/json)")
        length = request.headers.get("content-length", "")
        if length.isdigit() and int(length) > MAX_BODY:
            raise Refused(413, f"the request body is larger than {MAX_BODY} bytes")
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_BODY:
                raise Refused(413, f"the request body is larger than {MAX_BODY} bytes")
        try:
            data = json.loads(body)
        except (ValueError, RecursionError):
            raise BadRequest("the request body is not valid JSON (or nested too deeply)") from None
        return parse_request(model, data)

    async def in_worker(fn: Callable[[], Response]) -> Response:
        if not limiter:
            limiter.append(anyio.CapacityLimiter(WORKERS))
        return await anyio.to_thread.run_sync(fn, limiter=limiter[0])

    def refusal(exc: Exception) -> Response:
        status = exc.status if isinstance(exc, Refused) else 422
        return JSONResponse({"error": _param_names(str(exc))}, status_code=status)

    async def index(request: Request) -> Response:
        return FileResponse(WEB / "index.html")

    async def model_info(request: Request) -> Response:
        return JSONResponse(info)

    def answer(req: dict, cancel: threading.Event) -> Response:
        gen, ghost = run(req, cancel)
        out = motion_json(gen)
        out.update({
            "fps": frame_rate(model.frame_time), "factors": gen.factors, "factor_units": dict(zip(model.factor_names, model.factor_units)),
            "warnings": [_param_names(w) for w in gen.warnings],
            "mahalanobis": gen.mahalanobis, "contact_frame": gen.contact_frame,
            "ball": None if gen.ball is None else path_json(gen.ball, 2),
        })
        if ghost is not None:
            out["baseline"] = {"positions": np.round(points(ghost.motion), 2).reshape(ghost.motion.n_frames, -1).tolist()}
        try:
            return JSONResponse(out)
        except ValueError:
            raise BadRequest("the generated motion holds non-finite numbers (factors too far outside the training range)") from None

    def bvh_answer(req: dict, cancel: threading.Event) -> Response:
        gen, _ = run(req, cancel)
        return PlainTextResponse(format_bvh(gen.motion), headers={"Content-Disposition": 'attachment; filename="mrhmm_catch.bvh"'})

    def endpoint(work: Callable[[dict, threading.Event], Response]):
        """A POST handler: the request validated, ``work`` run in a worker thread with an event set if the client
        disconnects meanwhile (the generation then stops: ``Cancelled``), refusals as 4xx answers."""

        async def handle(request: Request) -> Response:
            try:
                req = await request_of(request)
            except ClientDisconnect:  # gone during its upload
                return Response(status_code=499)
            except (BadRequest, Refused, MrhmmError) as exc:
                return refusal(exc)
            cancel = threading.Event()
            failure: BaseException | None = None
            async with anyio.create_task_group() as tg:  # every error caught inside: the task group would wrap it in a group
                tg.start_soon(watch_disconnect, request, cancel)
                try:
                    response = await in_worker(lambda: work(req, cancel))
                except Cancelled:
                    response = Response(status_code=499)  # nginx's "client closed request": nobody reads it
                except (BadRequest, Refused, MrhmmError) as exc:
                    response = refusal(exc)
                except BaseException as exc:  # noqa: BLE001  (a bug: re-raised as itself below, a 500 as without the watch)
                    failure = exc
                finally:
                    tg.cancel_scope.cancel()
            if failure is not None:
                raise failure
            return response

        return handle

    generate, bvh = endpoint(answer), endpoint(bvh_answer)

    async def favicon(request: Request) -> Response:
        return Response(status_code=204)

    class HostCheck:
        """Refuse (403) any request whose Host header does not name this server."""

        def __init__(self, app) -> None:
            self.app = app

        async def __call__(self, scope, receive, send) -> None:
            if scope["type"] == "http":
                host = dict(scope.get("headers") or []).get(b"host", b"").decode("latin-1")
                if not host_ok(host):
                    await JSONResponse({"error": f"this viewer does not answer for host {host[:80]!r}"},
                                       status_code=403)(scope, receive, send)
                    return
            await self.app(scope, receive, send)

    return Starlette(middleware=[Middleware(HostCheck)], routes=[
        Route("/", index),
        Route("/favicon.ico", favicon),
        Route("/api/model", model_info),
        Route("/api/generate", generate, methods=["POST"]),
        Route("/api/bvh", bvh, methods=["POST"]),
        Mount("/static", StaticFiles(directory=WEB)),
        Mount("/vendor/three", app=ThreeFiles()),
    ])


def serve(model_path: str | Path, host: str = "127.0.0.1", port: int = 8000) -> None:
    """Load the model and serve the viewer until interrupted."""
    import socket

    import uvicorn

    find_three()  # fail before listening, not at the page's first request
    app = create_app(Model.load(model_path), allowed_hosts={host, socket.gethostname(), socket.getfqdn()})
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise MrhmmError(f"cannot listen on {host}:{port}: {exc.strerror}; choose another `port` or `host`") from None
    print(f"mrhmm viewer for {model_path}: http://{host}:{port}/  (Ctrl-C to stop)", flush=True)
    uvicorn.run(app, host=host, port=port, log_level="warning")



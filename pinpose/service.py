"""``pinpose serve``: the pose service for the cell controller (FastAPI + uvicorn).

Endpoints
---------
``POST /v1/locate``
    Body: one cloud (PLY, PCD or NPY; chosen by ``?format=``, else ``Content-Type``, else the
    file's magic bytes). Query parameters mirror ``pinpose locate``'s options (the fields of
    :class:`pinpose.options.LocateOptions`; a range is ``A:B``), plus ``unit`` (mm|m) and
    ``robot_pose`` (``X,Y,Z,RX,RY,RZ`` for an eye-in-hand calibration). The answer is the JSON of
    ``pinpose locate --json``: ``{"status": "ok", "pins": [...], ...}``, or on failure
    ``{"status": "error", "code": ..., "message": ...}`` with 400 (bad input), 422 (nothing found),
    401 (token), 413 (too large) or 500. With ``--watch DIR`` an empty body means "the newest
    complete cloud in DIR".
``GET /healthz``
    ``{"status": "ok"}``, no token needed.
``GET /v1/info``
    Versions, weights, default options, limits.
``GET /docs``, ``GET /openapi.json``
    The OpenAPI page.

Concurrency: requests are received and parsed in parallel, but the pipeline itself runs one
request at a time on one dedicated worker thread: Open3D's RANSAC re-seeds one process-wide RNG
per call and is multi-threaded itself, so two calls must never overlap. Each request has its own
cloud, options and result objects; nothing else is shared. (Open3D 0.20's ``segment_plane`` is not
bit-reproducible from run to run for some seeds even on one thread; that is the pipeline's
concern, not the service's.)
"""

from __future__ import annotations

import hmac
import inspect
import os
import tempfile
import threading
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
from fastapi import Request  # module level: endpoint annotations are resolved from these globals

from .errors import PinposeError, http_status

DEFAULT_MAX_BODY_BYTES = 256 * 1024 * 1024
FORMATS = ("ply", "pcd", "npy")
_CONTENT_TYPES = {
    "application/x-ply": "ply",
    "application/ply": "ply",
    "model/ply": "ply",
    "model/x-ply": "ply",
    "application/x-pcd": "pcd",
    "application/pcd": "pcd",
    "model/x-pcd": "pcd",
    "application/x-npy": "npy",
    "application/npy": "npy",
    "application/x-numpy": "npy",
}


def sniff_format(data: bytes) -> Optional[str]:
    """``"ply"``, ``"pcd"``, ``"npy"`` from a file's first bytes, or ``None``."""
    head = data[:64].lstrip()
    if head.startswith(b"ply"):
        return "ply"
    if data.startswith(b"\x93NUMPY"):
        return "npy"
    if head.startswith((b"# .PCD", b"VERSION", b"FIELDS")):
        return "pcd"
    return None


def choose_format(query_format: Optional[str], content_type: Optional[str], data: bytes) -> str:
    """The body's format: ``?format=`` first, then a specific ``Content-Type``, then magic bytes."""
    if query_format:
        f = query_format.lower().lstrip(".")
        if f not in FORMATS:
            raise PinposeError("UNKNOWN_FORMAT", f"format must be one of {', '.join(FORMATS)}; got {query_format!r}")
        return f
    ct = (content_type or "").split(";")[0].strip().lower()
    if ct in _CONTENT_TYPES:
        return _CONTENT_TYPES[ct]
    sniffed = sniff_format(data)
    if sniffed:
        return sniffed
    raise PinposeError(
        "UNKNOWN_FORMAT",
        f"cannot tell the cloud's format (Content-Type {ct or 'none'!r}); send ?format=ply|pcd|npy "
        "or Content-Type application/x-ply, application/x-pcd or application/x-npy",
    )


# --------------------------------------------------------------------------------------------- engine


@dataclass
class Engine:
    """What the HTTP and TCP front ends share: default options, calibration, the cloud folder,
    and the lock around the pipeline.

    Attributes
    ----------
    defaults : dict
        :class:`~pinpose.options.LocateOptions` fields the server was started with; a request's
        own parameters override them.
    calibration : dict or None
        :func:`pinpose.calib.load_hand_eye` of ``--base-from-camera``.
    euler : str or None
        SciPy Euler sequence of robot poses (and of the TCP answer's angles).
    watcher : pinpose.watch.Watcher or None
        ``--watch DIR``.
    """

    defaults: dict = field(default_factory=dict)
    calibration: Optional[dict] = None
    euler: Optional[str] = None
    watcher: Any = None
    unit: str = "mm"
    lock: threading.Lock = field(default_factory=threading.Lock)
    requests: int = 0

    def __post_init__(self) -> None:
        from .options import make_options

        self.default_options = make_options(**self.defaults)  # fail at start, not per request
        self._executor = None

    def _worker(self):
        from concurrent.futures import ThreadPoolExecutor

        with self.lock:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pinpose-locate")
            return self._executor

    def close(self) -> None:
        """Stop the pipeline worker thread."""
        with self.lock:
            ex, self._executor = self._executor, None
        if ex is not None:
            ex.shutdown(wait=True)

    @property
    def robot_euler(self) -> str:
        return self.euler or (self.calibration or {}).get("euler") or "xyz"

    def options(self, overrides: dict):
        from .options import make_options

        return make_options(**{**self.defaults, **{k: v for k, v in overrides.items() if v is not None}})

    def preload(self) -> None:
        """Load the segmentation network once at start (when the defaults use it).

        Loading includes a throw-away forward pass (:func:`pinpose.segment.infer.get_model`): the
        first pass of a process costs about ten times a later one, and stays off the first request.
        """
        if self.default_options.segmentation != "auto":
            return
        from .segment.infer import get_model  # cached per weights file for the process

        get_model(self.default_options.weights)

    def base_from_camera(self, robot_pose) -> Optional[np.ndarray]:
        from .calib import resolve_base_from_camera

        return resolve_base_from_camera(self.calibration, robot_pose, self.robot_euler)

    def locate_points(self, points: np.ndarray, overrides: dict | None = None, robot_pose=None, load_ms: float = 0.0):
        from .pipeline import locate

        opts = self.options(overrides or {})
        warn = None
        if robot_pose is None and (self.calibration or {}).get("setup") == "eye-in-hand":
            t_base = None  # the camera moves with the flange: no base frame without the shot's pose
            warn = "eye-in-hand calibration but no robot_pose: the base-frame pose is omitted"
        else:
            t_base = self.base_from_camera(robot_pose)
        with self.lock:
            self.requests += 1
        # One worker thread runs every pipeline call: Open3D's RANSAC is itself multi-threaded and
        # re-seeds one process-wide RNG per call, so two calls must never overlap.
        result = self._worker().submit(locate, points, base_from_camera=t_base, options=opts).result()
        result.timing_ms = {"load": load_ms, **result.timing_ms}
        if warn:
            result.warnings.append(warn)
        return result

    def load_bytes(self, data: bytes, fmt: str, unit: Optional[str] = None):
        from .io import load_cloud

        if not data:
            raise PinposeError("EMPTY_CLOUD", "the request body is empty; send a PLY, PCD or NPY cloud")
        fd, tmp = tempfile.mkstemp(prefix="pinpose-", suffix=f".{fmt}")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            cloud = load_cloud(tmp, unit or self.unit)
        finally:
            os.unlink(tmp)
        cloud.source = "<request body>"
        return cloud

    def locate_bytes(self, data: bytes, fmt: str, overrides: dict | None = None, robot_pose=None, unit=None):
        t0 = time.perf_counter()
        cloud = self.load_bytes(data, fmt, unit)
        return self.locate_points(cloud.points, overrides, robot_pose, (time.perf_counter() - t0) * 1e3)

    def latest_path(self) -> Path:
        if self.watcher is None:
            raise PinposeError("BAD_ARGUMENT", "no cloud: the request body is empty and the server watches no folder (start it with --watch DIR)")
        return self.watcher.newest_complete()

    def locate_latest(self, overrides: dict | None = None, robot_pose=None, unit=None):
        from .io import load_cloud

        path = self.latest_path()
        t0 = time.perf_counter()
        cloud = load_cloud(path, unit or self.unit)
        result = self.locate_points(cloud.points, overrides, robot_pose, (time.perf_counter() - t0) * 1e3)
        return result, path


# --------------------------------------------------------------------------------------------- query parameters


def _query_params() -> list[inspect.Parameter]:
    """One optional query parameter per :class:`LocateOptions` field (tuples as ``"A:B"`` strings)."""
    from fastapi import Query

    from .options import LocateOptions

    params = []
    for name, info in LocateOptions.model_fields.items():
        ann = info.annotation
        origin = typing.get_origin(ann)
        args = typing.get_args(ann)
        if origin is typing.Union and type(None) in args:
            inner = [a for a in args if a is not type(None)]
            ann = inner[0] if len(inner) == 1 else str
            origin = typing.get_origin(ann)
        if origin is tuple or ann is tuple or ann not in (int, float, str, bool) and origin is not typing.Literal:
            ann, desc = str, f"{name}: A:B (default {info.default})" if origin is tuple else f"{name}"
        else:
            desc = f"{name} (default {info.default})"
        params.append(
            inspect.Parameter(
                name, inspect.Parameter.KEYWORD_ONLY, default=Query(None, description=desc), annotation=Optional[ann]
            )
        )
    return params


def _tuple_fields() -> set[str]:
    from .options import LocateOptions

    out = set()
    for name, info in LocateOptions.model_fields.items():
        ann = info.annotation
        args = typing.get_args(ann)
        if typing.get_origin(ann) is typing.Union:
            ann = next((a for a in args if a is not type(None)), ann)
        if typing.get_origin(ann) is tuple:
            out.add(name)
    return out


def _parse_overrides(raw: dict) -> dict:
    from .options import parse_range

    tuples = _tuple_fields()
    out = {}
    for k, v in raw.items():
        if v is None:
            continue
        out[k] = parse_range(v) if k in tuples else v
    return out


# --------------------------------------------------------------------------------------------- app


def _error(status: int, code: str, message: str):
    from fastapi.responses import JSONResponse

    return JSONResponse({"status": "error", "code": code, "message": message}, status_code=status)


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("pinpose", "numpy", "open3d-cpu", "open3d", "torch", "opencv-contrib-python-headless", "fastapi", "uvicorn"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    import platform

    out["python"] = platform.python_version()
    return out


def create_app(
    engine: Optional[Engine] = None,
    token: Optional[str] = None,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    tcp_port: Optional[int] = None,
):
    """The FastAPI application. ``token`` (or ``None`` for no auth) guards ``/v1/*``."""
    from fastapi import FastAPI
    from fastapi.concurrency import run_in_threadpool
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse

    engine = engine or Engine()
    engine.preload()
    app = FastAPI(
        title="pinpose",
        version=_versions().get("pinpose", "0"),
        description="Pose of derrick pin end faces from one structured-light point cloud (mm, deg).",
    )
    app.state.engine = engine
    app.state.tcp_port = tcp_port

    @app.exception_handler(RequestValidationError)
    async def _bad_query(request, exc):  # same shape and code as the CLI's bad arguments
        first = exc.errors()[0] if exc.errors() else {"loc": ["?"], "msg": str(exc)}
        loc = ".".join(str(p) for p in first.get("loc", []) if p != "query")
        return _error(400, "BAD_ARGUMENT", f"invalid parameter {loc}: {first.get('msg')}")

    def _authorized(request: Request) -> bool:
        if not token:
            return True
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), token.encode())

    def _unauthorized():
        resp = _error(401, "UNAUTHORIZED", "missing or wrong bearer token (Authorization: Bearer <token>)")
        resp.headers["WWW-Authenticate"] = "Bearer"
        return resp

    @app.get("/healthz", summary="Liveness")
    def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/v1/info", summary="Versions, weights, defaults and limits")
    def info(request: Request):
        if not _authorized(request):
            return _unauthorized()
        calib = engine.calibration
        return {
            "status": "ok",
            "name": "pinpose",
            "versions": _versions(),
            "weights": engine.default_options.weights or ("shipped" if engine.default_options.segmentation == "auto" else None),
            "defaults": engine.default_options.model_dump(),
            "formats": list(FORMATS),
            "max_body_bytes": max_body_bytes,
            "calibration": None if calib is None else {"setup": calib.get("setup"), "euler": engine.robot_euler},
            "watch": str(engine.watcher.folder) if engine.watcher is not None else None,
            "tcp_port": app.state.tcp_port,
            "requests": engine.requests,
        }

    async def locate_endpoint(request: Request, **raw):
        if not _authorized(request):
            return _unauthorized()
        fmt_q = raw.pop("format", None)
        robot_pose = raw.pop("robot_pose", None)
        unit = raw.pop("unit", None)
        length = request.headers.get("content-length")
        if length is not None:
            try:
                if int(length) > max_body_bytes:
                    return _error(413, "TOO_LARGE", f"the body is {int(length)} bytes; the limit is {max_body_bytes}")
            except ValueError:
                return _error(400, "BAD_ARGUMENT", f"bad Content-Length {length!r}")
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > max_body_bytes:
                return _error(413, "TOO_LARGE", f"the body exceeds the limit of {max_body_bytes} bytes")
            chunks.append(chunk)
        data = b"".join(chunks)
        try:
            overrides = _parse_overrides(raw)
            if not data and engine.watcher is not None:
                result, _ = await run_in_threadpool(engine.locate_latest, overrides, robot_pose, unit)
            else:
                fmt = choose_format(fmt_q, request.headers.get("content-type"), data) if data else (fmt_q or "ply")
                result = await run_in_threadpool(engine.locate_bytes, data, fmt, overrides, robot_pose, unit)
        except PinposeError as exc:
            return JSONResponse(exc.to_dict(), status_code=http_status(exc.code))
        except Exception as exc:  # an internal fault: a JSON message, never a traceback
            if os.environ.get("PINPOSE_DEBUG"):
                raise
            return _error(500, "INTERNAL", f"{type(exc).__name__}: {exc}")
        return result.model_dump()

    from fastapi import Query

    extra = [
        inspect.Parameter("format", inspect.Parameter.KEYWORD_ONLY, annotation=Optional[str],
                          default=Query(None, description="ply | pcd | npy (else Content-Type, else magic bytes)")),
        inspect.Parameter("unit", inspect.Parameter.KEYWORD_ONLY, annotation=Optional[str],
                          default=Query(None, description="unit of the body's coordinates: mm (default) or m")),
        inspect.Parameter("robot_pose", inspect.Parameter.KEYWORD_ONLY, annotation=Optional[str],
                          default=Query(None, description="X,Y,Z,RX,RY,RZ (mm, deg): flange pose of the shot, eye-in-hand")),
    ]
    req = inspect.Parameter("request", inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=Request)
    locate_endpoint.__signature__ = inspect.Signature([req, *extra, *_query_params()])
    app.post(
        "/v1/locate",
        summary="Locate the pin end face(s) in the cloud of the request body",
        openapi_extra={
            "requestBody": {
                "required": False,
                "content": {
                    "application/x-ply": {"schema": {"type": "string", "format": "binary"}},
                    "application/x-pcd": {"schema": {"type": "string", "format": "binary"}},
                    "application/x-npy": {"schema": {"type": "string", "format": "binary"}},
                    "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
                },
            }
        },
    )(locate_endpoint)
    return app


# --------------------------------------------------------------------------------------------- running


class Server:
    """uvicorn (HTTP) plus, optionally, the robot TCP interface, started and stopped together.

    ``start()`` returns once both listen; ``stop()`` shuts both down. Used by ``pinpose serve``
    (``run()``, blocking) and by tests (``start()``/``stop()`` in-process).
    """

    def __init__(self, engine: Engine, host: str = "127.0.0.1", port: int = 8080, token: Optional[str] = None,
                 max_body_bytes: int = DEFAULT_MAX_BODY_BYTES, tcp_port: Optional[int] = None, log_level: str = "warning"):
        import uvicorn

        self.engine = engine
        self.host, self.port, self.tcp_port = host, port, tcp_port
        self.app = create_app(engine, token=token, max_body_bytes=max_body_bytes, tcp_port=tcp_port)
        config = uvicorn.Config(self.app, host=host, port=port, log_level=log_level, access_log=False,
                                timeout_graceful_shutdown=5)
        self._uv = uvicorn.Server(config)
        self._thread: Optional[threading.Thread] = None
        self.tcp = None

    def _start_tcp(self) -> None:
        if self.tcp_port is not None:
            from .robot_tcp import RobotTCPServer

            self.tcp = RobotTCPServer(self.engine, self.host, self.tcp_port)
            self.tcp.start()
            self.tcp_port = self.app.state.tcp_port = self.tcp.port

    def start(self, timeout_s: float = 20.0) -> "Server":
        self._start_tcp()
        self._thread = threading.Thread(target=self._uv.run, name="pinpose-http", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._uv.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise PinposeError("BAD_ARGUMENT", f"the HTTP server did not start on {self.host}:{self.port}")
            time.sleep(0.02)
        return self

    def run(self) -> None:
        self._start_tcp()
        try:
            self._uv.run()
        finally:
            if self.tcp is not None:
                self.tcp.stop()
            self.engine.close()

    def stop(self) -> None:
        self._uv.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.tcp is not None:
            self.tcp.stop()
        self.engine.close()

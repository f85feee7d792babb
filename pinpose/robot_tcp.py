"""The robot interface: plain TCP, one comma-separated ASCII line per command and per answer.

Robot controllers (ABB RAPID, FANUC KAREL, KUKA KRL, Yaskawa INFORM) speak sockets with ASCII,
not HTTP+JSON. The protocol is documented in ``docs/robot-interface.md``; in short::

    PING                      -> 0,PONG
    VERSION                   -> 0,pinpose,0.1.0
    LOCATE                    -> 0,N,x,y,z,rx,ry,rz,conf[,x,y,z,rx,ry,rz,conf...]   (base frame)
    LOCATE,X,Y,Z,RX,RY,RZ     -> same, eye-in-hand: the flange pose of the shot
    LOCATE_CAM                -> same, camera frame (no calibration needed)
    QUIT                      -> 0,BYE  (and the server closes the connection)
    anything else / malformed -> STATUS,0,CODE   (the connection stays open)

Every command line gets exactly one answer line (``\\r\\n`` terminated). Numbers: mm and degrees
with 3 decimals; ``conf`` is the pin's confidence in [0, 1], or -1 when there is none.
"""

from __future__ import annotations

import math
import os
import socket
import socketserver
import threading
from typing import Optional

import numpy as np

from .errors import INPUT_CODES, NOT_FOUND_CODES, PinposeError

MAX_LINE = 1024

#: Status codes, the first field of every answer.
OK = 0
NOT_FOUND = 1  # the cloud was read but no (accepted) pin end face was found
BAD_INPUT = 2  # the cloud is unreadable, empty, wrong unit, ...
NO_CLOUD = 3  # no complete cloud in the watched folder (or no --watch)
NOT_CALIBRATED = 4  # base frame asked for without a usable hand-eye calibration
MALFORMED = 5  # a known command with wrong arguments (or a line too long)
UNKNOWN_COMMAND = 6
INTERNAL = 9

STATUS_NAMES = {OK: "OK", NOT_FOUND: "NOT_FOUND", BAD_INPUT: "BAD_INPUT", NO_CLOUD: "NO_CLOUD",
                NOT_CALIBRATED: "NOT_CALIBRATED", MALFORMED: "MALFORMED", UNKNOWN_COMMAND: "UNKNOWN_COMMAND",
                INTERNAL: "INTERNAL"}


def _err(status: int, code: Optional[str] = None) -> str:
    return f"{status},0,{code or STATUS_NAMES[status]}"


def _num(v: float) -> str:
    s = f"{float(v):.3f}"
    return "0.000" if s == "-0.000" else s


def _status_of(code: str) -> int:
    if code in NOT_FOUND_CODES:
        return NOT_FOUND
    if code in INPUT_CODES:
        return BAD_INPUT
    return INTERNAL


def format_pins(result, frame: str, euler: str) -> str:
    """``0,N,x,y,z,rx,ry,rz,conf,...`` for the accepted pins of a :class:`LocateResult`."""
    from .calib import angles_from_rotation

    fields = []
    pins = [p for p in result.pins if p.status == "ok"]
    if not pins:
        return _err(NOT_FOUND, "REJECTED" if result.pins else "NO_PIN")
    for p in pins:
        if frame == "base":
            c, R = p.base.center_mm, p.base.rotation
        else:
            c, R = p.center_mm, p.rotation
        ang = angles_from_rotation(np.asarray(R), euler)
        conf = -1.0 if p.confidence is None or not math.isfinite(p.confidence) else float(p.confidence)
        fields += [_num(v) for v in c] + [_num(v) for v in ang] + [_num(conf)]
    return ",".join([str(OK), str(len(pins)), *fields])


def handle_line(engine, line: str) -> tuple[str, bool]:
    """Answer one command line; returns ``(answer, close)``. Never raises."""
    parts = [t.strip() for t in line.strip().split(",")]
    cmd = parts[0].upper() if parts else ""
    args = parts[1:]
    try:
        if cmd == "PING":
            return ("0,PONG" if not args else _err(MALFORMED)), False
        if cmd == "VERSION":
            from . import __version__

            return (f"0,pinpose,{__version__}" if not args else _err(MALFORMED)), False
        if cmd == "QUIT":
            return "0,BYE", True
        if cmd in ("LOCATE", "LOCATE_CAM"):
            return _locate(engine, cmd, args), False
        if not cmd:
            return _err(MALFORMED, "EMPTY"), False
        return _err(UNKNOWN_COMMAND), False
    except Exception as exc:  # never drop the connection over one command
        if os.environ.get("PINPOSE_DEBUG"):
            import traceback

            traceback.print_exc()
        return _err(INTERNAL, type(exc).__name__.upper()), False


def _locate(engine, cmd: str, args: list[str]) -> str:
    from .calib import parse_pose

    robot_pose = None
    if args:
        if cmd == "LOCATE_CAM" or len(args) != 6:
            return _err(MALFORMED)
        try:
            robot_pose = parse_pose(",".join(args))
        except PinposeError:
            return _err(MALFORMED)
    frame = "camera" if cmd == "LOCATE_CAM" else "base"
    if frame == "base":
        calib = engine.calibration
        if calib is None:
            return _err(NOT_CALIBRATED)
        if robot_pose is None and calib.get("setup") == "eye-in-hand":
            return _err(NOT_CALIBRATED, "NEED_ROBOT_POSE")
        if robot_pose is not None and calib.get("setup") == "eye-to-hand":
            return _err(MALFORMED, "EYE_TO_HAND_TAKES_NO_POSE")
    try:
        path = engine.latest_path()
    except PinposeError as exc:
        return _err(NO_CLOUD, exc.code)
    try:
        from .io import load_cloud

        cloud = load_cloud(path, engine.unit)
        result = engine.locate_points(cloud.points, {}, robot_pose if frame == "base" else None)
    except PinposeError as exc:
        return _err(_status_of(exc.code), exc.code)
    return format_pins(result, frame, engine.robot_euler)


class _Handler(socketserver.StreamRequestHandler):
    def setup(self) -> None:
        super().setup()
        self.server.track(self.connection, True)

    def finish(self) -> None:
        self.server.track(self.connection, False)
        try:
            super().finish()
        except OSError:
            pass

    def handle(self) -> None:
        while True:
            try:
                raw = self.rfile.readline(MAX_LINE + 1)
            except (OSError, ValueError):
                return
            if not raw:
                return  # the client closed
            if len(raw) > MAX_LINE and not raw.endswith(b"\n"):
                # discard the rest of the over-long line, answer once
                while raw and not raw.endswith(b"\n"):
                    try:
                        raw = self.rfile.readline(MAX_LINE + 1)
                    except (OSError, ValueError):
                        return
                answer, close = _err(MALFORMED, "LINE_TOO_LONG"), False
            else:
                try:
                    text = raw.decode("ascii")
                except UnicodeDecodeError:
                    answer, close = _err(MALFORMED, "NOT_ASCII"), False
                else:
                    if not text.strip():
                        continue  # blank keep-alive lines are ignored
                    answer, close = handle_line(self.server.engine, text)
            try:
                self.wfile.write((answer + "\r\n").encode("ascii"))
                self.wfile.flush()
            except OSError:
                return
            if close:
                return


class _TCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, addr, engine):
        self.engine = engine
        self._conns: set = set()
        self._conns_lock = threading.Lock()
        super().__init__(addr, _Handler)

    def track(self, conn, add: bool) -> None:
        with self._conns_lock:
            (self._conns.add if add else self._conns.discard)(conn)

    def close_all(self) -> None:
        with self._conns_lock:
            conns = list(self._conns)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


class RobotTCPServer:
    """The TCP interface on ``host:port`` (port 0 picks a free one; see :attr:`port`)."""

    def __init__(self, engine, host: str = "127.0.0.1", port: int = 0):
        self._srv = _TCPServer((host, port), engine)
        self.host = host
        self.port = self._srv.server_address[1]
        self._thread: Optional[threading.Thread] = None

    def start(self) -> "RobotTCPServer":
        self._thread = threading.Thread(target=self._srv.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="pinpose-tcp", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._thread is not None:
            self._srv.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self._srv.close_all()
        self._srv.server_close()

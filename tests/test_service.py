"""The pose service: the real uvicorn server on a free loopback port, over HTTP and TCP."""

from __future__ import annotations

import io
import json
import socket
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

import pinpose
from pinpose import calib
from pinpose.io import write_pcd, write_ply
from pinpose.service import Engine, Server
from pinpose.testing import analytic_scene
from pinpose.watch import Watcher

TOKEN = "s3cret-token"
LIMIT = 2_000_000  # bytes; the test cloud is ~0.5 MB
HAND_EYE = calib.pose_to_matrix([30.0, -50.0, 110.0, 0.0, 0.0, 90.0])
ROBOT_POSE = "400,-100,700,180,0,90"
pytestmark = pytest.mark.timeout(120)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _npy_bytes(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


@pytest.fixture(scope="module")
def scene():
    return analytic_scene(seed=1, width=320, height=240, tilt_deg=(8.0, -5.0, 0.0))


@pytest.fixture(scope="module")
def files(tmp_path_factory, scene):
    d = tmp_path_factory.mktemp("svc")
    write_ply(d / "cloud.ply", scene["points"])
    write_pcd(d / "cloud.pcd", scene["points"])
    watch = d / "watch"
    watch.mkdir()
    write_ply(watch / "shot_0001.ply", scene["points"])
    he = d / "hand_eye.json"
    he.write_text(json.dumps({"matrix": HAND_EYE.tolist(), "setup": "eye-in-hand", "euler": "xyz"}))
    return {"dir": d, "watch": watch, "hand_eye": he,
            "ply": (d / "cloud.ply").read_bytes(), "pcd": (d / "cloud.pcd").read_bytes(),
            "npy": _npy_bytes(scene["points"])}


@pytest.fixture(scope="module")
def server(files):
    engine = Engine(calibration=calib.load_hand_eye(files["hand_eye"]),
                    watcher=Watcher(files["watch"], settle_s=0.2, wait_s=2.0))
    srv = Server(engine, host="127.0.0.1", port=_free_port(), token=TOKEN, max_body_bytes=LIMIT, tcp_port=0)
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=f"http://127.0.0.1:{server.port}", timeout=60,
                      headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        yield c


def _range(scene) -> str:
    a, b = scene["pin_range_mm"]
    return f"{a}:{b}"


def _strip(d: dict) -> dict:
    d = dict(d)
    d.pop("timing_ms", None)
    return d


def test_health_info_openapi(client, server):
    assert httpx.get(f"http://127.0.0.1:{server.port}/healthz").json() == {"status": "ok"}
    info = client.get("/v1/info").json()
    assert info["defaults"]["ransac_iterations"] == 50 and info["max_body_bytes"] == LIMIT
    assert info["tcp_port"] == server.tcp_port and info["calibration"]["setup"] == "eye-in-hand"
    spec = client.get("/openapi.json").json()
    names = {p["name"] for p in spec["paths"]["/v1/locate"]["post"]["parameters"]}
    assert {"pin_range_mm", "slice_thickness_mm", "ransac_threshold_mm", "seed", "format", "robot_pose"} <= names
    assert {"segment_search", "further_joints", "segment_origins"} <= names  # every LocateOptions field
    assert info["defaults"]["segment_search"] is True


@pytest.mark.parametrize(
    "fmt,how",
    [("ply", {"headers": {"Content-Type": "application/x-ply"}}),
     ("pcd", {"params": {"format": "pcd"}}),
     ("npy", {"headers": {"Content-Type": "application/octet-stream"}})],  # sniffed from the magic bytes
)
def test_good_cloud_matches_python_api(client, files, scene, fmt, how):
    params = {"pin_range_mm": _range(scene), **how.get("params", {})}
    r = client.post("/v1/locate", content=files[fmt], params=params, headers=how.get("headers"))
    assert r.status_code == 200, r.text
    got = r.json()
    want = pinpose.locate(np.asarray(scene["points"], dtype=np.float32).astype(np.float64) if fmt != "npy"
                          else scene["points"], pin_range_mm=scene["pin_range_mm"]).model_dump()
    assert got["status"] == "ok" and len(got["pins"]) == 1
    assert np.allclose(got["pins"][0]["center_mm"], want["pins"][0]["center_mm"], atol=1e-6)
    assert np.linalg.norm(np.subtract(got["pins"][0]["center_mm"], scene["center_mm"])) < 2.0
    assert got["pins"][0]["base"] is None  # eye-in-hand without a robot pose: camera frame only
    assert "load" in got["timing_ms"]


def test_options_and_base_frame(client, files, scene):
    r = client.post("/v1/locate", content=files["ply"],
                    params={"method": "paper", "pin_range_mm": _range(scene), "slice_thickness_mm": 4,
                            "robot_pose": ROBOT_POSE})
    assert r.status_code == 200, r.text
    pin = r.json()["pins"][0]
    assert pin["quality"]["slab_edges_mm"][1] - pin["quality"]["slab_edges_mm"][0] <= 4.0 + 1e-9
    T = calib.pose_to_matrix(calib.parse_pose(ROBOT_POSE)) @ HAND_EYE
    want = T[:3, :3] @ np.array(pin["center_mm"]) + T[:3, 3]
    assert np.allclose(pin["base"]["center_mm"], want, atol=1e-6)


def test_empty_body_reads_the_watched_folder(client, scene):
    r = client.post("/v1/locate", params={"pin_range_mm": _range(scene)})
    assert r.status_code == 200, r.text
    assert np.linalg.norm(np.subtract(r.json()["pins"][0]["center_mm"], scene["center_mm"])) < 2.0


def _bad_inputs(files, scene):
    ply = files["ply"]
    rng = _range(scene)
    flat = scene["points"][scene["labels"] == 1]
    return [
        ("garbage as ply", b"this is not a cloud" * 10, {"format": "ply", "pin_range_mm": rng}, None, 400, "BAD_FILE"),
        ("truncated ply", ply[: len(ply) // 2], {"pin_range_mm": rng}, "application/x-ply", 400, "BAD_FILE"),
        ("unknown format", b"\x00\x01\x02" * 50, {"pin_range_mm": rng}, "application/octet-stream", 400, "UNKNOWN_FORMAT"),
        ("bad format name", ply, {"format": "stl", "pin_range_mm": rng}, None, 400, "UNKNOWN_FORMAT"),
        ("all NaN", _npy_bytes(np.full((100, 3), np.nan)), {"pin_range_mm": rng}, "application/x-npy", 400, "NO_FINITE_POINTS"),
        ("metres read as mm", _npy_bytes(scene["points"] / 1000.0), {"pin_range_mm": rng}, "application/x-npy", 400, "UNIT_MISMATCH"),
        ("bad npy shape", _npy_bytes(np.zeros((10, 2))), {"pin_range_mm": rng}, "application/x-npy", 400, "BAD_FILE"),
        ("no pin range for the paper method", ply, {"method": "paper"}, "application/x-ply", 400, "BAD_ARGUMENT"),
        ("bad range", ply, {"pin_range_mm": "45:25"}, "application/x-ply", 400, "BAD_ARGUMENT"),
        ("non-numeric option", ply, {"pin_range_mm": rng, "ransac_iterations": "many"}, "application/x-ply", 400, "BAD_ARGUMENT"),
        ("zero iterations", ply, {"pin_range_mm": rng, "ransac_iterations": 0}, "application/x-ply", 400, "BAD_ARGUMENT"),
        ("bad robot pose", ply, {"pin_range_mm": rng, "robot_pose": "1,2,3"}, "application/x-ply", 400, "BAD_ARGUMENT"),
        ("plate only", _npy_bytes(flat), {"pin_range_mm": rng}, "application/x-npy", 422, "NO_PIN"),
    ]


def test_bad_inputs(client, files, scene):
    for name, body, params, ctype, status, code in _bad_inputs(files, scene):
        headers = {"Content-Type": ctype} if ctype else {}
        r = client.post("/v1/locate", content=body, params=params, headers=headers)
        assert r.status_code == status, (name, r.text)
        body_json = r.json()
        assert body_json["status"] == "error" and body_json["code"] == code, (name, body_json)
        assert body_json["message"]


def test_oversize_body(client):
    big = b"\0" * (LIMIT + 1)
    r = client.post("/v1/locate", content=big, params={"format": "npy"})
    assert r.status_code == 413 and r.json()["code"] == "TOO_LARGE"

    def chunks():  # no Content-Length: the limit is enforced while streaming
        for _ in range(LIMIT // 65536 + 2):
            yield b"\0" * 65536

    r = client.post("/v1/locate", content=chunks(), params={"format": "npy"})
    assert r.status_code == 413


def test_token(server, files, scene):
    url = f"http://127.0.0.1:{server.port}/v1/locate"
    params = {"pin_range_mm": _range(scene)}
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}, {"Authorization": f"Basic {TOKEN}"}):
        r = httpx.post(url, content=files["ply"], params=params, headers=headers, timeout=30)
        assert r.status_code == 401 and r.json()["code"] == "UNAUTHORIZED", headers
    assert httpx.get(f"http://127.0.0.1:{server.port}/v1/info").status_code == 401


def _numpy_ransac(points, threshold_mm, iterations, seed):
    """A bit-reproducible 3-point RANSAC (Open3D 0.20's segment_plane is not, for some seeds)."""
    rng = np.random.default_rng(seed)
    best, best_count = None, -1
    for _ in range(int(iterations)):
        p = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        inl = np.flatnonzero(np.abs((points - p[0]) @ n) <= threshold_mm)
        if len(inl) > best_count:
            best, best_count = inl, len(inl)
    return best


def test_concurrent_requests_identical(client, files, scene, tmp_path, monkeypatch):
    # The service must add no cross-talk of its own: with a reproducible RANSAC, 16 concurrent
    # requests over two different clouds and two seeds equal the same requests made one by one.
    import pinpose.plane

    monkeypatch.setattr(pinpose.plane, "ransac_plane", _numpy_ransac)
    other = analytic_scene(seed=5, width=320, height=240, tilt_deg=(-6.0, 4.0, 30.0), offset_mm=(20.0, -15.0))
    write_ply(tmp_path / "other.ply", other["points"])
    bodies = {"a": files["ply"], "b": (tmp_path / "other.ply").read_bytes()}
    jobs = [(k, seed) for k in "ab" for seed in (3, 11)]

    def ask(job):
        k, seed = job
        r = client.post("/v1/locate", content=bodies[k], headers={"Content-Type": "application/x-ply"},
                        params={"pin_range_mm": _range(scene), "seed": seed})
        assert r.status_code == 200, r.text
        return r.json()

    single = {job: ask(job) for job in jobs}
    assert _strip(single[("a", 3)]) != _strip(single[("b", 3)])
    work = [jobs[i % len(jobs)] for i in range(16)]
    with ThreadPoolExecutor(16) as pool:
        answers = list(pool.map(ask, work))
    assert len(answers) == 16
    for job, ans in zip(work, answers):
        want = _strip(single[job])
        assert _strip(ans) == want, (job, _diff(_strip(ans), want)[:3])


def _diff(x, y, path=""):
    """Paths where two JSON values differ (for assertion messages)."""
    if isinstance(x, dict) and isinstance(y, dict):
        return [d for k in sorted(set(x) | set(y)) for d in _diff(x.get(k), y.get(k), f"{path}.{k}")]
    if isinstance(x, list) and isinstance(y, list) and len(x) == len(y):
        return [d for i, (u, v) in enumerate(zip(x, y)) for d in _diff(u, v, f"{path}[{i}]")]
    return [] if x == y else [f"{path}: {x!r} != {y!r}"]


# ------------------------------------------------------------------------------------------- TCP


class _Robot:
    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.f = self.sock.makefile("rwb")

    def ask(self, line: bytes | str) -> str:
        self.f.write(line.encode() if isinstance(line, str) else line)
        self.f.flush()
        return self.f.readline().decode().rstrip("\r\n")

    def close(self):
        self.f.close()
        self.sock.close()


@pytest.fixture()
def robot(server):
    r = _Robot(server.tcp_port)
    yield r
    r.close()


def test_tcp_locate_eye_in_hand(robot, server, scene, monkeypatch):
    # the TCP interface takes the server's default options; give it the pin range
    monkeypatch.setitem(server.engine.defaults, "pin_range_mm", tuple(scene["pin_range_mm"]))
    ans = robot.ask(f"LOCATE,{ROBOT_POSE}\n").split(",")
    assert ans[0] == "0" and ans[1] == "1" and len(ans) == 2 + 7, ans
    http = pinpose.locate(np.asarray(scene["points"], np.float32).astype(np.float64), pin_range_mm=scene["pin_range_mm"],
                          base_from_camera=calib.base_from_camera_with_robot_pose(HAND_EYE, ROBOT_POSE))
    base = http.pins[0].base
    assert np.allclose([float(v) for v in ans[2:5]], base.center_mm, atol=2e-3)
    assert np.allclose([float(v) for v in ans[5:8]], base.pose_mm_deg[3:], atol=2e-3)
    assert float(ans[8]) == -1.0 or 0.0 <= float(ans[8]) <= 1.0
    cam = robot.ask("locate_cam\r\n").split(",")
    assert cam[:2] == ["0", "1"] and np.allclose([float(v) for v in cam[2:5]], http.pins[0].center_mm, atol=2e-3)


def test_tcp_errors_keep_the_connection(robot):
    cases = [
        ("PING\n", "0,PONG"),
        ("LOCATE\n", "4,0,NEED_ROBOT_POSE"),  # eye-in-hand without the flange pose
        ("LOCATE,1,2,3\n", "5,0,MALFORMED"),
        ("LOCATE,1,2,3,4,5,six\n", "5,0,MALFORMED"),
        ("LOCATE,1,2,3,4,5,nan\n", "5,0,MALFORMED"),
        ("LOCATE_CAM,1\n", "5,0,MALFORMED"),
        ("FLY,TO,THE,MOON\n", "6,0,UNKNOWN_COMMAND"),
        (",,,\n", "5,0,EMPTY"),
        (b"PING\xff\xfe\n", "5,0,NOT_ASCII"),
        ("X" * 5000 + "\n", "5,0,LINE_TOO_LONG"),
        ("PING,extra\n", "5,0,MALFORMED"),
        ("VERSION\n", f"0,pinpose,{pinpose.__version__}"),
        ("ping\r\n", "0,PONG"),
    ]
    for line, want in cases:
        assert robot.ask(line) == want, line
    assert robot.ask("QUIT\n") == "0,BYE"
    assert robot.f.readline() == b""  # the server closed


def test_tcp_without_calibration_or_cloud(tmp_path, scene):
    empty = tmp_path / "empty"
    empty.mkdir()
    from pinpose.robot_tcp import RobotTCPServer

    srv = RobotTCPServer(Engine(watcher=Watcher(empty, settle_s=0.1, wait_s=0.2), defaults={"method": "paper"}),
                         "127.0.0.1", 0).start()
    try:
        r = _Robot(srv.port)
        assert r.ask("LOCATE\n") == "4,0,NOT_CALIBRATED"
        assert r.ask(f"LOCATE,{ROBOT_POSE}\n") == "4,0,NOT_CALIBRATED"
        assert r.ask("LOCATE_CAM\n") == "3,0,FILE_NOT_FOUND"
        write_ply(empty / "a.ply", scene["points"])
        assert r.ask("LOCATE_CAM\n") == "2,0,BAD_ARGUMENT"  # the paper method without a pin range
        r.close()
    finally:
        srv.stop()


def test_server_without_watch_refuses_empty_body():
    srv = Server(Engine(), host="127.0.0.1", port=_free_port()).start()
    try:
        r = httpx.post(f"http://127.0.0.1:{srv.port}/v1/locate", content=b"", timeout=30)
        assert r.status_code == 400 and r.json()["code"] == "EMPTY_CLOUD"
    finally:
        srv.stop()


def test_example_client_both_interfaces(server, files, scene, monkeypatch, tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("pinpose_example_client",
                                                  Path(__file__).resolve().parents[1] / "examples" / "client.py")
    client_mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(client_mod)
    ans = client_mod.locate_http(f"http://127.0.0.1:{server.port}", files["dir"] / "cloud.ply", TOKEN, ROBOT_POSE,
                                 pin_range_mm=_range(scene))
    assert ans["pins"][0]["base"] is not None
    with pytest.raises(RuntimeError, match="401"):
        client_mod.locate_http(f"http://127.0.0.1:{server.port}", files["dir"] / "cloud.ply", "bad", None)
    monkeypatch.setitem(server.engine.defaults, "pin_range_mm", tuple(scene["pin_range_mm"]))
    link = client_mod.RobotLink("127.0.0.1", server.tcp_port, timeout_s=30)
    try:
        pins = link.locate(ROBOT_POSE)
        assert len(pins) == 1 and np.allclose(pins[0][:3], ans["pins"][0]["base"]["center_mm"], atol=2e-3)
        with pytest.raises(RuntimeError, match="status 4"):
            link.locate()
    finally:
        link.close()


def test_watcher_takes_only_complete_files(tmp_path, files):
    import os
    import threading

    w = Watcher(tmp_path, settle_s=0.3, wait_s=0.2)
    with pytest.raises(pinpose.PinposeError):
        w.newest_complete()
    old = tmp_path / "a.ply"
    old.write_bytes(files["ply"])
    os.utime(old, (time.time() - 10, time.time() - 10))
    (tmp_path / ".b.ply").write_bytes(files["ply"])  # hidden: a writer's temporary
    (tmp_path / "c.ply.part").write_bytes(files["ply"])
    (tmp_path / "notes.txt.tmp").write_bytes(b"x")
    assert w.newest_complete() == old
    # a file still being written (its mtime keeps moving) is skipped in favour of the complete one
    growing = tmp_path / "d.ply"
    stop = threading.Event()

    def writer():
        with growing.open("wb") as fh:
            while not stop.is_set():
                fh.write(b"\0" * 1000)
                fh.flush()
                time.sleep(0.05)

    t = threading.Thread(target=writer)
    t.start()
    try:
        time.sleep(0.1)
        assert w.newest_complete() == old
    finally:
        stop.set()
        t.join()
    # once it has settled it is the newest complete file
    time.sleep(0.35)
    assert w.newest_complete() == growing
    # renamed in (written elsewhere first): taken once quiet for settle_s since its last write,
    # at once when that write is older
    staged = tmp_path.parent / f"{tmp_path.name}_staging.ply"
    staged.write_bytes(files["ply"])
    os.replace(staged, tmp_path / "e.ply")
    assert Watcher(tmp_path, settle_s=0.3, wait_s=2.0).newest_complete() == tmp_path / "e.ply"
    staged.write_bytes(files["ply"])
    t_old = time.time() - 5
    os.utime(staged, (t_old, t_old))
    os.replace(staged, tmp_path / "f.ply")
    start = time.monotonic()
    assert Watcher(tmp_path, settle_s=0.3, wait_s=2.0).newest_complete() == tmp_path / "e.ply"  # f's mtime is older
    assert time.monotonic() - start < 0.25
    assert Watcher(tmp_path, settle_s=0.0, max_age_s=0.05).newest_complete  # constructible
    time.sleep(0.1)
    with pytest.raises(pinpose.PinposeError, match="older than"):
        Watcher(tmp_path, settle_s=0.0, max_age_s=0.05).newest_complete()


def test_min_pin_diameter_per_request(client, files):
    """A request's ``min_pin_diameter_mm`` sets robust's TOO_SMALL limit for that call only."""
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust", "min_pin_diameter_mm": 500})
    assert r.status_code == 200, r.text
    assert all(p["reason"] == "TOO_SMALL" for p in r.json()["pins"])
    assert all(p["reason_detail"].endswith(" < 500") for p in r.json()["pins"])  # this request's limit
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust"})
    assert r.status_code == 200 and r.json()["pins"][0]["status"] == "ok"
    assert r.json()["pins"][0]["reason_detail"] is None
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust", "max_pin_diameter_mm": 30})
    assert r.status_code == 200 and all(p["reason"] == "TOO_LARGE" for p in r.json()["pins"])
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust", "max_pin_diameter_mm": 10})
    assert r.status_code == 400 and r.json()["code"] == "BAD_ARGUMENT"  # not above min_pin_diameter_mm


def test_strays_per_request(client, files):
    """The result says what ``strays`` found; a request may turn the stage off, and a bad value is a 400."""
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust"})
    assert r.status_code == 200 and r.json()["stray_points"] == 0 and r.json()["stray_share"] >= 0
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust", "strays": "off"})
    assert r.status_code == 200 and r.json()["stray_share"] == 0.0
    r = client.post("/v1/locate", content=files["ply"], params={"method": "robust", "strays": "sometimes"})
    assert r.status_code == 400 and r.json()["code"] == "BAD_ARGUMENT"

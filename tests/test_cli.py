"""The ``pinpose locate`` command as a user runs it: a real subprocess, real files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinpose.io import write_ply

from conftest import two_joints
from test_io import _codes

PINPOSE = [sys.executable, "-m", "pinpose"]


def run(*args):
    return subprocess.run([*PINPOSE, *map(str, args)], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def files(tmp_path_factory, scene):
    d = tmp_path_factory.mktemp("cli")
    write_ply(d / "scene.ply", scene["points"])
    np.save(d / "scene_m.npy", scene["points"] / 1000)
    (d / "hand_eye.json").write_text(json.dumps({"matrix": np.eye(4).tolist()}))
    (d / "bad_eye.json").write_text(json.dumps({"matrix": np.ones((4, 4)).tolist()}))
    return d


def test_locate_json(files, scene):
    a, b = scene["pin_range_mm"]
    r = run("locate", files / "scene.ply", "--pin-range", f"{a}:{b}", "--json", "--base-from-camera", files / "hand_eye.json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)  # stdout holds exactly one JSON object
    assert d["status"] == "ok"
    pin = d["pins"][0]
    assert np.linalg.norm(np.subtract(pin["center_mm"], scene["center_mm"])) < 0.5
    assert np.allclose(pin["base"]["center_mm"], pin["center_mm"])
    assert "load" in d["timing_ms"] and "strays" in d["timing_ms"]
    assert d["stray_points"] == 0 and 0 <= d["stray_share"] < 0.006 and d["warnings"] == []  # a clean scan


def test_locate_table_and_metres(files, scene):
    a, b = scene["pin_range_mm"]
    r = run("locate", files / "scene_m.npy", "--unit", "m", "--pin-range", f"{a}:{b}")
    assert r.returncode == 0, r.stderr
    assert "centre X mm" in r.stdout


@pytest.mark.parametrize(
    "args, code, rc",
    [
        (["--pin-range", "40:20"], "BAD_ARGUMENT", 2),
        (["--pin-range", "20:40", "--slice-thickness", "0"], "BAD_ARGUMENT", 2),
        (["--pin-range", "20:40", "--ransac-threshold", "-1"], "BAD_ARGUMENT", 2),
        (["--pin-range", "abc"], "BAD_ARGUMENT", 2),
        (["--pin-range", "20:40", "--strays", "sometimes"], "BAD_ARGUMENT", 2),
        (["--pin-range", "300:400"], "NO_PIN", 3),
    ],
)
def test_locate_bad_arguments(files, args, code, rc):
    r = run("locate", files / "scene.ply", "--json", *args)
    assert r.returncode == rc
    d = json.loads(r.stdout)
    assert d == {"status": "error", "code": code, "message": d["message"]}
    assert "Traceback" not in r.stderr


def test_locate_metres_declared_as_mm(files):
    r = run("locate", files / "scene_m.npy", "--pin-range", "20:40", "--json")
    assert r.returncode == 2 and json.loads(r.stdout)["code"] == "UNIT_MISMATCH"
    assert "--unit m" in json.loads(r.stdout)["message"]


def test_locate_bad_calibration(files):
    r = run("locate", files / "scene.ply", "--pin-range", "20:40", "--json", "--base-from-camera", files / "bad_eye.json")
    assert r.returncode == 2 and json.loads(r.stdout)["code"] == "BAD_CALIBRATION"


def test_locate_bad_files_json_only_on_stdout(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform([-100, -100, 400], [100, 100, 600], (500, 3))
    for name, code in _codes(tmp_path, pts).items():
        r = run("locate", tmp_path / name, "--pin-range", "20:40", "--json")
        assert r.returncode == 2, name
        assert json.loads(r.stdout)["code"] == code, name  # Open3D's prints never reach stdout
        assert "Traceback" not in r.stderr


def test_locate_no_plane_and_degenerate(tmp_path):
    rng = np.random.default_rng(0)
    np.save(tmp_path / "blob.npy", rng.uniform([-100, -100, 400], [100, 100, 600], (300, 3)))
    np.save(tmp_path / "line.npy", np.outer(np.linspace(0, 100, 50), [1, 2, 3]) + [0, 0, 500])
    np.save(tmp_path / "two.npy", np.array([[0, 0, 500.0], [50, 0, 500]]))
    r = run("locate", tmp_path / "blob.npy", "--pin-range", "20:40", "--ransac-threshold", "0.05", "--json")
    assert r.returncode == 3 and json.loads(r.stdout)["code"] == "NO_PLANE"
    r = run("locate", tmp_path / "line.npy", "--pin-range", "20:40", "--json")
    assert r.returncode == 2 and json.loads(r.stdout)["code"] == "DEGENERATE_CLOUD"
    r = run("locate", tmp_path / "two.npy", "--pin-range", "20:40", "--json")
    assert r.returncode == 2 and json.loads(r.stdout)["code"] == "TOO_FEW_POINTS"


def test_demo_example_is_accurate():
    root = Path(__file__).resolve().parents[1]
    truth = json.loads((root / "examples/scan_truth.json").read_text())["pins"][0]
    for args in (["--method", "paper", "--pin-range", "28:40"], []):  # the paper's method, then the default (robust)
        r = run("locate", root / "examples/scan.ply", "--json", *args)
        pin = json.loads(r.stdout)["pins"][0]
        assert np.linalg.norm(np.subtract(pin["center_mm"], truth["center_mm"])) < 0.5


def test_locate_eye_in_hand_robot_pose_and_pictures(files, scene, tmp_path):
    from pinpose.calib import pose_to_matrix

    a, b = scene["pin_range_mm"]
    x = np.eye(4)
    x[:3, 3] = [10, 20, 150]
    (tmp_path / "eih.json").write_text(json.dumps({"matrix": x.tolist(), "setup": "eye-in-hand", "euler": "xyz"}))
    pose = [400, -200, 800, 180, 0, 90]
    r = run("locate", files / "scene.ply", "--method", "paper", "--pin-range", f"{a}:{b}", "--json",
            "--base-from-camera", tmp_path / "eih.json", "--robot-pose", ",".join(map(str, pose)), "--render", tmp_path / "r.png", "--render-slices", tmp_path / "s.png")
    assert r.returncode == 0, r.stdout + r.stderr
    pin = json.loads(r.stdout)["pins"][0]
    t = pose_to_matrix(pose, "xyz") @ x
    assert np.allclose(pin["base"]["center_mm"], t[:3, :3] @ np.array(pin["center_mm"]) + t[:3, 3], atol=1e-6)
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG" and (tmp_path / "s.png").stat().st_size > 1000
    r = run("locate", files / "scene.ply", "--pin-range", f"{a}:{b}", "--json", "--base-from-camera", tmp_path / "eih.json")
    assert r.returncode == 2 and json.loads(r.stdout)["code"] == "BAD_ARGUMENT"  # eye-in-hand needs the pose


def test_locate_further_joints(tmp_path, scene):
    """``--further-joints`` (the network, then the whole cloud by geometry with the network's word on
    each pin found there): two joints side by side, both located, one JSON object."""
    pts, _, second = two_joints(scene)
    write_ply(tmp_path / "two.ply", pts)
    for extra in ([], ["--no-segment-search"]):  # with and without the segmentation's own search
        r = run("locate", tmp_path / "two.ply", "--further-joints", "--json", *extra)
        assert r.returncode == 0, r.stderr
        pins = [p for p in json.loads(r.stdout)["pins"] if p["status"] == "ok"]
        for c in (np.asarray(scene["center_mm"]), second):
            assert min(np.linalg.norm(np.subtract(p["center_mm"], c)) for p in pins) < 0.5


def test_locate_min_pin_diameter(files):
    """``--min-pin-diameter``: the example pin (about 60 mm) refused TOO_SMALL above its size, a bad
    value a clear error."""
    r = run("locate", files / "scene.ply", "--segmentation", "none", "--min-pin-diameter", "80", "--json")
    assert r.returncode == 0, r.stderr
    pin = json.loads(r.stdout)["pins"][0]
    assert pin["status"] == "rejected" and pin["reason"] == "TOO_SMALL"
    assert pin["reason_detail"].startswith("pin_span_mm ") and pin["reason_detail"].endswith(" < 80")
    r = run("locate", files / "scene.ply", "--segmentation", "none", "--max-pin-diameter", "40", "--json")
    assert r.returncode == 0, r.stderr
    pin = json.loads(r.stdout)["pins"][0]
    assert pin["status"] == "rejected" and pin["reason"] == "TOO_LARGE" and pin["reason_detail"].endswith(" > 40")
    bad = run("locate", files / "scene.ply", "--segmentation", "none", "--min-pin-diameter", "-3", "--json")
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert bad.returncode == 2 and json.loads(bad.stdout)["code"] == "BAD_ARGUMENT"


def test_locate_draws_the_truth_on_its_render(files, scene, tmp_path):
    """``--truth`` with ``--render``: the truth pin is drawn on the picture (magenta), not only
    printed beside the answer."""
    import matplotlib.image as mpimg

    (tmp_path / "truth.json").write_text(json.dumps({"pins": [{"center_mm": scene["center_mm"].tolist(),
                                                               "normal": scene["normal"].tolist()}]}))
    a, b = scene["pin_range_mm"]
    magenta = {}
    for name, extra in (("plain", []), ("truth", ["--truth", tmp_path / "truth.json"])):
        r = run("locate", files / "scene.ply", "--pin-range", f"{a}:{b}", "--render", tmp_path / f"{name}.png", *extra)
        assert r.returncode == 0, r.stderr
        img = mpimg.imread(tmp_path / f"{name}.png")[..., :3]
        magenta[name] = int(np.sum((img[..., 0] > 0.8) & (img[..., 1] < 0.3) & (img[..., 2] > 0.8)))
    assert "truth" in r.stdout  # the errors are still printed
    assert magenta["plain"] == 0 and magenta["truth"] > 50

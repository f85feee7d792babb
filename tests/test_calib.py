"""Hand-eye calibration on synthetic, exactly known transforms (plus noise)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pinpose import calib
from pinpose.errors import PinposeError


def _T(rotvec_deg, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.deg2rad(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


def _angle_deg(A, B):
    return float(np.rad2deg(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))


def make_stations(setup, n=15, noise_mm=0.05, noise_deg=0.01, euler="xyz", seed=0):
    """Robot and target pose tables for a known hand-eye transform; returns (robot, target, X_true)."""
    rng = np.random.default_rng(seed)
    X = _T([10.0, -5.0, 90.0], [35.0, -60.0, 120.0])  # camera -> flange (or camera -> base)
    fixed = _T([170.0, 10.0, -20.0], [600.0, 150.0, -200.0])  # target in base (or target in flange)
    robot, target = [], []
    for _ in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        T_bg = _T(axis * rng.uniform(10, 40), [500, 0, 800] + rng.uniform(-150, 150, 3)) @ _T([180, 0, 0], [0, 0, 0])
        if setup == "eye-in-hand":
            T_ct = np.linalg.inv(X) @ np.linalg.inv(T_bg) @ fixed
        else:
            T_ct = np.linalg.inv(X) @ T_bg @ fixed
        pose_r = calib.matrix_to_pose(T_bg, euler)
        pose_t = calib.matrix_to_pose(T_ct, euler)
        pose_r[:3] += rng.normal(scale=noise_mm, size=3)
        pose_r[3:] += rng.normal(scale=noise_deg, size=3)
        pose_t[:3] += rng.normal(scale=noise_mm, size=3)
        pose_t[3:] += rng.normal(scale=noise_deg, size=3)
        robot.append(pose_r)
        target.append(pose_t)
    return np.array(robot), np.array(target), X


@pytest.mark.parametrize("setup", calib.SETUPS)
@pytest.mark.parametrize("method", calib.METHODS)
def test_recovers_known_transform(setup, method):
    robot, target, X = make_stations(setup)
    res = calib.calibrate_hand_eye(robot, target, setup=setup, method=method)
    assert np.linalg.norm(res.matrix[:3, 3] - X[:3, 3]) < 0.5
    assert _angle_deg(res.matrix, X) < 0.1
    assert len(res.residuals) == len(robot)
    assert res.rms_translation_mm < 1.0 and res.rms_rotation_deg < 0.2
    assert res.refined


@pytest.mark.parametrize("setup", calib.SETUPS)
@pytest.mark.parametrize("method", ["tsai", "park", "horaud", "shah"])
def test_raw_opencv_methods_are_accurate_too(setup, method):
    robot, target, X = make_stations(setup, seed=1)
    res = calib.calibrate_hand_eye(robot, target, setup=setup, method=method, refine=False)
    assert not res.refined
    assert np.linalg.norm(res.matrix[:3, 3] - X[:3, 3]) < 0.5
    assert _angle_deg(res.matrix, X) < 0.1


@pytest.mark.parametrize("euler", ["ZYX", "zyx", "XYZ", "rotvec"])
def test_euler_conventions(euler):
    robot, target, X = make_stations("eye-in-hand", euler=euler, seed=3)
    res = calib.calibrate_hand_eye(robot, target, setup="eye-in-hand", method="park", euler=euler)
    assert np.linalg.norm(res.matrix[:3, 3] - X[:3, 3]) < 0.5
    assert _angle_deg(res.matrix, X) < 0.1
    # the wrong convention must not be silently accepted as a good calibration
    if euler != "rotvec":
        wrong = "xyz" if euler != "xyz" else "zyx"
        bad = calib.calibrate_hand_eye(robot, target, setup="eye-in-hand", method="park", euler=wrong)
        assert bad.rms_translation_mm > 1.0 or _angle_deg(bad.matrix, X) > 1.0


def test_noise_free_is_exact():
    robot, target, X = make_stations("eye-to-hand", noise_mm=0, noise_deg=0)
    res = calib.calibrate_hand_eye(robot, target, setup="eye-to-hand", method="tsai")
    assert np.allclose(res.matrix, X, atol=1e-5)
    assert res.rms_translation_mm < 1e-5


def test_refuses_too_few_poses():
    robot, target, _ = make_stations("eye-in-hand", n=2)
    with pytest.raises(PinposeError) as e:
        calib.calibrate_hand_eye(robot, target)
    assert e.value.code == "BAD_CALIBRATION" and "at least 3" in e.value.message


def test_refuses_parallel_axes():
    # every station rotates about the same (z) axis: the offset along z is unobservable
    X = _T([0, 0, 30], [10, 20, 30])
    fixed = _T([0, 0, 0], [500, 0, 0])
    robot, target = [], []
    for k in range(6):
        T_bg = _T([0, 0, 15.0 * k], [400 + 10 * k, 5 * k, 600])
        robot.append(calib.matrix_to_pose(T_bg))
        target.append(calib.matrix_to_pose(np.linalg.inv(X) @ np.linalg.inv(T_bg) @ fixed))
    with pytest.raises(PinposeError) as e:
        calib.calibrate_hand_eye(np.array(robot), np.array(target))
    assert e.value.code == "BAD_CALIBRATION" and "parallel" in e.value.message


def test_refuses_mismatched_counts_and_pure_translation():
    robot, target, _ = make_stations("eye-in-hand", n=5)
    with pytest.raises(PinposeError, match="one row per station"):
        calib.calibrate_hand_eye(robot, target[:4])
    robot[:, 3:] = robot[0, 3:]  # translations only
    with pytest.raises(PinposeError, match="degenerate"):
        calib.calibrate_hand_eye(robot, target)


def test_bad_arguments():
    robot, target, _ = make_stations("eye-in-hand", n=4)
    for kw in ({"method": "magic"}, {"setup": "eye-on-foot"}, {"euler": "xxy"}, {"euler": "xYz"}):
        with pytest.raises(PinposeError) as e:
            calib.calibrate_hand_eye(robot, target, **kw)
        assert e.value.code == "BAD_ARGUMENT"


def test_csv_round_trip_and_errors(tmp_path):
    robot, _, _ = make_stations("eye-in-hand", n=4)
    p = tmp_path / "r.csv"
    calib.write_pose_csv(p, robot)
    assert np.allclose(calib.read_pose_csv(p), robot, atol=1e-5)
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z,a,b,c\n1,2,3,4,5,6\n")
    with pytest.raises(PinposeError, match="header"):
        calib.read_pose_csv(bad)
    bad.write_text(",".join(calib.POSE_HEADER) + "\n1,2,3,4,five,6\n")
    with pytest.raises(PinposeError, match="row 2"):
        calib.read_pose_csv(bad)
    with pytest.raises(PinposeError) as e:
        calib.read_pose_csv(tmp_path / "missing.csv")
    assert e.value.code == "FILE_NOT_FOUND"


def test_save_load_and_robot_pose(tmp_path):
    robot, target, X = make_stations("eye-in-hand", noise_mm=0, noise_deg=0)
    res = calib.calibrate_hand_eye(robot, target)
    p = tmp_path / "he.json"
    calib.save_hand_eye(res, p)
    data = json.loads(p.read_text())
    assert np.asarray(data["matrix"]).shape == (4, 4) and data["setup"] == "eye-in-hand"
    loaded = calib.load_hand_eye(p)
    assert np.allclose(loaded["matrix"], X, atol=1e-5)
    # a point seen by the camera at station 0 maps to base through robot pose @ hand-eye
    T = calib.base_from_camera_with_robot_pose(loaded["matrix"], ",".join(str(v) for v in robot[0]))
    T_bg = calib.pose_to_matrix(robot[0])
    assert np.allclose(T, T_bg @ X, atol=1e-4)
    # the target origin seen from the camera lands on the fixed target position in base
    T_ct = calib.pose_to_matrix(target[0])
    assert np.allclose((T @ T_ct)[:3, 3], [600.0, 150.0, -200.0], atol=1e-3)
    with pytest.raises(PinposeError):
        calib.parse_pose("1,2,3")
    with pytest.raises(PinposeError):
        calib.parse_pose("1,2,3,4,5,x")
    p.write_text(json.dumps({"matrix": [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}))
    with pytest.raises(PinposeError, match="rigid"):
        calib.load_hand_eye(p)


def _cell_app():
    import typer

    from pinpose.commands import cell

    app = typer.Typer()
    cell.register(app)
    return app


def test_cli_calibrate_handeye(tmp_path):
    from typer.testing import CliRunner

    robot, target, X = make_stations("eye-in-hand", euler="ZYX")
    calib.write_pose_csv(tmp_path / "r.csv", robot)
    calib.write_pose_csv(tmp_path / "t.csv", target)
    out = tmp_path / "he.json"
    runner = CliRunner()
    res = runner.invoke(_cell_app(), ["calibrate-handeye", "--robot-poses", str(tmp_path / "r.csv"), "--target-poses",
                                      str(tmp_path / "t.csv"), "--setup", "eye-in-hand", "--method", "daniilidis",
                                      "--euler", "ZYX", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "residuals" in res.output and "RMS" in res.output
    M = np.asarray(json.loads(out.read_text())["matrix"])
    assert np.linalg.norm(M[:3, 3] - X[:3, 3]) < 0.5 and _angle_deg(M, X) < 0.1
    # the core's reader takes the same file
    from pinpose.pose import load_transform

    assert np.allclose(load_transform(out), M)
    # two stations: refused, exit code 2 and a clear message
    calib.write_pose_csv(tmp_path / "r2.csv", robot[:2])
    calib.write_pose_csv(tmp_path / "t2.csv", target[:2])
    res = runner.invoke(_cell_app(), ["calibrate-handeye", "--robot-poses", str(tmp_path / "r2.csv"), "--target-poses",
                                      str(tmp_path / "t2.csv"), "--out", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "at least 3" in res.output
    assert not (tmp_path / "x.json").exists()


def test_resolve_base_from_camera():
    X = calib.pose_to_matrix([1, 2, 3, 10, 20, 30])
    eih = {"matrix": X, "setup": "eye-in-hand", "euler": "xyz"}
    eth = {"matrix": X, "setup": "eye-to-hand", "euler": "xyz"}
    plain = {"matrix": X, "setup": None, "euler": None}
    assert calib.resolve_base_from_camera(None) is None
    assert np.allclose(calib.resolve_base_from_camera(eth), X)
    assert np.allclose(calib.resolve_base_from_camera(plain), X)
    pose = "100,200,300,180,0,90"
    assert np.allclose(calib.resolve_base_from_camera(eih, pose), calib.pose_to_matrix(calib.parse_pose(pose)) @ X)
    for cal, p in ((None, pose), (eih, None), (eth, pose)):
        with pytest.raises(PinposeError) as e:
            calib.resolve_base_from_camera(cal, p)
        assert e.value.code == "BAD_ARGUMENT"

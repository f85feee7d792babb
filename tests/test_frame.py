import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pinpose.frame import euler_zyx_deg, frame_from_normal, quaternion_xyzw


def test_camera_facing_plate_gives_paper_example():
    f = frame_from_normal([0, 0, 1])
    e = f.euler_deg
    assert e["roll"] == pytest.approx(0, abs=1e-9)
    assert e["pitch"] == pytest.approx(0, abs=1e-9)
    assert e["yaw"] == pytest.approx(-90, abs=1e-9)
    assert f.reference_axis == "x"


@pytest.mark.parametrize("theta", [0, 10, 20, 30, 40])
def test_table5_rotation_about_x(theta):
    t = np.radians(theta)
    e = frame_from_normal([0, np.sin(t), np.cos(t)]).euler_deg
    assert (e["roll"], e["pitch"], e["yaw"]) == pytest.approx((0, -theta, -90), abs=1e-9)


def test_frame_is_right_handed_and_z_is_normal():
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        r = frame_from_normal(n).rotation
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        assert np.allclose(r[:, 2], n)


def test_euler_matches_scipy_intrinsic_zyx_and_quaternion():
    rng = np.random.default_rng(1)
    for _ in range(50):
        n = rng.normal(size=3)
        r = frame_from_normal(n / np.linalg.norm(n)).rotation
        yaw, pitch, roll = Rotation.from_matrix(r).as_euler("ZYX", degrees=True)
        e = euler_zyx_deg(r)
        assert (e["yaw"], e["pitch"], e["roll"]) == pytest.approx((yaw, pitch, roll), abs=1e-9)
        q = quaternion_xyzw(r)
        assert np.allclose(Rotation.from_quat(q).as_matrix(), r, atol=1e-12)
        assert q[3] >= 0


def test_normal_along_reference_axis_falls_back_to_y():
    f = frame_from_normal([1, 0, 0.02])
    assert f.reference_axis == "y"
    assert np.isfinite(f.rotation).all()
    assert np.allclose(f.rotation.T @ f.rotation, np.eye(3), atol=1e-12)

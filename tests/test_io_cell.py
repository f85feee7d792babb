"""Depth images and ROS 1/2 bags (written here with rosbags' own writers)."""

from __future__ import annotations

import numpy as np
import pytest

import pinpose
from pinpose.errors import PinposeError
from pinpose.io_cell import depth_to_cloud, is_bag, load_any, load_depth_image, load_rosbag

K = (400.0, 400.0, 80.0, 60.0)  # fx, fy, cx, cy
H, W = 120, 160


def _depth_scene():
    """A plate at 500 mm with a 60 mm pin end face 35 mm proud of it, centred at pixel (90, 55)."""
    fx, fy, cx, cy = K
    v, u = np.mgrid[0:H, 0:W]
    z = np.full((H, W), 500.0)
    x_face, y_face = (u - cx) * 465.0 / fx, (v - cy) * 465.0 / fy
    centre = np.array([(90 - cx) * 465.0 / fx, (55 - cy) * 465.0 / fy, 465.0])
    inside = np.hypot(x_face - centre[0], y_face - centre[1]) < 30.0
    z[inside] = 465.0
    z[:3, :] = 0  # no return
    return z, centre


def test_depth_png_and_npy(tmp_path):
    import cv2

    z, centre = _depth_scene()
    cv2.imwrite(str(tmp_path / "d.png"), z.astype(np.uint16))
    np.save(tmp_path / "d.npy", z.astype(np.float32))
    np.save(tmp_path / "d_m.npy", (z / 1000.0).astype(np.float64))
    a = load_depth_image(tmp_path / "d.png", "400,400,80,60")
    b = load_any(tmp_path / "d.npy", intrinsics=K)
    c = load_depth_image(tmp_path / "d_m.npy", K, unit="m")
    assert a.organized_shape == (H, W) and len(a.points) == (H - 3) * W
    assert np.array_equal(a.valid_index, np.arange(3 * W, H * W))
    assert np.allclose(a.points, b.points) and np.allclose(a.points, c.points)
    # pixel (u=10, v=20) lies on the plate at 500 mm
    p = a.points[np.searchsorted(a.valid_index, 20 * W + 10)]
    assert np.allclose(p, [(10 - 80) * 500 / 400, (20 - 60) * 500 / 400, 500])
    res = pinpose.locate(a.points, pin_range_mm=(29, 41), segmentation="none")
    assert np.linalg.norm(np.subtract(res.pins[0].center_mm, centre)) < 1.5


def test_depth_errors(tmp_path):
    import cv2

    z, _ = _depth_scene()
    cv2.imwrite(str(tmp_path / "d.png"), z.astype(np.uint16))
    cv2.imwrite(str(tmp_path / "eight.png"), (z / 4).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((H, W, 3), np.uint16))
    (tmp_path / "junk.png").write_bytes(b"not a png")
    cases = [
        (lambda: load_depth_image(tmp_path / "d.png", None), "BAD_ARGUMENT"),
        (lambda: load_depth_image(tmp_path / "d.png", "400,400,80"), "BAD_ARGUMENT"),
        (lambda: load_depth_image(tmp_path / "eight.png", K), "BAD_FILE"),
        (lambda: load_depth_image(tmp_path / "rgb.png", K), "BAD_FILE"),
        (lambda: load_depth_image(tmp_path / "junk.png", K), "BAD_FILE"),
        (lambda: load_depth_image(tmp_path / "missing.png", K), "FILE_NOT_FOUND"),
        (lambda: depth_to_cloud(np.zeros((H, W)), K), "NO_FINITE_POINTS"),
        (lambda: load_depth_image(tmp_path / "d.png", K, unit="m"), "UNIT_MISMATCH"),  # 500 m away: mm read as m
    ]
    for fn, code in cases:
        with pytest.raises(PinposeError) as e:
            fn()
        assert e.value.code == code, (code, e.value.message)


# ------------------------------------------------------------------------------------------- bags


def _cloud_msg(ts, xyz_m: np.ndarray, organized=None, stamp_s: int = 0):
    """A PointCloud2 of float32 x, y, z plus a float32 intensity (point_step 16)."""
    PointCloud2 = ts.types["sensor_msgs/msg/PointCloud2"]
    PointField = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    n = len(xyz_m)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    rec["x"], rec["y"], rec["z"] = xyz_m.T
    rec["intensity"] = 7.0
    h, w = organized or (1, n)
    fields = [PointField(name=k, offset=4 * i, datatype=7, count=1) for i, k in enumerate(("x", "y", "z", "intensity"))]
    seq = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # ROS 1 headers carry a sequence number
    header = Header(**seq, stamp=Time(sec=stamp_s, nanosec=0), frame_id="camera")
    return PointCloud2(header=header, height=h, width=w, fields=fields, is_bigendian=False, point_step=16,
                       row_step=16 * w, data=np.frombuffer(rec.tobytes(), dtype=np.uint8), is_dense=False)


def _string_msg(ts, text):
    return ts.types["std_msgs/msg/String"](data=text)


@pytest.fixture(scope="module")
def clouds():
    from pinpose.testing import analytic_scene

    a = analytic_scene(seed=1, width=160, height=120)
    b = analytic_scene(seed=2, width=160, height=120, offset_mm=(25.0, 10.0))
    return a, b


def _write_bag(kind, path, clouds, extra_cloud_topic=False):
    from rosbags.typesys import Stores, get_typestore

    a, b = clouds
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        writer, ser = Writer(path, version=8), ts.serialize_cdr
    with writer:
        pc = writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        st = writer.add_connection("/status", "std_msgs/msg/String", typestore=ts)
        writer.write(st, 1, ser(_string_msg(ts, "hello"), "std_msgs/msg/String"))
        for k, s in enumerate((a, b)):
            pts = s["points"] / 1000.0
            if k == 1:  # organized, with a NaN row (no return)
                pts = np.vstack([pts[: (len(pts) // 40) * 40], np.full((40, 3), np.nan)])
                msg = _cloud_msg(ts, pts, organized=(len(pts) // 40, 40), stamp_s=k)
            else:
                msg = _cloud_msg(ts, pts, stamp_s=k)
            writer.write(pc, 10 + k, ser(msg, "sensor_msgs/msg/PointCloud2"))
        if extra_cloud_topic:
            pc2 = writer.add_connection("/points2", "sensor_msgs/msg/PointCloud2", typestore=ts)
            writer.write(pc2, 20, ser(_cloud_msg(ts, a["points"][:100] / 1000.0), "sensor_msgs/msg/PointCloud2"))
    return path


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_rosbag_messages(kind, tmp_path, clouds):
    a, b = clouds
    path = _write_bag(kind, tmp_path / ("scan.bag" if kind == "ros1" else "scan"), clouds)
    assert is_bag(path)
    first = load_rosbag(path)  # the only PointCloud2 topic; metres -> mm
    assert np.allclose(first.points, a["points"], atol=1e-3)  # float32 in metres: ~1e-4 mm
    assert first.organized_shape is None
    last = load_any(path, topic="/points", index=-1)
    n = (len(b["points"]) // 40) * 40
    assert last.organized_shape == (n // 40 + 1, 40) and len(last.points) == n
    assert np.allclose(last.points, b["points"][:n], atol=1e-3)
    assert np.allclose(load_rosbag(path, "/points", 1).points, last.points)
    res = pinpose.locate(first.points, pin_range_mm=a["pin_range_mm"], segmentation="none")
    assert np.linalg.norm(np.subtract(res.pins[0].center_mm, a["center_mm"])) < 2.0


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_rosbag_errors(kind, tmp_path, clouds):
    path = _write_bag(kind, tmp_path / ("two.bag" if kind == "ros1" else "two"), clouds, extra_cloud_topic=True)
    cases = [
        (dict(), "BAD_ARGUMENT", "--topic"),  # two PointCloud2 topics
        (dict(topic="/nope"), "BAD_ARGUMENT", "no topic"),
        (dict(topic="/status"), "BAD_ARGUMENT", "not sensor_msgs/PointCloud2"),
        (dict(topic="/points", index=2), "BAD_ARGUMENT", "out of range"),
        (dict(topic="/points", index=-3), "BAD_ARGUMENT", "out of range"),
        (dict(topic="/points", unit="mm"), "UNIT_MISMATCH", "metres"),
    ]
    for kw, code, text in cases:
        with pytest.raises(PinposeError) as e:
            load_rosbag(path, **kw)
        assert e.value.code == code and text in e.value.message, (kw, e.value.message)
    assert len(load_rosbag(path, "/points2").points) == 100
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 50)
    with pytest.raises(PinposeError) as e:
        load_rosbag(bad)
    assert e.value.code == "BAD_FILE"
    with pytest.raises(PinposeError) as e:
        load_rosbag(tmp_path / "missing.bag")
    assert e.value.code == "FILE_NOT_FOUND"

"""Input straight from the robot cell: depth images and ROS 1/2 bags, as :class:`pinpose.io.Cloud`.

* :func:`load_depth_image` — a 16-bit PNG in mm (0 = no return) or a float NPY (H×W, NaN/0 = no
  return), back-projected with pinhole intrinsics ``fx,fy,cx,cy`` (pixels; OpenCV convention:
  pixel ``(u, v)`` is column ``u``, row ``v``, centres at integer coordinates). The cloud is
  organized: ``organized_shape = (H, W)``, ``valid_index`` = flat indices of the kept pixels.
* :func:`load_rosbag` — one ``sensor_msgs/PointCloud2`` message (by index, negative from the end)
  of a topic in a ROS 1 ``.bag`` or a ROS 2 bag folder (sqlite3 or mcap), read with the
  pure-Python ``rosbags`` package. ROS clouds are in metres (REP 103), so ``unit`` defaults to
  ``"m"``.
* :func:`load_any` — dispatch on the path: bags, depth images, else :func:`pinpose.io.load_cloud`.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import PinposeError
from .io import UNIT_SCALE, Cloud, finite_points, load_cloud, read_npy, to_mm

DEPTH_EXTENSIONS = (".png", ".tif", ".tiff")
BAG_EXTENSIONS = (".bag", ".mcap", ".db3")
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
# sensor_msgs/PointField datatypes -> numpy
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def parse_intrinsics(intrinsics) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` or four numbers → floats; ``BAD_ARGUMENT`` when missing or malformed."""
    if intrinsics is None:
        raise PinposeError("BAD_ARGUMENT", "a depth image needs the camera intrinsics: --intrinsics fx,fy,cx,cy (pixels)")
    from .render import parse_intrinsics as _parse

    return _parse(intrinsics)


# --------------------------------------------------------------------------------------------- depth


def depth_to_cloud(depth_mm: np.ndarray, intrinsics, source: str = "<depth>") -> Cloud:
    """Back-project an H×W depth map in mm (≤ 0 or non-finite = no return) into an organized Cloud."""
    fx, fy, cx, cy = parse_intrinsics(intrinsics)
    z = np.asarray(depth_mm, dtype=np.float64)
    if z.ndim != 2:
        raise PinposeError("BAD_FILE", f"{source}: a depth image must be H×W (one channel), got shape {z.shape}")
    h, w = z.shape
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    v, u = np.mgrid[0:h, 0:w]
    xyz = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1).reshape(-1, 3)
    return finite_points(xyz, organized_shape=(h, w), source=source)


def load_depth_image(path: str | os.PathLike, intrinsics, unit: Optional[str] = None) -> Cloud:
    """Read a depth image and back-project it.

    Parameters
    ----------
    path : ``.png`` / ``.tif`` (16-bit, mm; via OpenCV) or ``.npy`` (H×W float or integer)
    intrinsics : "fx,fy,cx,cy" or four floats (pixels)
    unit : {"mm", "m"}, optional
        Unit of the depth values; default mm (a 16-bit PNG is always read as mm unless told).
    """
    p = Path(path)
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such file")
    unit = unit or "mm"
    if unit not in UNIT_SCALE:
        raise PinposeError("BAD_ARGUMENT", f"unit must be 'mm' or 'm', got {unit!r}")
    intr = parse_intrinsics(intrinsics)
    suffix = p.suffix.lower()
    if suffix == ".npy":
        depth = read_npy(p)
        if depth.ndim == 3 and depth.shape[2] == 1:
            depth = depth[..., 0]
        if depth.ndim != 2 or not (np.issubdtype(depth.dtype, np.floating) or np.issubdtype(depth.dtype, np.integer)):
            raise PinposeError("BAD_FILE", f"{p}: a depth NPY must be H×W numbers, got {depth.dtype} {depth.shape}")
    elif suffix in DEPTH_EXTENSIONS:
        import cv2

        depth = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise PinposeError("BAD_FILE", f"{p}: not a readable image")
        if depth.ndim != 2:
            raise PinposeError("BAD_FILE", f"{p}: a depth image has one channel; this one has shape {depth.shape}")
        if depth.dtype != np.uint16 and not np.issubdtype(depth.dtype, np.floating):
            raise PinposeError(
                "BAD_FILE", f"{p}: a depth PNG must be 16-bit (mm); this one is {depth.dtype} (an 8-bit picture?)"
            )
    else:
        raise PinposeError("UNKNOWN_FORMAT", f"{p}: not a depth image (.png, .tif, .npy)")
    cloud = depth_to_cloud(depth.astype(np.float64), intr, source=str(p))
    return to_mm(cloud, unit)


# --------------------------------------------------------------------------------------------- bags


def is_bag(path: str | os.PathLike) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml``), or a lone ``.mcap``/``.db3``."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_EXTENSIONS


def pointcloud2_to_xyz(msg) -> tuple[np.ndarray, Optional[tuple[int, int]]]:
    """(H·W, 3) float64 x, y, z of a ``sensor_msgs/PointCloud2`` (any field layout), and (H, W) if organized."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise PinposeError("BAD_FILE", f"PointCloud2 without x/y/z fields (has {', '.join(fields) or 'none'})")
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z"):
        f = fields[name]
        if f.datatype not in _PF_TYPES:
            raise PinposeError("BAD_FILE", f"PointCloud2 field {name} has unknown datatype {f.datatype}")
        names.append(name)
        formats.append(endian + _PF_TYPES[f.datatype])
        offsets.append(int(f.offset))
    h, w, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if step <= 0 or any(o + np.dtype(t).itemsize > step for o, t in zip(offsets, formats)):
        raise PinposeError("BAD_FILE", f"PointCloud2 point_step {step} does not hold its x/y/z fields")
    data = np.asarray(msg.data, dtype=np.uint8)
    if row_step < w * step or len(data) < h * row_step:
        raise PinposeError("BAD_FILE", f"PointCloud2 data holds {len(data)} bytes, {h}×{row_step} expected")
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    rows = data[: h * row_step].reshape(h, row_step)[:, : w * step]
    rec = np.ascontiguousarray(rows).view(dt).reshape(-1)
    xyz = np.column_stack([rec[n].astype(np.float64) for n in ("x", "y", "z")])
    return xyz, ((h, w) if h > 1 else None)


def bag_topics(path: str | os.PathLike) -> dict[str, tuple[str, int]]:
    """``{topic: (msgtype, message count)}`` of a bag."""
    with _reader(path) as reader:
        out: dict[str, tuple[str, int]] = {}
        for c in reader.connections:
            t, n = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (c.msgtype, n + int(c.msgcount))
        return out


@contextmanager
def _reader(path):
    """An open rosbags ``AnyReader`` (ROS 2 Humble types for bags that carry none); errors → ``BAD_FILE``."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such file or folder")
    paths = [p]
    if p.is_file() and p.suffix.lower() in (".mcap", ".db3") and (p.parent / "metadata.yaml").is_file():
        paths = [p.parent]
    try:
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for every kind of bad bag
        raise PinposeError("BAD_FILE", f"{p}: not a readable ROS bag ({type(exc).__name__}: {exc})") from None
    try:
        yield reader
    finally:
        reader.close()


def load_rosbag(path: str | os.PathLike, topic: Optional[str] = None, index: int = 0, unit: Optional[str] = None) -> Cloud:
    """One PointCloud2 message of a ROS 1/2 bag as a Cloud in mm.

    Parameters
    ----------
    path : a ``.bag`` file or a ROS 2 bag folder
    topic : str, optional
        Needed when the bag has several PointCloud2 topics.
    index : int
        Which message of the topic (0 first, -1 last).
    unit : {"m", "mm"}, optional
        Default ``"m"`` (ROS convention).
    """
    unit = unit or "m"
    if unit not in UNIT_SCALE:
        raise PinposeError("BAD_ARGUMENT", f"unit must be 'mm' or 'm', got {unit!r}")
    with _reader(path) as reader:
        clouds = sorted({c.topic for c in reader.connections if c.msgtype == POINTCLOUD2})
        if topic is None:
            if len(clouds) != 1:
                found = ", ".join(clouds) or "none"
                raise PinposeError("BAD_ARGUMENT", f"{path}: choose a PointCloud2 topic with --topic (found: {found})")
            topic = clouds[0]
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            known = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
            raise PinposeError("BAD_ARGUMENT", f"{path}: no topic {topic!r} (topics: {known})")
        if any(c.msgtype != POINTCLOUD2 for c in conns):
            raise PinposeError("BAD_ARGUMENT", f"{path}: topic {topic} is {conns[0].msgtype}, not sensor_msgs/PointCloud2")
        count = sum(int(c.msgcount) for c in conns)
        k = index + count if index < 0 else index
        if not 0 <= k < count:
            raise PinposeError("BAD_ARGUMENT", f"{path}: topic {topic} has {count} messages; index {index} is out of range")
        for i, (conn, _t, raw) in enumerate(reader.messages(connections=conns)):
            if i == k:
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    raise PinposeError("BAD_FILE", f"{path}: message {k} of {topic} cannot be decoded ({exc})") from None
                break
        else:  # pragma: no cover - counts and messages disagree only in a corrupt bag
            raise PinposeError("BAD_FILE", f"{path}: message {k} of {topic} is missing")
    xyz, shape = pointcloud2_to_xyz(msg)
    cloud = finite_points(xyz, organized_shape=shape, source=f"{path}:{topic}[{k}]")
    return to_mm(cloud, unit)


# --------------------------------------------------------------------------------------------- dispatch


def load_any(path: str | os.PathLike, unit: Optional[str] = None, intrinsics: Optional[Sequence[float] | str] = None,
             topic: Optional[str] = None, index: int = 0) -> Cloud:
    """Load a cloud file, a depth image (with ``intrinsics``) or a ROS bag (``topic``, ``index``).

    ``unit`` defaults to mm, except for bags (m).
    """
    p = Path(path)
    if is_bag(p):
        return load_rosbag(p, topic, index, unit)
    if topic is not None:
        raise PinposeError("BAD_ARGUMENT", f"--topic is for ROS bags; {p.name} is not one")
    suffix = p.suffix.lower()
    if suffix in DEPTH_EXTENSIONS:
        return load_depth_image(p, intrinsics, unit)
    if suffix == ".npy" and intrinsics is not None:
        if p.is_file():
            try:
                shape = np.load(str(p), mmap_mode="r", allow_pickle=False).shape
            except Exception:
                shape = None
            if shape is not None and (len(shape) == 2 and shape[1] != 3 or len(shape) == 3 and shape[2] == 1):
                return load_depth_image(p, intrinsics, unit)
    return load_cloud(p, unit or "mm")

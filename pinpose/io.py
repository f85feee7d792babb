"""Reading and writing point clouds, strictly, in millimetres.

Readers accept PLY (ascii / binary, via ``plyfile``, which rejects truncated files that Open3D
would silently pad), PCD (ascii / binary parsed here, organized clouds kept; binary_compressed
through Open3D), XYZ/CSV/TXT and NPY (N×3 or H×W×3). Every reader drops non-finite points and
keeps file order; :class:`Cloud` remembers where the kept points sit in an organized grid.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from .errors import PinposeError

UNIT_SCALE = {"mm": 1.0, "m": 1000.0}
CLOUD_EXTENSIONS = (".ply", ".pcd", ".xyz", ".csv", ".txt", ".npy")
#: A cloud declared in mm whose largest extent is below this is almost surely in metres.
MIN_EXTENT_MM = 10.0
#: A cloud declared in m whose largest extent is above this (in mm: 100 m) is almost surely in mm.
MAX_EXTENT_MM = 100_000.0


@dataclass
class Cloud:
    """A loaded point cloud.

    Attributes
    ----------
    points : ndarray, shape (N, 3), float64
        Finite points in mm, camera frame, in file order.
    organized_shape : tuple of int or None
        ``(H, W)`` when the file held an organized (image-shaped) cloud.
    valid_index : ndarray of int or None
        For organized clouds, the row-major flat index of each kept point in the H×W grid.
    source : str
        Where it came from (file path or ``"<array>"``).
    """

    points: np.ndarray
    organized_shape: Optional[tuple[int, int]] = None
    valid_index: Optional[np.ndarray] = None
    source: str = "<array>"


# ---------------------------------------------------------------------------------------------
# checks shared by every reader
# ---------------------------------------------------------------------------------------------
def finite_points(xyz: np.ndarray, organized_shape=None, source: str = "<array>") -> Cloud:
    """Drop non-finite rows of an (N, 3) array and wrap it in a :class:`Cloud`.

    Raises ``EMPTY_CLOUD`` for zero rows and ``NO_FINITE_POINTS`` when none is finite.
    """
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if xyz.shape[0] == 0:
        raise PinposeError("EMPTY_CLOUD", f"{source}: the cloud holds no points")
    keep = np.isfinite(xyz).all(axis=1)
    if not keep.any():
        raise PinposeError("NO_FINITE_POINTS", f"{source}: none of its {len(xyz)} points is finite (all NaN/inf)")
    index = np.flatnonzero(keep) if organized_shape is not None else None
    return Cloud(np.ascontiguousarray(xyz[keep]), organized_shape, index, source)


def to_mm(cloud: Cloud, unit: str) -> Cloud:
    """Scale a cloud to mm from ``unit`` ("mm" or "m") and check that its size fits the unit.

    Raises ``BAD_ARGUMENT`` for an unknown unit and ``UNIT_MISMATCH`` when the extent says the
    declared unit is wrong (a scene in metres read as mm is a few mm across).
    """
    if unit not in UNIT_SCALE:
        raise PinposeError("BAD_ARGUMENT", f"unit must be 'mm' or 'm', got {unit!r}")
    cloud.points = cloud.points * UNIT_SCALE[unit]
    extent = float(np.ptp(cloud.points, axis=0).max()) if len(cloud.points) else 0.0
    if len(cloud.points) >= 3 and 0 < extent < MIN_EXTENT_MM:
        hint = " Is it in metres? Use --unit m." if unit == "mm" else ""
        raise PinposeError(
            "UNIT_MISMATCH",
            f"{cloud.source}: the cloud is only {extent:.3g} mm across, too small for a pin joint.{hint}",
        )
    if extent > MAX_EXTENT_MM:
        hint = " Is it in millimetres? Use --unit mm." if unit == "m" else ""
        raise PinposeError("UNIT_MISMATCH", f"{cloud.source}: the cloud is {extent / 1000:.3g} m across.{hint}")
    return cloud


def check_points(points: np.ndarray, source: str = "<array>") -> np.ndarray:
    """Validate an array handed to the Python API: shape (N, 3), finite rows kept, N ≥ 3, not collinear."""
    arr = np.asarray(points)
    if arr.ndim < 2 or arr.shape[-1] < 3:
        raise PinposeError("BAD_ARGUMENT", f"{source}: points must have shape (N, 3), got {arr.shape}")
    cloud = finite_points(arr[..., :3], source=source)
    pts = cloud.points
    if len(pts) < 3:
        raise PinposeError("TOO_FEW_POINTS", f"{source}: {len(pts)} finite points; at least 3 are needed")
    sub = pts[:: max(1, len(pts) // 20000)]
    centred = sub - sub.mean(axis=0)
    ev = np.linalg.eigvalsh(centred.T @ centred)  # ascending: ev[1] is the second-largest spread
    if ev[1] <= 1e-12 * max(ev[2], 1e-24):  # spread ratio below 1e-6
        raise PinposeError("DEGENERATE_CLOUD", f"{source}: the points are collinear (or all equal); no plane fits them")
    return pts


# ---------------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------------
def _read_ply(path: Path) -> Cloud:
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"]
        xyz = np.column_stack([np.asarray(vertex[c], dtype=np.float64) for c in ("x", "y", "z")])
    except KeyError as exc:
        raise PinposeError("BAD_FILE", f"{path}: PLY without vertex x/y/z ({exc})") from None
    except Exception as exc:  # plyfile raises several types for corrupt / truncated files
        raise PinposeError("BAD_FILE", f"{path}: not a readable PLY file ({type(exc).__name__}: {exc})") from None
    return finite_points(xyz, source=str(path))


_PCD_NUMPY = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
              ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def _parse_pcd_header(raw: bytes, path: Path) -> tuple[dict, int]:
    header: dict[str, list[str]] = {}
    offset = 0
    for _ in range(64):
        end = raw.find(b"\n", offset)
        if end < 0:
            raise PinposeError("BAD_FILE", f"{path}: PCD header is incomplete")
        line = raw[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            return header, offset
    raise PinposeError("BAD_FILE", f"{path}: no DATA line in the PCD header")


def _read_pcd(path: Path) -> Cloud:
    raw = path.read_bytes()
    if not raw.startswith((b"#", b"VERSION", b"FIELDS")):
        raise PinposeError("BAD_FILE", f"{path}: not a PCD file (no PCD header)")
    header, offset = _parse_pcd_header(raw, path)
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        width, height = int(header["WIDTH"][0]), int(header.get("HEIGHT", ["1"])[0])
        n = int(header.get("POINTS", [width * height])[0])
        kind = header["DATA"][0].lower()
        dtype = np.dtype([(f"{f}_{i}" if c > 1 else f, _PCD_NUMPY[(t.upper(), s)], (c,) if c > 1 else ())
                          for i, (f, s, t, c) in enumerate(zip(fields, sizes, types, counts))])
    except (KeyError, ValueError, IndexError) as exc:
        raise PinposeError("BAD_FILE", f"{path}: malformed PCD header ({exc})") from None
    if not {"x", "y", "z"} <= set(fields):
        raise PinposeError("BAD_FILE", f"{path}: PCD without x/y/z fields")
    if n != width * height:
        raise PinposeError("BAD_FILE", f"{path}: POINTS {n} != WIDTH×HEIGHT {width}×{height}")
    if kind == "ascii":
        try:
            table = np.loadtxt(raw[offset:].decode("ascii").splitlines(), ndmin=2, dtype=np.float64)
        except ValueError as exc:
            raise PinposeError("BAD_FILE", f"{path}: corrupt ASCII PCD data ({exc})") from None
        if table.shape[0] != n or table.shape[1] != sum(counts):
            raise PinposeError("BAD_FILE", f"{path}: PCD says {n} points, the data holds {table.shape[0]}")
        cols = np.cumsum([0] + counts)
        xyz = np.column_stack([table[:, cols[fields.index(c)]] for c in ("x", "y", "z")])
    elif kind == "binary":
        need = n * dtype.itemsize
        if len(raw) - offset < need:
            raise PinposeError("BAD_FILE", f"{path}: truncated PCD: {len(raw) - offset} data bytes, {need} expected")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
        xyz = np.column_stack([rec[c].astype(np.float64) for c in ("x", "y", "z")])
    elif kind == "binary_compressed":
        xyz = _read_pcd_compressed(path, n)
    else:
        raise PinposeError("BAD_FILE", f"{path}: unknown PCD DATA kind {kind!r}")
    organized = (height, width) if height > 1 else None
    return finite_points(xyz, organized_shape=organized, source=str(path))


def _read_pcd_compressed(path: Path, n: int) -> np.ndarray:
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path), format="pcd", remove_nan_points=False, remove_infinite_points=False)
    xyz = np.asarray(pcd.points, dtype=np.float64)
    if len(xyz) != n:
        raise PinposeError("BAD_FILE", f"{path}: compressed PCD says {n} points, {len(xyz)} could be read")
    return xyz


def _read_text(path: Path) -> Cloud:
    text = path.read_text(errors="replace").splitlines()
    rows = [ln for ln in text if ln.strip() and not ln.lstrip().startswith(("#", "//"))]
    if rows and not _is_numeric_row(rows[0]):
        rows = rows[1:]  # a header line such as "x,y,z"
    if not rows:
        raise PinposeError("EMPTY_CLOUD", f"{path}: the file holds no points")
    delim = "," if "," in rows[0] else (";" if ";" in rows[0] else None)
    try:
        table = np.loadtxt(rows, delimiter=delim, ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise PinposeError("BAD_FILE", f"{path}: not a table of numbers ({exc})") from None
    if table.shape[1] < 3:
        raise PinposeError("BAD_FILE", f"{path}: needs at least 3 columns (x y z), found {table.shape[1]}")
    return finite_points(table[:, :3], source=str(path))


def _is_numeric_row(row: str) -> bool:
    try:
        [float(t) for t in row.replace(",", " ").replace(";", " ").split()]
        return True
    except ValueError:
        return False


def read_json(path: str | os.PathLike, bad_code: str, what: str = "file"):
    """Parse a JSON file: ``FILE_NOT_FOUND`` when missing, ``bad_code`` when it is not JSON."""
    import json

    p = Path(path)
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such {what}")
    try:
        return json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise PinposeError(bad_code, f"{p}: not valid JSON ({exc})") from None


def read_npy(path: str | os.PathLike) -> np.ndarray:
    """``numpy.load`` without pickles; an unreadable file is ``BAD_FILE``."""
    try:
        return np.load(str(path), allow_pickle=False)
    except Exception as exc:
        raise PinposeError("BAD_FILE", f"{path}: not a readable NPY file ({type(exc).__name__}: {exc})") from None


def _read_npy(path: Path) -> Cloud:
    arr = read_npy(path)
    if arr.ndim == 2 and arr.shape[1] >= 3:
        return finite_points(arr[:, :3], source=str(path))
    if arr.ndim == 3 and arr.shape[2] >= 3:
        return finite_points(arr[..., :3].reshape(-1, 3), organized_shape=arr.shape[:2], source=str(path))
    raise PinposeError("BAD_FILE", f"{path}: NPY must be N×3 or H×W×3, got shape {arr.shape}")


_READERS = {".ply": _read_ply, ".pcd": _read_pcd, ".xyz": _read_text, ".csv": _read_text,
            ".txt": _read_text, ".npy": _read_npy}


def load_cloud(path: str | os.PathLike, unit: str = "mm") -> Cloud:
    """Load a point cloud file into millimetres.

    Parameters
    ----------
    path : path-like
        ``.ply``, ``.pcd``, ``.xyz``, ``.csv``, ``.txt`` or ``.npy``.
    unit : {"mm", "m"}
        Unit of the coordinates in the file.

    Returns
    -------
    Cloud
        Finite points in mm, file order.

    Raises
    ------
    PinposeError
        ``FILE_NOT_FOUND``, ``UNKNOWN_FORMAT``, ``BAD_FILE``, ``EMPTY_CLOUD``, ``NO_FINITE_POINTS``,
        ``UNIT_MISMATCH``.
    """
    p = Path(path)
    if unit not in UNIT_SCALE:
        raise PinposeError("BAD_ARGUMENT", f"unit must be 'mm' or 'm', got {unit!r}")
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such file")
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise PinposeError(
            "UNKNOWN_FORMAT", f"{p}: unknown extension {p.suffix!r}; expected one of {', '.join(CLOUD_EXTENSIONS)}"
        )
    return to_mm(reader(p), unit)


# ---------------------------------------------------------------------------------------------
# writers (atomic: a temporary file in the same folder, renamed over the target)
# ---------------------------------------------------------------------------------------------
@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside ``path``; on success rename it over ``path``, else remove it."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_ply(path: str | os.PathLike, points: np.ndarray, fields: Optional[dict[str, np.ndarray]] = None) -> None:
    """Write a binary little-endian PLY of float32 x, y, z (mm) plus optional per-vertex scalar fields."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    cols = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    extra = {k: np.asarray(v).reshape(-1) for k, v in (fields or {}).items()}
    for name, values in extra.items():
        if len(values) != len(pts):
            raise ValueError(f"field {name} has {len(values)} values for {len(pts)} points")
        cols.append((name, values.dtype.newbyteorder("<").str))
    rec = np.empty(len(pts), dtype=cols)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    for name, values in extra.items():
        rec[name] = values
    ply_types = {"f4": "float", "f8": "double", "i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort",
                 "i4": "int", "u4": "uint"}
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}"]
    lines += [f"property {ply_types[np.dtype(t).str[1:]]} {name}" for name, t in cols]
    lines.append("end_header")
    with atomic_write(path) as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


def write_pcd(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write a binary PCD of float32 x, y, z (mm). An (H, W, 3) array is written organized (NaN kept)."""
    arr = np.asarray(points, dtype=np.float32)
    if arr.ndim == 3:
        height, width = arr.shape[:2]
    else:
        height, width = 1, arr.reshape(-1, 3).shape[0]
    flat = np.ascontiguousarray(arr.reshape(-1, 3))
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
        f"COUNT 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA binary\n"
    )
    with atomic_write(path) as fh:
        fh.write(header.encode("ascii"))
        fh.write(flat.astype("<f4").tobytes())

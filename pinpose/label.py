"""Labels for the user's own scans: import, boxes, proposals, and the dataset layout training reads.

Everything here is a pure function of arrays and files; the CLI (``pinpose label ...``,
:mod:`pinpose.commands.label`) is a thin layer over it.

Classes are ours everywhere: 0 background, 1 lug plate, 2 pin (see docs/CONTRACTS.md).

Import (:func:`import_labels`)
    Labels made elsewhere, aligned with the *finite points of the scan in file order* (what
    :func:`pinpose.io.load_cloud` returns). Two kinds of label file:

    * a PLY with a per-vertex scalar field (CloudCompare exports its scalar fields as float
      properties, a field ``label`` usually as ``scalar_label``): the field is ``field`` if given,
      else the first of ``label``, ``scalar_label`` (names compared case-insensitively). When the
      PLY also holds x, y, z, points are matched by coordinates (file order first, else nearest
      point within :data:`MATCH_TOL_MM`), so a reordered or merged export still lines up and a
      cropped or subsampled one is refused instead of being silently misaligned;
    * a NPY of one value per finite scan point (or one per pixel of an organized scan, H×W).

    Values are mapped to our classes by ``mapping`` (``"3:pin,2:plate,0:background"``; keys are
    numbers, ``nan`` or ``*`` for "every other value"). Without a mapping the values must already be
    0, 1, 2. **A value that the mapping does not name is an error** (``BAD_LABELS``), never
    background by default: a forgotten class or a wrong field must not become silent training
    noise. Say ``*:background`` to opt in.

Boxes (:func:`boxes_labels`)
    The paper's §3.2 way: oriented boxes (centre mm, size mm, rotation deg) around each joint.
    Inside a box the largest RANSAC plane is the lug plate; points more than ``pin_margin_mm``
    above it (toward the camera) are pin, points within it are plate, points behind it are
    background. Each raised group is then checked to be a pin (a round end face): its cylinder is
    pin, a low ring round it (washer) plate, other stand-offs background (:func:`split_by_plane`).
    Points outside every box are background.

Proposals (:func:`propose_labels`)
    The shipped network (:func:`pinpose.segment.segment_points`) finds the joint; the geometry of
    :func:`split_by_plane` re-splits plate and pin inside it, and the ``robust`` method gives a
    pose estimate. The proposal is written for a person to check (PNG render, PLY with a
    ``scalar_label`` field to correct in CloudCompare) and goes back in through import.

Dataset (:func:`write_scene`, :func:`write_manifest`)
    ``DIR/<scene>/cloud.ply, labels.npy, instances.npy, truth.json`` exactly as docs/CONTRACTS.md
    describes, plus ``DIR/manifest.json`` (format ``pinpose-labels/1``). Without ground truth,
    ``truth.json`` has ``"pose_truth": false``, ``"pins": []`` and the pins found in the labels under
    ``"label_pins"`` (centroid of each pin's points; not an end-face pose).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field as dc_field
from pathlib import Path
from typing import Iterable, Mapping, Optional

import numpy as np

from .errors import PinposeError
from .io import read_json, read_npy

BACKGROUND, PLATE, PIN = 0, 1, 2
CLASS_NAMES = {BACKGROUND: "background", PLATE: "plate", PIN: "pin"}
#: Names accepted on the right of ``--map`` (and the class numbers themselves).
CLASS_ALIASES = {"background": BACKGROUND, "bg": BACKGROUND, "other": BACKGROUND, "plate": PLATE, "lug": PLATE,
                 "lug_plate": PLATE, "lugplate": PLATE, "pin": PIN, "0": BACKGROUND, "1": PLATE, "2": PIN}
#: Scalar-field names tried, in order, when ``field`` is not given.
DEFAULT_FIELDS = ("label", "scalar_label")
#: Coordinates of a labelled PLY and of the scan are the same point within this (mm, plus float32 rounding).
MATCH_TOL_MM = 0.01
#: A label value equals a mapping key within this (CloudCompare writes float32).
VALUE_TOL = 1e-4
#: Points above the plate plane by more than this are pin (mm).
PIN_MARGIN_MM = 2.0
#: Fewest points a box must hold to fit its plate plane.
MIN_BOX_POINTS = 30
#: A proposal grows the network's plate along the plate plane this far beyond the joint (mm).
GROW_MM = 100.0
MANIFEST_FORMAT = "pinpose-labels/1"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


# =============================================================================================
# --map
# =============================================================================================
def parse_map(mapping: str | Mapping | None) -> dict:
    """``"3:pin,2:plate"`` (or a dict) → ``{3.0: 2, 2.0: 1}``; keys ``nan`` and ``*`` allowed.

    ``None`` gives the identity ``{0: background, 1: plate, 2: pin}``. Raises ``BAD_ARGUMENT``.
    """
    if mapping is None:
        return {0.0: BACKGROUND, 1.0: PLATE, 2.0: PIN}
    if isinstance(mapping, str):
        items = [t.strip() for t in mapping.split(",") if t.strip()]
        if not items:
            raise PinposeError("BAD_ARGUMENT", "--map is empty; give VALUE:CLASS pairs, e.g. --map 3:pin,2:plate,0:background")
        pairs = []
        for item in items:
            if item.count(":") != 1:
                raise PinposeError("BAD_ARGUMENT", f"--map entry {item!r} is not VALUE:CLASS (e.g. 3:pin)")
            pairs.append(tuple(s.strip() for s in item.split(":")))
    else:
        pairs = [(k, v) for k, v in dict(mapping).items()]
    out: dict = {}
    for key, cls in pairs:
        k = _map_key(key)
        c = CLASS_ALIASES.get(str(cls).strip().lower())
        if c is None:
            raise PinposeError("BAD_ARGUMENT", f"--map: unknown class {cls!r}; use background, plate or pin (or 0, 1, 2)")
        if any(_same_key(k, o) for o in out):
            raise PinposeError("BAD_ARGUMENT", f"--map names the value {key!r} twice")
        out[k] = c
    return out


def _map_key(key):
    if isinstance(key, str):
        s = key.strip().lower()
        if s == "*":
            return "*"
        if s == "nan":
            return math.nan
        try:
            v = float(s)
        except ValueError:
            raise PinposeError("BAD_ARGUMENT", f"--map: {key!r} is not a label value (a number, nan or *)") from None
    else:
        v = float(key)
    if math.isinf(v):
        raise PinposeError("BAD_ARGUMENT", f"--map: {key!r} is not a label value")
    return v


def _same_key(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return abs(a - b) <= VALUE_TOL


def apply_map(values: np.ndarray, mapping: dict, source: str = "labels") -> np.ndarray:
    """Our uint8 classes for raw label ``values``; ``BAD_LABELS`` listing any value not mapped."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    out = np.full(len(v), 255, dtype=np.uint8)
    for k, c in mapping.items():
        if k == "*":
            continue
        hit = np.isnan(v) if math.isnan(k) else np.abs(v - k) <= VALUE_TOL * max(1.0, abs(k))
        out[hit & (out == 255)] = c
    left = out == 255
    if left.any():
        if "*" in mapping:
            out[left] = mapping["*"]
        else:
            vals, counts = np.unique(v[left], return_counts=True)  # NaNs sort last (one group each in old numpy)
            nan = np.isnan(vals)
            shown = [f"{_fmt(x)} ({n} points)" for x, n in zip(vals[~nan][:10], counts[~nan][:10])]
            if nan.any():
                shown.append(f"nan ({int(counts[nan].sum())} points)")
            more = f" and {int((~nan).sum()) - 10} more values" if (~nan).sum() > 10 else ""
            known = ", ".join(f"{_fmt(k) if not isinstance(k, str) else k}:{CLASS_NAMES[c]}" for k, c in mapping.items())
            raise PinposeError(
                "BAD_LABELS",
                f"{source}: {int(left.sum())} of {len(v)} points have label values the mapping does not name: "
                f"{', '.join(shown)}{more}. Mapping in use: {known}. Map them, e.g. --map 3:pin,2:plate,0:background, "
                "or add *:background to make every other value background"
                + (" (many distinct values: is this the right --field?)" if (~nan).sum() > 10 else ""),
            )
    return out


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


# =============================================================================================
# import
# =============================================================================================
def read_label_file(labels_path: str | os.PathLike, field: Optional[str] = None,
                    unit_scale: float = 1.0) -> tuple[np.ndarray, Optional[np.ndarray], str]:
    """Raw values of a label file: ``(values (M,), xyz (M, 3) mm or None, field name)``.

    PLY: the scalar field ``field`` (default :data:`DEFAULT_FIELDS`) and x, y, z when present.
    NPY: the array flattened (N, N×1 or H×W). Raises ``FILE_NOT_FOUND``, ``UNKNOWN_FORMAT``,
    ``BAD_FILE``, ``BAD_LABELS``.
    """
    p = Path(labels_path)
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such labels file")
    ext = p.suffix.lower()
    if ext == ".npy":
        arr = read_npy(p)
        if arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise PinposeError("BAD_LABELS", f"{p}: labels NPY must be one value per point (N,) or per pixel (H, W); "
                                             f"got shape {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise PinposeError("BAD_LABELS", f"{p}: labels NPY must be numeric, got dtype {arr.dtype}")
        return arr.reshape(-1).astype(np.float64), None, "npy"
    if ext != ".ply":
        raise PinposeError("UNKNOWN_FORMAT", f"{p}: labels must be a .ply (per-vertex scalar field) or a .npy, got {p.suffix!r}")
    from plyfile import PlyData

    try:
        vertex = PlyData.read(str(p))["vertex"]
        names = [prop.name for prop in vertex.properties]
        data = vertex.data
    except KeyError:
        raise PinposeError("BAD_FILE", f"{p}: PLY without a vertex element") from None
    except Exception as exc:
        raise PinposeError("BAD_FILE", f"{p}: not a readable PLY file ({type(exc).__name__}: {exc})") from None
    lower = {n.lower(): n for n in names}
    wanted = [field] if field else list(DEFAULT_FIELDS)
    chosen = next((lower[w.lower()] for w in wanted if w.lower() in lower), None)
    if chosen is None:
        others = [n for n in names if n.lower() not in ("x", "y", "z")]
        raise PinposeError(
            "BAD_LABELS",
            f"{p}: no per-vertex field {' or '.join(repr(w) for w in wanted)}; its vertex fields are "
            f"{', '.join(others) or '(only x, y, z)'}" + ("; choose one with --field NAME" if others else ""),
        )
    try:
        values = np.asarray(data[chosen], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise PinposeError("BAD_LABELS", f"{p}: field {chosen!r} is not a scalar per vertex") from None
    xyz = None
    if all(c in names for c in ("x", "y", "z")):
        xyz = np.column_stack([np.asarray(data[c], dtype=np.float64) for c in ("x", "y", "z")]) * unit_scale
    return values, xyz, chosen


def align_values(values: np.ndarray, xyz: Optional[np.ndarray], cloud, source: str = "labels") -> np.ndarray:
    """The label values of each point of ``cloud`` (a :class:`pinpose.io.Cloud`), in its order.

    With coordinates (a labelled PLY): non-finite rows are dropped as the scan reader drops them,
    then points are taken in file order if they coincide, else matched to the nearest labelled
    point within :data:`MATCH_TOL_MM`. Without: one value per finite point, or per pixel of an
    organized scan. Raises ``BAD_LABELS`` when they cannot line up.
    """
    pts = cloud.points
    n = len(pts)
    if xyz is not None:
        keep = np.isfinite(xyz).all(axis=1)
        xyz, values = xyz[keep], values[keep]
        tol = MATCH_TOL_MM + 1e-6 * float(np.abs(pts).max())
        if len(xyz) == n and n and float(np.abs(xyz - pts).max()) <= tol:
            return values
        if len(xyz) == 0:
            raise PinposeError("BAD_LABELS", f"{source}: no finite points in the labelled PLY")
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(xyz).query(pts, k=1, distance_upper_bound=tol)
        missing = ~np.isfinite(dist)
        if missing.any():
            hint = ""
            if len(xyz) == n:
                shift = np.median(xyz - pts, axis=0)
                if float(np.linalg.norm(shift)) > tol:
                    hint = (f"; the labelled points are offset from the scan by about {np.round(shift, 3).tolist()} mm "
                            "(a CloudCompare global shift not undone on export, or another --unit?)")
            raise PinposeError(
                "BAD_LABELS",
                f"{source}: {int(missing.sum())} of the scan's {n} points have no labelled point within {tol:.3g} mm "
                f"(the labelled PLY has {len(xyz)} points): it is not this scan, or it was cropped, subsampled or "
                f"moved{hint}. Export the whole scan with its label field",
            )
        return values[idx]
    if len(values) == n:
        return values
    shape = cloud.organized_shape
    if shape is not None and len(values) == shape[0] * shape[1]:
        return values[cloud.valid_index]
    grid = f" or {shape[0] * shape[1]} (one per pixel of its {shape[0]}×{shape[1]} grid)" if shape is not None else ""
    raise PinposeError(
        "BAD_LABELS",
        f"{source}: {len(values)} labels for a scan with {n} finite points; expected {n} (one per finite point, "
        f"in file order){grid}",
    )


def import_labels(scan_path: str | os.PathLike, labels_path: str | os.PathLike, mapping: str | Mapping | None = None,
                  field: Optional[str] = None, unit: str = "mm", cloud=None) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) mm of the scan and our uint8 labels (0 background, 1 plate, 2 pin) for each.

    Parameters
    ----------
    scan_path : path
        The scan, any format :func:`pinpose.io.load_cloud` reads.
    labels_path : path
        A PLY with a per-vertex scalar field or a NPY of per-point labels (see the module docstring).
    mapping : str or dict, optional
        ``"3:pin,2:plate,0:background"``; default: the values are 0, 1, 2 already.
    field : str, optional
        PLY scalar field; default ``label`` then ``scalar_label``.
    unit : {"mm", "m"}
        Unit of the scan's coordinates (and of the labelled PLY's).
    cloud : Cloud, optional
        The scan already loaded (then ``scan_path`` is only used in messages).

    Raises
    ------
    PinposeError
        ``BAD_LABELS`` (wrong length, misaligned, missing field, unknown values), ``BAD_ARGUMENT``
        (malformed mapping), and the scan reader's codes.
    """
    from .io import UNIT_SCALE, load_cloud

    table = parse_map(mapping)
    c = cloud if cloud is not None else load_cloud(scan_path, unit)
    values, xyz, name = read_label_file(labels_path, field, UNIT_SCALE.get(unit, 1.0))
    src = f"{labels_path}" + (f" [{name}]" if name != "npy" else "")
    aligned = align_values(values, xyz, c, src)
    return c.points, apply_map(aligned, table, src)


# =============================================================================================
# boxes and the plane split
# =============================================================================================
@dataclass
class Box:
    """An oriented box: ``center_mm``, ``size_mm`` (full edge lengths) and ``rotation`` (3×3, box → camera)."""

    center_mm: np.ndarray
    size_mm: np.ndarray
    rotation: np.ndarray
    rotation_deg: tuple = (0.0, 0.0, 0.0)

    def contains(self, points: np.ndarray) -> np.ndarray:
        local = (np.asarray(points) - self.center_mm) @ self.rotation
        return (np.abs(local) <= self.size_mm / 2).all(axis=1)

    def describe(self) -> str:
        return (f"centre {np.round(self.center_mm, 1).tolist()} mm, size {np.round(self.size_mm, 1).tolist()} mm, "
                f"rotation {list(self.rotation_deg)} deg")


def _vec3(obj, what: str, i: int) -> np.ndarray:
    try:
        v = np.asarray(obj, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise PinposeError("BAD_ARGUMENT", f"box {i}: {what} must be 3 finite numbers, got {obj!r}")
    return v


def make_box(spec: Mapping, i: int = 0) -> Box:
    """A :class:`Box` from ``{"center_mm": [x,y,z], "size_mm": [sx,sy,sz], "rotation_deg": [rx,ry,rz]}``.

    ``rotation_deg`` (default 0) is extrinsic x-y-z Euler angles turning the box's axes into the
    camera frame (the box frame starts aligned with the camera's). ``center``/``size``/``rotation``
    are accepted as shorter names.
    """
    from scipy.spatial.transform import Rotation

    if not isinstance(spec, Mapping):
        raise PinposeError("BAD_ARGUMENT", f"box {i}: expected an object with center_mm, size_mm, rotation_deg; got {spec!r}")
    known = {"center_mm", "center", "size_mm", "size", "rotation_deg", "rotation", "name", "label"}
    extra = sorted(set(spec) - known)
    if extra:
        raise PinposeError("BAD_ARGUMENT", f"box {i}: unknown keys {extra}; use center_mm, size_mm, rotation_deg")
    if not any(k in spec for k in ("center_mm", "center")) or not any(k in spec for k in ("size_mm", "size")):
        raise PinposeError("BAD_ARGUMENT", f"box {i}: needs center_mm and size_mm")
    c = _vec3(spec.get("center_mm", spec.get("center")), "center_mm", i)
    s = _vec3(spec.get("size_mm", spec.get("size")), "size_mm", i)
    if (s <= 0).any():
        raise PinposeError("BAD_ARGUMENT", f"box {i}: size_mm must be positive, got {s.tolist()}")
    r = _vec3(spec.get("rotation_deg", spec.get("rotation", [0, 0, 0])), "rotation_deg", i)
    rot = Rotation.from_euler("xyz", r, degrees=True).as_matrix()
    return Box(c, s, rot, tuple(float(x) for x in r))


def load_boxes(path: str | os.PathLike) -> list[Box]:
    """Boxes from a JSON file: ``{"boxes": [...]}``, a list of boxes, or one box object."""
    return parse_boxes(read_json(path, "BAD_ARGUMENT", "box file"), str(path))


def parse_boxes(obj, source: str = "boxes") -> list[Box]:
    if isinstance(obj, Mapping) and "boxes" in obj:
        obj = obj["boxes"]
    elif isinstance(obj, Mapping):
        obj = [obj]
    if isinstance(obj, Box):
        return [obj]
    if not isinstance(obj, (list, tuple)) or not obj:
        raise PinposeError("BAD_ARGUMENT", f"{source}: expected a non-empty list of boxes")
    return [b if isinstance(b, Box) else make_box(b, i) for i, b in enumerate(obj)]


@dataclass
class Split:
    """Result of :func:`split_by_plane`: labels of the given points and the plate plane."""

    labels: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    rmse_mm: float
    warnings: list = dc_field(default_factory=list)


def split_by_plane(points: np.ndarray, pin_margin_mm: float = PIN_MARGIN_MM, threshold_mm: float = 1.0,
                   iterations: int = 200, seed: int = 0, plate_points: Optional[np.ndarray] = None,
                   pin_shape: bool = True) -> Split:
    """Plate / pin / background of ``points`` from the plate plane (as ``locate`` sees it).

    The plate plane is the largest RANSAC plane of ``plate_points`` (default ``points``). Points
    higher than ``pin_margin_mm`` above it toward the camera are pin (2), within ±``pin_margin_mm``
    plate (1), further behind background (0). With ``pin_shape`` each group of raised points is
    measured as a pin (end face from the height histogram, circle through its outline): only its cylinder stays
    pin; a low ring around it (washer, nut, retaining ring) becomes plate, as the synthetic labels
    have it (its points within ~1.5 mm of the pin's radius stay pin), and anything else standing
    off the plate background. A group that does not measure
    as a pin is background beside one that does, else it stays pin (with a warning). Raises ``NO_PLANE`` / ``TOO_FEW_POINTS``.
    """
    from . import pin, plane

    src = points if plate_points is None else plate_points
    pl = plane.fit_plane(src, threshold_mm, iterations, seed, min_inliers=min(MIN_BOX_POINTS, max(3, len(src) // 4)))
    h = pin.height_above_plate(points, pl)
    lab = np.zeros(len(points), np.uint8)
    lab[np.abs(h) <= pin_margin_mm] = PLATE
    lab[h > pin_margin_mm] = PIN
    warnings = []
    if pin_shape:
        _pin_shape(points, h, lab, pl, seed, warnings)
    n_pin, n_plate = int((lab == PIN).sum()), int((lab == PLATE).sum())
    if n_pin > n_plate:
        warnings.append(f"more pin ({n_pin}) than plate ({n_plate}) points: the largest plane may be the pin's end "
                        "face rather than the plate; make the box take in more of the plate")
    if n_pin == 0:
        warnings.append("no point stands above the plate plane: no pin in this box")
    return Split(lab, pl.normal, pl.point, pl.rmse_mm, warnings)


#: Hardware ring around a pin (washer, nut) reaches this multiple of the pin radius at most.
RING_RADIUS_FACTOR = 1.6
#: A pin's end face is within this of parallel to the plate (else the plate normal is its axis), deg.
MAX_TILT_DEG = 8.0
#: Spread of a round end face's outline radii over its radius, at most.
MAX_OUTLINE_CV = 0.06


def _cell_for(uv: np.ndarray) -> float:
    """3 mm, or twice the typical point spacing of ``uv`` where the scan is sparser."""
    from scipy.spatial import cKDTree

    sample = uv[:: max(1, len(uv) // 2000)]
    if len(sample) < 2:
        return 3.0
    spacing = float(np.median(cKDTree(sample).query(sample, k=2)[0][:, 1])) / np.sqrt(len(uv) / len(sample))
    return max(3.0, 2.0 * spacing)


def _outline_circle(uv: np.ndarray, sectors: int = 36) -> tuple[np.ndarray, float, float, int] | None:
    """Circle through the outline of end-face points ``uv`` (2-D, mm): the outermost point of each
    10° sector about the centroid, least-squares (Kasa) fit. Returns ``(centre, radius, cv, sectors
    seen)`` with ``cv`` the spread of the outline radii over the radius (a square face's corners
    give a large one); None when too few points."""
    from .centre import rim_samples

    if len(uv) < 20:
        return None
    rim = rim_samples(uv, uv.mean(0), bins=sectors, quantile=1.0)
    if len(rim) < 6:
        return None
    A = np.column_stack([2 * rim, np.ones(len(rim))])
    sol, *_ = np.linalg.lstsq(A, (rim**2).sum(1), rcond=None)
    centre = sol[:2]
    radius = float(np.sqrt(max(sol[2] + centre @ centre, 1e-12)))
    rr = np.hypot(*(rim - centre).T)
    return centre, radius, float(np.std(rr) / radius), len(rim)


def _pin_shape(points, h, lab, pl, seed, warnings) -> None:
    """Refine ``lab`` in place: raised groups → pin cylinder / hardware ring (plate) / background."""
    from . import frame, pin, plane

    raised = np.flatnonzero(lab == PIN)
    if len(raised) < 50:
        return
    rot = frame.frame_from_normal(pl.normal).rotation
    uv_all = (points[raised] - pl.point) @ rot[:, :2]
    groups = pin.instances_2d(uv_all, cell_mm=_cell_for(uv_all), min_points=50, min_extent_mm=12.0)
    grouped = np.zeros(len(raised), bool)
    unmeasured = []
    for g in groups:
        grouped[g] = True
        idx = raised[g]
        hg = h[idx]
        face_h = pin.find_end_face_height(hg[hg > PIN_MARGIN_MM])
        if face_h is None:
            unmeasured.append(idx)
            continue
        on_face = np.abs(hg - face_h) < 1.5
        axis = pl.normal
        if on_face.sum() >= 20:
            n_face, _ = plane.refine_plane(points[idx[on_face]])
            n_face = n_face if n_face @ pl.normal > 0 else -n_face
            if np.degrees(np.arccos(np.clip(n_face @ pl.normal, -1, 1))) < MAX_TILT_DEG:
                axis = n_face
        fr = frame.frame_from_normal(axis).rotation[:, :2]
        uv = (points[idx] - pl.point) @ fr
        circ = _outline_circle(uv[on_face])
        if circ is None or circ[2] > MAX_OUTLINE_CV or circ[3] < 18:
            unmeasured.append(idx)
            continue
        centre, radius = circ[0], circ[1]
        r = np.hypot(*(uv - centre).T)
        tol = max(1.5, 2.0 * circ[2] * radius)
        cyl = r <= radius + tol
        ring = ~cyl & (r <= RING_RADIUS_FACTOR * radius) & (hg < face_h - 2.0)
        lab[idx] = BACKGROUND
        lab[idx[cyl]] = PIN
        lab[idx[ring]] = PLATE
    # small raised specks (bolt heads, debris) belong to no pin
    lab[raised[~grouped]] = BACKGROUND
    measured = len(groups) - len(unmeasured)
    for idx in unmeasured:
        if measured:  # beside a real pin, a raised thing that is no pin is background
            lab[idx] = BACKGROUND
            warnings.append(f"a raised group of {len(idx)} points is not a pin (no round end face): background")
        else:
            warnings.append(f"a raised group of {len(idx)} points does not measure as a pin (no round end "
                            "face); kept as pin")


def boxes_labels(points: np.ndarray, boxes, pin_margin_mm: float = PIN_MARGIN_MM, seed: int = 0,
                 return_info: bool = False):
    """Three-class labels from oriented boxes (paper §3.2): the plane split inside each box.

    Points outside every box are background; where boxes overlap, pin wins over plate over
    background. ``boxes``: :class:`Box` objects, dicts, or the parsed JSON. Raises
    ``BAD_ARGUMENT`` for a box holding no points (or too few for a plane).
    With ``return_info`` also returns a list of per-box dicts (points, counts, plane, warnings).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    lab = np.zeros(len(pts), np.uint8)
    info = []
    for i, box in enumerate(parse_boxes(boxes)):
        inside = np.flatnonzero(box.contains(pts))
        if len(inside) == 0:
            lo, hi = pts.min(0), pts.max(0)
            raise PinposeError(
                "BAD_ARGUMENT",
                f"box {i} ({box.describe()}) holds no points of the scan; the scan spans "
                f"x {lo[0]:.0f}..{hi[0]:.0f}, y {lo[1]:.0f}..{hi[1]:.0f}, z {lo[2]:.0f}..{hi[2]:.0f} mm",
            )
        if len(inside) < MIN_BOX_POINTS:
            raise PinposeError("BAD_ARGUMENT", f"box {i} ({box.describe()}) holds only {len(inside)} points; "
                                               f"at least {MIN_BOX_POINTS} are needed to find the plate in it")
        try:
            sp = split_by_plane(pts[inside], pin_margin_mm, seed=seed + i)
        except PinposeError as exc:
            raise PinposeError("BAD_ARGUMENT", f"box {i} ({box.describe()}): no plate plane in it ({exc.message})") from None
        lab[inside] = np.maximum(lab[inside], sp.labels)
        info.append({"box": i, "points": int(len(inside)), "plate": int((sp.labels == PLATE).sum()),
                     "pin": int((sp.labels == PIN).sum()), "plane_normal": sp.normal.tolist(),
                     "plane_point_mm": sp.point.tolist(), "plane_rmse_mm": sp.rmse_mm, "warnings": sp.warnings})
    return (lab, info) if return_info else lab


# =============================================================================================
# instances and the scene layout
# =============================================================================================
def instances_from_labels(points: np.ndarray, labels: np.ndarray, min_points: int = 30) -> tuple[np.ndarray, list[dict]]:
    """Per-point pin ids (int16; -1 elsewhere) and a summary of each pin, from labels alone.

    Pin points are split into connected groups (3 mm cells in the plate's frame, or the camera's
    image plane when too few plate points); groups smaller than ``min_points`` join the nearest
    group. Each plate point takes the id of the nearest pin ("its own plate"). Pins are numbered
    by size, largest first.
    """
    from scipy.spatial import cKDTree

    from . import frame, pin, plane

    pts = np.asarray(points, dtype=np.float64)
    inst = np.full(len(pts), -1, np.int16)
    pin_idx = np.flatnonzero(labels == PIN)
    if len(pin_idx) == 0:
        return inst, []
    plate_idx = np.flatnonzero(labels == PLATE)
    if len(plate_idx) >= 3:
        n, c = plane.refine_plane(pts[plate_idx])
        rot = frame.frame_from_normal(plane.orient_away_from_camera(n, c)).rotation
        uv = (pts[pin_idx] - c) @ rot[:, :2]
    else:
        uv = pts[pin_idx, :2] / np.maximum(pts[pin_idx, 2:3], 1e-6) * 1000.0  # image plane, ~mm at 1 m
    groups = pin.instances_2d(uv, cell_mm=_cell_for(uv), min_points=min_points, min_extent_mm=0.0)
    if not groups:
        groups = [np.arange(len(pin_idx))]
    gid = np.full(len(pin_idx), -1, np.int64)
    for k, g in enumerate(groups):
        gid[g] = k
    if (gid < 0).any():  # stragglers join the nearest group
        tree = cKDTree(pts[pin_idx[gid >= 0]])
        _, j = tree.query(pts[pin_idx[gid < 0]], k=1)
        gid[gid < 0] = gid[gid >= 0][j]
    inst[pin_idx] = gid
    if len(plate_idx):
        _, j = cKDTree(pts[pin_idx]).query(pts[plate_idx], k=1)
        inst[plate_idx] = gid[j]
    pins = []
    for k in range(len(groups)):
        p = pts[pin_idx[gid == k]]
        pins.append({"id": k, "centroid_mm": p.mean(0).tolist(), "points": int(len(p)),
                     "plate_points": int(((inst == k) & (labels == PLATE)).sum())})
    return inst, pins


def check_labels(points: np.ndarray, labels: np.ndarray, source: str = "labels") -> np.ndarray:
    """Labels as uint8 0..2, one per point; ``BAD_LABELS`` otherwise."""
    lab = np.asarray(labels).reshape(-1)
    if len(lab) != len(points):
        raise PinposeError("BAD_LABELS", f"{source}: {len(lab)} labels for {len(points)} points")
    if lab.size and (not np.isfinite(lab.astype(np.float64)).all() or lab.min() < 0 or lab.max() > 2
                     or not np.all(lab == np.round(lab))):
        bad = np.unique(lab[~np.isin(lab, [0, 1, 2])])[:10]
        raise PinposeError("BAD_LABELS", f"{source}: labels must be 0 background, 1 plate, 2 pin; found {bad.tolist()}")
    return lab.astype(np.uint8)


def class_counts(labels: np.ndarray) -> dict:
    c = np.bincount(np.asarray(labels, dtype=np.int64), minlength=3)
    return {CLASS_NAMES[k]: int(c[k]) for k in range(3)}


def _dumps(obj) -> str:
    return json.dumps(obj, indent=1, sort_keys=True, allow_nan=False)


def check_scene_name(name: str) -> str:
    if not _NAME_RE.match(name or ""):
        raise PinposeError("BAD_ARGUMENT", f"scene name {name!r}: use letters, digits, '_', '-', '.' (not starting with '.')")
    return name


def scene_name_for(path: str | os.PathLike) -> str:
    """A scene folder name from a scan's file name (``scan 01.ply`` → ``scan_01``)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(path).stem).strip("._-")
    return stem[:128] or "scene"


def write_scene(out_dir: str | os.PathLike, points: np.ndarray, labels: np.ndarray, truth: Optional[dict] = None,
                instances: Optional[np.ndarray] = None, meta: Optional[dict] = None) -> dict:
    """Write one scene folder exactly as docs/CONTRACTS.md lays it out.

    ``cloud.ply`` (float32 x, y, z mm), ``labels.npy`` (uint8), ``instances.npy`` (int16; derived
    by :func:`instances_from_labels` when not given), ``truth.json``. ``truth`` is the ground truth
    when known (a synthetic scene's, or measured): it is written as given (``scene`` set to the
    folder name) with ``"pose_truth": true``. Without it, ``pins`` is empty, ``"pose_truth": false``
    and ``label_pins`` lists the pins found in the labels. ``meta`` (source files, mapping...) is
    stored under ``"label_source"``. Returns the truth dict written.
    """
    from .io import atomic_write, check_points, write_ply

    d = Path(out_dir)
    check_scene_name(d.name)
    pts = check_points(np.asarray(points, dtype=np.float64).reshape(-1, 3), str(d))
    lab = check_labels(pts, labels)
    inst_auto, label_pins = instances_from_labels(pts, lab)
    if instances is not None:
        inst = np.asarray(instances).reshape(-1)
        if len(inst) != len(pts):
            raise PinposeError("BAD_LABELS", f"{d}: {len(inst)} instance ids for {len(pts)} points")
        inst = inst.astype(np.int16)
    else:
        inst = inst_auto
    if truth is not None:
        t = dict(truth)
        t.setdefault("units", "mm")
        t.setdefault("pose_truth", True)
    else:
        t = {"units": "mm", "pose_truth": False, "pins": [], "conditions": []}
    t["scene"] = d.name
    t["label_pins"] = label_pins
    t["class_counts"] = class_counts(lab)
    if meta:
        t["label_source"] = meta
    d.mkdir(parents=True, exist_ok=True)
    write_ply(d / "cloud.ply", pts)
    for name, arr in (("labels.npy", lab), ("instances.npy", inst)):
        with atomic_write(d / name) as fh:
            np.save(fh, arr, allow_pickle=False)
    with atomic_write(d / "truth.json", "w") as fh:
        fh.write(_dumps(_jsonable(t)) + "\n")
    return t


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_manifest(dataset_dir: str | os.PathLike) -> dict:
    """(Re)write ``DIR/manifest.json`` from the scene folders on disk (format ``pinpose-labels/1``).

    Refuses (``BAD_ARGUMENT``) to overwrite another kind of manifest, e.g. a synthetic dataset's.
    """
    from .io import atomic_write

    d = Path(dataset_dir)
    check_dataset_dir(d)
    scenes, totals = [], {"background": 0, "plate": 0, "pin": 0}
    n_pins = 0
    for s in sorted(p for p in d.iterdir() if p.is_dir() and (p / "labels.npy").exists()):
        lab = np.load(s / "labels.npy", mmap_mode="r", allow_pickle=False)
        counts = class_counts(lab)
        try:
            truth = json.loads((s / "truth.json").read_text())
        except (OSError, ValueError):
            truth = {}
        for k, v in counts.items():
            totals[k] += v
        pins = len(truth.get("pins") or truth.get("label_pins") or [])
        n_pins += pins
        src = truth.get("label_source", {})
        scenes.append({"scene": s.name, "points": int(len(lab)), "classes": counts, "pins": pins,
                       "pose_truth": bool(truth.get("pose_truth", bool(truth.get("pins")))),
                       "how": src.get("how"), "scan": src.get("scan")})
    manifest = {"format": MANIFEST_FORMAT,
                "counts": {"scenes": len(scenes), "pins": n_pins, "points_by_class": totals,
                           "with_pose_truth": sum(s["pose_truth"] for s in scenes)},
                "scenes": scenes}
    with atomic_write(d / "manifest.json", "w") as fh:
        fh.write(_dumps(manifest) + "\n")
    return manifest


def check_dataset_dir(d: Path) -> None:
    m = d / "manifest.json"
    if m.exists():
        try:
            fmt = json.loads(m.read_text()).get("format")
        except (OSError, ValueError, AttributeError):
            fmt = "<unreadable>"
        if fmt != MANIFEST_FORMAT:
            raise PinposeError("BAD_ARGUMENT", f"{d} holds another dataset (manifest format {fmt!r}); write the "
                                               "user's labelled scans into a folder of their own")


def add_scene(dataset_dir: str | os.PathLike, name: str, points: np.ndarray, labels: np.ndarray,
              truth: Optional[dict] = None, meta: Optional[dict] = None) -> tuple[Path, dict]:
    """Write (or replace) scene ``name`` in a dataset folder and refresh its manifest."""
    d = Path(dataset_dir)
    check_scene_name(name)
    check_dataset_dir(d)
    t = write_scene(d / name, points, labels, truth=truth, meta=meta)
    return d / name, write_manifest(d)


def load_truth(path: str | os.PathLike) -> dict:
    p = Path(path)
    if not p.is_file():
        raise PinposeError("FILE_NOT_FOUND", f"{p}: no such truth file")
    try:
        t = json.loads(p.read_text())
    except ValueError as exc:
        raise PinposeError("BAD_ARGUMENT", f"{p}: not valid JSON ({exc})") from None
    if not isinstance(t, dict) or not isinstance(t.get("pins", []), list) or any(
            not isinstance(q, dict) or "center_mm" not in q for q in t.get("pins", [])):
        raise PinposeError("BAD_ARGUMENT", f"{p}: truth must be an object whose pins each have center_mm (docs/CONTRACTS.md)")
    return t


# =============================================================================================
# proposals
# =============================================================================================
def propose_labels(points: np.ndarray, weights: Optional[str] = None, seed: int = 0, use_model: bool = True,
                   pin_margin_mm: float = PIN_MARGIN_MM) -> dict:
    """Proposed labels of a scan for a person to accept or correct.

    1. The network (:func:`pinpose.segment.segment_points`) labels the scan; its plate + pin
       points are the joint (``use_model=False``: the whole scan is the joint, geometry only).
    2. Geometry inside the joint: the plate plane is fitted on the network's plate points, then
       every joint point is re-split by :func:`split_by_plane`; background points on the plate
       plane, joined to the plate and within :data:`GROW_MM` of the joint, become plate, and
       those above it under a pin's footprint become pin.
    3. The ``robust`` method on the proposed plate + pin gives a pose estimate.

    Returns a dict: ``labels`` (uint8), ``model_labels`` (or None), ``pins`` (robust poses, may be
    empty), ``warnings``. Raises ``NOT_AVAILABLE`` when the network cannot be imported, the
    segmenter's own errors (e.g. missing weights), ``NO_SEGMENT`` when it finds no joint.
    """
    from scipy.spatial import cKDTree

    from . import frame, pin

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    warnings: list[str] = []
    model = None
    if use_model:
        try:
            from .segment import segment_points
        except ImportError as exc:
            raise PinposeError("NOT_AVAILABLE", f"the segmentation model cannot be imported ({exc}); propose needs it "
                                                "(or use --no-model for geometry only)") from None
        model = check_labels(pts, segment_points(pts, weights=weights, seed=seed), "segmentation")
        joint = model > 0
        if joint.sum() < MIN_BOX_POINTS:
            raise PinposeError("NO_SEGMENT", f"the network found {int(joint.sum())} plate/pin points: no joint to propose "
                                             "labels for (label it with boxes instead)")
        plate_src = pts[model == PLATE] if (model == PLATE).sum() >= MIN_BOX_POINTS else pts[joint]
    else:
        joint = np.ones(len(pts), bool)
        plate_src = pts
    sp = split_by_plane(pts[joint], pin_margin_mm, seed=seed, plate_points=plate_src)
    warnings += sp.warnings
    lab = np.zeros(len(pts), np.uint8)
    lab[joint] = sp.labels
    if model is not None:
        # grow into what the network missed, within the joint's footprint on the plate (+ 20 mm)
        rot = frame.frame_from_normal(sp.normal).rotation
        uv = (pts - sp.point) @ rot[:, :2]
        h = pin.height_above_plate(pts, _PlaneLike(sp.normal, sp.point))
        lo, hi = uv[joint].min(0) - GROW_MM, uv[joint].max(0) + GROW_MM
        near = ~joint & (uv >= lo).all(1) & (uv <= hi).all(1)
        on_plane = np.flatnonzero(near & (np.abs(h) <= pin_margin_mm))
        lab[on_plane[_connected_to(uv, on_plane, np.flatnonzero(lab == PLATE))]] = PLATE
        pin_uv = uv[lab == PIN]
        if len(pin_uv):
            cand = np.flatnonzero(near & (h > pin_margin_mm))
            if len(cand):
                d, _ = cKDTree(pin_uv).query(uv[cand], k=1, distance_upper_bound=3.0)
                lab[cand[np.isfinite(d)]] = PIN
    pins = []
    keep = lab > 0
    if (lab == PIN).sum() >= 30 and (lab == PLATE).sum() >= 30:
        from .pipeline import locate

        try:
            res = locate(pts[keep], method="robust", segmentation="none", seed=seed)  # already the joint
            pins = [p.model_dump() for p in res.pins]
        except PinposeError as exc:
            warnings.append(f"robust pose on the proposal failed: [{exc.code}] {exc.message}")
    else:
        warnings.append("too few plate or pin points for a pose estimate")
    return {"labels": lab, "model_labels": model, "pins": pins, "warnings": warnings,
            "plane": {"normal": sp.normal.tolist(), "point_mm": sp.point.tolist(), "rmse_mm": sp.rmse_mm}}


def _connected_to(uv: np.ndarray, cand: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """Mask over ``cand``: points joined to some ``seeds`` point through occupied 2-D cells."""
    from scipy import ndimage

    if len(cand) == 0 or len(seeds) == 0:
        return np.zeros(len(cand), bool)
    both = np.concatenate([cand, seeds])
    cell = _cell_for(uv[seeds])
    ij = np.floor((uv[both] - uv[both].min(0)) / cell).astype(np.int64)
    grid = np.zeros(ij.max(0) + 1, bool)
    grid[ij[:, 0], ij[:, 1]] = True
    comp, _ = ndimage.label(grid, structure=np.ones((3, 3)))
    point_comp = comp[ij[:, 0], ij[:, 1]]
    good = np.unique(point_comp[len(cand):])
    return np.isin(point_comp[: len(cand)], good)


@dataclass
class _PlaneLike:
    normal: np.ndarray
    point: np.ndarray


# =============================================================================================
# render
# =============================================================================================
COLOURS = {BACKGROUND: "#b0b0b0", PLATE: "#1f77b4", PIN: "#d62728"}


def render_labels(path: str | os.PathLike, points: np.ndarray, labels: np.ndarray, title: str = "",
                  centers_mm: Iterable = (), max_points: int = 200_000, seed: int = 0) -> Path:
    """A PNG of the scan as the camera saw it (pinhole projection), coloured by label.

    Grey background, blue plate, red pin; ``centers_mm`` are marked with a cross.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .io import atomic_write

    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels).reshape(-1)
    ok = pts[:, 2] > 1e-6
    idx = np.flatnonzero(ok)
    if len(idx) > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_points, replace=False))
    u, v = pts[idx, 0] / pts[idx, 2], pts[idx, 1] / pts[idx, 2]
    fig, ax = plt.subplots(figsize=(8, 6), dpi=100)
    size = float(np.clip(6e4 / max(len(idx), 1), 0.5, 8.0))
    for k in (BACKGROUND, PLATE, PIN):
        m = lab[idx] == k
        ax.scatter(u[m], v[m], s=size, c=COLOURS[k], marker=".", linewidths=0, rasterized=True,
                   label=f"{CLASS_NAMES[k]} ({int((lab == k).sum())})")
    for c in centers_mm:
        c = np.asarray(c, dtype=np.float64)
        if c[2] > 0:
            ax.plot(c[0] / c[2], c[1] / c[2], "x", color="black", markersize=12, mew=2)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # image rows go down (+Y)
    ax.set_xlabel("x / z")
    ax.set_ylabel("y / z")
    ax.set_title(title or "labels (camera view)")
    ax.legend(loc="upper right", markerscale=max(1.0, 8.0 / max(size, 0.1)), fontsize=8)
    fig.tight_layout()
    out = Path(path)
    with atomic_write(out) as fh:
        fig.savefig(fh, format="png")
    plt.close(fig)
    return out


def write_label_ply(path: str | os.PathLike, points: np.ndarray, labels: np.ndarray, field: str = "scalar_label") -> None:
    """The scan with a float32 per-vertex ``field`` (as CloudCompare writes it) to correct and re-import."""
    from .io import write_ply

    write_ply(path, points, {field: np.asarray(labels).astype(np.float32)})

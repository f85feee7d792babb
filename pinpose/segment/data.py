"""Datasets, sampling and normalisation for the segmentation network.

The network never sees a raw scene: it sees a *view*, a fixed number of points taken from the
scene in one of two ways, identical in training and in inference. Both start from the scene's
*pool*: the cloud voxelized at ``FINE_VOXEL_MM`` (2 mm), one real point per voxel (the first in
file order, so its label is exact).

``coarse`` view (the whole scene)
    the pool voxelized again with the voxel size that leaves about ``N_POINTS`` (16,384) points
    (:func:`coarse_voxel_size`); of those, the ``n_points`` nearest their mean (all of them at
    inference, where ``n_points = N_POINTS``; a sub-region when training with fewer points).
    Centre: the mean of the kept points.
``fine`` view (a crop around one joint)
    the pool points within ``CROP_RADIUS_MM`` (128 mm) of a centre, cut to the ``n_points``
    nearest it (at inference the centroid of a pin found by the coarse pass; in training the
    true end-face centre plus a random offset up to 35 mm). Centre: the crop centre.

Views are never thinned at random, only cut to the nearest points, so the density the network
sees is the pool's whatever the input size; a view with fewer points is padded by repeating
randomly chosen points.

Normalisation (both views): ``xyz_n = (xyz_mm - centre_mm) / SCALE_MM`` with ``SCALE_MM = 100``
(so coordinates are in decimetres about the centre, not rescaled per scene: a pin of 60 mm
is 0.6 units in every view and the ball radii of :mod:`pinpose.segment.model` are fixed
lengths, 0.25 = 25 mm). Points are then put in a random order (the ball query takes the first
neighbours in index order, and furthest point sampling starts at index 0).

Augmentation (training only): rotation about the camera's view axis (+Z) through the centre,
a small tilt (±``tilt_deg`` about X and Y), isotropic scale, Gaussian jitter, random point
dropout and, for coarse views, a random rectangular crop of the image-plane extent.

On disk (``pinpose synth``, see docs/CONTRACTS.md): ``DIR/scene_*/cloud.ply`` (float32 x, y, z mm),
``labels.npy`` (uint8 per point, 0 background, 1 plate, 2 pin), ``truth.json`` (written last:
a scene folder without it is incomplete and skipped). The training code turns each scene once
into a cache (``DIR/.segcache/<scene>-<key>.npz``) of its coarse pool and of a generous crop of the
2 mm pool around each pin (plus crops centred on plate points and on background, used only with
``--p-plate`` / ``--p-background``), so epochs do not re-read million-point clouds.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import PinposeError

SCALE_MM = 100.0
FINE_VOXEL_MM = 2.0
CROP_RADIUS_MM = 128.0
#: Extra radius kept around each pin in the cache, so training crops can be offset.
CACHE_MARGIN_MM = 40.0
N_POINTS = 16384
#: Pin clusters under this share of the largest are stray labels: no fine crop is opened on them
#: (inference) and they become background (the label refinement).
MIN_JOINT_FRACTION = 0.3
CACHE_VERSION = 4


# --------------------------------------------------------------------------- reading
def read_ply_xyz(path: str | os.PathLike) -> np.ndarray:
    """x, y, z of every vertex of a PLY, in file order (no filtering), as (N, 3) float64."""
    from plyfile import PlyData  # noqa: PLC0415

    try:
        v = PlyData.read(str(path))["vertex"]
        return np.column_stack([np.asarray(v[c], dtype=np.float64) for c in ("x", "y", "z")])
    except FileNotFoundError:
        raise PinposeError("FILE_NOT_FOUND", f"{path}: no such file") from None
    except Exception as exc:
        raise PinposeError("BAD_DATASET", f"{path}: unreadable PLY ({type(exc).__name__}: {exc})") from None


@dataclass
class Scene:
    name: str
    points: np.ndarray  # (N, 3) float64 mm
    labels: np.ndarray  # (N,) uint8
    truth: dict

    @property
    def conditions(self) -> list[str]:
        return list(self.truth.get("conditions", []))

    @property
    def pin_centers(self) -> np.ndarray:
        """Crop centres for training: the true end-face centres, else (scans labelled by hand,
        ``truth.json`` without poses) the centroid of each pin found in the labels."""
        pins = self.truth.get("pins") or []
        if pins:
            return np.array([p["center_mm"] for p in pins], dtype=np.float64).reshape(-1, 3)
        lp = self.truth.get("label_pins") or []
        return np.array([p["centroid_mm"] for p in lp], dtype=np.float64).reshape(-1, 3)


def parse_data_dirs(data: str | os.PathLike | list) -> list[Path]:
    """``DIR[,DIR...]`` (or a list) as folders, in the order given, duplicates dropped."""
    items = data if isinstance(data, (list, tuple)) else str(data).split(",")
    out: list[Path] = []
    for it in items:
        it = str(it).strip()
        if not it:
            raise PinposeError("BAD_ARGUMENT", f"--data {data!r}: empty folder name in the list")
        p = Path(it)
        if p not in out:
            out.append(p)
    return out


def list_datasets(data: str | os.PathLike | list) -> list[Path]:
    """Scene folders of one or several datasets (``DIR[,DIR...]``), each dataset in name order."""
    return [s for d in parse_data_dirs(data) for s in list_scenes(d)]


def list_scenes(data_dir: str | os.PathLike) -> list[Path]:
    """Scene folders of a dataset, in name order; a clear error when there are none."""
    d = Path(data_dir)
    if not d.is_dir():
        raise PinposeError("FILE_NOT_FOUND", f"{d}: no such dataset folder")
    # truth.json is written last (atomically) by pinpose synth: a scene without it is incomplete
    scenes = sorted(p for p in d.iterdir() if p.is_dir() and (p / "labels.npy").exists() and (p / "truth.json").exists())
    if not scenes:
        raise PinposeError("BAD_DATASET", f"{d}: no scene_*/ folders with cloud.ply, labels.npy and truth.json")
    return scenes


def load_scene(scene_dir: str | os.PathLike) -> Scene:
    """One scene: points (mm), labels, truth; checks that points and labels line up."""
    s = Path(scene_dir)
    ply = s / "cloud.ply"
    if not ply.exists():
        raise PinposeError("BAD_DATASET", f"{s}: no cloud.ply")
    pts = read_ply_xyz(ply)
    try:
        labels = np.load(s / "labels.npy", allow_pickle=False)
    except Exception as exc:
        raise PinposeError("BAD_DATASET", f"{s}/labels.npy: unreadable ({exc})") from None
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(pts):
        raise PinposeError("BAD_DATASET", f"{s}: {len(labels)} labels for {len(pts)} points")
    if labels.size and (labels.min() < 0 or labels.max() > 2):
        raise PinposeError("BAD_DATASET", f"{s}: labels outside 0..2")
    truth = {}
    if (s / "truth.json").exists():
        truth = json.loads((s / "truth.json").read_text())
    finite = np.isfinite(pts).all(1)
    if not finite.all():  # not expected by the contract, but never feed NaN to the network
        pts, labels = pts[finite], labels[finite]
    return Scene(s.name, pts, labels.astype(np.uint8), truth)


# --------------------------------------------------------------------------- sampling
def _voxel_keys(points: np.ndarray, voxel: float, origin: np.ndarray | None, border: int = 0):
    """Each point's voxel key and the key space's shape (``border`` empty voxels all round)."""
    # column by column: reductions along the long axis of an (N, 3) array are several times slower
    cols = []
    for c in range(3):
        x = points[:, c]
        o = x.min() if origin is None else origin[c]
        kc = np.floor((x - o) / voxel).astype(np.int64)
        kc -= kc.min() - border
        cols.append(kc)
    dims = np.array([int(kc.max()) + 1 + border for kc in cols])
    return (cols[0] * dims[1] + cols[1]) * dims[2] + cols[2], dims


def _first_points(key: np.ndarray):
    """Group equal keys: the sort order, the sorted keys, where each group starts, and each group's
    first point (in key order)."""
    # an unstable (faster) sort; each voxel's first point is the smallest index in its group,
    # whatever order the sort left the group in
    order = np.argsort(key)
    ks = key[order]
    new = np.empty(len(ks), bool)
    new[0] = True
    np.not_equal(ks[1:], ks[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    return order, ks, new, starts, np.minimum.reduceat(order, starts)


def voxel_downsample(points: np.ndarray, voxel: float, origin: np.ndarray | None = None, return_inverse: bool = False):
    """Indices of one point per occupied voxel: the first in array order; sorted ascending.

    With ``return_inverse`` also the voxel of every input point, as an index into the result.
    """
    if len(points) == 0:
        e = np.zeros(0, dtype=np.int64)
        return (e, e) if return_inverse else e
    if return_inverse:
        g = voxel_grid(points, voxel, origin)
        return g.first, g.inverse
    return np.sort(_first_points(_voxel_keys(points, voxel, origin)[0])[4])


class VoxelGrid(NamedTuple):
    """A cloud's voxels (:func:`voxel_grid`)."""

    first: np.ndarray  # (V,) the first point of every voxel, ascending (what voxel_downsample gives)
    inverse: np.ndarray  # (N,) the voxel of every point
    counts: np.ndarray  # (V,) points in each voxel
    keys: np.ndarray  # (V,) the voxels' keys, sorted (an empty voxel all round: neighbours never wrap)
    at: np.ndarray  # (V,) each voxel's position in ``keys``
    dims: np.ndarray  # (3,) the key space's shape


def voxel_grid(points: np.ndarray, voxel: float, origin: np.ndarray | None = None) -> VoxelGrid:
    """:func:`voxel_downsample` with the inverse, and the voxels' sorted keys and counts for
    neighbour lookups (:func:`pinpose.strays.scan`), from the one sort of the points' keys."""
    if len(points) == 0:
        e = np.zeros(0, dtype=np.int64)
        return VoxelGrid(e, e, e, e, e, np.ones(3, np.int64))
    key, dims = _voxel_keys(points, voxel, origin, border=1)
    order, ks, new, starts, first = _first_points(key)
    inv = np.empty(len(key), np.int64)
    inv[order] = np.cumsum(new) - 1  # each point's voxel, in key order
    by_first = np.argsort(first)  # voxels in order of their first point
    rank = np.empty_like(by_first)
    rank[by_first] = np.arange(len(by_first))
    counts = np.diff(np.append(starts, len(key)))
    return VoxelGrid(first[by_first], rank[inv], counts[by_first], ks[starts], by_first, dims)


def coarse_voxel_size(points: np.ndarray, n_points: int = N_POINTS, min_voxel: float = FINE_VOXEL_MM) -> float:
    """The voxel size (mm) that leaves about ``n_points`` occupied voxels (at least ``min_voxel``).

    Deterministic: three refinement steps from ``min_voxel`` (occupied voxels of a surface
    scale as 1 / voxel²). Pass points already voxelized at ``min_voxel`` to make it cheap.
    """
    v = float(min_voxel)
    count = len(voxel_downsample(points, v))
    for _ in range(3):
        if count <= n_points * 1.03 and (v == min_voxel or count >= n_points * 0.9):
            break
        v = max(float(min_voxel), v * float(np.sqrt(count / n_points)))
        count = len(voxel_downsample(points, v))
    return v


def scene_pools(points_mm: np.ndarray, n_points: int = N_POINTS, return_inverse: bool = False,
                voxels: tuple[np.ndarray, np.ndarray] | None = None):
    """The two point pools a scene is seen through, as indices into ``points_mm``.

    Returns ``(fine_pool, coarse_pool, coarse_voxel_mm)``: ``fine_pool`` is the scene
    voxelized at ``FINE_VOXEL_MM`` (fine crops are cut from it), ``coarse_pool`` that pool
    voxelized again at the coarse voxel size. Same function in training and inference.
    With ``return_inverse`` a fourth array: the fine-pool voxel of every input point.
    ``voxels``: ``(fine_pool, inverse)`` already made (:func:`pinpose.strays.filter_cloud`).
    """
    if voxels is not None:
        fine, inv = voxels
    elif return_inverse:
        fine, inv = voxel_downsample(points_mm, FINE_VOXEL_MM, return_inverse=True)
    else:
        fine = voxel_downsample(points_mm, FINE_VOXEL_MM)
    v = coarse_voxel_size(points_mm[fine], n_points)
    coarse = fine[voxel_downsample(points_mm[fine], v)] if v > FINE_VOXEL_MM else fine
    return (fine, coarse, v, inv) if return_inverse else (fine, coarse, v)


def sample_fixed(n_have: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices giving exactly ``n_points``: a random subset, or all (shuffled) plus random repeats."""
    if n_have <= 0:
        raise PinposeError("TOO_FEW_POINTS", "no points to sample from")
    if n_have >= n_points:
        return rng.choice(n_have, n_points, replace=False)
    extra = rng.integers(0, n_have, n_points - n_have)
    return rng.permutation(np.concatenate([np.arange(n_have), extra]))


def normalise(points_mm: np.ndarray, center_mm: np.ndarray) -> np.ndarray:
    """The network's input frame: ``(p - centre) / SCALE_MM``, float32."""
    return ((points_mm - center_mm) / SCALE_MM).astype(np.float32)


@dataclass
class View:
    """Points prepared for the network and how they map back to the source array."""

    xyz: np.ndarray  # (n_points, 3) float32, normalised
    index: np.ndarray  # (n_points,) indices into the source points (repeats where padded)
    center_mm: np.ndarray  # (3,)
    voxel_mm: float


def coarse_view(points_mm: np.ndarray, n_points: int = N_POINTS, rng=None) -> View:
    """Whole-scene view (see module docstring)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    _, keep, v = scene_pools(points_mm, n_points)
    return coarse_view_from_pool(points_mm, keep, n_points, rng, v)


def coarse_view_from_pool(points_mm, pool, n_points, rng, voxel_mm) -> View:
    """The coarse view of a coarse pool: its ``n_points`` points nearest its mean (all of them
    when the pool is no larger), centred on their mean."""
    keep = nearest(points_mm, pool, points_mm[pool].mean(0), n_points)
    sel = keep[sample_fixed(len(keep), n_points, rng)]
    center = points_mm[keep].mean(0)
    return View(normalise(points_mm[sel], center), sel, center, voxel_mm)


def fine_view(
    points_mm: np.ndarray,
    center_mm: np.ndarray,
    n_points: int = N_POINTS,
    rng=None,
    radius_mm: float = CROP_RADIUS_MM,
    voxel_mm: float = FINE_VOXEL_MM,
    candidates: np.ndarray | None = None,
) -> View | None:
    """Crop of radius ``radius_mm`` around ``center_mm`` (see module docstring); None if empty.

    ``candidates`` optionally restricts the search to a subset of indices (already voxelized).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    center_mm = np.asarray(center_mm, dtype=np.float64)
    pool = np.arange(len(points_mm)) if candidates is None else candidates
    d2 = ((points_mm[pool] - center_mm) ** 2).sum(1)
    inside = pool[d2 < radius_mm * radius_mm]
    if len(inside) < 16:
        return None
    if candidates is None:
        inside = inside[voxel_downsample(points_mm[inside], voxel_mm)]
    inside = nearest(points_mm, inside, center_mm, n_points)
    sel = inside[sample_fixed(len(inside), n_points, rng)]
    return View(normalise(points_mm[sel], center_mm), sel, center_mm, voxel_mm)


def nearest(points_mm: np.ndarray, idx: np.ndarray, center_mm: np.ndarray, n: int) -> np.ndarray:
    """The (at most) ``n`` of ``idx`` nearest to ``center_mm``, in their original order.

    Views larger than the network input are cut to the points nearest their centre, never
    thinned: the density the network sees is the pool's, whatever the input size.
    """
    if len(idx) <= n:
        return idx
    d2 = ((points_mm[idx] - center_mm) ** 2).sum(1)
    return np.sort(idx[np.argpartition(d2, n - 1)[:n]])


# --------------------------------------------------------------------------- augmentation
#: Stray returns for training come no nearer their surface than this (mm): see ``Augment.stray_min_mm``.
STRAY_MIN_MM = 8.0


@dataclass
class Augment:
    rotate: bool = True
    tilt_deg: float = 5.0
    scale: tuple[float, float] = (0.92, 1.08)
    jitter_mm: float = 0.3
    dropout: float = 0.15  # up to this fraction of points dropped before sampling
    crop_prob: float = 0.2  # coarse views only
    fine_offset_mm: float = 35.0
    #: Coarse views only: the view's origin moved off the scene's mean by up to this much in the
    #: image plane (uniform in a disc) and a third of it in depth. The camera of a synthetic scene
    #: always aims at joint 0, so without it the network learns "pins sit at the view's centre" and
    #: labels further joints (and any pin off-centre, as on a real cell) background.
    coarse_shift_mm: float = 0.0
    #: Stray returns (flying pixels, multipath): the share of views given them (0: off, the
    #: default, and then no random number is drawn for them). A view given them gets a share
    #: drawn uniformly up to ``stray_share_max`` (coarse views; fine views half of it) of extra
    #: points, labelled background, each a kept point moved along its camera ray by a distance
    #: drawn log-uniformly in [``stray_min_mm``, ``stray_spread_mm``] toward or away from the
    #: camera, and a tenth of them anywhere in the view's bounding box (:func:`stray_returns`).
    #: Not nearer than 8 mm: a point a few mm off a surface is that surface's noise at the coarse
    #: pass's voxel (6-10 mm), and labelling it background taught the network label noise (a first
    #: run from 2 mm: training loss three times the plain run's, validation mIoU a point lower).
    stray_prob: float = 0.0
    stray_share_max: float = 0.5
    stray_min_mm: float = STRAY_MIN_MM
    stray_spread_mm: float = 200.0


def stray_returns(pts: np.ndarray, keep: np.ndarray, share: float, spread_mm: float,
                  rng: np.random.Generator, min_mm: float = STRAY_MIN_MM) -> np.ndarray:
    """Points a camera might return off every surface, for training against stray returns.

    Parameters
    ----------
    pts : (N, 3) ndarray
        A view's points (mm, camera frame: the camera at the origin).
    keep : (K,) int ndarray
        The indices of ``pts`` the view keeps; the strays are drawn from these.
    share : float
        The strays' share of the result, in [0, 1): ``round(share / (1 - share) * K)`` points.
    spread_mm : float
        The largest distance a stray moves along its ray (mm).
    rng : numpy.random.Generator
    min_mm : float
        The smallest (mm).

    Returns
    -------
    (M, 3) ndarray
        Nine in ten: a kept point moved along the ray through it, log-uniformly ``min_mm`` to
        ``spread_mm``, toward or away from the camera, with 1 mm of sideways jitter; the rest
        uniform in the kept points' bounding box.
    """
    m = int(round(share / (1.0 - share) * len(keep))) if len(keep) else 0
    if m <= 0:
        return np.zeros((0, 3))
    base = pts[keep[rng.integers(0, len(keep), m)]]
    ray = base / np.maximum(np.linalg.norm(base, axis=1, keepdims=True), 1e-9)
    lo, hi = np.log(min_mm), np.log(max(spread_mm, min_mm * (1 + 1e-6)))
    dist = np.exp(rng.uniform(lo, hi, m)) * rng.choice([-1.0, 1.0], m)
    out = base + ray * dist[:, None] + rng.normal(0, 1.0, (m, 3))
    wild = rng.random(m) < 0.1
    if wild.any():
        p = pts[keep]
        out[wild] = rng.uniform(p.min(0), p.max(0), (int(wild.sum()), 3))
    return out


def _with_strays(pts: np.ndarray, lab: np.ndarray, keep: np.ndarray, aug: "Augment | None", rng,
                 fine: bool):
    """``(pts, lab, keep)`` with a view's stray returns appended (labelled background), when
    :attr:`Augment.stray_prob` draws them for this view; unchanged (and no draw) when it is 0."""
    if aug is None or aug.stray_prob <= 0 or rng.random() >= aug.stray_prob:
        return pts, lab, keep
    top = aug.stray_share_max * (0.5 if fine else 1.0)
    extra = stray_returns(pts, keep, rng.uniform(0.0, top), aug.stray_spread_mm, rng, aug.stray_min_mm)
    if not len(extra):
        return pts, lab, keep
    n = len(pts)
    pts = np.concatenate([pts, extra])
    lab = np.concatenate([lab, np.zeros(len(extra), lab.dtype)])
    return pts, lab, np.concatenate([keep, np.arange(n, n + len(extra))])


def coarse_shift(aug: Augment | None, rng: np.random.Generator) -> np.ndarray:
    """A random offset (mm, camera frame) for a coarse view's origin; zeros without augmentation."""
    if aug is None or aug.coarse_shift_mm <= 0:
        return np.zeros(3)
    r = aug.coarse_shift_mm * np.sqrt(rng.random())
    a = rng.uniform(0, 2 * np.pi)
    dz = rng.uniform(-1, 1) * aug.coarse_shift_mm / 3
    return np.array([r * np.cos(a), r * np.sin(a), dz])


def random_rotation(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(a), np.sin(a)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    tx, ty = np.deg2rad(rng.uniform(-tilt_deg, tilt_deg, 2))
    rx = np.array([[1, 0, 0], [0, np.cos(tx), -np.sin(tx)], [0, np.sin(tx), np.cos(tx)]])
    ry = np.array([[np.cos(ty), 0, np.sin(ty)], [0, 1, 0], [-np.sin(ty), 0, np.cos(ty)]])
    return rz @ rx @ ry


def augment_xyz(xyz: np.ndarray, aug: Augment, rng: np.random.Generator, normals: np.ndarray | None = None):
    """Rotation about the view axis (+ small tilt), scale, jitter, in the normalised frame.

    With ``normals`` returns ``(xyz, normals)``, the normals turned by the same rotation.
    """
    out = xyz.astype(np.float64)
    rot = random_rotation(rng, aug.tilt_deg) if aug.rotate else np.eye(3)
    out = out @ rot.T
    out *= rng.uniform(*aug.scale)
    if aug.jitter_mm > 0:
        j = np.clip(rng.normal(0, aug.jitter_mm, out.shape), -3 * aug.jitter_mm, 3 * aug.jitter_mm)
        out += j / SCALE_MM
    if normals is None:
        return out.astype(np.float32)
    return out.astype(np.float32), (normals.astype(np.float64) @ rot.T).astype(np.float32)


def estimate_normals(xyz: np.ndarray, viewpoint: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals of a view's points (PCA of the ``k`` nearest neighbours, Open3D), each turned
    toward ``viewpoint`` (the camera, in the same frame): the optional input features."""
    import open3d as o3d  # noqa: PLC0415

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    pc.orient_normals_towards_camera_location(np.asarray(viewpoint, dtype=np.float64).reshape(3, 1))
    return np.asarray(pc.normals, dtype=np.float32)


def view_normals(v: View) -> np.ndarray:
    """The normals of a view's points, turned toward the camera (the origin of the camera frame)."""
    return estimate_normals(v.xyz, -v.center_mm / SCALE_MM)


def view_input(v: View, normals: bool) -> np.ndarray:
    """The network input of a view: ``(n, 3)`` xyz, or ``(n, 6)`` xyz + normals."""
    return np.concatenate([v.xyz, view_normals(v)], axis=1) if normals else v.xyz


# --------------------------------------------------------------------------- cache
def _cache_key(scene_dir: Path) -> str:
    st = (scene_dir / "cloud.ply").stat()
    h = hashlib.sha1(f"{CACHE_VERSION}|{FINE_VOXEL_MM}|{CROP_RADIUS_MM}|{N_POINTS}|{st.st_size}|{st.st_mtime_ns}".encode())
    return h.hexdigest()[:12]


def build_cache(scene_dir: Path, cache_dir: Path, n_points: int = N_POINTS, n_plate: int = 2, n_background: int = 1) -> Path:
    """Write (once) the reduced arrays training needs for one scene; return the .npz path."""
    scene_dir = Path(scene_dir)
    out = cache_dir / f"{scene_dir.name}-{_cache_key(scene_dir)}.npz"
    if out.exists():
        return out
    sc = load_scene(scene_dir)
    pts, lab = sc.points, sc.labels
    fine_keep, keep, v = scene_pools(pts, n_points)
    arrays = {
        "coarse_xyz": pts[keep].astype(np.float32),
        "coarse_lab": lab[keep],
        "coarse_voxel": np.float32(v),
    }
    fp, fl = pts[fine_keep], lab[fine_keep]
    centers = sc.pin_centers
    rad = CROP_RADIUS_MM + CACHE_MARGIN_MM

    def crop_at(c):
        m = ((fp - c) ** 2).sum(1) < rad * rad
        return c, fp[m], fl[m]

    crops = [crop_at(c) for c in centers]
    rng = np.random.default_rng(int(hashlib.sha1(scene_dir.name.encode()).hexdigest()[:8], 16))
    # Plate crops: centred on plate points away from the pins (the fine pass can tile a joint).
    plate = np.flatnonzero(fl == 1)
    if len(centers) and len(plate):
        dmin = np.min([np.linalg.norm(fp[plate] - c, axis=1) for c in centers], axis=0)
        plate = plate[dmin > 0.6 * CROP_RADIUS_MM]
    for _ in range(n_plate if len(plate) else 0):
        crops.append(crop_at(fp[rng.choice(plate)]))
    n_plate_crops = len(crops) - len(centers)
    # Background crops: centred on a point far from every pin (so the network learns "no joint").
    far = np.ones(len(fp), bool)
    for c in centers:
        far &= ((fp - c) ** 2).sum(1) > (CROP_RADIUS_MM * 1.5) ** 2
    cand = np.flatnonzero(far & (fl == 0))
    for _ in range(n_background if len(cand) else 0):
        crops.append(crop_at(fp[rng.choice(cand)]))
    arrays["n_plate_crops"] = np.int64(n_plate_crops)
    arrays["n_crops"] = np.int64(len(crops))
    arrays["n_pins"] = np.int64(len(centers))
    for i, (c, p, l) in enumerate(crops):
        arrays[f"crop{i}_center"] = c.astype(np.float64)
        arrays[f"crop{i}_xyz"] = p.astype(np.float32)
        arrays[f"crop{i}_lab"] = l
    arrays["conditions"] = np.array(json.dumps(sc.conditions))
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, out)
    return out


def default_cache_dir(data_dir: str | os.PathLike) -> Path:
    return Path(data_dir) / ".segcache"


class SegDataset:
    """Training / validation samples from a dataset folder.

    Each item is one view: with probability ``p_fine`` a fine crop (around a pin; among fine
    views with probability ``p_plate`` around a plate point away from the pin and with
    ``p_background`` around background), else the coarse view.
    Returns ``(xyz (n, 3) float32, labels (n,) int64)``; with ``normals`` the input is ``(n, 6)``,
    xyz then each point's normal (:func:`estimate_normals`, turned toward the camera). ``augment=None`` gives the
    deterministic validation views (item ``i`` always the same).
    """

    def __init__(
        self,
        data_dir=None,
        n_points: int = N_POINTS,
        augment: Augment | None = None,
        p_fine: float = 0.5,
        p_background: float = 0.0,
        p_plate: float = 0.0,
        views_per_scene: int = 1,
        seed: int = 0,
        cache_dir=None,
        progress=None,
        scenes=None,
        normals: bool = False,
    ):
        if scenes is None and data_dir is None:
            raise ValueError("give data_dir or scenes")
        self.scenes = [Path(s) for s in scenes] if scenes is not None else list_scenes(data_dir)
        self.n_points = n_points
        self.augment = augment
        self.p_fine = p_fine
        self.p_background = p_background
        self.p_plate = p_plate
        self.views_per_scene = views_per_scene
        self.normals = normals
        self.seed = seed
        self.epoch = 0
        self._mem: dict = {}  # scene index -> its cached arrays, read once
        self.files = []
        for s in self.scenes:
            # each dataset keeps its caches in its own folder unless one cache folder is given
            cdir = Path(cache_dir) if cache_dir else default_cache_dir(s.parent)
            self.files.append(build_cache(s, cdir))  # pools sized for the inference input (N_POINTS)
            if progress is not None:
                progress()

    def __len__(self) -> int:
        return len(self.scenes) * self.views_per_scene

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _rng(self, i: int) -> np.random.Generator:
        if self.augment is None:
            return np.random.default_rng([self.seed, i])
        return np.random.default_rng([self.seed, self.epoch, i])

    def _load(self, k: int) -> dict:
        """The cached arrays of scene ``k`` (kept in memory after the first read)."""
        if k not in self._mem:
            with np.load(self.files[k], allow_pickle=False) as z:
                self._mem[k] = {name: z[name] for name in z.files}
        return self._mem[k]

    def _pick_crop(self, rng, n_pins: int, n_plate: int, n_crops: int) -> int:
        """Crop index: a pin crop, else (``p_plate``) a plate crop, else (``p_background``) background."""
        n_bg = n_crops - n_pins - n_plate
        u = rng.random()
        if n_bg and (u < self.p_background or (n_pins + n_plate) == 0):
            return int(n_pins + n_plate + rng.integers(0, n_bg))
        if n_plate and (u < self.p_background + self.p_plate or n_pins == 0):
            return int(n_pins + rng.integers(0, n_plate))
        return int(rng.integers(0, n_pins)) if n_pins else 0

    def __getitem__(self, i: int):
        rng = self._rng(i)
        z = self._load(i // self.views_per_scene)
        aug = self.augment
        n_pins, n_crops = int(z["n_pins"]), int(z["n_crops"])
        if self.augment is None:
            kind = ["coarse", "fine"][(i % self.views_per_scene + i // self.views_per_scene) % 2]
        else:
            kind = "fine" if rng.random() < self.p_fine else "coarse"
        if kind == "fine" and n_crops:
            j = self._pick_crop(rng, n_pins, int(z["n_plate_crops"]), n_crops)
            pts = z[f"crop{j}_xyz"].astype(np.float64)
            lab = z[f"crop{j}_lab"]
            center = z[f"crop{j}_center"].copy()
            if aug is not None and aug.fine_offset_mm > 0:
                d = rng.normal(size=3)
                center += d / np.linalg.norm(d) * aug.fine_offset_mm * rng.random() ** (1 / 3)
            keep = _dropout(len(pts), aug, rng)
            pts, lab, keep = _with_strays(pts, lab, keep, aug, rng, fine=True)
            v = fine_view(pts, center, self.n_points, rng, candidates=keep)
            if v is None:  # offset pushed the crop off the cloud: fall back to the pin centre
                v = fine_view(pts, z[f"crop{j}_center"], self.n_points, rng)
        else:
            v = None
        if v is None:
            pts = z["coarse_xyz"].astype(np.float64)
            lab = z["coarse_lab"]
            keep = _dropout(len(pts), aug, rng)
            if aug is not None and rng.random() < aug.crop_prob:
                keep = _rect_crop(pts, keep, rng)
            pts, lab, keep = _with_strays(pts, lab, keep, aug, rng, fine=False)
            if len(keep) > self.n_points:
                # a view smaller than the scene: the points nearest a centre near a pin (half of
                # the time) or anywhere; at inference the coarse pool (~16k) is seen whole
                if n_pins and rng.random() < 0.5:
                    c = z["crop0_center"] + rng.normal(0, 60.0, 3)
                else:
                    c = pts[keep[rng.integers(len(keep))]]
                keep = nearest(pts, keep, c, self.n_points)
            sel = keep[sample_fixed(len(keep), self.n_points, rng)]
            center = pts[keep].mean(0) + coarse_shift(aug, rng)
            v = View(normalise(pts[sel], center), sel, center, float(z["coarse_voxel"]))
        y = lab[v.index].astype(np.int64)
        if self.normals:
            nrm = view_normals(v)
            xyz, nrm = (v.xyz, nrm) if aug is None else augment_xyz(v.xyz, aug, rng, normals=nrm)
            return np.concatenate([xyz, nrm], axis=1), y
        xyz = v.xyz if aug is None else augment_xyz(v.xyz, aug, rng)
        return xyz, y


class MixedDataset:
    """A dataset's views plus, each epoch, a seeded draw of views from a second one.

    Used to fine-tune on a user's scans (``main``) while still seeing synthetic scenes
    (``extra``), so the network does not forget what it knew: ``fraction`` of every epoch's
    views come from ``extra`` (``pinpose train --mix synth=F``). Every ``main`` view is seen
    once per epoch; ``round(F / (1 - F) * len(main))`` ``extra`` scenes are drawn anew each epoch.
    """

    def __init__(self, main: SegDataset, extra: SegDataset, fraction: float, seed: int = 0):
        if not 0.0 <= fraction < 1.0:
            raise PinposeError("BAD_ARGUMENT", f"mix fraction {fraction} outside [0, 1)")
        self.main, self.extra, self.fraction, self.seed = main, extra, float(fraction), seed
        self.n_extra = max(1, int(round(fraction / (1.0 - fraction) * len(main)))) if fraction > 0 else 0
        self.files = list(main.files) + list(extra.files)
        self.set_epoch(0)

    def __len__(self) -> int:
        return len(self.main) + self.n_extra

    def set_epoch(self, epoch: int) -> None:
        self.main.set_epoch(epoch)
        self.extra.set_epoch(epoch)
        rng = np.random.default_rng([self.seed, 104729, epoch])
        n = len(self.extra)
        self._pick = rng.choice(n, self.n_extra, replace=self.n_extra > n) if self.n_extra else np.zeros(0, np.int64)

    def __getitem__(self, i: int):
        if i < len(self.main):
            return self.main[i]
        return self.extra[int(self._pick[i - len(self.main)])]


def _dropout(n: int, aug: Augment | None, rng) -> np.ndarray:
    if aug is None or aug.dropout <= 0:
        return np.arange(n)
    frac = rng.uniform(0, aug.dropout)
    keep = np.flatnonzero(rng.random(n) >= frac)
    return keep if len(keep) >= 16 else np.arange(n)


def _rect_crop(pts: np.ndarray, keep: np.ndarray, rng) -> np.ndarray:
    """Keep a random axis-aligned rectangle (60–100% of each image-plane extent)."""
    p = pts[keep]
    lo, hi = p[:, :2].min(0), p[:, :2].max(0)
    size = (hi - lo) * rng.uniform(0.6, 1.0, 2)
    start = lo + (hi - lo - size) * rng.random(2)
    m = ((p[:, :2] >= start) & (p[:, :2] <= start + size)).all(1)
    return keep[m] if m.sum() >= 64 else keep

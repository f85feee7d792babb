"""Stray returns: the points a camera without an outlier filter leaves floating off the surfaces.

A structured-light camera's false phase matches put single points in front of and behind the
steel. Off a surface each is alone in space: its 3×3×3 block of small cells holds only itself,
where a surface puts several points into the same block even at a sparse camera's pixel spacing.
:func:`stray_points` is that test (on the segmentation's 2 mm voxels); :func:`scan` measures the
share of a scan's points that are alone in blocks of coarser cells (a dark or far surface's sparse
returns are alone at 2 mm but not at 4 mm), which says whether the scan holds stray returns at all;
:func:`filter_cloud` drops them when it does.

The segmentation network learnt its scenes with the simulator's own few isolated points (flying
pixels at depth edges, sparse dark surfaces) and reads a scene worse when they are taken out
(stop 27: test mIoU 97.16 → 96.79 %); with 1 % stray returns it finds no pin in some scenes. So
the pipeline drops stray points only from a scan that holds markedly more of them than the scenes
the network learnt on (:func:`has_strays`, ``LocateOptions.strays``): the network's input then
looks like what it learnt on, and a scan from a camera with its outlier filter on is untouched.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .arrays import col_max, col_min

#: A point is a stray return when its 3×3×3 block of cells holds fewer points than this (itself
#: included). Fixed from the sampling, not fitted: a surface at 1.4 mm pixel spacing with 45 %
#: dropout puts tens of points in a block of 2–3 mm cells; a stray return at 1 % of a scene is
#: alone in it.
STRAY_MIN_POINTS = 3
#: The cells of the test that picks the stray points: the segmentation's 2 mm voxels (a stray
#: return takes one of its own, and weighs in the network's coarse view as a surface voxel does)
STRAY_CELL_MM = 2.0
#: The test stands down in a cloud too sparse for it: its median block holds fewer than this many
#: times ``STRAY_MIN_POINTS`` (a scan thinned to a few mm before it came here would be all "stray")
STRAY_DENSE_FACTOR = 4
#: A scan holds stray returns when more than this share of its points are alone in their block of
#: ``SHARE_CELL_MM`` cells (:func:`has_strays`). Chosen on 874 development scenes of the simulator
#: (27 splits, both pin families, every camera preset) and two development copies with 1 % of the
#: points moved up to 60 mm along their rays (200 scenes; stop 29): without stray returns the
#: share's median is 0.04 %, 8 scenes (0.9 %, all far and dark: sparse returns) lie above 0.35 %;
#: with them every scene lay at 0.41 % or more (median 0.75 %).
STRAY_SHARE_MAX = 0.0035
#: The share is measured with blocks of 3×3×3 cells of this size: stray returns float far enough
#: off the surfaces to be alone in them, while a dark or far surface's sparse returns (alone in a
#: block of 2 mm cells: the 2 mm share of such clean scenes reached 2.5 %) have neighbours there
SHARE_CELL_MM = 4.0
#: Input points sampled for the share (:func:`scan`): its standard error at a share of 1 % is
#: about 0.1 %; the exact test of every voxel runs only where the share says it is needed
SHARE_SAMPLES = 8000


def _cells(points: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's cell key (cells of ``cell_mm`` with an empty border all round) and the key
    space's shape."""
    ijk = np.floor((points - col_min(points)) / cell_mm).astype(np.int64) + 1
    dims = col_max(ijk) + 2
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], dims


def _block_sums(cells: np.ndarray, cnt: np.ndarray, dims: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Sum of ``cnt`` over the 3×3×3 block of each of the sorted cell keys ``cells[which]``."""
    total = np.zeros(len(which), np.int64)
    last = len(cells) - 1
    base = cells[which]
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
                q = base + (di * dims[1] + dj) * dims[2] + dk
                j = np.minimum(np.searchsorted(cells, q), last)
                hit = cells[j] == q
                total[hit] += cnt[j[hit]]
    return total


def block_counts(points: np.ndarray, cell_mm: float, weights: np.ndarray | None = None) -> np.ndarray:
    """Points in each point's 3×3×3 block of ``cell_mm`` cells (itself included).

    Parameters
    ----------
    points : (N, 3) array, mm (N ≥ 1).
    cell_mm : the cells' edge.
    weights : (N,) counts each point stands for (a voxel's points), or None for 1 each.

    Returns
    -------
    (N,) int64 counts. The occupied cells are counted once each (one sort of their keys) and
    their 26 neighbours looked up in the sorted keys; no dense grid (a whole scene's bounding box
    holds 10^8 cells).
    """
    key, dims = _cells(points, cell_mm)
    cells, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if weights is not None:
        cnt = np.bincount(inv, weights=weights, minlength=len(cells)).astype(np.int64)
    return _block_sums(cells, cnt, dims, np.arange(len(cells)))[inv]


def _offsets(dims: np.ndarray) -> np.ndarray:
    """The 26 neighbour key offsets of a cell, face neighbours first, then edges, then corners."""
    d = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])
    d = d[np.argsort(np.abs(d).sum(1), kind="stable")]
    return (d[:, 0] * dims[1] + d[:, 1]) * dims[2] + d[:, 2]


def stray_points(points: np.ndarray, cell_mm: float = STRAY_CELL_MM, min_points: int = STRAY_MIN_POINTS,
                 weights: np.ndarray | None = None) -> np.ndarray:
    """Which points are stray returns.

    Parameters
    ----------
    points : (N, 3) array, mm.
    cell_mm : the cells' edge.
    min_points : a point is stray when its 3×3×3 block of cells holds fewer points than this.
    weights : (N,) counts each point stands for (a voxel's points), or None for 1 each.

    Returns
    -------
    (N,) bool, True for the points with fewer than ``min_points`` points in their block
    (:func:`block_counts`). A cloud too sparse for the test (the median block, over about 2,000
    sampled points, holds fewer than ``STRAY_DENSE_FACTOR`` × ``min_points``) has none.

    Only a cell holding fewer than ``min_points`` points itself is looked at (a block holds at
    least its own cell's points), and its neighbours are added face neighbours first until the
    block holds enough: the answers of thresholding :func:`block_counts`, at a fraction of its cost.
    """
    if len(points) == 0:
        return np.zeros(0, bool)
    key, dims = _cells(points, cell_mm)
    cells, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    if weights is not None:
        cnt = np.bincount(inv, weights=weights, minlength=len(cells)).astype(np.int64)
    step = max(1, len(points) // 2000)
    if np.median(_block_sums(cells, cnt, dims, inv[::step])) < STRAY_DENSE_FACTOR * min_points:
        return np.zeros(len(points), bool)
    pending = np.flatnonzero(cnt < min_points)
    total = cnt[pending].astype(np.int64)
    last = len(cells) - 1
    for off in _offsets(dims):
        if not len(pending):
            break
        q = cells[pending] + off
        j = np.minimum(np.searchsorted(cells, q), last)
        hit = cells[j] == q
        total[hit] += cnt[j[hit]]
        keep = total < min_points
        pending, total = pending[keep], total[keep]
    stray_cell = np.zeros(len(cells), bool)
    stray_cell[pending] = True
    return stray_cell[inv]


def _pool_cells(pool_mm: np.ndarray, counts: np.ndarray, cell_mm: float):
    """Sorted occupied cell keys, their point counts, the key space's shape and each voxel's cell."""
    key, dims = _cells(pool_mm, cell_mm)
    cells, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    return cells, np.bincount(inv, weights=counts, minlength=len(cells)).astype(np.int64), dims, inv


class Strays(NamedTuple):
    """What :func:`scan` found in a scan's 2 mm voxels."""

    share: float  # estimated share of the scan's points that are stray (0 for a cloud too sparse to tell)
    active: bool  # whether they are dropped (``has_strays``)
    voxels: np.ndarray  # (V,) bool: the stray voxels (all False unless ``active``)


def scan(pool_mm: np.ndarray, counts: np.ndarray, mode: str = "auto", seed: int = 0,
         cell_mm: float = STRAY_CELL_MM, min_points: int = STRAY_MIN_POINTS, n_samples: int = SHARE_SAMPLES,
         share_cell_mm: float = SHARE_CELL_MM) -> Strays:
    """Stray returns among a scan's voxels: how many, and (when they are to be dropped) which.

    Parameters
    ----------
    pool_mm : (V, 3) one point per voxel of the scan (the segmentation's 2 mm pool), mm.
    counts : (V,) the scan's points in each voxel.
    mode : ``"auto"``, ``"on"`` or ``"off"`` (:func:`has_strays`).
    seed : seed of the sample the share is estimated on.
    cell_mm : the cells of the block test that picks the stray voxels (the voxels' size).
    min_points, n_samples : :func:`stray_points`' threshold; input points sampled for the share.
    share_cell_mm : the cells of the block test that the share is measured with (coarser: a dark
        or far surface's sparse returns have neighbours within a block of these).

    Returns
    -------
    Strays. The share is the fraction of ``n_samples`` input points, drawn with replacement, whose
    voxel's 3×3×3 block of ``share_cell_mm`` cells holds fewer than ``min_points`` points; when it
    says the scan holds stray returns, the stray voxels are those of :func:`stray_points` with
    ``cell_mm`` cells (what the network's 2 mm pool would hold alone). A cloud too sparse for the test
    (:func:`stray_points`) has share 0 and is never filtered, not even with ``mode="on"``: every
    point of it would look alone.
    """
    n = len(pool_mm)
    none = np.zeros(n, bool)
    if n == 0 or mode == "off":
        return Strays(0.0, False, none)
    counts = np.asarray(counts, np.int64)
    cells, cnt, dims, vcell = _pool_cells(pool_mm, counts, share_cell_mm)
    rng = np.random.default_rng(seed)
    step = max(1, n // 2000)
    if np.median(_block_sums(cells, cnt, dims, vcell[::step])) < STRAY_DENSE_FACTOR * min_points:
        return Strays(0.0, False, none)
    cum = np.cumsum(counts)
    pick = np.searchsorted(cum, rng.integers(0, cum[-1], n_samples), side="right")  # voxels, by their points
    share = float(np.mean(_block_sums(cells, cnt, dims, np.sort(vcell[pick])) < min_points))
    if not has_strays(share, mode):
        return Strays(share, False, none)
    return Strays(share, True, stray_points(pool_mm, cell_mm, min_points, weights=counts))


def has_strays(share: float, mode: str = "auto", share_max: float = STRAY_SHARE_MAX) -> bool:
    """Whether stray returns are to be dropped.

    Parameters
    ----------
    share : the scan's :func:`stray_share` on its 2 mm voxels.
    mode : ``"auto"`` (when ``share`` exceeds ``share_max``), ``"on"`` (always), ``"off"`` (never).
    share_max : the share a scan without stray returns stays under.
    """
    if mode not in ("auto", "on", "off"):
        raise ValueError(f"mode must be auto, on or off, got {mode!r}")
    return mode == "on" or (mode == "auto" and share > share_max)


class Filtered(NamedTuple):
    """What :func:`filter_cloud` gives: the scan less its stray returns, and its 2 mm voxels."""

    keep: np.ndarray  # (N,) bool: the points kept (all True unless ``active``)
    share: float  # :attr:`Strays.share`
    active: bool  # whether stray returns were dropped
    voxels: np.ndarray  # the first point of every kept 2 mm voxel, as indices into the kept points
    inverse: np.ndarray  # the voxel (into ``voxels``) of every kept point


def filter_cloud(points_mm: np.ndarray, mode: str = "auto", seed: int = 0, voxel_mm: float | None = None) -> Filtered:
    """Drop a scan's stray returns when it holds them (:func:`scan` on its ``voxel_mm`` voxels).

    Parameters
    ----------
    points_mm : (N, 3) the scan, mm.
    mode : ``"auto"`` (drop them when :func:`has_strays` says the scan holds them), ``"on"``, ``"off"``.
    seed : seed of the share's sample.
    voxel_mm : the voxels; None: the segmentation's pool (:data:`pinpose.segment.data.FINE_VOXEL_MM`,
        2 mm), which it then reuses.

    Returns
    -------
    Filtered. The voxelization is that of the whole scan, restricted to the kept points (a stray
    voxel's points are all dropped, so every kept voxel keeps its first point): the segmentation
    reuses it instead of voxelizing again.
    """
    from .segment.data import FINE_VOXEL_MM, voxel_downsample  # noqa: PLC0415  (numpy only)

    voxel_mm = FINE_VOXEL_MM if voxel_mm is None else float(voxel_mm)

    pts = np.asarray(points_mm, dtype=np.float64)
    vox, inv = voxel_downsample(pts, voxel_mm, return_inverse=True)
    counts = np.bincount(inv, minlength=len(vox))
    found = scan(pts[vox], counts, mode, seed, cell_mm=voxel_mm)
    if not found.active or not found.voxels.any():
        return Filtered(np.ones(len(pts), bool), found.share, found.active, vox, inv)
    keep = ~found.voxels[inv]
    new_point = np.cumsum(keep) - 1  # a kept point's index in the kept cloud
    new_voxel = np.cumsum(~found.voxels) - 1  # a kept voxel's index among the kept voxels
    return Filtered(keep, found.share, True, new_point[vox[~found.voxels]], new_voxel[inv[keep]])

"""Stray returns: the points a camera without an outlier filter leaves floating off the surfaces.

A structured-light camera's false phase matches put single points in front of and behind the
steel. Off a surface each is alone in space: its 3×3×3 block of small cells holds only itself,
where a surface puts several points into the same block even at a sparse camera's pixel spacing.
:func:`stray_points` is that test (on the segmentation's 2 mm voxels); :func:`scan` measures the
share of a scan's points that are alone in their blocks with a surface on their rays
(:func:`surface_on_ray`: a dark or far surface's sparse returns are alone too, with air in front of
them), and against a gate that follows the scan's density (:func:`share_gate`) says whether the
scan holds stray returns at all; :func:`filter_cloud` drops them when it does.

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
#: A scan holds stray returns when more than its gate's share of its points are stray (alone in
#: their block and a surface on their ray; :func:`has_strays`). The gate follows the scan's density
#: (:func:`share_gate`): ``STRAY_BLOCK_SHARE`` over the points in a typical point's 3×3×3 block of
#: 2 mm cells (the block's lower quartile), between ``STRAY_SHARE_MIN`` and ``STRAY_SHARE_MAX``. A
#: clean scan's own lone points (a dark or far surface's sparse returns, a depth edge's mixed pixels
#: with the surface behind on their rays) are the fewer the denser it is sampled, while a camera's
#: stray returns are a share of its points whatever the density: at 0.5 % stray returns a dense
#: 3-megapixel scan's share (0.36–0.66 %) lay under the 0.6 % a sparse clean one reaches. Chosen on
#: development data (stop 30): the clean shares and densities of 461 of 3,400 unperturbed scenes of
#: 36 splits (every one whose share exceeds 0.12 %; the test set not looked at), 120 scenes copied
#: with 0.25 / 0.5 / 1 % stray returns; the gate fires on 4 of the 3,400 (3 with stop 29's fixed
#: 0.6 %) and on 50, 60, 60 of 60 light-pin copies at 0.25, 0.5, 1 % (stop 29's: 0, 2, 60). Judged
#: on fresh splits made after it was written down (prereg30.md): with 0.5 % stray returns 37 of 41
#: light pins located (stop 29's gate: 16) and 45 of 46 standard (42); none of the 200 test scenes fires.
STRAY_SHARE_MAX = 0.006
#: The lowest gate (the densest scans): 9 of 1,690 clean light-pin scans exceed 0.15 %
STRAY_SHARE_MIN = 0.0015
#: The gate of a scan whose typical block holds ``D`` points is ``STRAY_BLOCK_SHARE / D`` (a share):
#: the stray points per typical surface block a scan must hold to be filtered
STRAY_BLOCK_SHARE = 0.6
#: The density's quantile (percent) of the sampled points' block counts, and how many of the
#: sampled points it is taken over
DENSITY_QUANTILE = 25
DENSITY_SAMPLES = 2000
#: A point alone in its block is a stray return when a surface lies on its ray (:func:`surface_on_ray`):
#: a cell of ``RAY_CELL_MM`` with ``RAY_MIN_POINTS`` points or more, ``RAY_NEAR_MM`` to ``RAY_FAR_MM``
#: from it either way, looked up every ``RAY_STEP_MM``. A dark or far surface's sparse returns are
#: alone in a block of 2 mm cells too (the share of such clean scenes reached 2.5 % without this
#: test), but nothing lies on their rays: air in front, themselves in the way behind
RAY_CELL_MM = 4.0
RAY_MIN_POINTS = 2
RAY_NEAR_MM = 8.0
RAY_FAR_MM = 120.0
RAY_STEP_MM = 3.0
#: What ``strays`` (``LocateOptions.strays``, ``--strays``) may be
MODES = ("auto", "retry", "on", "off")
#: Input points sampled for the share (:func:`scan`): its standard error at a share of 0.6 % is
#: about 0.06 %; the exact test of every voxel runs only where the share says it is needed
SHARE_SAMPLES = 16000


def _key(ijk: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """The key of integer cell coordinates ``ijk`` (..., 3) in a key space of shape ``dims``."""
    return (ijk[..., 0] * dims[1] + ijk[..., 1]) * dims[2] + ijk[..., 2]


def _cells(points: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Each point's cell key (cells of ``cell_mm`` with an empty border all round) and the key
    space's shape: the voxel keys of :func:`pinpose.segment.data.voxel_grid`."""
    from .segment.data import _voxel_keys  # noqa: PLC0415  (numpy only)

    return _voxel_keys(points, cell_mm, None, border=1)


def _cell_counts(points: np.ndarray, cell_mm: float, weights: np.ndarray | None = None):
    """Sorted occupied cell keys, the points in each (``weights`` summed, or 1 per point), the key
    space's shape, and each point's cell (an index into the keys)."""
    key, dims = _cells(points, cell_mm)
    cells, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv, weights=weights, minlength=len(cells)).astype(np.int64)
    return cells, cnt, dims, inv


def _too_sparse(cells: np.ndarray, cnt: np.ndarray, dims: np.ndarray, vcell: np.ndarray, min_points: int) -> bool:
    """Whether a cloud is too sparse for the block test: the median block, over about 2,000 of its
    points (``vcell``: each point's cell), holds fewer than ``STRAY_DENSE_FACTOR`` × ``min_points``."""
    step = max(1, len(vcell) // 2000)
    return bool(np.median(_block_sums(cells, cnt, dims, np.sort(vcell[::step]))) < STRAY_DENSE_FACTOR * min_points)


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
    cells, cnt, dims, inv = _cell_counts(points, cell_mm, weights)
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
    cells, cnt, dims, inv = _cell_counts(points, cell_mm, weights)
    if _too_sparse(cells, cnt, dims, inv, min_points):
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


class Strays(NamedTuple):
    """What :func:`scan` found in a scan's 2 mm voxels."""

    share: float  # estimated share of the scan's points that are stray (0 for a cloud too sparse to tell)
    active: bool  # whether they are dropped (``has_strays``)
    voxels: np.ndarray  # (V,) bool: the stray voxels (all False unless ``active``)
    gate: float = STRAY_SHARE_MAX  # the share over which this scan is filtered (:func:`share_gate`)


def share_gate(density: float, block_share: float = STRAY_BLOCK_SHARE, lo: float = STRAY_SHARE_MIN,
               hi: float = STRAY_SHARE_MAX) -> float:
    """The stray share over which a scan of ``density`` holds stray returns.

    Parameters
    ----------
    density : points in a typical point's 3×3×3 block of 2 mm cells (the lower quartile over the
        scan's points, :func:`scan`).
    block_share : the gate is ``block_share / density``: a scan is filtered when its stray points
        number more than ``block_share`` per typical block.
    lo, hi : the gate's bounds (the densest scans; the sparsest).

    Returns
    -------
    float, a share in ``[lo, hi]``.
    """
    return float(np.clip(block_share / max(float(density), 1e-9), lo, hi))


def _ray_offsets(near_mm: float = RAY_NEAR_MM, far_mm: float = RAY_FAR_MM, step_mm: float = RAY_STEP_MM) -> np.ndarray:
    """Distances along the ray, both ways, at which :func:`surface_on_ray` looks."""
    d = np.arange(near_mm, far_mm + 1e-9, step_mm)
    return np.concatenate([-d[::-1], d])


def surface_on_ray(points_mm: np.ndarray, pool_mm: np.ndarray, counts: np.ndarray,
                   cell_mm: float = RAY_CELL_MM, min_points: int = RAY_MIN_POINTS) -> np.ndarray:
    """Whether a surface lies on each point's ray from the camera, in front of it or behind it.

    Parameters
    ----------
    points_mm : (M, 3) the points asked about, mm, camera frame (the camera at the origin).
    pool_mm, counts : the scan's voxels (one point each) and their points.
    cell_mm, min_points : a surface is a cell of ``cell_mm`` holding ``min_points`` points or more.

    Returns
    -------
    (M,) bool: True where one of the cells the ray passes through between ``RAY_NEAR_MM`` and
    ``RAY_FAR_MM`` from the point (either way) holds a surface. A stray return is a pixel's false
    match moved along its ray: the surface its pixel saw, and its neighbours', lie on that ray.
    A real point alone in its block (a dark or far surface's sparse returns) has air in front of
    it and itself in the way behind.
    """
    if len(points_mm) == 0:
        return np.zeros(0, bool)
    lo = col_min(pool_mm)
    ijk = np.floor((pool_mm - lo) / cell_mm).astype(np.int64)
    dims = col_max(ijk) + 1
    key = _key(ijk, dims)
    order = np.argsort(key)
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    cnt = np.add.reduceat(np.asarray(counts)[order], starts)  # points per occupied cell
    surf = ks[starts][cnt >= min_points]
    if not len(surf):
        return np.zeros(len(points_mm), bool)
    p = np.asarray(points_mm, dtype=np.float64)
    ray = p / np.linalg.norm(p, axis=1, keepdims=True)
    q = p[:, None, :] + _ray_offsets()[None, :, None] * ray[:, None, :]  # (M, K, 3)
    qi = np.floor((q - lo) / cell_mm).astype(np.int64)
    inside = np.all((qi >= 0) & (qi < dims), axis=2)
    qk = _key(qi, dims)
    own = _key(np.floor((p - lo) / cell_mm).astype(np.int64), dims)  # the point's own cell is not "on its ray"
    j = np.minimum(np.searchsorted(surf, qk), len(surf) - 1)
    return np.any(inside & (surf[j] == qk) & (qk != own[:, None]), axis=1)


def scan(pool_mm: np.ndarray, counts: np.ndarray, mode: str = "auto", seed: int = 0,
         cell_mm: float = STRAY_CELL_MM, min_points: int = STRAY_MIN_POINTS,
         n_samples: int = SHARE_SAMPLES, grid=None) -> Strays:
    """Stray returns among a scan's voxels: how many, and (when they are to be dropped) which.

    Parameters
    ----------
    pool_mm : (V, 3) one point per voxel of the scan (the segmentation's 2 mm pool), mm.
    counts : (V,) the scan's points in each voxel.
    mode : ``"auto"``, ``"retry"``, ``"on"`` or ``"off"`` (:func:`has_strays`).
    seed : seed of the sample the share is estimated on.
    cell_mm, min_points : a voxel is alone when its 3×3×3 block of ``cell_mm`` cells holds fewer
        than ``min_points`` points (:func:`stray_points`).
    n_samples : input points sampled for the share.
    grid : the voxels' :class:`pinpose.segment.data.VoxelGrid` when ``cell_mm`` is their size (its
        sorted keys serve the share's block test without another sort), or None.

    Returns
    -------
    Strays. The share is the fraction of ``n_samples`` input points, drawn with replacement, in
    voxels that are alone and have a surface on their ray (:func:`surface_on_ray`: a stray return;
    a dark or far surface's sparse returns are alone too, with nothing on their rays); the gate is
    :func:`share_gate` of the lower quartile of the block counts of ``DENSITY_SAMPLES`` of those
    points. When the share exceeds the gate, every voxel alone in its block is a stray one (``voxels``). A
    cloud too sparse for the block test (:func:`stray_points`) has share 0 and is never
    filtered, not even with ``mode="on"``: every point of it would look alone.
    """
    n = len(pool_mm)
    none = np.zeros(n, bool)
    if n == 0 or mode == "off":
        return Strays(0.0, False, none)
    counts = np.asarray(counts, np.int64)
    if grid is None:
        cells, cnt, dims, vcell = _cell_counts(pool_mm, cell_mm, counts)
    else:  # the voxels are the cells: their keys are sorted already
        cells, dims, vcell = grid.keys, grid.dims, grid.at
        cnt = np.empty(n, np.int64)
        cnt[vcell] = counts
    if _too_sparse(cells, cnt, dims, vcell, min_points):
        return Strays(0.0, False, none)
    rng = np.random.default_rng(seed)
    cum = np.cumsum(counts)
    pick = np.searchsorted(cum, rng.integers(0, cum[-1], n_samples), side="right")  # voxels, by their points
    some = np.sort(vcell[pick[:DENSITY_SAMPLES]])  # the density: a typical point's block
    gate = share_gate(np.percentile(_block_sums(cells, cnt, dims, some), DENSITY_QUANTILE))
    pick = np.sort(pick[cnt[vcell[pick]] < min_points])  # a block holds its own cell: only these can be alone
    alone = pick[_block_sums(cells, cnt, dims, vcell[pick]) < min_points]
    share = float(np.count_nonzero(surface_on_ray(pool_mm[alone], pool_mm, counts)) / n_samples)
    if not has_strays(share, mode, gate):
        return Strays(share, False, none, gate)
    # dropped: every voxel alone in its block. Among stray returns a dark face's sparse returns
    # cannot be told from the stray points in front of it (the face too sparse to be a surface on
    # their rays), and keeping those put a wrong pose through on a development copy (dev 8600
    # scene 19 with 1 % stray returns: 3.3 mm off, where dropping them all refuses the pin)
    return Strays(share, True, stray_points(pool_mm, cell_mm, min_points, weights=counts), gate)


def has_strays(share: float, mode: str = "auto", share_max: float = STRAY_SHARE_MAX) -> bool:
    """Whether stray returns are to be dropped.

    Parameters
    ----------
    share : the scan's stray share on its 2 mm voxels (:func:`scan`).
    mode : ``"auto"`` and ``"retry"`` (when ``share`` exceeds ``share_max``; ``"retry"`` also tries a
        scan that kept them and gave no accepted pin once more without them, :func:`pinpose.locate`),
        ``"on"`` (always), ``"off"`` (never).
    share_max : the share a scan without stray returns stays under (its :func:`share_gate`).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode == "on" or (mode in ("auto", "retry") and share > share_max)


def check_mode(mode: str, name: str = "--strays") -> str:
    """``mode`` when it is one of :data:`MODES`, else ``BAD_ARGUMENT`` naming the option ``name``."""
    from .errors import PinposeError  # noqa: PLC0415

    if mode not in MODES:
        raise PinposeError("BAD_ARGUMENT", f"{name} must be {', '.join(MODES[:-1])} or {MODES[-1]}, got {mode!r}")
    return mode


SEGMENT_MODES = ("auto", "on", "off")  # "retry" needs a pose: only locate and what calls it take it


def check_segment_mode(mode: str, name: str = "--strays") -> str:
    """``mode`` when labels alone can follow it (:data:`SEGMENT_MODES`), else ``BAD_ARGUMENT``.

    ``"retry"`` tries a scan again without its lone points when it gave no accepted pose; a
    segmentation makes no pose, so it would silently act as ``"auto"``: it is refused by name.
    """
    from .errors import PinposeError  # noqa: PLC0415

    if check_mode(mode, name) not in SEGMENT_MODES:
        raise PinposeError("BAD_ARGUMENT", f"{name} {mode} tries a scan again when it gave no accepted pose; labels "
                           "make no pose: use auto, on or off here, or retry with pinpose locate")
    return mode


class Filtered(NamedTuple):
    """What :func:`filter_cloud` gives: the scan less its stray returns, and its 2 mm voxels."""

    keep: np.ndarray  # (N,) bool: the points kept (all True unless ``active``)
    share: float  # :attr:`Strays.share`
    active: bool  # whether stray returns were dropped
    voxels: np.ndarray  # the first point of every kept 2 mm voxel, as indices into the kept points
    inverse: np.ndarray  # the voxel (into ``voxels``) of every kept point
    gate: float = STRAY_SHARE_MAX  # :attr:`Strays.gate`
    grid: object = None  # the whole scan's VoxelGrid (pinpose.segment.data), for another filter_cloud of it

    @property
    def dropped(self) -> bool:
        """Whether points were dropped (``active`` with no stray voxel found drops none)."""
        return self.active and not self.keep.all()


def filter_cloud(points_mm: np.ndarray, mode: str = "auto", seed: int = 0, voxel_mm: float | None = None,
                 grid=None) -> Filtered:
    """Drop a scan's stray returns when it holds them (:func:`scan` on its ``voxel_mm`` voxels).

    Parameters
    ----------
    points_mm : (N, 3) the scan, mm.
    mode : ``"auto"`` and ``"retry"`` (drop them when :func:`has_strays` says the scan holds them),
        ``"on"``, ``"off"``.
    seed : seed of the share's sample.
    voxel_mm : the voxels; None: the segmentation's pool (:data:`pinpose.segment.data.FINE_VOXEL_MM`,
        2 mm), which it then reuses.
    grid : the same scan's voxels at ``voxel_mm`` (``Filtered.grid`` of an earlier call on it), so
        that a second look at one scan (``strays="retry"``'s second try) does not voxelize it again.

    Returns
    -------
    Filtered. The voxelization is that of the whole scan, restricted to the kept points (a stray
    voxel's points are all dropped, so every kept voxel keeps its first point): the segmentation
    reuses it instead of voxelizing again.
    """
    from .segment.data import FINE_VOXEL_MM, voxel_grid  # noqa: PLC0415  (numpy only)

    voxel_mm = FINE_VOXEL_MM if voxel_mm is None else float(voxel_mm)
    pts = np.asarray(points_mm, dtype=np.float64)
    if len(pts) == 0:
        e = np.zeros(0, np.int64)
        return Filtered(np.zeros(0, bool), 0.0, False, e, e)
    if grid is None or len(grid.inverse) != len(pts):
        grid = voxel_grid(pts, voxel_mm)
    vox, inv, counts = grid.first, grid.inverse, grid.counts
    found = scan(pts[vox], counts, mode, seed, cell_mm=voxel_mm, grid=grid)
    if not found.active or not found.voxels.any():
        return Filtered(np.ones(len(pts), bool), found.share, found.active, vox, inv, found.gate, grid)
    keep = ~found.voxels[inv]
    new_point = np.cumsum(keep) - 1  # a kept point's index in the kept cloud
    new_voxel = np.cumsum(~found.voxels) - 1  # a kept voxel's index among the kept voxels
    return Filtered(keep, found.share, True, new_point[vox[~found.voxels]], new_voxel[inv[keep]], found.gate, grid)

"""Stage 4 — the pin above the plate (paper Eq. 10–15): height band and slabs."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .arrays import col_max, col_min, stable_argsort_small
from .plane import Plane, signed_distance


@dataclass
class Slabs:
    """Slabs of the pin band, from the plate outward (Eq. 14 with the corrected upper bound).

    Attributes
    ----------
    edges_mm : ndarray, shape (n + 1,)
        Slab boundaries as heights above the plate: ``a + k (b - a) / n``.
    counts : ndarray of int, shape (n,)
        Points per slab.
    index : ndarray of int, shape (M,)
        Slab of each band point (0 … n-1).
    """

    edges_mm: np.ndarray
    counts: np.ndarray
    index: np.ndarray

    @property
    def best(self) -> int:
        """The slab with most points (the paper's end face); ties go to the one nearest the plate."""
        return int(np.argmax(self.counts))


def height_above_plate(points: np.ndarray, plane: Plane) -> np.ndarray:
    """Height (mm) of each point above the plate, positive toward the camera (where the pin sticks out)."""
    return -signed_distance(points, plane.normal, plane.point)


def band_mask(height_mm: np.ndarray, a: float, b: float, exclude: np.ndarray | None = None) -> np.ndarray:
    """Points with ``a < height < b`` (Eq. 12), minus ``exclude`` (the plane inliers, Eq. 10)."""
    mask = (height_mm > a) & (height_mm < b)
    if exclude is not None:
        mask &= ~exclude
    return mask


def slice_band(height_mm: np.ndarray, a: float, b: float, thickness_mm: float) -> Slabs:
    """Cut ``(a, b)`` into ``n = ceil((b - a) / thickness)`` equal slabs and count the points in each.

    The slabs are equal (Eq. 14), so their thickness is ``(b - a) / n`` ≤ ``thickness_mm``.
    """
    n = max(1, int(np.ceil((b - a) / thickness_mm - 1e-9)))
    edges = a + (b - a) * np.arange(n + 1) / n
    index = np.clip(np.searchsorted(edges, height_mm, side="right") - 1, 0, n - 1)
    counts = np.bincount(index, minlength=n)
    return Slabs(edges, counts, index)


# ---------------------------------------------------------------------------------------------
# the robust method: end-face height from the histogram, instances in the plate frame
# ---------------------------------------------------------------------------------------------
def smoothed_histogram(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Counts of ``values`` in the bins ``edges``, smoothed by a [1/4, 1/2, 1/4] kernel (a peak split
    across two bins is still one peak)."""
    counts, _ = np.histogram(values, edges)
    return np.convolve(counts, [0.25, 0.5, 0.25], mode="same")


#: The end face is the highest histogram peak holding at least this share of the largest one
#: (:func:`find_end_face_height`). A washer's annulus can hold many times the face's points: a
#: plain washer about 3 times, a heavy one (outer diameter 3 times the bore) about 8 times, and the
#: synthetic light pins (24-40 mm, washers 8-20 mm wider in radius) up to 6 times. At 0.3 (until
#: stop 21) the washer's top was taken for the face on 15 of the 115 searches on a pin of a
#: light-family development split (seed 32000: a pose accepted 13 mm off, three refused); at 0.1
#: on none, and none of the 1,011 searches on a pin of the calibration, tuning and development
#: splits (seeds 8000, 7000, 8500, 8600) changed its answer (``bench/end_face_census.py``, run
#: with 0.3 in place; with 0.1 in place the searches themselves differ: 9 of 109 on seed 32000).
#: Stop 32: 0.1 -> 0.05. A chamfered light pin's flat face (its chamfer takes 3 mm of a 12 mm
#: radius) holds a tenth of a wide washer's annulus or less, and a plate layer under the washer, when
#: the pin's group is measured from a plate behind its own, more again. On light 67000, 61000 and
#: 35000 and std 66000 (941 searches) 0.05 found the true face on 7 more searches on a pin and on
#: none fewer; it took back a pose accepted at no pin (67000 scene 24). Pre-registered
#: (/work/data/notes/prereg32.md, entry 2) and judged on fresh seeds 68000 (light) and 69000
#: (standard): correct poses 57 -> 57 and 62 -> 62, a pose accepted at a pin out of view no longer
#: accepted (68000 scene 58), nothing else changed.
FACE_MIN_FRACTION = 0.05


#: ... and a larger peak less than ``grease_mm`` below it wins (the face under a layer of grease)
#: only when that highest peak is no sharp flat layer: at most this many times the median of the
#: histogram 1-3 mm below it. Grease blobs spread their points over their whole height (a dome has
#: about as much surface in every height slice); an end face standing over a washer's top is a
#: sharp peak over the thin side wall. Without this, a washer whose top lay less than 6 mm under a
#: small pin's face was taken for the face (stop 21: 12 of the 186 searches on a pin of the light
#: scans of seed 33000, looked at after their first run, and none of the 1,011 searches on a pin of
#: the calibration, tuning and development splits changed). :func:`lower_layer_height`'s layer
#: test uses the same ratio.
FACE_SHARP_RATIO = 4.0
#: ... or when the points within 0.75 mm of that peak are at least this many times those 0.75-2 mm
#: from it: a flat layer, however many points lie just below it. A small pin's chamfer fills the
#: window 1-3 mm under its face, so where the pin stands only 3-4 mm over a thick washer the test
#: above took the washer's top for the face (seed 41000 scene 11: a pin 3.6 mm over a 7.9 mm
#: washer, accepted 3.6 mm off); a grease dome's top spreads its points over both ranges alike
#: (stop 26; bench/end_face_census.py).
FACE_CORE_RATIO = 4.0
#: ... and when its points spread no more than this many times as much as the larger layer's below
#: (median absolute deviations; a grease layer's top is rougher than steel, so a layer of grease
#: 3 mm over the face is still looked through: at 1.5 the test's layer, 0.5 mm of spread over a face
#: of 0.3 mm, would pass)
FACE_SPREAD_RATIO = 1.3
#: A flat layer above the face so chosen wins when it holds at least this share of the largest
#: peak (and ``FACE_FLAT_MIN_POINTS`` within 0.75 mm of it) and passes the flat-layer test above
#: (``core_ratio``, ``spread_ratio``) against the chosen one: steel standing on the "face" is the
#: face (grease is rougher). Stop 32: a light pin 3.7 mm over a wide washer, its group measured from
#: the plate behind its own, held 3.5 % of the largest peak (its own plate's layer), and the washer's
#: top was taken for the face (fresh light 67000 scene 56, accepted 3.7 mm off).
FACE_FLAT_FRACTION = 0.02
FACE_FLAT_MIN_POINTS = 50


def find_end_face_height(height_mm: np.ndarray, bin_mm: float = 0.5, min_fraction: float = FACE_MIN_FRACTION,
                         grease_mm: float = 6.0, sharp_ratio: float = FACE_SHARP_RATIO,
                         core_ratio: float = FACE_CORE_RATIO, spread_ratio: float = FACE_SPREAD_RATIO,
                         flat_fraction: float = FACE_FLAT_FRACTION) -> float | None:
    """Height of the end face above the plate, from the histogram of the pin's heights.

    A flat end face is a sharp peak; the side wall spreads thinly over all heights. The end face is
    the highest peak holding at least ``min_fraction`` (:data:`FACE_MIN_FRACTION`) of the largest
    peak, except that a larger peak less than ``grease_mm`` below it wins (a grease layer sits on
    top of the face) when the highest one is not a sharp flat layer (``sharp_ratio``,
    :data:`FACE_SHARP_RATIO`, times the histogram 1-3 mm below it; or ``core_ratio``,
    :data:`FACE_CORE_RATIO`, times as many points within 0.75 mm of it as 0.75-2 mm from it, spread
    no more than ``spread_ratio``, :data:`FACE_SPREAD_RATIO`, times the larger peak's; ``core_ratio``
    ``inf``: that second test off, the rule until stop 26). Washers and retaining rings
    are lower than the face, so they are never taken when the face is seen, however much more of
    them is seen. Last, a flat layer above the peak so chosen, with ``flat_fraction``
    (:data:`FACE_FLAT_FRACTION`) of the largest peak, that passes the flat-layer test against it is
    the face (the highest such; ``flat_fraction`` ``inf``: off, the rule until stop 32).
    """
    h = height_mm[np.isfinite(height_mm)]
    if len(h) < 10:
        return None
    n_bins = int(np.ceil((h.max() - h.min()) / bin_mm)) + 4  # two empty bins each side: every peak is interior
    edges = h.min() - 2 * bin_mm + bin_mm * np.arange(n_bins + 1)
    smooth = smoothed_histogram(h, edges)
    mids = 0.5 * (edges[:-1] + edges[1:])  # each bin's centre
    peaks = [i for i in range(1, len(smooth) - 1) if smooth[i] >= smooth[i - 1] and smooth[i] > smooth[i + 1]]
    if not peaks:
        return None
    top = max(smooth[i] for i in peaks)
    strong = [i for i in peaks if smooth[i] >= min_fraction * top]
    best = max(strong)
    below = [i for i in strong if i < best and (best - i) * bin_mm < grease_mm and smooth[i] > smooth[best]]
    if below:
        under = smooth[max(best - int(round(3.0 / bin_mm)), 0):max(best - int(round(1.0 / bin_mm)), 1)]
        floor = max(float(np.median(under)) if len(under) else 0.0, 1.0)
        lower = max(below, key=lambda i: smooth[i])
        if smooth[best] < sharp_ratio * floor and not _core_sharp(h, mids[best], mids[lower], core_ratio, spread_ratio):
            best = lower  # a spread top (grease): the face is the peak below
    if math.isfinite(flat_fraction):
        best = _flat_layer_above(h, smooth, mids, peaks, best, flat_fraction * top, core_ratio, spread_ratio)
    # refine: mean height of the points within ±1 bin of the peak
    centre = mids[best]
    near = np.abs(h - centre) <= 1.5 * bin_mm
    return float(np.median(h[near])) if near.any() else float(centre)


def _flat_layer_above(h: np.ndarray, smooth: np.ndarray, mids: np.ndarray, peaks: list[int], best: int,
                      min_count: float, core_ratio: float, spread_ratio: float) -> int:
    """The highest peak more than 1.5 mm above ``best`` with ``min_count`` in its smoothed bin,
    :data:`FACE_FLAT_MIN_POINTS` points within 0.75 mm, and a flat layer over ``best``
    (:func:`_core_sharp`); else ``best``."""
    for i in sorted((i for i in peaks if mids[i] > mids[best] + 1.5 and smooth[i] >= min_count), reverse=True):
        if _core_sharp(h, mids[i], mids[best], core_ratio, spread_ratio, min_core=FACE_FLAT_MIN_POINTS):
            return i
    return best


def _core_sharp(h: np.ndarray, centre: float, lower: float, core_ratio: float, spread_ratio: float,
                min_core: int = 0) -> bool:
    """Whether the layer at ``centre`` is a flat steel face over the larger layer at ``lower``: the
    points within 0.75 mm of it (at least ``min_core``) are ``core_ratio`` times those 0.75-2 mm
    from it (not a grease dome's spread top) and they spread no more than ``spread_ratio`` times as
    much as the lower layer's (median absolute deviation within 0.75 mm of each: the same sensor
    sees both steel surfaces alike; grease is rougher)."""
    if not math.isfinite(core_ratio):
        return False
    d = np.abs(h - centre)
    core = d <= 0.75
    n_core = np.count_nonzero(core)
    if n_core < min_core or n_core < core_ratio * np.count_nonzero((d > 0.75) & (d <= 2.0)):
        return False
    return _mad(h[core]) <= spread_ratio * max(_mad(h[np.abs(h - lower) <= 0.75]), 0.05)


def _mad(v: np.ndarray) -> float:
    """Median absolute deviation from the median (``scipy.stats.median_abs_deviation`` gives the same
    but costs 0.5 s of import and four times the time on 5k heights)."""
    return float(np.median(np.abs(v - np.median(v))))


def lower_layer_height(height_mm: np.ndarray, face_mm: float, bin_mm: float = 0.5, min_gap_mm: float = 2.0,
                       peak_ratio: float = FACE_SHARP_RATIO) -> float | None:
    """Height of the highest flat layer below the end face (a washer's or a ring's top), or None.

    Between the plate and the end face a pin's side wall spreads thinly over all heights; the
    top of a washer or a retaining ring is a flat annulus, a peak in the height histogram. A
    peak counts when its bin holds ``peak_ratio`` times the median bin of that range; only heights
    from 0.5 mm above the plate to ``min_gap_mm`` below the face are looked at.
    """
    h = height_mm[np.isfinite(height_mm)]
    h = h[(h > 0.5) & (h < face_mm - min_gap_mm)]
    if len(h) < 20:
        return None
    edges = np.arange(0.5, face_mm - min_gap_mm + bin_mm, bin_mm)
    if len(edges) < 4:
        return None
    smooth = smoothed_histogram(h, edges)
    floor = max(float(np.median(smooth)), 1.0)
    peaks = np.flatnonzero(smooth >= peak_ratio * floor)
    if not len(peaks):
        return None
    return float(edges[peaks.max() + 1])


def auto_pin_range(height_mm: np.ndarray, margin_mm: float = 6.0) -> tuple[float, float] | None:
    """``(a, b)`` around the end face found by :func:`find_end_face_height` (the paper's ± margin)."""
    face = find_end_face_height(height_mm)
    if face is None:
        return None
    return max(0.5, face - margin_mm), face + margin_mm


def linked_components(points: np.ndarray, link_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-linkage clusters of 3-D points: points closer than ``link_mm`` share a cluster.

    Returns ``(comp, sizes)``: each point's cluster (0..n-1) and each cluster's point count.
    """
    from scipy.sparse import coo_matrix  # noqa: PLC0415
    from scipy.sparse.csgraph import connected_components  # noqa: PLC0415
    from scipy.spatial import cKDTree  # noqa: PLC0415

    n_pts = len(points)
    pairs = cKDTree(points).query_pairs(link_mm, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_pts, n_pts))
    n, comp = connected_components(graph, directed=False)
    return comp, np.bincount(comp, minlength=n)


def grid_components(uv: np.ndarray, cell_mm: float, diagonal: bool = True, close: bool = False,
                    thin: bool = False) -> tuple[np.ndarray, int]:
    """Connected patches of 2-D points on a grid of ``cell_mm`` cells.

    Parameters
    ----------
    uv : (N, 2) array, mm (N ≥ 1).
    cell_mm : grid cell size.
    diagonal : 8-connectivity (else 4).
    close : bridge one-cell gaps first (a morphological closing; the gaps stay in their patch).
    thin : patches are found on the grid less its strips one or two cells wide (a morphological
        opening), then take back the cells next to them: a coplanar edge of other steel touching a
        plate does not join it, and the plate keeps its own edge.

    Returns
    -------
    (N,) patch label of each point (1..n; 0 for a point in a dropped strip) and the number of patches n.
    """
    ij = np.floor((uv - col_min(uv)) / cell_mm).astype(np.int64)
    grid = np.zeros(col_max(ij) + 1, dtype=bool)
    grid[ij[:, 0], ij[:, 1]] = True
    if close:
        grid |= ndimage.binary_closing(grid, iterations=1)
    structure = np.ones((3, 3)) if diagonal else None
    if not thin:
        lab, n = ndimage.label(grid, structure=structure)
        return lab[ij[:, 0], ij[:, 1]], int(n)
    # patches are found on the grid's core (an opening); the cells around the core take its label
    # back (a patch keeps its edge), a strip's further cells none
    lab, n = ndimage.label(ndimage.binary_opening(grid, iterations=1), structure=structure)
    lab = np.where(lab > 0, lab, ndimage.grey_dilation(lab, size=(3, 3))) * grid
    return lab[ij[:, 0], ij[:, 1]], int(n)


def instances_2d(uv: np.ndarray, cell_mm: float = 3.0, min_points: int = 50, min_extent_mm: float = 12.0) -> list[np.ndarray]:
    """Split points into connected groups on a 2-D grid of ``cell_mm`` cells (8-connectivity).

    Returns index arrays, largest group first; groups with fewer than ``min_points`` points or a
    smaller extent than ``min_extent_mm`` are dropped.
    """
    if len(uv) == 0:
        return []
    point_lab, n = grid_components(uv, cell_mm)
    # the points of every group big enough, in one stable sort (not a pass over all points per
    # group: a cluttered whole scene has hundreds of groups and a million points)
    counts = np.bincount(point_lab, minlength=n + 1)
    counts[0] = 0
    big = counts >= min_points
    sel = np.flatnonzero(big[point_lab])
    sel = sel[stable_argsort_small(point_lab[sel], n + 1)]  # labels 0..n
    ks = np.flatnonzero(big)
    if not len(ks):
        return []
    bounds = np.concatenate([[0], np.cumsum(counts[ks])])
    sorted_uv = uv[sel]  # every group's extent in two passes
    ext = (np.maximum.reduceat(sorted_uv, bounds[:-1], axis=0) - np.minimum.reduceat(sorted_uv, bounds[:-1], axis=0)).max(axis=1)
    groups = [sel[a:b] for a, b, e in zip(bounds[:-1], bounds[1:], ext) if e >= min_extent_mm]
    return sorted(groups, key=len, reverse=True)

"""The ``robust`` method: the end-face centre from the rim, not the mass.

Per pin: a local plate plane, the end face found in the height histogram (no pin range needed),
the end-face normal from a plane fit of the face, and the axis point from circle fits (RANSAC →
Hyper → geometric) of the face's rim and of the side wall, projected along the pin axis. A face
with a missing sector, a mushroomed lip or grease still gives the axis. Several pins are separated
in the plate frame and sorted by their angle from the optical axis.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import centre, confidence, frame, pin, plane
from .frame import rim_in_view
from .arrays import col_max, col_mean, col_min
from .errors import PinposeError
from .options import LocateOptions
from .pipeline import Timer, register_method

#: Above this pin tilt the end-face normal is not trusted as the pin axis (a damaged face).
MAX_AXIS_TILT_DEG = 3.0
#: Pin radius range (mm) accepted by the circle fits: pins 20-120 mm across. The face's circle is
#: smaller than the pin by its chamfer (up to 3 mm), so a 24 mm pin's face is about 9 mm in
#: radius; the lower bound of 12 mm that served the pins of 40-90 mm could not fit it at all
#: (the fit then took a circle through grease beside the face: stop 22's note).
RADIUS_RANGE_MM = (7.0, 60.0)
#: Radial run per unit of depth of a pin's end chamfer (45°: 1).
CHAMFER_SLOPE = 1.0
#: The face-rim circle is refitted with its far half's silhouette erosion
#: (:func:`pinpose.centre.refine_silhouette`) when the camera sees the face more than this far
#: (degrees) from its axis (nearer, the erosion runs all round and the circle only shrinks) ...
SILHOUETTE_MIN_DEG = 2.0
#: ... and keeps the plain circle when the erosion comes out above this many of the face's point
#: spacings (:func:`face_spacing_mm`, about a pixel's footprint there): a silhouette loses its last
#: pixel or so; a larger "erosion" is a mushroomed lip's or a chamfer's shape, not the camera's
SILHOUETTE_MAX_SPACINGS = 1.5
#: A side-wall circle belongs to the pin when its radius minus the face rim's lies in this range:
#: the face is smaller by the chamfer (up to +4.5) or larger by a mushroomed lip (hammering flares
#: the rim by 1-4 mm, plus its irregular edge).
SIDE_MINUS_FACE_MM = (-3.5, 4.5)
#: A hammered (mushroomed) end deforms the side wall this far below the face; the side-wall
#: circle uses the wall below it when enough wall is seen.
LIP_ZONE_MM = 9.0
#: The side-wall circle starts this far above the plate, or above the highest flat layer under
#: the face (a washer's or a ring's top: :func:`pinpose.pin.lower_layer_height`).
SIDE_WALL_FLOOR_MM = 2.0
#: A face rim wider than the side wall's circle by more than this is mushroomed (see measure_pin).
MUSHROOM_MM = 0.5
#: ... and the side wall must be seen over this share of its circle: a greased pin's short arc
#: (28 %, a 36 mm "wall" beside a face rim seen at 89 %) once passed as a shaft (stop 14's note).
MUSHROOM_WALL_SEEN = 0.35
#: A rim sample is covered (grease on the face's edge, a part lying across the pin) when its sector
#: holds at least ``COVER_POINTS`` points standing higher than the end face's layer, radially
#: within ``COVER_ABOVE_MM`` of the sample (from inside it to outside it): the face's outermost
#: point there is the foot of what covers it, or its flank coming down through the face's layer.
#: And it is no face edge when points lower than the layer lie inward of it (``COVER_BELOW_MM``):
#: nothing inside a face's edge is lower than the face (dents are under 1 mm), so the sample is on
#: something past the rim, over the chamfer (grease on the pin's side reaching the face's height).
#: See :func:`covered_rim`.
COVER_POINTS = 3
COVER_ABOVE_MM = (-3.0, 8.0)
COVER_BELOW_MM = (-5.0, -0.5)
#: A rim sample is detached from the face (:func:`detached_rim`) when, within this depth (mm)
#: inside it in its sector, the face's points leave a radial gap wider than this many point
#: spacings, and at least this many mm.
DETACHED_DEPTH_MM = 6.0
DETACHED_GAP_SPACINGS = 4.0
DETACHED_GAP_MM = 1.2
#: :func:`end_face_fill` counts what stands on the face up to this far (mm) above its layer as
#: face: grease (:func:`pinpose.pin.find_end_face_height` takes a peak up to 6 mm under a spread
#: top for the face under grease, too).
ON_FACE_MM = 6.0
#: ... unless it is a flat layer of its own: at least this share of it within ``ON_FACE_FLAT_MM``
#: of its median height (a bolt's end through a nut, 0.97 on a development scan; grease 0.36-0.49).
ON_FACE_FLAT_SHARE = 0.75
ON_FACE_FLAT_MM = 0.5
#: A rim sample this far inside the fitted face circle (mm; from the circle fit's inlier band to a
#: missing part of the face, whose samples lie deeper) is a face that ends short of the circle:
#: ``rim_short_share``
RIM_SHORT_MM = (0.8, 3.0)
#: ... seen to end there when points below the face's layer, within this depth of it (its chamfer,
#: the wall's top), lie outward of the sample before the circle's edge
SHORT_EDGE_DEPTH_MM = 8.0
#: :func:`pin_span_mm` measures the pin over this depth (mm) below its end face.
SPAN_DEPTH_MM = 5.0
#: ... over the points within this distance (mm) past the face's extent (its chamfer, its wall).
SPAN_MARGIN_MM = 8.0
#: ``face_outside``: the share of the face's points farther than this (mm) outside its circle.
FACE_OUTSIDE_MM = 1.5
#: Radial cell (mm) in which a lower point counts as under the face (:func:`under_face`).
UNDER_FACE_CELL_MM = 0.5
#: ... and lie inside the face's circle, to this tolerance (mm).
MUSHROOM_INSIDE_MM = 1.0
#: Off-plate groups wider than this (mm) are other plates or members, searched for pins of their own.
MAX_PIN_EXTENT_MM = 180.0
#: ``face_beyond_rim`` counts face-height points in the ring this far (mm) outside the fitted rim …
BEYOND_RIM_MM = 4.0
#: … and this wide (mm), on about this many of the candidate's neighbours.
BEYOND_RING_MM = 10.0
BEYOND_SAMPLE = 8000
#: ``face_beyond_rim_sector`` is the largest ratio over this many equal sectors of that ring.
BEYOND_SECTORS = 8
#: The view's extent (:func:`view_bounds`) is taken over about this many scan points.
VIEW_BOUNDS_POINTS = 40_000
#: A face's outermost point within this distance (mm, at its depth) of the view's extent is the
#: image's edge, not the rim (:func:`at_view_edge`).
VIEW_EDGE_MM = 3.0
#: A pin's local plate plane is fitted on at most this many of its neighbours (every k-th in scan order).
LOCAL_PLANE_POINTS = 30_000
#: The local plane looks at every k-th scan point, k chosen to leave about this many in all.
LOCAL_SCAN_POINTS = 150_000
#: :func:`local_plane` picks a pin's neighbourhood from every k-th point of about this many (the
#: plane is fitted on at most ``LOCAL_PLANE_POINTS`` of it in any case).
LOCAL_SELECT_POINTS = 50_000
#: The first (dominant) plane, which only finds the candidates, is fitted on about this many of
#: the network's plate points (the whole-cloud search keeps ``LOCAL_SCAN_POINTS``).
FIRST_PLANE_POINTS = 40_000
#: With the network: the search region reaches this far (mm) beyond its pin and plate points.
ROI_MARGIN_MM = 40.0
#: With the network: the search region around its pin points (a pin's radius plus plate for its plane),
#: when it calls at least ``MIN_PIN_LABELS`` points pin (else around its plate points).
PIN_ROI_MM = 90.0
MIN_PIN_LABELS = 50
#: The search region's voxel grid holds at most about this many cells.
ROI_GRID_CELLS = 400_000
#: With the network: the first plane is fitted on its plate points when it labels at least this many.
MIN_PLATE_VOTES = 500
#: With the network: a candidate is a pin when at least this share of its points is labelled pin.
MIN_PIN_VOTE = 0.3
#: With the network: when its region gives no accepted pin, search around its plate points by
#: geometry alone (``PLATE_FALLBACK``), then, still without, the whole cloud (``GEOMETRY_FALLBACK``).
PLATE_FALLBACK = True
GEOMETRY_FALLBACK = True
#: With the network: a group too wide for one pin is searched for its pin-labelled clusters of at
#: least this many points, each taken with the group's points within this margin (mm).
MIN_SPLIT_PIN_POINTS = 200
SPLIT_MARGIN_MM = 8.0
#: A plate that carries a pin is at least this wide (bore plus two ligaments); narrower planes
#: (a plate's edge, a flange) are not searched for pins.
MIN_PLATE_WIDTH_MM = 60.0
#: A candidate group on which no pin can be measured (``measure_pin`` raises) is searched again with
#: a plane of its own, as a wider group is: a further joint's pin with the part of its plate in view
#: can form one group no wider than a pin with its washer (``MAX_PIN_EXTENT_MM``). Stop 33,
#: pre-registered (development light seed 70000 scene 52, pin 1: missed by every search before).
RECURSE_UNMEASURED = True
#: A candidate group whose measured part is refused (a bolt, a rod or a member's square end taller
#: than the pin beside it, which the height histogram takes for the end face) may hold a pin that
#: lower steel joins to it in the plate's plane (a keeper plate, clutter lying between): the group
#: is searched again without that part's column (:func:`part_column`: the plate-plane cells of its
#: points within ``PEEL_TOP_MM`` of its face height, grown by ``PEEL_GROW_CELLS``), up to
#: ``PEEL_ROUNDS`` times, and what is found so is kept only when the confidence accepts it. Stop
#: 35: the three pins in view missed on the development splits with clutter (light seeds 82000
#: scene 13, 90000 scenes 47 and 55) each shared its group with a taller part.
PEEL_REFUSED = True
PEEL_ROUNDS = 3
PEEL_TOP_MM = 3.0
PEEL_CELL_MM = 3.0
PEEL_GROW_CELLS = 2
#: How deep :func:`find_pins` searches groups again with planes of their own (the first plane is
#: depth 0) ...
SEARCH_DEPTH = 2
#: ... and how deep a ``deep`` search goes, which also searches again the groups behind the plane
#: (not pins standing toward the camera, but maybe another joint's plate with its pins): a wall,
#: the members' faces and the plates can lie behind one another. ``robust``'s whole-cloud fallback
#: (the network's region gave no accepted pin) searches deep (stop 33, pre-registered: light pins
#: seen by the standard cameras, seed 77000, 59 -> 63 of 68; no cost on the median scene). Searching
#: deep everywhere (the segmentation's search too) cost about a third more time on the median scene.
DEEP_SEARCH_DEPTH = 3
#: Whether robust's whole-cloud fallback searches deep (False: as until stop 33).
FALLBACK_DEEP = True


def scan_subset(points: np.ndarray, n: int = LOCAL_SCAN_POINTS, where: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """``(k, points[::k])``: every k-th scan point (a view, no copy), k chosen to leave about
    ``n``; a plate plane needs thousands of points, not a million. With the mask ``where``: every
    k-th of ``points[where]`` (the same points, without copying all of ``points[where]`` first)."""
    if where is not None:
        idx = np.flatnonzero(where)
        k = max(1, -(-len(idx) // n))
        return k, points[idx[::k]]
    k = max(1, -(-len(points) // n))
    return k, points[::k]


def sampled_plane(points: np.ndarray, n: int, opts: LocateOptions, iterations: int,
                  where: np.ndarray | None = None) -> tuple[plane.Plane, np.ndarray]:
    """RANSAC plane on every k-th point (about ``n``; :func:`scan_subset`) of ``points`` (of
    ``points[where]`` with a mask), the inlier minimum scaled by k and ``Plane.sampling`` set to
    k. Returns the plane and the subset it was fitted on. Raises ``NO_PLANE`` as
    :func:`pinpose.plane.fit_plane` does."""
    k, sub = scan_subset(points, n, where)
    pl = plane.fit_plane(sub, opts.ransac_threshold_mm, iterations, opts.seed, max(3, opts.min_plane_inliers // k))
    pl.sampling = k
    return pl, sub


def local_plane(points: np.ndarray, around: np.ndarray, radius_mm: float, opts: LocateOptions,
                fallback: plane.Plane, exclude: np.ndarray | None = None) -> plane.Plane:
    """The plate plane fitted on the points within ``radius_mm`` (in 3-D) of ``around`` (less the
    indices ``exclude``: the pin itself); ``fallback`` when there are too few.

    When most of those points already lie on ``fallback`` (one plate), the plane is only refined on
    them; otherwise (another plate, a bent plate) RANSAC is run on the neighbourhood.
    """
    k, sub = scan_subset(points, LOCAL_SELECT_POINTS)  # this stage must stay cheap
    cand = np.flatnonzero(np.abs(sub[:, 0] - around[0]) < radius_mm)  # a cheap slab first, then the ball
    d = sub[cand] - around
    idx = cand[np.einsum("ij,ij->i", d, d) < radius_mm**2]
    if exclude is not None and len(exclude):
        drop = np.zeros(len(points), bool)
        drop[exclude] = True
        idx = idx[~drop[::k][idx]]
    near_all = sub[idx]
    if len(near_all) * k < max(200, opts.min_plane_inliers):
        return fallback
    near = near_all
    if len(near) > LOCAL_PLANE_POINTS:  # an even subset (scan order) fits the plane as well
        near = near[:: -(-len(near) // LOCAL_PLANE_POINTS)]
    on = np.abs(plane.signed_distance(near, fallback.normal, fallback.point)) <= opts.ransac_threshold_mm
    if on.mean() >= 0.7:
        n, c = plane.refine_plane(near[on])
        n = plane.orient_away_from_camera(n, c)
        iters = fallback.ransac_iterations
    else:
        try:
            fit = plane.fit_plane(near, opts.ransac_threshold_mm, max(opts.ransac_iterations, 100), opts.seed,
                                  opts.min_plane_inliers)
        except PinposeError:
            return fallback
        n, c, iters = fit.normal, fit.point, fit.ransac_iterations
    # the figures reported (inliers, RMSE, Eq. 19) are over the neighbourhood; with k > 1 the
    # inlier count is the sampled count times k (``Plane.sampling``)
    dist = plane.signed_distance(near_all, n, c)
    inl = np.abs(dist) <= opts.ransac_threshold_mm
    if not inl.any():
        return fallback
    return plane.Plane(n, c, inl, float(np.sqrt(np.mean(dist[inl] ** 2))), iters, plane.iterations_needed(inl.mean()), k)


#: :func:`rectangularity` takes a regular subset of about this many of the face's points (the hull
#: of 40,000 costs about 11 ms, of 3,000 about 2).
RECTANGULARITY_POINTS = 3000


def rectangularity(xy: np.ndarray) -> float | None:
    """How rectangular a face's outline is: its points' convex hull area over the area of the
    hull's minimum-area bounding rectangle (rotating calipers: one side of that rectangle lies
    along a hull edge).

    Parameters
    ----------
    xy : (N, 2) the face's points in its plane (mm).

    Returns
    -------
    float or None
        A disc pi/4 = 0.785 (a half or a quarter disc too), a regular hexagon 0.75, a rectangle 1;
        None for fewer than 3 points or a degenerate hull. (scipy's ConvexHull, not OpenCV's
        minAreaRect: importing cv2 costs about 170 ms on the first locate.)
    """
    from scipy.spatial import ConvexHull, QhullError
    if len(xy) < 3:
        return None
    xy = xy[::max(1, len(xy) // RECTANGULARITY_POINTS)]  # a ratio of areas: a regular subset will do
    try:
        hull = ConvexHull(xy)
    except QhullError:
        return None
    v = xy[hull.vertices]
    edges = np.roll(v, -1, axis=0) - v
    d = edges / np.maximum(np.linalg.norm(edges, axis=1, keepdims=True), 1e-12)
    along, across = v @ d.T, v @ np.c_[-d[:, 1], d[:, 0]].T  # (vertex, edge direction)
    rect = np.ptp(along, axis=0) * np.ptp(across, axis=0)
    return float(hull.volume / rect.min()) if rect.min() > 0 else None


def pin_coordinates(points: np.ndarray, origin: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v) across the axis and height w along it toward the camera; plus the frame used."""
    fr = frame.frame_from_normal(axis)
    d = points - origin
    return d @ fr.rotation[:, :2], -(d @ axis), fr.rotation


def _fit_face_plane(p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    if len(p) < 20:
        return None
    n, c = plane.refine_plane(p)
    return plane.orient_away_from_camera(n, c), c


def _side_wall_plausible(side: dict, face: dict | None) -> bool:
    """A side-wall circle is the pin's cylinder only if it is seen well enough and its radius fits the
    face's rim (the face is smaller by the chamfer, or larger by a mushroomed lip)."""
    if side["coverage"] < 0.25 or side["inliers"].sum() < 150:
        return False  # a few dozen wall points are mostly flying pixels at the silhouette
    if face is None:
        return side["coverage"] >= 0.3 and side["inliers"].sum() >= 200
    return SIDE_MINUS_FACE_MM[0] <= side["radius"] - face["radius"] <= SIDE_MINUS_FACE_MM[1]


def sample_radius(rim_uv: np.ndarray, centre_uv: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """The sector of each rim sample (at most one per sector, :func:`pinpose.centre.polar`) and,
    per sector of ``bins``, its sample's radius (NaN where the sector has none)."""
    ks, rs = centre.polar(rim_uv, centre_uv, bins)
    sample_r = np.full(bins, np.nan)
    sample_r[ks] = rs
    return ks, sample_r


def covered_rim(rim_uv: np.ndarray, other_uv: np.ndarray, centre_uv: np.ndarray, bins: int,
                window_mm: tuple[float, float], min_points: int = COVER_POINTS) -> np.ndarray:
    """Which rim samples have other points (higher, or lower, than the end face) near them.

    Parameters
    ----------
    rim_uv : (K, 2) rim samples in the pin frame (mm), at most one per sector of ``bins`` around
        ``centre_uv`` (as :func:`pinpose.centre.rim_samples` gives them).
    other_uv : (M, 2) the pin frame positions of the points higher (or lower) than the face's layer.
    centre_uv : (2,) the centre the sectors are counted around (mm).
    bins : the number of equal sectors.
    window_mm : (lo, hi): a point counts for the sample of its sector when its radius minus the
        sample's lies in this range (negative: inward of the sample).
    min_points : a sample is flagged when at least this many points count for it.

    Returns
    -------
    (K,) bool, True where the sample is flagged.
    """
    if len(rim_uv) == 0 or len(other_uv) == 0:
        return np.zeros(len(rim_uv), bool)
    ks, sample_r = sample_radius(rim_uv, centre_uv, bins)
    ka, ra = centre.polar(other_uv, centre_uv, bins)
    with np.errstate(invalid="ignore"):
        dr = ra - sample_r[ka]
        near = (dr >= window_mm[0]) & (dr <= window_mm[1])
    return np.bincount(ka[near], minlength=bins)[ks] >= min_points


def face_spacing_mm(n_face: int, reach_mm: float) -> float:
    """The mean spacing (mm) of ``n_face`` points spread over a disc ``reach_mm`` in radius."""
    return float(np.sqrt(np.pi * reach_mm * reach_mm / max(n_face, 1)))


def detached_rim(rim_uv: np.ndarray, face_polar: tuple[np.ndarray, np.ndarray], centre_uv: np.ndarray,
                 bins: int, spacing_mm: float) -> np.ndarray:
    """Which rim samples lie on a band of the face's layer cut off from the face by a radial gap.

    In each sample's sector of ``bins`` around ``centre_uv``, the face points (``face_polar``:
    their :func:`pinpose.centre.polar` sectors and radii) within ``DETACHED_DEPTH_MM`` inside the sample are
    sorted by radius; a gap wider than
    ``DETACHED_GAP_SPACINGS`` point spacings (at least ``DETACHED_GAP_MM``) flags it. Grease on the
    pin's side that reaches the face's height lies past the chamfer, over a gap; a face's own rim
    has no gap inside it. (An oil dropout next to the rim is a gap too: its sample is lost, not
    moved, so the rim is seen less, never in the wrong place.)
    """
    if len(rim_uv) == 0:
        return np.zeros(0, bool)
    k, r = face_polar
    ks, sample_r = sample_radius(rim_uv, centre_uv, bins)
    with np.errstate(invalid="ignore"):
        keep = r >= sample_r[k] - DETACHED_DEPTH_MM
    kk, rr = k[keep], r[keep]
    order = centre.sector_order(kk, rr, bins)
    kk, rr = kk[order], rr[order]
    gap = np.diff(rr)
    same = kk[1:] == kk[:-1]
    limit = max(DETACHED_GAP_MM, DETACHED_GAP_SPACINGS * spacing_mm)
    widest = np.zeros(bins)
    np.maximum.at(widest, kk[1:][same], gap[same])
    return widest[ks] > limit


def pin_span_mm(uv: np.ndarray, w: np.ndarray, centre_uv: np.ndarray, w_face: float, half_mm: float,
                reach_mm: float, depth_mm: float = SPAN_DEPTH_MM) -> float:
    """The pin's size at its top (mm): twice the 98th percentile of the distance from the axis of
    its points within ``reach_mm`` of it, from ``depth_mm`` below the end face (or from just above
    the highest flat layer under the face, :func:`pinpose.pin.lower_layer_height`, if that is
    higher) up to the face's layer: the face, its chamfer and the top of the side wall. A chamfered
    face's flat edge alone is smaller than its pin; a bolt's end standing on its hex head is its
    own width here, not the head's."""
    r = np.hypot(*(uv - centre_uv).T)
    near = r < reach_mm
    layer = pin.lower_layer_height(w[near], w_face)  # a washer's (or a bolt head's) top: not the pin
    bottom = w_face - depth_mm if layer is None else max(w_face - depth_mm, layer + 0.5)
    top = (w > bottom) & (w < w_face + half_mm) & near
    if not np.any(top):
        return 0.0
    return float(2.0 * np.percentile(r[top], 98))


def outside_share(xy: np.ndarray, fit: dict | None, margin_mm: float = FACE_OUTSIDE_MM) -> float | None:
    """Share of the points ``xy`` more than ``margin_mm`` outside the circle ``fit`` (None without one)."""
    if fit is None or len(xy) == 0:
        return None
    xy = xy[::max(1, len(xy) // 5000)]  # a share: a regular subset will do
    r = np.hypot(*(xy - fit["centre"]).T)
    return float(np.mean(r > fit["radius"] + margin_mm))


def under_face(xy: np.ndarray, face_polar: tuple[np.ndarray, np.ndarray], centre_uv: np.ndarray, bins: int,
               cell_mm: float = UNDER_FACE_CELL_MM) -> np.ndarray:
    """Which of the points ``xy`` lie under the end face in the pin frame's projection: a face point
    (``face_polar``: the face points' :func:`pinpose.centre.polar` sectors and radii) in the same sector of
    ``bins`` around ``centre_uv`` at the same radius, to one ``cell_mm`` either side (a mushroomed
    lip overhangs the shaft, which is lower than the face and seen under it; grease past the rim
    leaves a gap in the face's layer over the chamfer).
    """
    kf, rf = face_polar
    if len(xy) == 0 or len(kf) == 0:
        return np.zeros(len(xy), bool)
    cf = (rf / cell_mm).astype(np.intp) + 1  # column 0 is the cell below the first
    face = np.zeros((bins, int(cf.max()) + 2), bool)
    face[kf, cf] = True
    near = face.copy()  # a face point in the cell, or in one either side of it
    near[:, 1:] |= face[:, :-1]
    near[:, :-1] |= face[:, 1:]
    kx, rx = centre.polar(xy, centre_uv, bins)
    cx = (rx / cell_mm).astype(np.intp) + 1
    inside = cx < near.shape[1]
    hit = np.zeros(len(xy), bool)
    hit[inside] = near[kx[inside], cx[inside]]
    return hit


def rim_cover_tests(rim: np.ndarray, face_uv: np.ndarray, face_reach_mm: float, centre_uv: np.ndarray, bins: int,
                    uv: np.ndarray, w: np.ndarray, w_face: float, half_mm: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which rim samples are no rim: covered by something standing on the face, over a lower
    surface inward of them in a gap of the face's layer, or cut off from the face by a gap.

    Parameters
    ----------
    rim : (K, 2) the rim samples (:func:`pinpose.centre.rim_samples` of the face, ``bins``
        sectors around ``centre_uv``).
    face_uv : the face layer's points (chamfer pulled in).
    face_reach_mm : how far they reach from ``centre_uv`` (the 98th percentile of their radii),
        for their spacing (:func:`face_spacing_mm`).
    uv, w : every pin point's frame position and height above the plate (mm).
    w_face, half_mm : the face's height and the half-thickness of its layer (mm).

    Returns
    -------
    Three (K,) bool masks: :func:`covered_rim` with the points higher than the layer; the same
    with those lower than it by 0.5 mm more that no face point lies over (:func:`under_face`);
    :func:`detached_rim`. A sample flagged by any of them is no rim.
    """
    face_polar = centre.polar(face_uv, centre_uv, bins)
    below = uv[w < w_face - half_mm - 0.5]
    below = below[~under_face(below, face_polar, centre_uv, bins)]  # not under a flared lip: in a gap
    spacing = face_spacing_mm(len(face_uv), face_reach_mm)
    return (covered_rim(rim, uv[w > w_face + half_mm], centre_uv, bins, COVER_ABOVE_MM),
            covered_rim(rim, below, centre_uv, bins, COVER_BELOW_MM),
            detached_rim(rim, face_polar, centre_uv, bins, spacing))


def end_face_fill(r_face: np.ndarray, uv: np.ndarray, w: np.ndarray, centre_uv: np.ndarray, radius: float,
                  w_face: float, half_mm: float, on_face_mm: float = ON_FACE_MM) -> float | None:
    """How filled the end face is: the share of its points within 0.6 of the rim's radius of the
    centre, per a filled disc's share (0.36), so about 1 for a pin's end face and about 0 for a
    washer or a retaining ring taken for it. What stands on the face inside the rim, up to
    ``on_face_mm`` above its layer (grease, dirt), counts as face: it hides the face under it,
    and grease over the face's middle is no ring. Not when it is a flat layer of its own
    (``ON_FACE_FLAT_SHARE`` of it within ``ON_FACE_FLAT_MM`` of its median height): a bolt's end
    standing out of a nut, a pin's top inside a washer, is no grease, and the ring under it stays
    a ring (:func:`pinpose.pin.find_end_face_height` takes such a top for the end face when it is
    seen well enough).

    Parameters
    ----------
    r_face : the face layer's points' distances from ``centre_uv`` (mm).
    uv, w : every pin point's frame position and height above the plate (mm).
    radius : the rim's radius (mm); None is returned when it is not finite or not positive.
    w_face, half_mm : the face's height and its layer's half-thickness (mm).
    on_face_mm : how far above the face's layer what stands on it still counts (mm).

    Returns
    -------
    float or None
        The fill (``quality.end_face_fill``); None without a rim or without face points.
    """
    if not np.isfinite(radius) or radius <= 0:
        return None
    on = (w > w_face + half_mm) & (w < w_face + on_face_mm)
    r_on = np.hypot(*(uv[on] - centre_uv).T)
    inside = r_on < radius
    h = w[on][inside]
    if len(h) and np.mean(np.abs(h - np.median(h)) < ON_FACE_FLAT_MM) >= ON_FACE_FLAT_SHARE:
        inside[:] = False  # a flat top of its own, not grease
    r_all = np.concatenate([r_face, r_on[inside]])
    return float(np.mean(r_all < 0.6 * radius) / 0.36) if len(r_all) else None


def face_beyond_rim(context: np.ndarray | None, origin: np.ndarray, axis: np.ndarray, rot: np.ndarray,
                    centre_uv: np.ndarray, radius: float, w_face: float, half_mm: float, n_face: int,
                    sectors: int = 1) -> float | np.ndarray | None:
    """Density of points at the end face's height in a ring just outside the fitted rim, relative
    to the face's own density (about 0 for a pin's end face, whose edge is its rim; about 1 when the
    "rim" is only the edge of a crop from a larger flat surface).

    Parameters
    ----------
    context : (M, 3) points around the candidate (mm), or None (then None is returned).
    origin, axis, rot : the pin frame of :func:`pin_coordinates`.
    centre_uv, radius : the fitted rim circle in that frame (mm).
    w_face, half_mm : the end face's height above the plate and the half-thickness of its layer (mm).
    n_face : the number of end-face points (inside the rim).
    sectors : 1 for the whole ring (a float); more for the ratio in each of that many equal
        sectors of it (an array, the first sector starting at the frame's u axis): a flat that goes
        on past one side only (a bar's rounded end) fills its sectors there.
    """
    if context is None or not np.isfinite(radius) or radius <= 0 or n_face <= 0:
        return None
    step = max(1, len(context) // BEYOND_SAMPLE)  # a density ratio: a regular subset will do
    d = context[::step] - origin
    layer = np.abs(-(d @ axis) - w_face) < half_mm  # the height first: few points are at the face's
    q = d[layer] @ rot[:, :2] - centre_uv
    r = np.hypot(*q.T)
    r0, r1 = radius + BEYOND_RIM_MM, radius + BEYOND_RIM_MM + BEYOND_RING_MM
    ring = (r > r0) & (r < r1)
    face_density = n_face / (np.pi * radius * radius)
    if sectors <= 1:
        n_ring = step * int(np.count_nonzero(ring))
        return float((n_ring / (np.pi * (r1 * r1 - r0 * r0))) / face_density)
    k = (np.arctan2(q[ring, 1], q[ring, 0]) % (2 * np.pi) * (sectors / (2 * np.pi))).astype(np.intp)
    n_sector = step * np.bincount(np.minimum(k, sectors - 1), minlength=sectors)
    return (n_sector / (np.pi * (r1 * r1 - r0 * r0) / sectors)) / face_density


def end_face_layer(pts: np.ndarray, h: np.ndarray, pl: plane.Plane, opts: LocateOptions
                   ) -> tuple[np.ndarray, float, np.ndarray, float, np.ndarray, float]:
    """The end face's points among a pin's: the face height from the height histogram (within
    ``opts.pin_range_mm`` when given), a thin layer around it, refined by a plane fit of the layer
    (a tilted pin).

    Parameters
    ----------
    pts : (N, 3) the pin's points (mm); ``h`` their heights above the plate ``pl`` (mm).

    Returns
    -------
    face : (N,) bool, the face layer's points.
    face_h : the face's height above the plate in the histogram (mm).
    face_normal : (3,) the face plane's normal (the plate's without a fit).
    tilt_deg : the angle between it and the plate normal.
    axis : (3,) the pin axis: the face normal, or the plate's when the tilt exceeds
        ``MAX_AXIS_TILT_DEG`` (a damaged face).
    half_mm : the layer's half-thickness.

    Raises ``NO_PIN`` when the histogram shows no end face.
    """
    if opts.pin_range_mm is not None:
        a, b = opts.pin_range_mm
        sel = (h > a) & (h < b)
        face_h = pin.find_end_face_height(h[sel]) if sel.sum() >= 10 else None
    else:
        face_h = pin.find_end_face_height(h[h > 2.5 * opts.ransac_threshold_mm])
    if face_h is None:
        raise PinposeError("NO_PIN", "no end face in the height histogram of the pin points")
    half = max(1.2, 3.0 * pl.rmse_mm)
    face = np.abs(h - face_h) < half
    fit = _fit_face_plane(pts[face])
    face_normal = pl.normal if fit is None else fit[0]
    tilt = float(np.degrees(np.arccos(np.clip(face_normal @ pl.normal, -1, 1))))
    axis = face_normal if tilt < MAX_AXIS_TILT_DEG else pl.normal
    if fit is not None:
        face = np.abs((pts - fit[1]) @ fit[0]) < half
    return face, face_h, face_normal, tilt, axis, half


def face_rim_circle(face_uv: np.ndarray, face_w: np.ndarray, uv: np.ndarray, w: np.ndarray, half_mm: float,
                    rng_seed: int, to_camera=None, bounds: np.ndarray | None = None,
                    camera_uvw: np.ndarray | None = None) -> dict:
    """The circle of the end face's rim: the outermost face point per sector, less the samples
    something covers (:func:`rim_cover_tests`) or the image's edge cuts (:func:`at_view_edge`).

    Parameters
    ----------
    face_uv, face_w : the face layer's points in the pin frame and their heights (mm).
    uv, w : every pin point's, for the cover tests.
    half_mm : the face layer's half-thickness (mm).
    rng_seed : the circle fit's seed.
    to_camera, bounds : ``to_camera(uv, w)`` maps pin-frame points back to the camera frame, and
        ``bounds`` is the view's extent (:func:`view_bounds`); without them no sample is taken for
        the image's edge.
    camera_uvw : the camera's position in the pin frame (u, v, w); with it, the circle is also
        refitted with the far half's silhouette erosion (:func:`pinpose.centre.refine_silhouette`)
        when the camera sees the face at more than ``SILHOUETTE_MIN_DEG`` from its axis, the
        erosion limited to ``SILHOUETTE_MAX_SPACINGS`` of the face's point spacing.

    Returns
    -------
    dict with ``fit`` (:func:`pinpose.centre.fit_circle`'s result on the rim samples kept, or
    None), ``silhouette`` (that circle refitted with its far half's erosion, or None where it was
    not tried: no ``camera_uvw``, a frontal view; ``erosion_mm`` 0 where the fit was kept),
    ``outer`` (the outer face points, the rim among them), ``bins`` (the sectors), ``w_face`` (the
    face's median height), ``rim_uv`` (the face's points, the chamfer's pulled in),
    ``covered_share`` and ``edge_share`` (None without ``bounds``): the shares of rim samples
    dropped as covered and at the image's edge, and ``short_share`` (:func:`rim_short_share` of the
    samples kept).
    """
    rough = np.median(face_uv, axis=0)
    bins = int(np.clip(len(face_uv) / 25, 24, 180))  # ~25 face points a sector, so its outer end is the rim
    # the chamfer's upper part lies in the face layer, but only on the side the camera sees: pull
    # each point in by its depth below the face (a 45° chamfer), so every side shows the same edge
    w_face = float(np.median(face_w))
    rim_uv = centre.pull_in(face_uv, rough, CHAMFER_SLOPE * np.clip(w_face - face_w, 0.0, None))
    r_rough = np.hypot(*(rim_uv - rough).T)
    r98, r99 = np.percentile(r_rough, [98, 99])
    outer = rim_uv[r_rough >= 0.5 * r99]  # the rim is among the outer points
    rim = centre.rim_samples(outer, rough, bins=bins)
    # a rim sample with grease (or a part) standing on the face at it is no rim: the face's
    # outermost point there is where the grease meets it, or the grease's flank beyond the rim
    covered = np.any(rim_cover_tests(rim, rim_uv, float(r98), rough, bins, uv, w, w_face, half_mm), axis=0)
    covered_share = float(covered.mean()) if len(covered) else 0.0
    rim = rim[~covered]
    edge_share = None
    if bounds is not None and to_camera is not None:
        edge = at_view_edge(to_camera(rim, w_face), bounds)
        edge_share = float(edge.mean()) if len(edge) else 0.0
        rim = rim[~edge]
    # one rim sample per sector: with fewer than 36 sectors (a sparse face) the coverage is counted
    # in those, or a whole rim could never show more than bins / 36 of itself
    fit = centre.fit_circle(rim, 0.8, RADIUS_RANGE_MM, seed=rng_seed, coverage_bins=min(36, bins))
    if fit is not None:
        fit["jackknife_mm"] = centre.circle_jackknife(rim[fit["inliers"]], fit["centre"], fit["radius"])
        fit["rival"] = centre.circle_rival(rim, fit["centre"], fit["radius"], radius_range_mm=RADIUS_RANGE_MM)
    silhouette = None
    if fit is not None and camera_uvw is not None:
        toward = np.asarray(camera_uvw[:2], dtype=np.float64) - fit["centre"]
        if np.degrees(np.arctan2(np.hypot(*toward), max(float(camera_uvw[2]) - w_face, 1e-9))) > SILHOUETTE_MIN_DEG:
            reach = SILHOUETTE_MAX_SPACINGS * face_spacing_mm(len(face_uv), float(r98))
            silhouette = centre.refine_silhouette(rim, fit, toward, max_erosion_mm=reach)
    return {"fit": fit, "silhouette": silhouette, "outer": outer, "bins": bins, "w_face": w_face, "rim_uv": rim_uv,
            "covered_share": covered_share, "edge_share": edge_share,
            "short_share": rim_short_share(rim, fit, uv, w, w_face, half_mm)}


def rim_short_share(rim: np.ndarray, fit: dict | None, uv: np.ndarray | None = None, w: np.ndarray | None = None,
                    w_face: float = 0.0, half_mm: float = 0.0, band_mm: tuple[float, float] = RIM_SHORT_MM) -> float | None:
    """Share of the rim samples ``rim`` that lie ``band_mm`` inside the circle ``fit`` where the
    face is seen to end there (its edge drops away), and no part of the face is missing.

    A circle pulled off the face (grease beside the rim that merges with the chamfer, taken for
    rim) runs past the face's true edge on the side away from the grease, and the rim samples there
    lie 1-3 mm inside it, with the chamfer or the wall below the face between them and the circle.
    Samples inside a right circle come from a part of the face missing, whose cut reaches deeper:
    a run of samples inside the circle (in their order round it) that goes deeper than
    ``band_mm[1]`` anywhere counts not at all (a chord's ends lie in the band); or from a dropout
    (oil) over the rim, where nothing returned between the sample and the circle. With ``uv`` and
    ``w`` (every pin point in the pin frame, its height; ``w_face`` and ``half_mm`` the face
    layer's height and half-thickness) a sample counts only when at least ``COVER_POINTS`` points
    below the face's layer, within ``SHORT_EDGE_DEPTH_MM`` of it, lie radially outward of it
    before the circle's edge (1.5 mm either side of its ray); without them every sample in the band
    counts. None without a fit.

    :mod:`pinpose.confidence` refuses a pose above ``AMBIGUOUS_SHORT_SHARE`` (0.015,
    ``RIM_AMBIGUOUS``) when the face rim alone, less than ``AMBIGUOUS_RIM_SEEN`` of it seen, gives
    its centre; how the threshold was chosen and tested is written beside it there.
    """
    if fit is None or not len(rim):
        return None
    d = rim - fit["centre"]
    order = np.argsort(np.arctan2(d[:, 1], d[:, 0]))
    r_s = np.hypot(d[order, 0], d[order, 1])
    short = fit["radius"] - r_s
    inside = short > band_mm[0]
    if inside.all():
        counted = np.full(len(short), short.max() < band_mm[1])
    else:  # runs of samples inside the circle, round the circle (a run may wrap past the first sample)
        start = int(np.argmin(inside))  # an outside sample: no run crosses it
        inside_r, short_r = np.roll(inside, -start), np.roll(short, -start)
        run_id = np.cumsum(inside_r & ~np.r_[False, inside_r[:-1]])
        deep = np.zeros(run_id.max() + 1, bool)
        np.logical_or.at(deep, run_id[inside_r], short_r[inside_r] >= band_mm[1])
        counted = np.roll(inside_r & ~deep[run_id], start)
    if uv is not None and w is not None and counted.any():
        below = (w < w_face - half_mm) & (w > w_face - SHORT_EDGE_DEPTH_MM)
        q = uv[below] - fit["centre"]
        q = q[np.hypot(q[:, 0], q[:, 1]) < fit["radius"] + 1.0]  # before the circle's edge
        for i in np.flatnonzero(counted):
            ray = d[order[i]] / max(r_s[i], 1e-9)
            along = q @ ray
            across = np.abs(q[:, 0] * ray[1] - q[:, 1] * ray[0])
            counted[i] = np.count_nonzero((along > r_s[i] + 0.3) & (across < 1.5)) >= COVER_POINTS
    return float(np.mean(counted))


def side_wall_circle(uv: np.ndarray, w: np.ndarray, w_face: float, face_fit: dict | None,
                     rng_seed: int) -> tuple[dict | None, bool]:
    """The circle of the pin's side wall, between the washer zone and the hammered lip (its
    projection along the axis is the pin's cross-section).

    Returns the fit (None when too few wall points or none fits) and whether it is plausibly the
    pin's (:func:`_side_wall_plausible` against the face rim's circle ``face_fit``).
    """
    washer_zone = max(0.35 * w_face, 9.0)
    bottom, top = washer_zone, w_face - LIP_ZONE_MM
    if top - bottom < 5.0:
        # a short pin: no room above the washer zone and below the lip; start the wall just above
        # the highest flat layer under the face (a washer's top) instead, else above the lip anyway
        layer = pin.lower_layer_height(w, w_face)
        bottom = max(SIDE_WALL_FLOOR_MM, (layer + SIDE_WALL_FLOOR_MM) if layer is not None else 0.0)
        if top - bottom < 3.0:
            bottom, top = washer_zone, w_face - 3.0
    wall = uv[(w > bottom) & (w < top)]
    if len(wall) < 30:
        return None, False
    fit = centre.fit_circle(wall, 0.6, RADIUS_RANGE_MM, seed=rng_seed + 1)
    return fit, fit is not None and _side_wall_plausible(fit, face_fit)


class Fused(NamedTuple):
    """What :func:`fuse_centres` gives."""

    centre_uv: np.ndarray
    #: ``face_rim``, ``side_wall``, ``face_rim+side_wall`` or ``centroid`` (no circle)
    source: str
    #: the side wall's radius when it takes part, else the face's outer edge around the centre; NaN without a circle
    radius: float
    #: the best-weighted fit's RMS residual
    rms: float
    #: the larger of the fits' rim coverages
    coverage: float
    #: the two centres' distance (mm; 0 with fewer than two fits)
    disagreement: float
    #: the centre's standard deviation from the fits' covariances (mm: the one fit taken's, or the
    #: inverse-variance combination's; None without a circle)
    centre_sd: float | None


def fuse_centres(fits: list[tuple[str, dict]], centroid_uv: np.ndarray, outer: np.ndarray, bins: int,
                 moved: dict[str, np.ndarray] | None = None) -> Fused:
    """The axis point from the face rim's and the side wall's circles (in that order, either may be
    missing), weighted by their covariances, or one of them when they cannot both be right
    (:class:`Fused`).

    ``moved``: centres that replace a fit's own in the result (by name: the face rim's silhouette
    refit, :func:`pinpose.centre.refine_silhouette`); which fits agree, their weights and the
    uncertainty are still decided on the fits' own circles, as the confidence was calibrated.
    """
    if not fits:
        return Fused(centroid_uv, "centroid", float("nan"), float("nan"), 0.0, 0.0, None)
    # inverse-variance weights from each fit's covariance (a short or ragged arc counts less)
    sds = np.array([max(f["centre_sd_mm"], 0.01) for _, f in fits])
    weights = 1.0 / sds**2
    cs = np.array([f["centre"] for _, f in fits])
    disagreement = float(np.linalg.norm(cs[0] - cs[-1]))
    if moved:
        cs = np.array([moved.get(name, f["centre"]) for name, f in fits])
    if len(fits) == 2 and disagreement > 1.0 + 3.0 * np.hypot(*sds):
        # they cannot both be right. A face wider than its shaft has been beaten out (mushroomed):
        # its rim is not concentric with the axis, the shaft below the lip is. Otherwise trust
        # the face's rim when most of it is seen.
        rim_fit, wall_fit = fits[0][1], fits[1][1]  # two fits: the face rim's first, then the side wall's
        # the shaft of a mushroomed pin lies inside its flared face: a "wall" circle that pokes
        # out of the face's is something else (grease on the side, a washer's bore)
        mushroomed = (wall_fit["radius"] < rim_fit["radius"] - MUSHROOM_MM
                      and wall_fit["coverage"] >= MUSHROOM_WALL_SEEN
                      and disagreement + wall_fit["radius"] <= rim_fit["radius"] + MUSHROOM_INSIDE_MM)
        k = 1 if mushroomed else 0 if rim_fit["coverage"] >= 0.5 else int(np.argmax(weights))
        centre_uv, source, centre_sd = cs[k], fits[k][0], float(sds[k])
    else:
        centre_uv, source = (weights[:, None] * cs).sum(0) / weights.sum(), "+".join(n for n, _ in fits)
        centre_sd = float(1.0 / np.sqrt(weights.sum()))
    rms = fits[int(np.argmax(weights))][1]["rms"]
    wall = dict(fits).get("side_wall")
    if "side_wall" in source:
        radius = wall["radius"]  # the cylinder itself (not a wall that disagrees with the centre taken)
    else:  # the face's outer edge: the median over sectors of the outermost point
        radius = float(np.median(np.linalg.norm(centre.rim_samples(outer, centre_uv, bins=bins, quantile=1.0) - centre_uv, axis=1)))
    coverage = max(f["coverage"] for _, f in fits)
    return Fused(centre_uv, source, radius, rms, coverage, disagreement, centre_sd)


def measure_pin(pts: np.ndarray, pl: plane.Plane, opts: LocateOptions, rng_seed: int,
                context: np.ndarray | None = None, bounds: np.ndarray | None = None) -> dict:
    """Centre, axis and quality figures of one pin from its points and its plate plane.

    The stages: :func:`end_face_layer`, :func:`face_rim_circle`, :func:`side_wall_circle`,
    :func:`fuse_centres`, then the figures the confidence scores.
    ``context``: points around the candidate (its off-plate neighbours) for ``face_beyond_rim``.
    ``bounds``: the view's extent (:func:`view_bounds`); where the face runs out of it, the
    outermost face points are the image's edge, not the rim, and are no rim samples.
    Raises ``NO_PIN`` when no end face can be found.
    """
    h = pin.height_above_plate(pts, pl)
    face, face_h, face_normal, tilt, axis, half = end_face_layer(pts, h, pl, opts)
    uv, w, rot = pin_coordinates(pts, pl.point, axis)
    face_uv = uv[face]
    if len(face_uv) < 20:
        raise PinposeError("NO_PIN", f"only {len(face_uv)} points on the end face")
    cam_uv, cam_w, _ = pin_coordinates(np.zeros((1, 3)), pl.point, axis)  # the camera sits at the origin
    rim = face_rim_circle(face_uv, w[face], uv, w, half, rng_seed,
                          to_camera=lambda q, wq: _uv_to_camera(q, pl.point, rot, axis, wq), bounds=bounds,
                          camera_uvw=np.r_[cam_uv[0], cam_w[0]])
    c_face, w_face = rim["fit"], rim["w_face"]
    rival = None if c_face is None else c_face["rival"]
    c_side, side_ok = side_wall_circle(uv, w, w_face, c_face, rng_seed)
    fits = [f for f in (("face_rim", c_face), ("side_wall", c_side if side_ok else None)) if f[1] is not None]
    centroid_uv = col_mean(face_uv)
    sil = rim["silhouette"]
    moved = {"face_rim": sil["centre"]} if sil is not None and sil["erosion_mm"] > 0 else None
    centre_uv, source, radius, rms, coverage, disagreement, centre_sd = fuse_centres(
        fits, centroid_uv, rim["outer"], rim["bins"], moved=moved)
    # the axis point at the end-face plane (the face plane fitted on its outer annulus: domes cancel)
    n_face = int(len(face_uv))
    r_face = np.linalg.norm(face_uv - centre_uv, axis=1)
    fill = end_face_fill(r_face, uv, w, centre_uv, radius, w_face, half)
    rmax = np.percentile(r_face, 98) if len(r_face) else 0.0
    ring = (r_face > 0.55 * rmax) & (r_face < 0.95 * rmax)
    w_c = float(np.median(w[face][ring])) if ring.sum() >= 20 else w_face
    c3 = _uv_to_camera(centre_uv, pl.point, rot, axis, w_c)
    beyond = face_beyond_rim(context, pl.point, axis, rot, centre_uv, radius, w_face, half, n_face, sectors=BEYOND_SECTORS)
    quality = {
        **pl.quality(),
        "pin_points": int(len(pts)),
        "end_face_height_mm": float(w_c),
        "pin_range_mm": [max(0.5, face_h - 6.0), face_h + 6.0] if opts.pin_range_mm is None else list(opts.pin_range_mm),
        "end_face_points": n_face,
        "end_face_extent_mm": float(rmax),
        # how far the face's points reach from the centre, per rim radius (about 1; a circle fitted
        # on part of a wider flat: several), and the pin's size at its top
        "end_face_extent_ratio": float(rmax / radius) if np.isfinite(radius) and radius > 0 else None,
        # the face's outline: a disc 0.785, a rectangle (a member's square end) 1
        "end_face_rectangularity": rectangularity(face_uv),
        "pin_span_mm": (float(2 * radius) if "side_wall" in source  # the cylinder itself
                        else pin_span_mm(uv, w, centre_uv, w_face, half, reach_mm=rmax + SPAN_MARGIN_MM)),
        "rim_at_view_edge": rim["edge_share"],
        "rim_covered": rim["covered_share"],
        # the face's points (chamfer pulled in) more than FACE_OUTSIDE_MM outside the face's circle:
        # the face goes on past it there (a square end, grease the cover tests missed)
        "face_outside": outside_share(rim["rim_uv"], c_face),
        "rim_short_share": rim["short_share"],
        "end_face_fill": fill,
        "face_beyond_rim": None if beyond is None else float(np.mean(beyond)),  # the whole ring's: its sectors' mean
        "face_beyond_rim_sector": None if beyond is None else float(np.max(beyond)),
        "centre_source": source,
        "diameter_mm": float(2 * radius),
        "diameter_source": "side_wall" if "side_wall" in source else "end_face",
        "circle_rms_mm": float(rms),
        "rim_fraction": float(coverage),
        "face_rim_fraction": float(c_face["coverage"]) if c_face is not None else 0.0,
        "side_wall_fraction": float(c_side["coverage"]) if c_side is not None else 0.0,
        "centroid_offset_mm": float(np.linalg.norm(centroid_uv - centre_uv)),
        "rim_wall_disagreement_mm": disagreement,
        # the circle fits' own 1-sigma uncertainty of the centre in the plate plane (noise and arc
        # length only: no bias from grease, erosion or a mushroomed lip)
        "centre_sd_mm": centre_sd,
        # the largest move of the face rim circle's centre with a third of its arc left out
        # (:func:`pinpose.centre.circle_jackknife`; None without a face circle)
        "rim_jackknife_mm": None if c_face is None else c_face["jackknife_mm"],
        # the circle through the rim samples inside the face circle (:func:`pinpose.centre.circle_rival`;
        # None without a face circle or without a rival)
        "rim_rival_offset_mm": None if rival is None else rival["offset_mm"],
        "rim_rival_support": None if rival is None else rival["support"],
        "rim_rival_radius_mm": None if rival is None else rival["radius"],
        # how far the face rim's far half, its silhouette, came out inside the circle (mm; 0 when not
        # refitted: a frontal view, too few samples on either half; None without a face circle)
        "rim_erosion_mm": None if c_face is None else (float(sil["erosion_mm"]) if sil is not None else 0.0),
        "end_face_normal": face_normal.tolist(),
        "tilt_deg": tilt,
    }
    return {"center_mm": c3, "quality": quality, "end_face_normal": face_normal}


def _uv_to_camera(uv: np.ndarray, origin: np.ndarray, rot: np.ndarray, axis: np.ndarray, w: float) -> np.ndarray:
    """Camera-frame points of plate-frame coordinates ``uv`` at height ``w`` above the plate
    (:func:`pin_coordinates`' inverse)."""
    return origin + uv @ rot[:, :2].T - axis * w


def at_view_edge(points: np.ndarray, bounds: np.ndarray, margin_mm: float = VIEW_EDGE_MM) -> np.ndarray:
    """Which points lie within ``margin_mm`` (at their depth) of the view's extent ``bounds``
    (:func:`view_bounds`): where a surface ends there, the image ended, not the surface."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    z = np.maximum(p[:, 2], 1e-9)
    m = margin_mm / z
    x, y = p[:, 0] / z, p[:, 1] / z
    return (x - bounds[0, 0] < m) | (bounds[1, 0] - x < m) | (y - bounds[0, 1] < m) | (bounds[1, 1] - y < m)


def view_bounds(points: np.ndarray, n: int = VIEW_BOUNDS_POINTS) -> np.ndarray | None:
    """The cloud's extent in normalised image coordinates: ``[[x/z min, y/z min], [x/z max, y/z max]]``
    over every k-th point (about ``n``: every row of a scan keeps points within a few pixels of its
    ends), None when no point lies in front of the camera. Within a camera's frame this is the
    image, less the parts where nothing returned."""
    _, sub = scan_subset(points, n)
    z = sub[:, 2]
    if not (z > 0).all():
        sub = sub[z > 0]
        z = sub[:, 2]
    if not len(sub):
        return None
    x, y = sub[:, 0] / z, sub[:, 1] / z
    return np.array([[x.min(), y.min()], [x.max(), y.max()]])


def plate_width_mm(inliers: np.ndarray) -> float:
    """Width of a planar patch across its narrow direction (4 standard deviations of its points)."""
    if len(inliers) < 10:
        return 0.0
    sv = np.linalg.svd(inliers[:: max(1, len(inliers) // 5000)] - col_mean(inliers), compute_uv=False)
    n = min(len(inliers), 5000)
    return float(4.0 * sv[1] / np.sqrt(n))


def find_pins(points: np.ndarray, opts: LocateOptions, timer: Timer, depth: int = 0,
              votes: np.ndarray | None = None, veto: bool = True,
              bounds: np.ndarray | None = None, deep: bool = False, peel: bool | None = None
              ) -> tuple[list[dict], list[PinposeError]]:
    """Pins standing off the dominant plate of ``points``, and those of other plates (recursively).

    ``votes`` (the network's labels of ``points``, optional) drop candidates it does not call pin
    (unless ``veto`` is False: then they only choose the first plane and split wide groups);
    where it calls enough points plate (``MIN_PLATE_VOTES``), the first plane is fitted on those
    (in a region with more of other steel than of plate, the dominant plane is not the plate).

    ``bounds``: the view's extent (:func:`view_bounds` of the whole scan, which ``points`` may be
    a part of), so that a face cut by the image's edge is measured on its rim alone.

    ``deep``: search again down to :data:`DEEP_SEARCH_DEPTH` (else :data:`SEARCH_DEPTH`), the
    groups behind the plane too.

    Off-plate groups no wider than a pin are measured against their own local plate plane; wider
    groups (another joint's plate, a member), and those on which no pin can be measured
    (:data:`RECURSE_UNMEASURED`), are searched again with a plane of their own and, for wider
    groups with ``votes``, for the clusters the network calls pin inside them (:func:`voted_pins`).
    A group whose measured part the confidence refuses is searched again without that part's
    column (:func:`part_column`, :data:`PEEL_REFUSED`): a pin beside a taller bolt or post.
    """
    with timer.stage("plane"):
        # the dominant plane only finds the candidates (each pin gets its own local plane): a scan
        # subset is plenty, and it keeps this stage's cost flat in the cloud size
        plate_votes = votes == 1 if depth == 0 and votes is not None else None
        voted = plate_votes is not None and np.count_nonzero(plate_votes) >= MIN_PLATE_VOTES
        # on the network's plate points the dominant plane is the plate: fewer points find it as well
        # (on a whole cloud, 40k of a million lost the plate to other steel on 2 calibration scenes)
        pl, sub = sampled_plane(points, FIRST_PLANE_POINTS if voted else LOCAL_SCAN_POINTS, opts, opts.ransac_iterations,
                                where=plate_votes if voted else None)
    if depth > 0 and plate_width_mm(sub[pl.inliers]) < MIN_PLATE_WIDTH_MM:
        return [], []  # a plate's edge, a flange or a strip: nothing that carries a pin
    with timer.stage("pin"):
        h = pin.height_above_plate(points, pl)
        cand = np.flatnonzero(np.abs(h) > 2.5 * opts.ransac_threshold_mm)
        g = frame.frame_from_normal(pl.normal).rotation
        uv = (points[cand] - pl.point) @ g[:, :2]
        groups = pin.instances_2d(uv)
    found, errors = [], []
    candidates = []  # (seed index, indices into cand, extent in the plate plane, cut from a wider group)
    for k, grp in enumerate(groups[:12]):
        ext = _extent_mm(uv[grp])
        if ext <= MAX_PIN_EXTENT_MM:
            candidates.append((k, grp, ext, False))
            continue
        idx = cand[grp]
        if votes is not None:  # a pin touching other steel (a keeper bar, a bolt): the network's pins in it
            candidates += [(100 * (k + 1) + j, g, e, True) for j, (g, e) in enumerate(voted_pins(grp, uv, votes[idx]))]
        more, errs = _search_again(points, idx, opts, timer, depth, votes, veto, bounds, deep, peel)
        found += more
        errors += errs
    candidates = [(k, grp, ext, cut, 0) for k, grp, ext, cut in candidates]  # and the peel round (PEEL_REFUSED)
    while candidates:
        k, grp, ext, cut, peeled = candidates.pop(0)
        idx = cand[grp]
        if float(np.median(h[idx])) <= 0:
            # behind the plate: not a pin standing toward the camera, but it may be another plate
            # with its own pins (a further joint behind this plane)
            if deep and not cut:
                more, errs = _search_again(points, idx, opts, timer, depth, votes, veto, bounds, deep, peel)
                found += more
                errors += errs
            continue
        vote = None if votes is None else pin_vote(votes[idx])
        lp = None
        if veto and vote is not None and vote < MIN_PIN_VOTE:
            if cut or np.count_nonzero(votes[idx] == 2) < MIN_SPLIT_PIN_POINTS:
                continue  # the network does not call it a pin
            # a further joint's pin with some of its own plate around it (a plane off this one)
            with timer.stage("plane"):
                lp = voted_plate(points[idx], votes[idx], opts)
            vote = None if lp is None else upper_pin_vote(points[idx], votes[idx], lp)
            if vote is None or vote < MIN_PIN_VOTE:
                continue
        pts = points[idx]
        if lp is None:
            with timer.stage("plane"):
                lp = local_plane(points, np.median(pts, axis=0), ext + 60.0, opts, pl, exclude=idx)
        # the points around the candidate for face_beyond_rim: a whole off-plate group is its own
        # (a flat that goes on past the rim is connected to it); a network pin cut from a wider
        # group (voted_pins) needs the group's points around the cut
        context = pts
        if cut:
            mid = 0.5 * (col_min(uv[grp]) + col_max(uv[grp]))
            reach = 0.5 * ext + BEYOND_RIM_MM + BEYOND_RING_MM + 5.0
            near = (np.abs(uv[:, 0] - mid[0]) < reach) & (np.abs(uv[:, 1] - mid[1]) < reach)
            context = points[cand[near]]
        try:
            with timer.stage("centre"):
                m = measure_pin(pts, lp, opts, opts.seed + 17 * k + 1000 * depth, context=context, bounds=bounds)
        except PinposeError as exc:
            errors.append(exc)
            if RECURSE_UNMEASURED and not cut and not peeled:
                # no pin measured on the group: it may be a further joint, its plate and its pin
                # (a plate no wider than a washer), searched again with a plane of its own
                more, errs = _search_again(points, idx, opts, timer, depth, votes, veto, bounds, deep, peel)
                found += more
                errors += errs
            continue
        m["plate_normal"] = lp.normal
        m["plate_point"] = lp.point
        if vote is not None:
            m["quality"]["network_pin_vote"] = vote
        refused = (PEEL_REFUSED if peel is None else peel) and not cut and _refused(m, opts, bounds)
        if not (peeled and refused):
            found.append(m)
        if refused and peeled < PEEL_ROUNDS:
            h_top = float(pin.height_above_plate(np.asarray(m["center_mm"])[None], pl)[0])
            c_uv = (np.asarray(m["center_mm"]) - pl.point) @ g[:, :2]
            rest = grp[~part_column(uv[grp], np.abs(h[cand[grp]] - h_top) < PEEL_TOP_MM, c_uv)]
            candidates += [(k, rest[sub], _extent_mm(uv[rest[sub]]), False, peeled + 1)
                           for sub in pin.instances_2d(uv[rest])[:3]]
    return found, errors


def _extent_mm(uv: np.ndarray) -> float:
    """A group's extent in the plate's plane: the longer side of its points' bounding box (mm)."""
    return float((col_max(uv) - col_min(uv)).max())


def part_column(uv: np.ndarray, top: np.ndarray, centre_uv: np.ndarray, cell_mm: float = PEEL_CELL_MM,
                grow: int = PEEL_GROW_CELLS) -> np.ndarray:
    """The points of a part's column: those in the plate-plane cells (``cell_mm``) that its top
    occupies, grown by ``grow`` cells each way (its walls, seen at an angle, and their edges). Its
    top: of the points ``top`` (at its face's height), the connected patch nearest ``centre_uv``
    (another face at the same height, a pin's beside a bolt's, is not its top).

    Parameters
    ----------
    uv : (N, 2) a group's points in the plate's plane (mm).
    top : (N,) bool, those at the part's face height.
    centre_uv : (2,) the part's measured centre in the plane.

    Returns
    -------
    (N,) bool
    """
    at = np.flatnonzero(top)
    if not len(at):
        return np.zeros(len(uv), bool)
    from scipy.ndimage import binary_dilation  # noqa: PLC0415

    patch_of, _ = pin.grid_components(uv[at], cell_mm)
    nearest = int(np.argmin(np.linalg.norm(uv[at] - centre_uv, axis=1)))
    ij = np.floor(uv / cell_mm).astype(np.int64)
    ij -= ij.min(axis=0)
    grid = np.zeros(tuple(ij.max(axis=0) + 1), bool)
    tops = ij[at[patch_of == patch_of[nearest]]]
    grid[tops[:, 0], tops[:, 1]] = True
    grid = binary_dilation(grid, np.ones((2 * grow + 1, 2 * grow + 1), bool))
    return grid[ij[:, 0], ij[:, 1]]


def _refused(m: dict, opts: LocateOptions, bounds: np.ndarray | None) -> bool:
    """Whether the confidence refuses a measured pin (``measure_pin``'s result with its plate
    normal), as :func:`score_pins` will score it (with the normal its pose takes, :func:`_pose_normal`)."""
    q = m["quality"]
    q = {**q, "rim_in_view": rim_in_view(m["center_mm"], _pose_normal(m, opts), 0.5 * q["diameter_mm"], bounds)}
    return confidence.score(q, opts.min_pin_diameter_mm, opts.max_pin_diameter_mm)[1] is not None


def _pose_normal(m: dict, opts: LocateOptions) -> np.ndarray:
    """The normal a measured pin's pose takes: its end face's with ``--orientation end-face``, else its plate's."""
    return m["end_face_normal"] if opts.orientation == "end-face" else m["plate_normal"]


def _search_again(points: np.ndarray, idx: np.ndarray, opts: LocateOptions, timer: Timer, depth: int,
                  votes: np.ndarray | None, veto: bool, bounds: np.ndarray | None,
                  deep: bool = False, peel: bool | None = None) -> tuple[list[dict], list[PinposeError]]:
    """:func:`find_pins` one level deeper on a group, ``points[idx]`` (``votes[idx]`` its votes), when
    the depth allows it (:data:`SEARCH_DEPTH`, or :data:`DEEP_SEARCH_DEPTH` when ``deep``) and the
    group can hold a plate (500 points or more, :data:`MIN_PLATE_WIDTH_MM` wide); nothing otherwise."""
    pts = points[idx]
    if depth + 1 > (DEEP_SEARCH_DEPTH if deep else SEARCH_DEPTH) or len(pts) < 500 \
            or plate_width_mm(pts) < MIN_PLATE_WIDTH_MM:
        return [], []
    try:
        return find_pins(pts, opts, timer, depth + 1, votes=None if votes is None else votes[idx], veto=veto,
                         bounds=bounds, deep=deep, peel=peel)
    except PinposeError as exc:
        return [], [exc]


def voted_plate(points: np.ndarray, votes: np.ndarray, opts: LocateOptions) -> plane.Plane | None:
    """The plane of what the network calls plate among a candidate's points (RANSAC), or None
    when it calls too few points plate or no plane holds them."""
    plate_pts = points[votes == 1]
    if len(plate_pts) < max(200, opts.min_plane_inliers):
        return None
    try:
        return sampled_plane(plate_pts, LOCAL_PLANE_POINTS, opts, max(opts.ransac_iterations, 100))[0]
    except PinposeError:
        return None


def upper_pin_vote(points: np.ndarray, votes: np.ndarray, pl: plane.Plane) -> float:
    """Share of the candidate's upper half (above half its height over ``pl``: above washers,
    grease and keepers) that the network calls pin."""
    h = pin.height_above_plate(points, pl)
    return pin_vote(votes[h > 0.5 * np.percentile(h, 99)])


def voted_pins(grp: np.ndarray, uv: np.ndarray, group_votes: np.ndarray,
               margin_mm: float = SPLIT_MARGIN_MM) -> list[tuple[np.ndarray, float]]:
    """The network's pins inside an off-plate group too wide to be one pin.

    A pin whose head touches other steel (a keeper bar, a bolt, a brace) joins it in one group;
    the points the network calls pin are grouped again in the plate plane, and each of their
    clusters no wider than a pin becomes a candidate with every point of the group (labelled or
    not) within ``margin_mm`` of the cluster's extent: the network says where, the geometry measures.

    Returns ``(indices into uv, extent mm)`` per candidate.
    """
    pv = grp[group_votes == 2]
    if len(pv) < MIN_SPLIT_PIN_POINTS:
        return []
    out = []
    guv = uv[grp]
    for sg in pin.instances_2d(uv[pv]):
        suv = uv[pv[sg]]
        lo, hi = col_min(suv), col_max(suv)
        ext = float((hi - lo).max())
        if ext > MAX_PIN_EXTENT_MM or len(sg) < MIN_SPLIT_PIN_POINTS:
            continue
        r = 0.5 * ext + margin_mm
        d = guv - 0.5 * (lo + hi)
        out.append((grp[np.einsum("ij,ij->i", d, d) <= r * r], ext + 2 * margin_mm))
    return out


def in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of the points with ``lo <= p < hi`` on every axis.

    Column by column (x and y over the cloud, z over what is left): about five times faster than
    ``np.all((points >= lo) & (points < hi), axis=1)`` on a million points, which builds two
    (N, 3) arrays and reduces them along the short axis.
    """
    x, y = points[:, 0], points[:, 1]
    m = (x >= lo[0]) & (x < hi[0])
    m &= y >= lo[1]
    m &= y < hi[1]
    idx = np.flatnonzero(m)
    z = points[idx, 2]
    return idx[(z >= lo[2]) & (z < hi[2])]


def joint_region(points: np.ndarray, labels: np.ndarray, margin_mm: float = ROI_MARGIN_MM,
                 plate: bool = False, voxels: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Indices (ascending) of the points within ``PIN_ROI_MM`` of what the network calls pin (or within
    ``margin_mm`` of its plate points when it sees no pin, or when ``plate`` is True).

    The network is asked only where the joints are; the geometry inside that region decides which
    points are plate and pin, so coarse or ragged network boundaries do not move the pose.

    The distance is measured on a voxel grid (cells of about ``margin / 9``: a Euclidean distance
    transform from the cells that hold labelled points), so the region's edge is exact to within
    a cell's diagonal (≈ 17 mm at the 90 mm margin) and its cost is a few passes over the points
    rather than a nearest-neighbour query per point.

    ``voxels``: ``(first point of each voxel, voxel of every point)`` of the 2 mm voxels the labels
    were decided on (every point of a voxel has its label): the region is then found on one point
    per voxel and every point takes its voxel's answer (on 0.7-1.2 M-point scenes about half the
    time, the region's edge moving by up to a voxel).
    """
    from scipy import ndimage

    if voxels is not None:
        rep, inv = voxels
        near = np.zeros(len(rep), bool)
        near[joint_region(points[rep], labels[rep], margin_mm, plate)] = True
        return np.flatnonzero(near[inv])

    fg = np.flatnonzero(labels == 2) if not plate else np.zeros(0, np.intp)
    if len(fg) >= MIN_PIN_LABELS:
        margin_mm = max(margin_mm, PIN_ROI_MM)  # around the pins: enough plate for their local planes
    else:
        fg = np.flatnonzero(labels > 0)
    if len(fg) == 0:
        return np.zeros(0, np.intp)
    p = points[fg]
    lo, hi = col_min(p) - margin_mm, col_max(p) + margin_mm
    cell = max(margin_mm / 9.0, float(np.prod(hi - lo) / ROI_GRID_CELLS) ** (1.0 / 3.0))
    shape = np.maximum(1, np.ceil((hi - lo) / cell).astype(int))

    def cells(idx: np.ndarray) -> np.ndarray:
        """The flat grid cell of the points ``idx``, column by column (no (N, 3) temporaries)."""
        flat = None
        for a in range(3):
            c = points[idx, a]
            c -= lo[a]
            c /= cell
            i = c.astype(np.intp)
            np.minimum(i, shape[a] - 1, out=i)
            if flat is None:
                flat = i
            else:
                flat *= shape[a]
                flat += i
        return flat

    occupied = np.zeros(int(np.prod(shape)), bool)
    occupied[cells(fg)] = True
    near = (ndimage.distance_transform_edt(~occupied.reshape(shape)) * cell <= margin_mm).ravel()
    box = in_box(points, lo, hi)
    return box[near[cells(box)]]


def pin_vote(labels: np.ndarray) -> float:
    """Share of a candidate pin's points that the network calls pin."""
    return float((labels == 2).mean()) if len(labels) else 0.0


def score_pins(found: list[dict], opts: LocateOptions, timer: Timer, search: str, bounds: np.ndarray | None,
               geometry_only: bool = False) -> list[dict]:
    """Frame, confidence and status of each measured pin; ``search`` says where it was found,
    ``bounds`` (:func:`view_bounds`) how far the view reaches. ``geometry_only``: the network's
    labels were there but call no pin at these pins (``quality["geometry_only"]``; the
    confidence then asks for a fuller end face, :data:`pinpose.confidence.GEOMETRY_ONLY_MIN_FILL`)."""
    results = []
    for m in found:
        with timer.stage("frame"):
            z = _pose_normal(m, opts)
            fr = frame.frame_from_normal(z)
        m["quality"]["reference_axis"] = fr.reference_axis
        m["quality"]["search"] = search
        m["quality"]["geometry_only"] = bool(geometry_only)
        m["quality"]["rim_in_view"] = rim_in_view(m["center_mm"], z, 0.5 * m["quality"]["diameter_mm"], bounds)
        conf, reason = confidence.score(m["quality"], opts.min_pin_diameter_mm, opts.max_pin_diameter_mm)
        results.append({"center_mm": m["center_mm"], "rotation": fr.rotation, "quality": m["quality"],
                        "confidence": conf, "status": "ok" if reason is None else "rejected", "reason": reason})
    return results


def confirmed_by_network(points: np.ndarray, found: list[dict], known: list[dict], opts: LocateOptions,
                         timer: Timer, radius_mm: float = 15.0) -> list[dict]:
    """Of the accepted pins ``found`` by geometry alone, those farther than ``radius_mm`` from
    every pin ``known`` that the network, looking at a crop centred on each
    (:func:`pinpose.segment.infer.pin_share_at`), calls pin (:func:`pinpose.segment.infer.network_confirms`,
    the rule the segmentation's own search uses; ``quality["network_pin_share"]``). The others
    are dropped."""
    from .segment.infer import network_confirms, pin_share_at  # noqa: PLC0415 (torch: only with the network)

    out = []
    for r in found:
        if r["status"] != "ok" or any(np.linalg.norm(np.subtract(r["center_mm"], k["center_mm"])) <= radius_mm
                                      for k in known):
            continue
        with timer.stage("confirm"):
            share, n = pin_share_at(points, r["center_mm"], r["rotation"][:, 2], 0.5 * r["quality"]["diameter_mm"],
                                    opts.weights, opts.seed)
        r["quality"]["network_pin_share"] = share
        if network_confirms(share, n):
            out.append(r)
    return out


def _dedupe(results: list[dict], radius_mm: float = 15.0) -> list[dict]:
    """One result per pin: of results within ``radius_mm`` of each other keep the most confident."""
    keep: list[dict] = []
    for r in sorted(results, key=lambda r: (r["status"] != "ok", -(r["confidence"] or 0.0))):
        if all(np.linalg.norm(np.subtract(r["center_mm"], k["center_mm"])) > radius_mm for k in keep):
            keep.append(r)
    return keep


# The network's passes with a moved origin: the segmentation's default (4; calibration split with
# the shipped network: 0 / 2 / 4 passes gave 122 / 125 / 127 of 132 pins).
# ``segment_refine=False``: robust fits its own plane around each pin and reads the labels as
# votes; with stop 16's refined labels the calibration split gives 126 of 132 pins against 127 and
# the development split 206 of 217 against 210, one of them a wrong pose (stop 15's refinement:
# 127 and 209).


@register_method("robust", segment_refine=False)
def locate_robust(points: np.ndarray, opts: LocateOptions, timer: Timer, labels: np.ndarray | None = None,
                  voxels: tuple[np.ndarray, np.ndarray] | None = None) -> list[dict]:
    """Every pin in the cloud: local plate plane, rim-circle centre, end-face normal, confidence.

    Without labels the cloud is taken as pin + plate (data1). With the network's labels, the
    search runs on the region around its pin and plate points, and a candidate that the network
    does not call pin (``MIN_PIN_VOTE``) is dropped: a bolt head or a member's end is not a pin.
    ``voxels``: the segmentation's 2 mm voxels (:func:`joint_region`), when it gives them.
    """
    with timer.stage("frame"):
        bounds = view_bounds(points)
    if labels is None:
        found, errors = find_pins(points, opts, timer, bounds=bounds)
        results = score_pins(found, opts, timer, "whole_cloud", bounds)
    else:
        found, errors = [], []
        with timer.stage("region"):  # the network's search region (its own stage: not the network)
            roi = joint_region(points, labels, voxels=voxels)
        if len(roi) >= max(200, opts.min_plane_inliers):
            try:
                found, errors = find_pins(points[roi], opts, timer, votes=labels[roi], bounds=bounds)
            except PinposeError as exc:
                errors = [exc]
        results = _dedupe(score_pins(found, opts, timer, "network_roi", bounds))  # a split pin can also be found by recursion
        if PLATE_FALLBACK and not any(r["status"] == "ok" for r in results) and np.count_nonzero(labels == 2) >= MIN_PIN_LABELS:
            # a few stray pin labels can pull the region away from a joint whose pin the network
            # missed but whose plate it saw: search around its plate points, by geometry alone
            with timer.stage("region"):
                plate_roi = joint_region(points, labels, plate=True, voxels=voxels)
            if len(plate_roi) >= max(200, opts.min_plane_inliers):
                try:
                    more, errs = find_pins(points[plate_roi], opts, timer, votes=labels[plate_roi], veto=False,
                                           bounds=bounds)
                except PinposeError as exc:
                    more, errs = [], [exc]
                results = _dedupe(results + score_pins(more, opts, timer, "network_plate", bounds, geometry_only=True))
                errors += errs
        fallback = GEOMETRY_FALLBACK and not any(r["status"] == "ok" for r in results)
        if fallback or opts.further_joints:
            # the network missed the joint (or only gave doubtful pins): search the whole cloud by
            # geometry alone; the confidence still decides what is reported as a pose. Where it
            # found pins, a pin found elsewhere by geometry must also be one to the network
            # (further_joints: a further joint every pass labelled background)
            try:
                more, errs = find_pins(points, opts, timer, bounds=bounds, deep=fallback and FALLBACK_DEEP)
            except PinposeError as exc:
                more, errs = [], [exc]
            # the fallback's pins are geometry's alone; further joints' are confirmed by the network next
            more = score_pins(more, opts, timer, "whole_cloud", bounds, geometry_only=fallback)
            if not fallback:
                more = confirmed_by_network(points, more, results, opts, timer)
            results += more
            errors += errs
            results = _dedupe(results)
    if not results:
        if errors:
            raise errors[0]
        raise PinposeError("NO_PIN", "no pin stands off the plate")
    # the pin nearest the optical axis first
    results.sort(key=lambda r: np.arccos(np.clip(r["center_mm"][2] / np.linalg.norm(r["center_mm"]), -1, 1)))
    return results

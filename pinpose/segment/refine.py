"""Refine the network's labels with the joint's own geometry (after the carry-back).

The network's weakest class is the lug plate: most of a plate lies far from the pin, outside
the fine crop, where only the coarse pass (3–8 mm spacing) labels it, so large parts of it come
back as background, and some other steel as plate. But a lug plate is a plane that carries the
pin. So (:func:`refine_plate`):

1. RANSAC finds the plane of most of the points the network calls plate.
2. The points within ``threshold_mm`` of that plane are cut into connected patches on a grid in
   the plane; the network's pin points standing on the plane (up to ``PIN_HEIGHT_MM`` toward the
   camera), projected onto it, stand on the patch nearest them within ``FOOT_GAP_MM`` (a washer
   or the bore's clearance leaves a gap between the pin and its plate).
3. A patch is the plate when at least ``min_vote`` of its points are plate to the network, it
   holds a tenth of the plane's plate votes, and the pin stands on it (``min_pin`` projected pin
   points); so is any other patch of that plane with ``min_vote`` of its points plate and
   ``COPLANAR_SHARE`` of the plane's votes (the plate beyond a shadow or a bar lying across it).
   Their points become plate (pin labels on the plate itself too); pin labels more than
   ``BEHIND_MM`` behind the plate's face become background (the pin seen stands out of its
   plate toward the camera).
4. Plate labels off that plate and farther than ``keep_mm`` from every pin point (washers and
   rings stand on the plate around the pin, so they stay), or farther than ``JOINT_REACH_MM``
   from every pin cluster that is no stray patch, become background, except on the
   plate's own edges: up to ``EDGE_DEPTH_MM`` behind its face and within ``EDGE_GAP_MM`` of its
   outline.

When the pin does not stand on the plane of most plate votes (other steel the network calls
plate), the plane of most of the rest is tried, if the pin also comes out of it (its lowest points
within ``EMERGE_MM``, or its end face within ``FACE_MAX_MM``: a pin stands far above the inner
clevis plate or a lug behind its own plate, which its projection also meets). One plate only: a further plane of plate votes is as
often such a plate behind as a further joint's plate.

The pin's own labels (:func:`grow_pin`, ``refine_plate(grow=True)``): the network often calls
part of the pin plate (one side of a partial or greased face, the shaft low down). A pin is a post
on its plate, so for each pin cluster the plate labels in its footprint seen along the plate
normal, above any washer or ring and linked to it, become pin, in a few rounds (the footprint of a
pin labelled on one side grows with it). When the network labels (almost) no pin,
:func:`seed_pin` looks for one among the plate labels: a compact post with a flat top standing on
the plane of most plate votes.

Then :func:`drop_stray_pins`: pin-labelled clusters under 30 % of the largest become background;
and :func:`drop_unround_pins`: a pin cluster 5 cm or more across whose face is not a disc (a box,
a bar, a member's end: what a fine crop opened on other steel reads as a pin) becomes background;
the face's outline is seen from its centroid and then from the fitted circle's centre (a face with
a wedge missing), a face whose points lie far apart is allowed the gaps inside its rim that its
density explains (:func:`sparse_round_share`), and, where the cluster's biggest plane is not
parallel to the plate (a pin seen from the side), its layer nearest the camera along the plate
normal is judged as the face too.
:func:`refine_labels` runs them all. Measured with ``pinpose evaluate-seg`` (every point scored,
the default 4 moved-origin passes), shipped weights, network → refined: validation (seed 2000)
88.4 → 97.9 %, aimed anywhere (seed 2100) 85.6 → 97.9 %, the test split (seed 9000) 96.2 %
(docs/model-card.md has the steps).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from .. import centre as centremod
from .. import pin as pinmod
from .. import plane as planemod
from ..arrays import col_mean
from ..frame import frame_from_normal
from .data import MIN_JOINT_FRACTION

#: Pin points up to this far above the plane (toward the camera) count as standing on it.
PIN_HEIGHT_MM = 150.0
#: A further patch of the pin's plate plane holding this share of the plane's plate votes is plate.
COPLANAR_SHARE = 0.05
#: A pin stands on the patch nearest its projected points within this distance (a washer's width).
FOOT_GAP_MM = 25.0
#: Plate labels off the plate are kept near pin labels (washers, rings, the inner plate) only
#: within this distance of a pin cluster that :func:`drop_stray_pins` keeps: a stray pin patch on
#: far steel protected the plate labels around it, other steel at the end face's height that the
#: paper method's densest slab then took in (seed 2700 scene 19: a flat 340 mm from the pin, 20 mm
#: off the plate). Development splits (seeds 2300-2800, 100 scenes each): mIoU unchanged or up
#: (2700 +0.07), paper end to end on undamaged scenes 116 -> 119 of 180 (true labels 124); 150 mm
#: and 300 mm gave +0.01 / -0.04 points of mIoU and 3 / 1 scenes
JOINT_REACH_MM = 200.0
#: Plate labels up to this far behind the plate's face and within ``EDGE_GAP_MM`` of its outline
#: (in the plane) are the plate's own edges (lug plates are 20–40 mm thick) and stay plate.
EDGE_DEPTH_MM = 40.0
EDGE_GAP_MM = 3.0
#: A plane tried after the first must have the pin come out of it: its lowest points this close, or
#: its end face this close (a pin seen head-on shows little of its side wall). The inner clevis
#: plate behind the pin's own lies the protrusion, a plate's thickness and a gap below the face
#: (36–105 mm for the standard family), so a short pin in a thin plate could take it; the foot test
#: (the pin's projection within ``FOOT_GAP_MM`` of the patch: the outer plate hides the inner one
#: around the bore) still applies.
EMERGE_MM = 15.0
FACE_MAX_MM = 45.0
#: Pin labels more than this far behind the plate's face (away from the camera) are other steel.
BEHIND_MM = 3.0
#: :func:`grow_pin`: plate labels standing this far out of the plate's face may be on the pin when
#: no washer's or ring's top is found under it (just above the plate's own points, 1.5 mm).
PIN_RISE_MM = 2.5
#: The pin's footprint in the plane: its points' 98th-percentile reach from their median, plus this.
FOOTPRINT_MARGIN_MM = 5.0
#: Plate labels this far above a washer's or ring's top are on the pin (:func:`grow_pin`).
LAYER_CLEARANCE_MM = 1.5
#: Pin points closer than this are one pin (:func:`grow_pin`).
PIN_LINK_MM = 10.0
#: :func:`refine_labels` looks for a pin among the plate labels (:func:`seed_pin`) when fewer pin
#: labels than this are left.
SEED_BELOW = 30
#: :func:`seed_pin`: plate labels this far out of the plate (above any washer) may be a pin ...
SEED_FLOOR_MM = 10.0
#: ... when they form one cluster at most this wide ...
SEED_EXTENT_MM = 130.0
#: ... and at least this tall, with this share of its points within ``SEED_FACE_MM`` of one
#: height (the end face).
SEED_RISE_MM = 8.0
SEED_FACE_MM = 2.0
SEED_FACE_SHARE = 0.3
#: :func:`refine_plate` with ``plates``: a plate of votes parallel to the plane geometry found
#: (within ``PARALLEL_DEG``) and ``IN_FRONT_MM`` nearer the camera is the pin's plate instead
PARALLEL_DEG = 3.0
IN_FRONT_MM = 5.0
#: :func:`drop_unround_pins`: a pin cluster's face this wide or wider must show a circle for this
#: share of its outline.
ROUND_EXTENT_MM = 50.0
ROUND_SHARE = 0.5
#: ... or, seen from the centre of the circle that outline gives, this share: a face with a sector
#: missing has its centroid off the axis, and from there the outline falls off the rim on the far
#: side (a real pin at 0.49 on seed 2500, 0.90 seen from its fitted centre; the phantom clusters of
#: seeds 2300 and 2500 at most 0.48 and 0.67).
ROUND_SHARE_CENTRED = 0.8
#: ... or, for a face whose points lie far apart (far, dark: the outermost point of a direction is
#: often inside the rim), ``SPARSE_ROUND_SHARE`` of it between ``SPARSE_GAP_QUANTILE`` of the gaps
#: its point density leaves inside the rim and 1.5 mm outside (:func:`sparse_round_share`); that
#: inward tolerance at most ``SPARSE_MAX_TOL_MM`` (a face sparser than that is not judged by it).
#: Uniform samples with 0.3 mm noise, 60 draws each (``bench/round_shapes.py``): 60 mm discs of
#: 450-1000 points pass 55-60 of 60 (the 1.5 mm rules 7-60), 52-60 mm squares and rectangles of
#: 350-3000 points never.
SPARSE_ROUND_SHARE = 0.55
SPARSE_GAP_QUANTILE = 0.75
SPARSE_MAX_TOL_MM = 5.5
#: :func:`drop_unround_pins`: a cluster's plane this far off its plate's is not its face; the face is
#: then its layer this thick nearest the camera, along the plate normal.
FACE_OFF_AXIS_DEG = 30.0
FACE_LAYER_MM = 6.0
#: Rounds of :func:`grow_pin` (each round's footprint is that of the pin grown so far).
GROW_ROUNDS = 3


class _PlateFit(NamedTuple):
    """A plane of plate votes and the patches of it that are the pin's plate (see :func:`_pin_plate`)."""

    on: np.ndarray  # indices of the plate's points; empty when the pin does not stand on the plane
    normal: np.ndarray  # away from the camera
    centre: np.ndarray
    rot: np.ndarray  # (3, 2) in-plane axes
    explained: np.ndarray  # the plate votes on the plane


def _plane_of(points_mm, idx, threshold_mm, iterations, seed, min_inliers):
    """``(inliers, normal, centre)`` of the RANSAC plane of ``points_mm[idx]`` (inliers as positions in
    ``idx``; refined on them, normal away from the camera), or None when it holds fewer than
    ``min_inliers`` points."""
    inl = planemod.ransac_plane(points_mm[idx], threshold_mm, iterations, seed)
    return _refined_on(points_mm, idx, inl, min_inliers)


def _given_plane(points_mm, plate, given, threshold_mm, min_plate):
    """``(inliers, normal, centre)`` of the plate votes on a plane found by geometry (``given``:
    normal and a point; refined on those votes), or None when fewer than ``min_plate`` lie on it."""
    normal, point = (np.asarray(v, dtype=np.float64) for v in given)
    inl = np.flatnonzero(np.abs((points_mm[plate] - point) @ normal) < threshold_mm)
    return _refined_on(points_mm, plate, inl, min_plate)


def _refined_on(points_mm, idx, inl, min_inliers):
    """``(inl, normal, centre)``: the plane refined on ``points_mm[idx[inl]]``, normal away from the
    camera; None when there are fewer than ``min_inliers``."""
    if len(inl) < min_inliers:
        return None
    normal, centre = planemod.refine_plane(points_mm[idx[inl]])
    return inl, planemod.orient_away_from_camera(normal, centre), centre


def _pin_plate(points_mm, lab, plate, pin_pts, seed, threshold_mm, cell_mm, min_vote, min_pin, min_plate,
               iterations, emerging=False, given=None) -> _PlateFit | None:
    """The plane of most ``plate`` points and its patches that are the pin's plate.

    Returns a :class:`_PlateFit`, or None when no plane holds ``min_plate`` points. ``emerging``:
    the pin must also come out of the plane (its lowest points within ``EMERGE_MM``, or its end
    face within ``FACE_MAX_MM``), not stand far above it as it does above a plate behind its own.
    ``given``: the plane (normal, point) instead of the votes' RANSAC plane.
    """
    fit = (_plane_of(points_mm, plate, threshold_mm, iterations, seed, min_plate) if given is None
           else _given_plane(points_mm, plate, given, threshold_mm, min_plate))
    if fit is None:
        return None
    inl, normal, centre = fit
    explained = plate[np.abs((points_mm[plate] - centre) @ normal) < threshold_mm]
    cand = np.flatnonzero(np.abs((points_mm - centre) @ normal) < threshold_mm)
    rot = frame_from_normal(normal).rotation[:, :2]
    none = _PlateFit(np.zeros(0, np.intp), normal, centre, rot, explained)
    if not len(cand):
        return none
    height = -((pin_pts - centre) @ normal)  # toward the camera
    standing = (height > -5.0) & (height < PIN_HEIGHT_MM)
    if emerging and (standing.sum() < min_pin or (np.percentile(height[standing], 5) > EMERGE_MM
                                                  and np.percentile(height[standing], 95) > FACE_MAX_MM)):
        return none
    standing = pin_pts[standing]
    uv = (points_mm[cand] - centre) @ rot
    comp_pts, n = pinmod.grid_components(uv, cell_mm)
    votes = np.bincount(comp_pts, weights=(lab[cand] == 1), minlength=n + 1)
    size = np.bincount(comp_pts, minlength=n + 1)
    # the pin stands on the patch whose points lie nearest its foot, projected onto the plane
    # (a washer or the bore's clearance leaves a gap between them)
    support = np.zeros(n + 1)
    if len(standing):
        step = max(1, len(uv) // 20_000)  # a gap of centimetres needs no full density
        dist, near = cKDTree(uv[::step]).query((standing - centre) @ rot, k=1, distance_upper_bound=FOOT_GAP_MM)
        hit = np.isfinite(dist)
        support = np.bincount(comp_pts[::step][near[hit]], minlength=n + 1)
    voted = votes >= min_vote * size
    carrying = voted & (votes >= 0.1 * len(inl)) & (support >= min_pin)
    carrying[0] = False
    if not carrying.any():
        return none
    # once the pin's plate is found, its other patches on the same plane (cut off from it by a
    # shadow or a bar lying across it) are plate too when the network says so for enough of them
    good = carrying | (voted & (votes >= COPLANAR_SHARE * len(inl)))
    good[0] = False
    return _PlateFit(cand[good[comp_pts]], normal, centre, rot, explained)


def _in_front(votes_fit: _PlateFit | None, geometric: _PlateFit) -> bool:
    """Whether the plate of votes that carries the pin lies parallel to the plane geometry found
    under it and nearer the camera by more than ``IN_FRONT_MM``: the pin's local plane was then a
    plate behind its own (the inner plate of a clevis), and the pin comes out of the front one."""
    if votes_fit is None or not len(votes_fit.on):
        return False
    parallel = float(np.dot(votes_fit.normal, geometric.normal)) > np.cos(np.radians(PARALLEL_DEG))
    return parallel and float((geometric.centre - votes_fit.centre) @ geometric.normal) > IN_FRONT_MM


def refine_plate(
    points_mm: np.ndarray,
    labels: np.ndarray,
    seed: int = 0,
    threshold_mm: float = 1.5,
    cell_mm: float = 4.0,
    min_vote: float = 0.2,
    min_pin: int = 30,
    keep_mm: float = 30.0,
    min_plate: int = 500,
    iterations: int = 100,
    max_planes: int = 2,
    grow: bool = False,
    plate_out: dict | None = None,
    plates: list | None = None,
) -> np.ndarray:
    """Plate labels made to follow the plate plane that carries the pin.

    Parameters
    ----------
    points_mm : (N, 3) points (mm), e.g. a scene's 2 mm voxel pool.
    labels : (N,) uint8 labels from the network (0 background, 1 plate, 2 pin).
    seed : seeds the RANSAC.
    threshold_mm : plane inlier distance.
    cell_mm : grid cell of the patches in the plane.
    min_vote, min_pin : a patch is the plate when this share of its points is plate to the network
        and this many projected pin points fall in it.
    keep_mm : off-plane plate labels within this distance of a pin point are kept (washers, rings),
        and so are the plate's edges (``EDGE_DEPTH_MM``, ``EDGE_GAP_MM``).
    min_plate : fewer plate labels than this: nothing to refine.
    iterations : RANSAC hypotheses.
    max_planes : planes of plate votes tried, most votes first, until the pin stands on one.
    grow : also make plate labels on the pin pin (:func:`grow_pin`, on the plate found), before
        the plate labels off the plate are judged by their distance to the pin.
    plate_out : if a dict, given the plate found: ``normal`` (away from the camera) and ``centre``.
    plates : planes ``(normal, point)`` that geometry found pins standing on (the local plate of a
        pin the network confirmed, :func:`pinpose.segment.infer.searched_views`): the first that
        carries the pin is the plate, unless the planes of plate votes give one parallel to it and
        nearer the camera (:func:`_in_front`).

    Returns
    -------
    (N,) uint8 labels; pin labels change only on the plate itself and behind it (and, with
    ``grow``, plate labels on the pin). Unchanged when no plate carrying a pin is found.
    """
    lab = np.asarray(labels, dtype=np.uint8)
    plate = np.flatnonzero(lab == 1)
    pin_pts = points_mm[lab == 2]
    if len(plate) < min_plate or len(pin_pts) < min_pin:
        return lab
    geometric = None
    for given in plates or ():
        geometric = _pin_plate(points_mm, lab, plate, pin_pts, seed, threshold_mm, cell_mm, min_vote, min_pin,
                               min_plate, iterations, given=given)
        if geometric is not None and len(geometric.on):
            break
        geometric = None
    rest, found = plate, None
    for attempt in range(max_planes):
        if len(rest) < min_plate:
            break
        found = _pin_plate(points_mm, lab, rest, pin_pts, seed + attempt, threshold_mm, cell_mm, min_vote, min_pin,
                           min_plate, iterations, emerging=attempt > 0)
        if found is None or len(found.on):
            break
        rest = np.setdiff1d(rest, found.explained, assume_unique=True)  # not the pin's plate: the next plane
    if geometric is not None and not _in_front(found, geometric):
        found = geometric
    if found is None or not len(found.on):
        return lab
    on, normal, centre, rot = found.on, found.normal, found.centre, found.rot
    if plate_out is not None:
        plate_out.update(normal=normal, centre=centre)
    out = lab.copy()
    out[on] = 1
    # the pin seen is the part that stands out of its plate toward the camera: pin labels behind
    # the plate's face are other steel
    pins = np.flatnonzero(out == 2)
    out[pins[(points_mm[pins] - centre) @ normal > BEHIND_MM]] = 0
    if grow:
        out = grow_pin(points_mm, out, normal, centre, min_pin=min_pin)
        pin_pts = points_mm[out == 2]
    off = np.zeros(len(lab), bool)
    off[plate] = True
    off[on] = False
    off = np.flatnonzero(off)
    if len(off):
        dist, _ = cKDTree(pin_pts).query(points_mm[off], k=1, distance_upper_bound=keep_mm)
        joint = points_mm[drop_stray_pins(points_mm, out) == 2]
        if len(joint):  # ... and within a joint's reach of a pin that is no stray patch
            d_joint, _ = cKDTree(joint).query(points_mm[off], k=1, distance_upper_bound=JOINT_REACH_MM)
            dist[~np.isfinite(d_joint)] = np.inf
        drop = off[~np.isfinite(dist)]
        if len(drop):
            # the plate's own edges: just behind its face, along its outline
            depth = (points_mm[drop] - centre) @ normal  # away from the camera
            near = (depth > 0) & (depth < EDGE_DEPTH_MM)
            if near.any():
                step = max(1, len(on) // 50_000)
                d_edge, _ = cKDTree(((points_mm[on] - centre) @ rot)[::step]).query(
                    (points_mm[drop[near]] - centre) @ rot, k=1, distance_upper_bound=EDGE_GAP_MM)
                keep = np.zeros(len(drop), bool)
                keep[np.flatnonzero(near)[np.isfinite(d_edge)]] = True
                drop = drop[~keep]
        out[drop] = 0
    return out


def grow_pin(points_mm: np.ndarray, labels: np.ndarray, normal: np.ndarray, centre: np.ndarray,
             link_mm: float = 6.0, min_pin: int = 30) -> np.ndarray:
    """Plate labels on the pin itself made pin.

    For each cluster of pin points standing on the plate (single linkage at ``PIN_LINK_MM``), the
    points the network calls plate that lie in the pin's footprint (within the cluster's
    98th-percentile reach from its median, seen along the plate normal, plus
    ``FOOTPRINT_MARGIN_MM``), stand above any washer or ring (the highest flat layer under the end
    face, :func:`pinpose.pin.lower_layer_height`, plus ``LAYER_CLEARANCE_MM``; ``PIN_RISE_MM``
    when none is found) and are linked to the cluster (``link_mm``) become pin.

    Parameters
    ----------
    points_mm : (N, 3) points (mm).
    labels : (N,) uint8 labels (after :func:`refine_plate`).
    normal, centre : the plate's plane (normal away from the camera).
    link_mm : single-linkage distance that joins a plate-labelled point to the pin.
    min_pin : pin clusters with fewer standing points are left alone.

    Returns
    -------
    (N,) uint8 labels; only plate labels change, to pin.
    """
    lab = np.asarray(labels, dtype=np.uint8)
    height = -((points_mm - centre) @ normal)  # toward the camera
    pins = np.flatnonzero((lab == 2) & (height > -5.0) & (height < PIN_HEIGHT_MM))
    plate = np.flatnonzero((lab == 1) & (height > 0.5) & (height < PIN_HEIGHT_MM))
    if len(pins) < min_pin or not len(plate):
        return lab
    rot = frame_from_normal(normal).rotation[:, :2]
    uv_plate = (points_mm[plate] - centre) @ rot
    comp, sizes = pinmod.linked_components(points_mm[pins], PIN_LINK_MM)
    out = lab.copy()
    # the pins (not stray pin labels on other steel: the clusters drop_stray_pins drops)
    for k in np.flatnonzero(sizes >= max(min_pin, MIN_JOINT_FRACTION * sizes.max())):
        own = pins[comp == k]
        for _ in range(GROW_ROUNDS):  # a pin labelled on one side only: its footprint grows too
            more = _grow_once(points_mm, height, own, plate, uv_plate, rot, centre, link_mm)
            more = more[out[more] == 1]
            if not len(more):
                break
            out[more] = 2
            own = np.concatenate([own, more])
    return out


def seed_pin(points_mm: np.ndarray, labels: np.ndarray, seed: int = 0, threshold_mm: float = 1.5,
             min_plate: int = 500, iterations: int = 100, link_mm: float = 6.0, min_points: int = 30) -> np.ndarray:
    """Pin labels for a pin the network called plate.

    When the network labels (almost) no pin, the plate points standing ``SEED_FLOOR_MM`` ..
    ``PIN_HEIGHT_MM`` out of the plane of most plate votes (above any washer) are clustered
    (single linkage at ``link_mm``); the biggest cluster (of the five biggest) that is a post on
    the plate becomes pin: at most ``SEED_EXTENT_MM`` across, ``SEED_RISE_MM`` tall or more, a
    ``SEED_FACE_SHARE`` of its points within ``SEED_FACE_MM`` of one height (a flat end face
    parallel to the plate), and over the plate (most of it within ``FOOT_GAP_MM`` of the plane's
    plate points, seen along the normal). :func:`refine_plate` and :func:`grow_pin` then treat it
    as the network's own pin. Unchanged when there is no such cluster.
    """
    lab = np.asarray(labels, dtype=np.uint8)
    plate = np.flatnonzero(lab == 1)
    if len(plate) < min_plate:
        return lab
    fit = _plane_of(points_mm, plate, threshold_mm, iterations, seed, min_plate)
    if fit is None:
        return lab
    _, normal, centre = fit
    height = -((points_mm[plate] - centre) @ normal)
    up = plate[(height > SEED_FLOOR_MM) & (height < PIN_HEIGHT_MM)]
    if len(up) < min_points:
        return lab
    comp, sizes = pinmod.linked_components(points_mm[up], link_mm)
    rot = frame_from_normal(normal).rotation[:, :2]
    on = plate[np.abs(height) < threshold_mm]
    on_uv = cKDTree(((points_mm[on] - centre) @ rot)[:: max(1, len(on) // 20_000)])
    best = None
    for k in np.argsort(sizes)[::-1][:5]:
        if sizes[k] < min_points:
            break
        own = up[comp == k]
        uv = (points_mm[own] - centre) @ rot
        h = -((points_mm[own] - centre) @ normal)
        # a pin: a post a few centimetres across on the plate (the plate around it), its end face
        # flat and parallel to the plate (most of its points at one height)
        counts, edges = np.histogram(h, np.arange(h.min(), h.max() + 1.0, 1.0))
        mode = edges[np.argmax(counts)] + 0.5
        if (np.ptp(uv, axis=0).max() <= SEED_EXTENT_MM and np.ptp(h) >= SEED_RISE_MM
                and (np.abs(h - mode) < SEED_FACE_MM).mean() >= SEED_FACE_SHARE
                and np.isfinite(on_uv.query(uv, k=1, distance_upper_bound=FOOT_GAP_MM)[0]).mean() > 0.5):
            best = own
            break
    if best is None:
        return lab
    out = lab.copy()
    out[best] = 2
    return out


def _grow_once(points_mm, height, own, plate, uv_plate, rot, centre, link_mm) -> np.ndarray:
    """The ``plate`` points that :func:`grow_pin` makes pin for the pin points ``own``, one round."""
    uv = (points_mm[own] - centre) @ rot
    mid = np.median(uv, axis=0)
    reach = np.percentile(np.linalg.norm(uv - mid, axis=1), 98) + FOOTPRINT_MARGIN_MM
    inside = plate[np.linalg.norm(uv_plate - mid, axis=1) <= reach]
    if not len(inside):
        return inside
    face = float(np.percentile(height[own], 95))
    layer = pinmod.lower_layer_height(height[inside], face)
    floor = layer + LAYER_CLEARANCE_MM if layer is not None else PIN_RISE_MM
    cand = inside[height[inside] > floor]
    if not len(cand):
        return cand
    both = np.concatenate([own, cand])
    comp, sizes = pinmod.linked_components(points_mm[both], link_mm)
    linked = np.bincount(comp[: len(own)], minlength=len(sizes)) > 0
    return cand[linked[comp[len(own):]]]


def drop_stray_pins(points_mm: np.ndarray, labels: np.ndarray, link_mm: float = 6.0,
                    min_fraction: float = MIN_JOINT_FRACTION) -> np.ndarray:
    """Pin labels of small separate clusters made background.

    The pin-labelled points are linked into clusters (single linkage at ``link_mm``); a cluster
    under ``min_fraction`` of the largest is a stray patch on some other steel (the same rule that
    keeps the inference from opening a fine crop there), and becomes background.
    """
    lab = np.asarray(labels, dtype=np.uint8)
    idx = np.flatnonzero(lab == 2)
    if len(idx) < 2:
        return lab
    comp, sizes = pinmod.linked_components(points_mm[idx], link_mm)
    small = sizes[comp] < min_fraction * sizes.max()
    if not small.any():
        return lab
    out = lab.copy()
    out[idx[small]] = 0
    return out


def drop_unround_pins(points_mm: np.ndarray, labels: np.ndarray, seed: int = 0, link_mm: float = 6.0,
                      min_points: int = 100, axis: np.ndarray | None = None) -> np.ndarray:
    """Pin labels on steel whose face is not a disc made background.

    Each pin-labelled cluster (single linkage at ``link_mm``, ``min_points`` or more) has its face
    found as the plane of most of its points (RANSAC, 1.5 mm); seen along that plane's normal, the
    face's outline (its outermost point in each of 72 directions) must lie on a circle. A face
    ``ROUND_EXTENT_MM`` or more across whose outline is not (:func:`_round_outline`: for
    ``ROUND_SHARE`` of it seen from the face's centroid, or ``ROUND_SHARE_CENTRED`` seen from the
    circle's centre, within 1.5 mm of one circle, 8–70 mm in radius; or ``SPARSE_ROUND_SHARE`` of
    it with the inward gaps its point density explains, :func:`sparse_round_share`) is a box, a bar
    or a member's end that the network read as a pin; a smaller cluster has too few points to judge and stays.

    ``axis``: the normal of the plate the pins stand on, when known (:func:`refine_plate`). A pin's
    face is parallel to its plate; where the plane of most of a cluster's points is not (more than
    ``FACE_OFF_AXIS_DEG``: the side wall of a pin seen from the side) and its outline is not round,
    the cluster's layer nearest the camera along ``axis`` (``FACE_LAYER_MM``), seen along ``axis``,
    is judged too: the cluster stays when that face is ``ROUND_EXTENT_MM`` or more across and
    round. (It only ever keeps a cluster the plane alone would drop.)
    """
    lab = np.asarray(labels, dtype=np.uint8)
    idx = np.flatnonzero(lab == 2)
    if len(idx) < min_points:
        return lab
    comp, sizes = pinmod.linked_components(points_mm[idx], link_mm)
    out = lab
    for k in np.flatnonzero(sizes >= min_points):
        own = idx[comp == k]
        p = points_mm[own]
        face = cluster_face(p, seed)
        if face is None:
            continue
        normal, uv = face
        if np.ptp(uv, axis=0).max() < ROUND_EXTENT_MM or _round_outline(uv, seed):
            continue
        if axis is not None and abs(float(normal @ axis)) < np.cos(np.radians(FACE_OFF_AXIS_DEG)):
            # that plane is not the face: judge the layer nearest the camera along the plate normal
            depth = (p - col_mean(p)) @ axis  # away from the camera
            face = p[depth < np.percentile(depth, 2) + FACE_LAYER_MM]
            uv = (face - col_mean(face)) @ frame_from_normal(axis).rotation[:, :2]
            if np.ptp(uv, axis=0).max() >= ROUND_EXTENT_MM and _round_outline(uv, seed):
                continue
        if out is lab:
            out = lab.copy()
        out[own] = 0
    return out


def cluster_face(points_mm: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """A pin cluster's face as :func:`drop_unround_pins` judges it: the plane of most of its points
    (RANSAC, 1.5 mm, refined on its inliers). Returns ``(normal, uv)``, the inliers seen along the
    normal, or None when RANSAC finds fewer than 3."""
    inl = planemod.ransac_plane(points_mm, 1.5, 100, seed)
    if len(inl) < 3:
        return None
    normal, centre = planemod.refine_plane(points_mm[inl])
    return normal, (points_mm[inl] - centre) @ frame_from_normal(normal).rotation[:, :2]


def outline_fits(uv: np.ndarray, seed: int = 0):
    """Circles of a face's outline (the outermost point in each of 72 directions;
    :func:`pinpose.centre.fit_circle`, 1.5 mm, 8–70 mm in radius), seen first from the face's
    centroid, then each from the last circle's centre; a generator, ended by the first direction
    set that gives no circle."""
    centre = uv.mean(0)
    while True:
        fit = centremod.fit_circle(centremod.rim_samples(uv, centre, bins=72), threshold_mm=1.5,
                                   radius_range_mm=(8.0, 70.0), seed=seed)
        if fit is None:
            return
        yield fit
        centre = fit["centre"]


def sparse_round_share(uv: np.ndarray, centre: np.ndarray, bins: int = 72) -> float:
    """The share of a face's outline on a circle about ``centre``, with an inward tolerance that the
    face's point density explains; NaN where that tolerance would exceed ``SPARSE_MAX_TOL_MM``.

    The outline is :func:`pinpose.centre.rim_samples` in ``bins`` directions, the circle's radius
    ``R`` the 90th percentile of their distances from ``centre``. On a disc of ``n`` points the
    outermost point of a direction lies inside the rim by a gap ``d`` with
    ``P(d > t) = exp(-lam * t)``, ``lam = n / (pi R^2) * R * 2 pi / bins`` (the points expected per mm
    of depth in that direction's sector); the tolerance inward is 1.5 mm plus that gap's
    ``SPARSE_GAP_QUANTILE`` quantile, outward 1.5 mm. A square's corners and flats differ by a fifth
    of its size, more than that tolerance wherever the tolerance is decisive.

    Parameters
    ----------
    uv : (N, 2) ndarray
        The face's points seen along its normal, mm.
    centre : (2,) ndarray
        The centre to look from (a circle fit's).
    bins : int
        Directions of the outline.

    Returns
    -------
    float
        The share in [0, 1], or NaN.
    """
    r = np.linalg.norm(centremod.rim_samples(uv, centre, bins=bins) - centre, axis=1)
    radius = float(np.quantile(r, 0.9))
    lam = len(uv) / (np.pi * radius * radius) * radius * 2.0 * np.pi / bins
    tol = 1.5 - np.log(1.0 - SPARSE_GAP_QUANTILE) / max(lam, 1e-9)
    if tol > SPARSE_MAX_TOL_MM:
        return float("nan")
    return float(np.mean((r >= radius - tol) & (r <= radius + 1.5)))


def _round_outline(uv: np.ndarray, seed: int = 0) -> bool:
    """Whether a face's outline lies on one circle (:func:`outline_fits`): for ``ROUND_SHARE`` of it
    seen from the face's centroid, or for ``ROUND_SHARE_CENTRED`` seen from that circle's centre,
    or, about either circle's centre, for ``SPARSE_ROUND_SHARE`` with the inward tolerance of its
    point density (:func:`sparse_round_share`)."""
    fits = []
    for need, fit in zip((ROUND_SHARE, ROUND_SHARE_CENTRED), outline_fits(uv, seed)):
        if fit["inliers"].mean() >= need:
            return True
        fits.append(fit)
    return any(sparse_round_share(uv, fit["centre"]) >= SPARSE_ROUND_SHARE for fit in fits)


def refine_labels(points_mm: np.ndarray, labels: np.ndarray, seed: int = 0, grow: bool = True,
                  round_pins: bool = True, plates: list | None = None) -> np.ndarray:
    """What ``segment(refine=True)`` runs.

    :func:`seed_pin` when the network labels fewer than ``SEED_BELOW`` pin points,
    :func:`refine_plate` with :func:`grow_pin` on the plate found, :func:`drop_stray_pins`, then
    :func:`drop_unround_pins`; when that last step leaves no pin (every pin cluster the network saw
    was other steel), once more from :func:`seed_pin`.
    ``grow=False`` leaves the pin labels as they are (no seed, no growth); ``round_pins=False``
    keeps pin clusters whatever their face; ``plates``: planes found by geometry under pins the
    network confirmed, tried first (:func:`refine_plate`).
    """
    start = np.asarray(labels, dtype=np.uint8)
    for attempt in range(2):
        lab = start
        if grow and np.count_nonzero(lab == 2) < SEED_BELOW:
            lab = seed_pin(points_mm, lab, seed=seed)
        plate: dict = {}
        lab = drop_stray_pins(points_mm, refine_plate(points_mm, lab, seed=seed, grow=grow, plate_out=plate,
                                                      plates=plates))
        if not round_pins:
            break
        kept = drop_unround_pins(points_mm, lab, seed=seed, axis=plate.get("normal"))
        phantom = (lab == 2) & (kept != 2)
        lab = kept
        if attempt or not grow or not phantom.any() or np.count_nonzero(lab == 2) >= SEED_BELOW:
            break
        # every pin cluster the network saw was other steel: start again without them, and look
        # for the pin among the plate labels
        start = start.copy()
        start[phantom & (start == 2)] = 0
    return lab

"""Segment a full-resolution scene: coarse pass, fine pass per joint, labels carried back.

1. Pools (:func:`pinpose.segment.data.scene_pools`): the scene voxelized at 2 mm, and that
   pool voxelized again at the coarse voxel size that leaves about 16k points.
2. Coarse pass: one forward pass over the whole scene (the coarse view) finds the joints:
   the pin-labelled points are clustered (single linkage at 2.5 coarse voxels) and each
   cluster with enough points is a joint, its centre the cluster's centroid (plate clusters are
   used when no pin is found). Then, by default, :data:`DEFAULT_ORIGINS` more coarse passes with
   the view's origin moved over the scene add the joints they see far from those
   (:func:`off_centre_joints`; one sampling and grouping for all of them).
3. Fine pass: for each joint a crop of radius 128 mm at 2 mm resolution, all crops in one
   batch; then each crop is re-centred on the pin its fine pass found and run once more
   (training crops sit within a few cm of the end face; the coarse cluster's centroid may not).
   Pin clusters under 30% of the largest are not cropped (a crop anywhere tends to be read as
   having a pin at its centre, which is what every training crop has).
4. Carry-back: every point of the 2 mm pool takes the label of its nearest network point:
   from the fine crop whose centre is nearest when it lies within ``use_radius_mm`` of one,
   else from the coarse pass.
5. Refinement (:mod:`pinpose.segment.refine`): the pool's plate labels follow the plate plane
   that carries the pin, the pin's labels its footprint on that plate, and small stray pin
   clusters and pin clusters whose face is not a disc become background; then every input
   point takes its pool voxel's label.

The same sampling and normalisation code serves training (:mod:`pinpose.segment.data`).
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager
from functools import partial
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from .. import robust
from ..errors import PinposeError
from ..options import make_options
from ..pin import linked_components
from ..pipeline import Timer
from . import data as D
from .model import PointNet2Seg, load_weights
from .refine import refine_labels

#: Shipped weights, inside the package.
DEFAULT_WEIGHTS = "pinpose-seg.safetensors"
#: Coarse passes with a moved origin that every segmentation runs unless told otherwise
#: (``segment(origins=)``): the network learnt its scenes with the target joint at the view's
#: centre and misses some joints away from it. With the shipped weights and the refinement, mIoU
#: 0 → 4 passes: seed 2300 (100 scenes) 94.3 → 97.1 %, seed 2400 96.9 → 97.6 %, validation 97.4 →
#: 97.9 %; the ``paper`` method end to end on seed 2300 52 → 55 % (= the true labels'); ``robust``
#: on the calibration split 122 → 127 of 132 pins (docs/model-card.md). Cost ≈ 65 ms, plus the
#: fine crops of the joints they add.
DEFAULT_ORIGINS = 4

_CACHE: dict[str, tuple[PointNet2Seg, dict]] = {}
#: ``segment(search=)``: joints that every pass missed, found by geometry and confirmed by a fine
#: crop centred on them (:func:`searched_views`)
DEFAULT_SEARCH = True
#: :func:`network_confirms`: a pin found by geometry is one to the network when a fine pass centred
#: on it calls this share of its end face pin, over this many points (``segment``'s search and
#: ``locate --further-joints``; seeds 8500 / 8600: the 6 real further pins 0.84-1.0, a pose 27 mm
#: off its pin 0.32, a pose at no pin 0.0)
CONFIRM_MIN_PIN_SHARE = 0.5
CONFIRM_MIN_FACE_POINTS = 20
SEARCH_COVERED_MM = 40.0
SEARCH_MAX_CROPS = 2
#: RANSAC iterations of the search's planes, not the paper's 50 of the pose's plate plane: the
#: search only finds joints for crops (the poses are fitted after), and the plane of each level of
#: its recursion must be a plate's, not the slanted member 50 iterations can pick on the 2 mm pool
#: (development seed 8600 scene 172, a clean pin at the image's edge missed; seed 8500 scene 91 pin
#: 2). Eq. 19: 200 find a plane holding 30 % of a group's points with probability 0.996 (50: 0.75).
#: Stop 32, pre-registered and judged on fresh seeds 66000 / 67000 (no record moved, no time added);
#: on five development runs 2 of 688 pins more, nothing else changed; about 7 ms per scene.
SEARCH_RANSAC_ITERATIONS = 200
#: Whether the geometric search on the pool also searches a group again without a refused part's
#: column (:data:`pinpose.robust.PEEL_REFUSED`); off: the fine crops it would add cost network passes.
PEEL_IN_SEARCH = False
#: The search also crops pins that geometry refuses for these reasons only: a face that runs out of
#: the image is a pin all the same (the robot must be told to aim at it), and every pass of the
#: network, which learnt its joints whole, can miss one cut by the image's edge
SEARCH_REFUSED = frozenset({"END_FACE_OUT_OF_FRAME"})
#: ... and such a pin's crop is kept only when the network calls this share of its face pin (it has
#: no accepted pose to vouch for it: seed 2800 scene 43, a clutter item at the image's edge, 0.55,
#: against a real pin cut by the edge, seed 8600 scene 50, 1.0; real further pins confirmed so
#: scored 0.84-1.0)
SEARCH_REFUSED_MIN_SHARE = 0.8
#: Refusals that doubt a pose, not that a pin is there: the search takes such a pin as found (the
#: circle of a greased face can be ambiguous while the face is plainly a pin's; stop 24)
SEARCH_AS_FOUND = frozenset({"RIM_AMBIGUOUS"})
#: A centred pass whose share of the face called pin lies strictly inside these bounds is in doubt:
#: the same crop re-sampled (the network's furthest-point sampling starting elsewhere) can then say
#: anything (development seeds 8600 / 35000: a true pin 0.09 / 0.63 / 1 / 1 / 1, a member's end
#: 0.56 / 0 / 0.69 / 0.51 / 0), so :data:`DOUBT_PASSES` passes in all decide it, each point taking
#: its majority label (:func:`centred_pass`). Shares outside them were the same in every re-sampling.
DOUBT_SHARES = (0.05, 0.95)
DOUBT_PASSES = 5
_LOCK = threading.Lock()


def default_weights_path() -> Path:
    return Path(str(resources.files("pinpose.segment") / "weights" / DEFAULT_WEIGHTS))


def resolve_weights(weights: str | os.PathLike | None) -> Path:
    p = Path(weights) if weights else Path(os.environ.get("PINPOSE_SEG_WEIGHTS", "") or default_weights_path())
    if not p.exists():
        raise PinposeError(
            "FILE_NOT_FOUND",
            f"{p}: segmentation weights not found"
            + ("" if weights else " (the shipped weights are missing; train with `pinpose train` and pass --weights)"),
        )
    return p


def get_model(weights: str | os.PathLike | None = None) -> tuple[PointNet2Seg, dict]:
    """The model for ``weights`` (default: shipped), loaded once per process and cached.

    A first, throw-away forward pass at the inference size is run on loading: the first pass of a
    process costs about ten times a later one (kernel set-up), and it belongs to loading, not to
    the first scene.
    """
    p = resolve_weights(weights).resolve()
    key = f"{p}:{p.stat().st_mtime_ns}"
    with _LOCK:
        if key not in _CACHE:
            model, meta = load_weights(p)
            model.eval()
            c = 3 + model.config.in_channels
            with torch_threads(default_threads()), torch.inference_mode():
                model(torch.zeros(1, D.N_POINTS, c).uniform_(-1.0, 1.0, generator=torch.Generator().manual_seed(0)))
            _CACHE[key] = (model, meta)
        return _CACHE[key]


def default_threads() -> int:
    """Torch threads for inference: ``PINPOSE_TORCH_THREADS`` or 1 (measured in bench/segment_speed.py:
    on this 2-core machine shared with other work, one thread is the fastest)."""
    try:
        return max(1, int(os.environ.get("PINPOSE_TORCH_THREADS", "1")))
    except ValueError:
        return 1


@contextmanager
def torch_threads(n: int | None):
    """Run with ``n`` intra-op torch threads, restoring the previous count afterwards."""
    if not n:
        yield
        return
    old = torch.get_num_threads()
    if old != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if old != n:
            torch.set_num_threads(old)


def predict_views(model: PointNet2Seg, views: list[D.View], tta: int = 1, shared_geometry: bool = False) -> list[np.ndarray]:
    """Class ids for a list of views (one batch); one label array per view.

    ``tta > 1`` averages the softmax over that many rotations about the view axis (the
    training augmentation), at ``tta`` times the cost. ``shared_geometry``: the views are the
    same points in the same order with different centres (the moved-origin passes), so the
    network samples and groups them once (:class:`~pinpose.segment.model.PointNet2Seg`).
    """
    if not views:
        return []
    normals = model.config.in_channels == 3
    x = torch.from_numpy(np.stack([D.view_input(v, normals) for v in views])).float()
    with torch.inference_mode():
        prob = None
        for k in range(max(1, tta)):
            a = 2 * np.pi * k / max(1, tta)
            r = torch.tensor([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], dtype=torch.float32)
            r = torch.block_diag(r, r) if normals else r  # normals turn with the points
            xin = x @ r.T if k else x
            p = torch.softmax(model(xin, shared_geometry=True) if shared_geometry else model(xin), 1)
            prob = p if prob is None else prob + p
    return [lab for lab in prob.argmax(1).to(torch.uint8).numpy()]


def _unique_labels(index: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Source indices of a view (padding repeats removed) with their predicted labels."""
    u, first = np.unique(index, return_index=True)
    return u, labels[first]


def find_joints(
    points_mm: np.ndarray, labels: np.ndarray, link_mm: float, min_points: int = 6, min_fraction: float = 0.0
) -> list[np.ndarray]:
    """Centres of joints: clusters of pin points (else of plate points), largest first.

    Clusters smaller than ``min_fraction`` of the largest are dropped (stray pin labels of the
    coarse pass: a fine crop there would be read as a pin, since training crops have one).
    """
    for cls in (2, 1):
        pts = points_mm[labels == cls]
        if len(pts) < min_points:
            continue
        comp, sizes = linked_components(pts, link_mm)
        order = np.argsort(-sizes, kind="stable")
        big = max(min_points, min_fraction * sizes.max())
        centres = [pts[comp == c].mean(0) for c in order if sizes[c] >= big]
        kept: list[np.ndarray] = []
        for c in centres:  # one crop per joint: drop centres already covered by a bigger cluster
            if all(np.linalg.norm(c - k) > 0.5 * D.CROP_RADIUS_MM for k in kept):
                kept.append(c)
        if kept:
            return kept
    return []


def off_centre_joints(model, pts, cview, cidx, centres, origins, shift, link_mm, tta=1,
                      stride: int = 1) -> list[np.ndarray]:
    """Joint centres seen by coarse passes whose origin is moved over the scene (see ``segment``'s
    ``origins``), farther than half a crop from ``centres``. ``stride``: these passes see every
    stride-th point of the coarse view (they only propose joints; the fine crops label them)."""
    spread = cover_joint(pts[cidx], [cview.center_mm], origins, 0.0)
    index = cview.index[:: max(1, stride)]
    views = []
    for o in spread:
        c = cview.center_mm + shift * (o - cview.center_mm)
        views.append(D.View(D.normalise(pts[index], c), index, c, cview.voxel_mm))
    new: list[np.ndarray] = []
    for lab in predict_views(model, views, tta=tta, shared_geometry=True):
        idx, lab = _unique_labels(index, lab)
        # pin clusters only (find_joints would fall back to plate clusters)
        for c in find_joints(pts[idx], np.where(lab == 2, 2, 0).astype(np.uint8), link_mm=link_mm,
                             min_fraction=D.MIN_JOINT_FRACTION):
            if all(np.linalg.norm(c - k) > 0.5 * D.CROP_RADIUS_MM for k in list(centres) + new):
                new.append(c)
    return new


def cover_joint(points: np.ndarray, centres: list, k: int, spacing_mm: float) -> list[np.ndarray]:
    """Up to ``k`` more crop centres among ``points``, farthest-first from ``centres``, while the
    farthest point is more than ``spacing_mm`` from every centre."""
    if not len(points) or k <= 0:
        return []
    d = np.min([np.linalg.norm(points - c, axis=1) for c in centres], axis=0)
    out = []
    for _ in range(k):
        i = int(np.argmax(d))
        if d[i] <= spacing_mm:
            break
        out.append(points[i].copy())
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return out


def segment(
    points_mm: np.ndarray,
    weights: str | os.PathLike | None = None,
    seed: int = 0,
    *,
    model: PointNet2Seg | None = None,
    n_points: int = D.N_POINTS,
    fine: bool = True,
    use_radius_mm: float = 0.9 * D.CROP_RADIUS_MM,
    threads: int | None = None,
    max_joints: int = 4,
    tiles: int = 0,
    recentre: int = 1,
    tta: int = 1,
    fine_tta: int = 1,
    min_joint_fraction: float = D.MIN_JOINT_FRACTION,
    origins: int | None = None,
    origin_shift: float = 0.5,
    origin_stride: int = 2,
    refine: bool = True,
    search: bool | None = None,
    voxels: tuple[np.ndarray, np.ndarray] | None = None,
    info: dict | None = None,
) -> np.ndarray:
    """One label per input point (uint8: 0 background, 1 plate, 2 pin), in input order.

    Parameters
    ----------
    points_mm : (N, 3) array, mm, camera frame, finite.
    weights : path to weights (``.safetensors`` or a training ``.pt``); default the shipped ones.
    seed : seeds the point sampling (same seed, same labels).
    model : an already loaded model (overrides ``weights``).
    fine : run the fine pass on a crop around each joint (else coarse labels only).
    max_joints : at most this many fine crops on pins (the biggest pin clusters).
    tiles : at most this many further fine crops, placed farthest-first over the points the
        coarse pass calls plate or pin, so the fine pass also covers the plate far from the pin.
    recentre : re-centre each pin crop on the pin found by its fine pass and run it again,
        up to this many times.
    tta : coarse pass averaged over this many rotations about the view axis.
    fine_tta : the same for each fine crop.
    min_joint_fraction : drop pin clusters smaller than this fraction of the largest.
    origins : (default :data:`DEFAULT_ORIGINS`) this many more coarse passes over the same points with the view's origin moved
        ``origin_shift`` of the way from the scene's mean toward points spread over the scene
        (farthest-first): the network learnt its scenes with joint 0 at the view's centre and can
        miss joints far from it. Those passes only add joint centres (pin clusters farther than
        half a crop from those found already); their fine crops decide the labels. They see
        every ``origin_stride``-th point of the coarse view (2: half the cost, as many joints
        found on the calibration split).
    refine : make the plate labels follow the plate plane that carries the pin and drop stray
        pin clusters (:func:`pinpose.segment.refine.refine_labels`, on the 2 mm pool before
        every input point takes its voxel's label).
    search : (default :data:`DEFAULT_SEARCH`) search the pool for pins by geometry: a pin whose
        face no crop centred on it calls pin gets a fine crop of its own, kept when the network
        calls the face pin there (at most ``SEARCH_MAX_CROPS``), and the local plates of the pins
        the network confirms are the refinement's first planes (:func:`searched_views`).
    threads : torch intra-op threads for this call (default :func:`default_threads`).
    voxels : the scene's 2 mm voxels already made, ``(first point of each, voxel of every point)``
        (:func:`pinpose.strays.filter_cloud` makes them); None: voxelized here.
    info : if a dict, filled with timings (ms), the joint centres found, the 2 mm voxels the
        labels were decided on (``pool_index``: the first point of each voxel; ``pool_inverse``:
        the voxel of every input point) and the search's ``plates`` (what ``refine_labels`` got,
        or would have with ``refine=True``).
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    origins = DEFAULT_ORIGINS if origins is None else int(origins)
    search = DEFAULT_SEARCH if search is None else bool(search)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PinposeError("BAD_ARGUMENT", f"points must be (N, 3), got {pts.shape}")
    if len(pts) == 0:
        raise PinposeError("EMPTY_CLOUD", "no points to segment")
    if not np.isfinite(pts).all():
        raise PinposeError("BAD_ARGUMENT", "points must be finite (drop NaN / inf first)")
    if len(pts) < 16:
        raise PinposeError("TOO_FEW_POINTS", f"{len(pts)} points; at least 16 are needed to segment")
    if model is None:
        model, _ = get_model(weights)
    model.eval()
    rng = np.random.default_rng(seed)
    t = {}
    t0 = time.perf_counter()

    with torch_threads(threads or default_threads()):
        fine_pool, coarse_pool, cvox, inv = D.scene_pools(pts, n_points, return_inverse=True, voxels=voxels)
        pool = pts[fine_pool]  # the scene at FINE_VOXEL_MM: labels are decided here
        cview = D.coarse_view_from_pool(pts, coarse_pool, n_points, rng, cvox)
        t["prepare"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        (clab,) = predict_views(model, [cview], tta=tta)
        t["coarse"] = time.perf_counter() - t1
        cidx, clab = _unique_labels(cview.index, clab)
        link = max(2.5 * cvox, 12.0)
        centres = find_joints(pts[cidx], clab, link_mm=link, min_fraction=min_joint_fraction) if fine else []
        centres = centres[:max_joints]
        if fine and origins > 0:
            t_o = time.perf_counter()
            centres += off_centre_joints(model, pts, cview, cidx, centres, origins, origin_shift, link, tta,
                                         stride=origin_stride)
            centres = centres[:max_joints]
            t["origins"] = time.perf_counter() - t_o
        n_pin_crops = len(centres)
        if tiles > 0 and centres:
            centres = centres + cover_joint(pts[cidx][clab > 0], centres, tiles, 0.8 * use_radius_mm)
        views = []
        t2 = time.perf_counter()
        for c in centres:
            v = D.fine_view(pts, c, n_points, rng, candidates=fine_pool)
            if v is not None:
                views.append(v)
        flabs = predict_views(model, views, tta=fine_tta)
        for _ in range(recentre):
            # re-centre each pin crop on the pin its fine pass found (training crops are centred
            # within a few cm of the end face), and run the fine pass again
            moved = []
            for j, (v, lab) in enumerate(zip(views, flabs)):
                pin = v.index[lab == 2]
                if j < n_pin_crops and len(pin) >= 20:
                    c = pts[np.unique(pin)].mean(0)
                    if np.linalg.norm(c - v.center_mm) > 5.0:
                        nv = D.fine_view(pts, c, n_points, rng, candidates=fine_pool)
                        if nv is not None:
                            views[j] = nv
                            moved.append(j)
            if not moved:
                break
            new = predict_views(model, [views[j] for j in moved], tta=fine_tta)
            for j, lab in zip(moved, new):
                flabs[j] = lab
        t["fine"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        # each pool voxel takes the label of its nearest point in the fine crop whose centre is
        # nearest (within use_radius_mm), else of its nearest coarse point: the coarse query is
        # made only for the voxels outside every crop
        pool_lab = carry_back(pts, pool, views, flabs, cidx, clab, use_radius_mm)
        t["carry_back"] = time.perf_counter() - t3
        plates: list = []
        if search and fine:
            t6 = time.perf_counter()
            look = fine_looker(model, pts, n_points, rng, candidates=fine_pool, tta=fine_tta,
                               doubt_rng=np.random.default_rng([seed, 1]))
            more, plates = searched_views(look, pool, pool_lab, views, seed, SEARCH_MAX_CROPS)
            t["search"] = time.perf_counter() - t6
            if more:
                t3 = time.perf_counter()
                views += [v for v, _ in more]
                flabs += [lab for _, lab in more]
                pool_lab = carry_back(pts, pool, views, flabs, cidx, clab, use_radius_mm)
                t["carry_back"] += time.perf_counter() - t3
        if refine:
            t4 = time.perf_counter()
            pool_lab = refine_labels(pool, pool_lab, seed=seed, plates=plates)
            t["refine"] = time.perf_counter() - t4
        t5 = time.perf_counter()
        out = pool_lab[inv]  # every input point takes its 2 mm voxel's label
        t["carry_back"] += time.perf_counter() - t5
    if info is not None:
        info["timing_ms"] = {k: 1000 * v for k, v in t.items()}
        info["timing_ms"]["total"] = 1000 * (time.perf_counter() - t0)
        info["joints_mm"] = [np.asarray(v.center_mm).tolist() for v in views]
        info["coarse_voxel_mm"] = cvox
        info["pool_index"] = fine_pool  # the 2 mm voxels: the first point of each ...
        info["pool_inverse"] = inv  # ... and the voxel of every input point (its label is the voxel's)
        info["plates"] = plates  # the search's plates (normal, point), tried first by the refinement
    return out


def carry_back(pts: np.ndarray, pool: np.ndarray, views: list, flabs: list, cidx: np.ndarray, clab: np.ndarray,
               use_radius_mm: float) -> np.ndarray:
    """Labels of the pool points: each takes the label of its nearest point in the fine crop whose
    centre is nearest (within ``use_radius_mm``), else of its nearest coarse point (``cidx``,
    ``clab``); the coarse query is made only for the points outside every crop."""
    from scipy.spatial import cKDTree  # noqa: PLC0415

    owner = np.zeros(len(pool), np.intp)
    inside = np.zeros(len(pool), bool)
    if views:
        d2 = np.empty((len(pool), len(views)))
        for j, v in enumerate(views):
            q = pool - v.center_mm
            d2[:, j] = np.einsum("ij,ij->i", q, q)
        owner = d2.argmin(1)
        inside = d2[np.arange(len(pool)), owner] < use_radius_mm**2
    pool_lab = np.empty(len(pool), np.uint8)
    outside = np.flatnonzero(~inside)
    if len(outside):
        _, nn = cKDTree(pts[cidx]).query(pool[outside], k=1)
        pool_lab[outside] = clab[nn]
    for j, (v, lab) in enumerate(zip(views, flabs)):
        m = np.flatnonzero(inside & (owner == j))
        if not len(m):
            continue
        fidx, flab = _unique_labels(v.index, lab)
        _, nn = cKDTree(pts[fidx]).query(pool[m], k=1)
        pool_lab[m] = flab[nn]
    return pool_lab


def searched_views(look, pool: np.ndarray, pool_lab: np.ndarray, views: list, seed: int, k: int) -> tuple[list, list]:
    """Fine crops on joints that the network's passes missed and geometry finds, and the plates
    that geometry finds under the pins the network confirms.

    The pool is searched for pins by geometry alone (:func:`pinpose.robust.find_pins`: accepted
    poses, most confident first, and those refused only for an uncertain pose, ``SEARCH_AS_FOUND``,
    then those refused only for a face that runs out of the image, ``SEARCH_REFUSED``). A pin whose end face the labels so far call pin
    (:func:`face_pin_share` at least ``CONFIRM_MIN_PIN_SHARE``) from a crop centred within
    ``SEARCH_COVERED_MM`` of it is confirmed as it is; any other gets a fine crop centred on its
    face (the view the network knows best), kept when the network, seeing it there, calls the
    face pin (``SEARCH_REFUSED_MIN_SHARE`` of it for a refused pin).

    Parameters
    ----------
    look : ``look(center_mm, normal, radius_mm)``, one fine pass centred on a pin
        (:func:`centred_pass` with the model, the scene and the sampling bound: :func:`fine_looker`).
    pool, pool_lab : the scene's 2 mm pool and its labels so far.
    views : the fine crops made so far (their centres).
    seed : the geometric search's seed.
    k : at most this many new crops.

    Returns
    -------
    (crops, plates): up to ``k`` ``(view, labels)`` pairs, and the local plate plane
    ``(normal, point)`` of every confirmed pin (for :func:`pinpose.segment.refine.refine_labels`).
    """
    opts = make_options(method="robust", seed=seed, ransac_iterations=SEARCH_RANSAC_ITERATIONS)
    tm = Timer()
    bounds = robust.view_bounds(pool)
    try:
        found, _ = robust.find_pins(pool, opts, tm, bounds=bounds, peel=robust.PEEL_REFUSED and PEEL_IN_SEARCH)
    except PinposeError:
        return [], []
    scored = robust.score_pins(found, opts, tm, "whole_cloud", bounds)
    out, plates = [], []
    for j in sorted(range(len(found)), key=lambda j: -(scored[j]["confidence"] or 0.0)):
        r = scored[j]
        found_ok = r["status"] == "ok" or r["reason"] in SEARCH_AS_FOUND
        if not found_ok and r["reason"] not in SEARCH_REFUSED:
            continue
        c, n, rad = r["center_mm"], r["rotation"][:, 2], 0.5 * r["quality"]["diameter_mm"]
        if not np.isfinite(rad):  # no rim circle (a face cut by the image's edge): the face seen
            rad = r["quality"]["end_face_extent_mm"]
        plate = (found[j]["plate_normal"], found[j]["plate_point"])
        share, m = face_pin_share(pool, pool_lab, c, n, rad)
        near = min((np.linalg.norm(np.subtract(v.center_mm, c)) for v in views), default=np.inf)
        if m and share >= CONFIRM_MIN_PIN_SHARE and near <= SEARCH_COVERED_MM:
            plates.append(plate)  # the labels already have it, from a crop centred on it
            continue
        if len(out) >= k:
            continue
        seen = look(c, n, rad)
        need = CONFIRM_MIN_PIN_SHARE if found_ok else SEARCH_REFUSED_MIN_SHARE
        if seen is not None and network_confirms(*seen[2:], min_share=need):
            out.append(seen[:2])
            plates.append(plate)
    return out, plates


def pin_share_at(points_mm: np.ndarray, center_mm, normal, radius_mm: float, weights: str | os.PathLike | None = None,
                 seed: int = 0) -> tuple[float, int]:
    """What the network says of a pin found by geometry alone: one fine pass on a crop centred on
    its end face (the view the network knows best: training crops are centred within a few cm
    of a pin; more when it is in doubt, :func:`centred_pass`), and the share of the crop's points
    on that face that it calls pin.

    Parameters
    ----------
    points_mm : (N, 3) the scene, mm.
    center_mm, normal : the end face's centre and its normal (away from the camera, the tool's
        approach direction).
    radius_mm : the pin's radius; the face's points are those within 0.8 of it of the axis and
        from 3 mm in front of the face to 10 mm behind it (the chamfer and lip).
    weights, seed : the network (default the shipped one) and the crop's sampling seed. The crop
        is voxelized alone at the pool's 2 mm (far cheaper than pooling the whole scene).

    Returns
    -------
    (share, points): the share called pin (0 when the crop holds none of the face) and how many
    face points were judged.
    """
    model, _ = get_model(weights)
    model.eval()
    with torch_threads(default_threads()):
        seen = centred_pass(model, np.asarray(points_mm, dtype=np.float64), center_mm, normal, radius_mm, D.N_POINTS,
                            np.random.default_rng(seed), doubt_rng=np.random.default_rng([seed, 1]))
    return (0.0, 0) if seen is None else seen[2:]


def fine_looker(model, pts: np.ndarray, n_points: int, rng: np.random.Generator,
                candidates: np.ndarray | None = None, tta: int = 1, doubt_rng: np.random.Generator | None = None):
    """:func:`centred_pass` on the scene ``pts`` with this model and sampling, as a function of
    the pin alone: ``look(center_mm, normal, radius_mm)``."""
    return partial(centred_pass, model, pts, n_points=n_points, rng=rng, candidates=candidates, tta=tta,
                   doubt_rng=doubt_rng)


def centred_pass(model, pts: np.ndarray, center_mm, normal, radius_mm: float, n_points: int, rng: np.random.Generator,
                 candidates: np.ndarray | None = None, tta: int = 1, doubt_rng: np.random.Generator | None = None,
                 doubt_passes: int = DOUBT_PASSES):
    """One fine pass on a crop centred on a pin's end face, and what it says of the face.

    When that pass is in doubt (its share strictly inside :data:`DOUBT_SHARES`), ``doubt_passes``
    passes in all (the others on further samplings of the same crop, drawn from ``doubt_rng``, so
    that ``rng``'s later crops are the same whether or not a look was in doubt; default: a generator
    seeded 0) label it: each point takes the label most of the passes that sampled it gave (ties:
    the first pass's), and the share is read from those labels.

    Returns ``(view, labels, share, points)``: the crop (:func:`pinpose.segment.data.fine_view`,
    from ``candidates`` when given), the network's labels of it, and :func:`face_pin_share` of
    them; None when the crop holds too few points.
    """
    c = np.asarray(center_mm, dtype=np.float64)
    view = D.fine_view(pts, c, n_points, rng, candidates=candidates)
    if view is None:
        return None
    (lab,) = predict_views(model, [view], tta=tta)
    idx, ulab = _unique_labels(view.index, lab)
    share, count = face_pin_share(pts[idx], ulab, c, normal, radius_mm)
    lo, hi = DOUBT_SHARES
    if doubt_passes > 1 and lo < share < hi:
        more_rng = doubt_rng if doubt_rng is not None else np.random.default_rng(0)
        more = [D.fine_view(pts, c, n_points, more_rng, candidates=candidates) for _ in range(doubt_passes - 1)]
        more = [v for v in more if v is not None]
        labs = predict_views(model, more, tta=tta)
        ulab = majority_labels(idx, ulab, [_unique_labels(v.index, lb) for v, lb in zip(more, labs)])
        lab = ulab[np.searchsorted(idx, view.index)]
        share, count = face_pin_share(pts[idx], ulab, c, normal, radius_mm)
    return view, lab, share, count


def majority_labels(index: np.ndarray, labels: np.ndarray, others: list[tuple[np.ndarray, np.ndarray]],
                    n_classes: int = 3) -> np.ndarray:
    """Per point of ``index`` (sorted, unique), the label most of the passes that saw it gave.

    ``labels``: the first pass's labels of ``index``; ``others``: ``(index, labels)`` of further
    passes (unique indices each; points outside ``index`` are ignored). Ties go to the first pass.
    """
    votes = np.zeros((len(index), n_classes), dtype=np.int64)
    votes[np.arange(len(index)), labels] += 1
    for oi, ol in others:
        pos = np.searchsorted(index, oi)
        hit = (pos < len(index)) & (index[np.minimum(pos, len(index) - 1)] == oi)
        np.add.at(votes, (pos[hit], ol[hit].astype(np.int64)), 1)
    best = votes.max(1)
    out = np.asarray(labels).copy()
    move = votes[np.arange(len(index)), labels] < best
    out[move] = votes[move].argmax(1)
    return out.astype(np.uint8)


def network_confirms(share: float, points: int, min_share: float = CONFIRM_MIN_PIN_SHARE) -> bool:
    """Whether a centred pass's word on a pin found by geometry (:func:`centred_pass`) confirms it:
    ``min_share`` (:data:`CONFIRM_MIN_PIN_SHARE`; a refused pin's search crop asks
    :data:`SEARCH_REFUSED_MIN_SHARE`) of its end face called pin, over ``CONFIRM_MIN_FACE_POINTS``
    or more."""
    return share >= min_share and points >= CONFIRM_MIN_FACE_POINTS


def face_pin_share(points_mm: np.ndarray, labels: np.ndarray, center_mm, normal, radius_mm: float) -> tuple[float, int]:
    """Share of the points on a pin's end face that ``labels`` call pin, and how many there are.

    The face's points are those within 0.8 ``radius_mm`` of the axis through ``center_mm`` along
    ``normal`` (away from the camera), from 3 mm in front of the face to 10 mm behind it (the
    chamfer and lip). Returns ``(0.0, 0)`` when there are none.
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    q = np.asarray(points_mm, dtype=np.float64) - np.asarray(center_mm, dtype=np.float64)
    along = q @ n
    radial = np.linalg.norm(q - along[:, None] * n, axis=1)
    face = (radial < 0.8 * radius_mm) & (along > -3.0) & (along < 10.0)
    if not face.any():
        return 0.0, 0
    return float(np.mean(labels[face] == 2)), int(face.sum())

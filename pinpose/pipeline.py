"""``pinpose.locate``: the stages strung together, one method at a time.

A method is a function ``(points_mm, options, timer[, labels]) -> list[dict]`` registered with
:func:`register_method`; each returned dict holds ``center_mm``, ``rotation`` and ``quality``
(and optionally ``status``, ``reason``, ``confidence``). Methods that accept ``labels`` get the
whole cloud and the network's labels (0 background, 1 plate, 2 pin; ``None`` without
segmentation), and those that also accept ``voxels`` the 2 mm voxels the labels were decided on
(``(first point of each voxel, voxel of every point)``); the others get the paper's data1, the
points labelled plate or pin.
The CLI, the service and the benchmark all call :func:`locate`.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import centre, confidence, frame, pin, plane, strays
from .errors import NOT_FOUND_CODES, PinposeError
from .io import check_points
from .options import LocateOptions, make_options
from .pose import LocateResult, check_transform, make_pin_pose

MethodFn = Callable[[np.ndarray, LocateOptions, "Timer"], list[dict]]
METHODS: dict[str, MethodFn] = {}


@dataclass(frozen=True)
class SegmentRequest:
    """What a method asks of the network (``segmentation="auto"``).

    ``origins``: its moved-origin passes when ``LocateOptions.segment_origins`` is None (None: the
    segmentation's default, :data:`pinpose.segment.infer.DEFAULT_ORIGINS`); ``refine``: whether
    the labels are refined by the joint's geometry (:mod:`pinpose.segment.refine`).
    """

    origins: int | None = None
    refine: bool = True


#: Per method, what it asks of the network (a method not registered here gets the defaults).
SEGMENT_REQUESTS: dict[str, SegmentRequest] = {}


def register_method(name: str, segment_origins: int | None = None, segment_refine: bool = True) -> Callable[[MethodFn], MethodFn]:
    """Decorator: make ``fn`` available as ``locate(..., method=name)``.

    ``segment_origins``: the network passes with a moved origin this method asks for by default
    (see :func:`pinpose.segment.infer.segment`); None: the segmentation's default.
    ``segment_refine``: the plate labels follow the plate plane that carries the pin
    (:mod:`pinpose.segment.refine`); a method that fits its own plane around each pin and reads
    the labels only as votes may ask for the network's labels as they are.
    """

    def deco(fn: MethodFn) -> MethodFn:
        METHODS[name] = fn
        SEGMENT_REQUESTS[name] = SegmentRequest(None if segment_origins is None else int(segment_origins),
                                                bool(segment_refine))
        return fn

    return deco


class Timer:
    """Wall-clock milliseconds per named stage (repeated stages add up)."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t0) * 1e3


@register_method("paper")
def locate_paper(points: np.ndarray, opts: LocateOptions, timer: Timer) -> list[dict]:
    """The paper's §2.2–2.3: RANSAC plane, normal frame, height band, slabs, densest slab's centroid."""
    if opts.pin_range_mm is None:
        raise PinposeError(
            "BAD_ARGUMENT",
            "the paper method needs the pin range: --pin-range A:B, the end face's height above the plate in mm "
            "(e.g. 25:45 for a pin protruding about 35 mm)",
        )
    a, b = opts.pin_range_mm
    with timer.stage("plane"):
        pl = plane.fit_plane(points, opts.ransac_threshold_mm, opts.ransac_iterations, opts.seed, opts.min_plane_inliers)
    with timer.stage("frame"):
        fr = frame.frame_from_normal(pl.normal)
    with timer.stage("pin"):
        h = pin.height_above_plate(points, pl)
        band = pin.band_mask(h, a, b, exclude=pl.inliers)
        if not band.any():
            raise PinposeError("NO_PIN", f"no points between {a} and {b} mm above the plate; check --pin-range")
        slabs = pin.slice_band(h[band], a, b, opts.slice_thickness_mm)
        k = slabs.best
        slab_pts = points[band][slabs.index == k]
        if len(slab_pts) < opts.min_slab_points:
            raise PinposeError("NO_PIN", f"the densest slab holds {len(slab_pts)} points (need {opts.min_slab_points})")
    with timer.stage("centre"):
        c = centre.slab_centroid(slab_pts)
    quality = {
        **pl.quality(),
        "reference_axis": fr.reference_axis,
        "pin_range_mm": [a, b],
        "band_points": int(band.sum()),
        "slab_edges_mm": slabs.edges_mm.tolist(),
        "slab_counts": slabs.counts.tolist(),
        "slab_index": k,
        "slab_points": int(len(slab_pts)),
        "end_face_points": int(len(slab_pts)),
    }
    return [{"center_mm": c, "rotation": fr.rotation, "quality": quality}]


def load_segmenter(opts: LocateOptions) -> None:
    """Load (once per process) the network ``segment_scene`` will use."""
    try:
        from .segment.infer import get_model
    except ImportError as exc:  # pragma: no cover - only without the segmentation package
        raise PinposeError("NOT_AVAILABLE", f"segmentation is not available in this install ({exc})") from None
    get_model(opts.weights)


def segment_scene(points: np.ndarray, opts: LocateOptions, info: dict | None = None,
                  voxels: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Labels (0 background, 1 plate, 2 pin) of every point, by the shipped network or ``opts.weights``
    (``info``, ``voxels``: see :func:`pinpose.segment.segment_points`)."""
    try:
        from .segment import segment_points
    except ImportError as exc:  # pragma: no cover - only without the segmentation package
        raise PinposeError("NOT_AVAILABLE", f"segmentation is not available in this install ({exc})") from None
    req = SEGMENT_REQUESTS.get(opts.method, SegmentRequest())
    origins = opts.segment_origins if opts.segment_origins is not None else req.origins
    return segment_points(points, weights=opts.weights, seed=opts.seed, origins=origins, refine=req.refine,
                          search=opts.segment_search, info=info, voxels=voxels,
                          strays="auto" if opts.strays == "retry" else opts.strays)  # retry's first try is auto


def locate(points_mm: np.ndarray, base_from_camera: Optional[np.ndarray] = None, **options) -> LocateResult:
    """Pose of each pin end face in a point cloud.

    Parameters
    ----------
    points_mm : ndarray, shape (N, 3)
        The cloud in mm, camera frame (OpenCV: +X right, +Y down, +Z forward). Non-finite rows are dropped.
    base_from_camera : ndarray, shape (4, 4), optional
        Camera → robot base transform (mm); adds the base-frame pose to each pin.
    **options
        Fields of :class:`pinpose.options.LocateOptions` (``method``, ``segmentation``,
        ``pin_range_mm``, ``slice_thickness_mm``, ``ransac_threshold_mm``, ``ransac_iterations``, ``seed``…).

    Returns
    -------
    LocateResult

    Raises
    ------
    PinposeError
        With a stable ``code``: ``BAD_ARGUMENT``, ``TOO_FEW_POINTS``, ``DEGENERATE_CLOUD``,
        ``NO_PLANE``, ``NO_PIN``, ...
    """
    opts = options.pop("options", None) or make_options(**options)
    if opts.method not in METHODS:
        _load_optional_methods()
    if opts.method not in METHODS:
        raise PinposeError("BAD_ARGUMENT", f"unknown method {opts.method!r}; known: {', '.join(sorted(METHODS))}")
    t_base = check_transform(base_from_camera, "base_from_camera") if base_from_camera is not None else None
    timer = Timer()
    t0 = time.perf_counter()
    pts = check_points(points_mm)
    with timer.stage("strays"):  # a camera's stray returns, dropped where the scan holds them
        flt = strays.filter_cloud(pts, opts.strays, opts.seed)
    why = f"over this scan's gate of {100 * flt.gate:.2f} %" if flt.share > flt.gate else "strays='on'"
    try:
        res, err = _locate_filtered(pts, flt, opts, t_base, timer, t0, why), None
    except PinposeError as exc:
        if exc.code not in NOT_FOUND_CODES:
            raise
        res, err = None, exc
    if opts.strays == "retry" and not flt.dropped and (res is None or not _accepts(res)):
        second = _second_try(pts, opts, t_base, t0, flt.grid)
        if second is not None:
            return second
    if err is not None:
        raise err
    return res


def _accepts(result: LocateResult) -> bool:
    """Whether ``result`` holds a pose the cell may use (a pin with status ``ok``)."""
    return any(p.status == "ok" for p in result.pins)


def _second_try(pts: np.ndarray, opts: LocateOptions, t_base, t0: float, grid=None) -> Optional[LocateResult]:
    """The scan once more with its lone points dropped (``strays="on"``), for a scan that kept them
    (``strays="retry"``, share under its gate) and gave no accepted pin; the answer when it accepts
    one (``stray_retry`` true), else None. Stop 31: stray returns under the gate still blind the
    network on some scans, and dropping lone points always cost correct poses elsewhere
    (docs/model-card.md); tried only where the first answer had nothing to lose."""
    timer = Timer()
    timer.ms["first_try"] = (time.perf_counter() - t0) * 1e3
    with timer.stage("strays"):
        flt = strays.filter_cloud(pts, "on", opts.seed, grid=grid)  # the first try's voxels: the same scan
    if not flt.dropped:
        return None
    why = (f"under this scan's gate of {100 * flt.gate:.2f} %, dropped on a second try: "
           "nothing was accepted with them kept")
    try:
        res = _locate_filtered(pts, flt, opts.model_copy(update={"strays": "on"}), t_base, timer, t0, why)
    except PinposeError as exc:
        if exc.code in NOT_FOUND_CODES:
            return None
        raise
    if not _accepts(res):
        return None
    res.stray_retry = True  # its share and gate are the first try's: the same points, the same seed
    return res


def _locate_filtered(pts: np.ndarray, flt: "strays.Filtered", opts: LocateOptions, t_base, timer: Timer,
                     t0: float, why: str) -> LocateResult:
    """Every stage after the strays stage, on ``pts`` less what ``flt`` drops (``why``: the warning's words)."""
    n_in = len(pts)
    labels, seg_info, warnings = None, {}, []
    if flt.dropped:
        pts = pts[flt.keep]
        warnings.append(f"stray returns: about {100 * flt.share:.2f} % of the points float alone off the "
                        f"surfaces ({why}); {n_in - len(pts)} dropped (is the camera's outlier filter off?)")
    n_strays = n_in - len(pts)  # before the paper's data1 cut below (its background is not stray)
    if opts.segmentation == "auto":
        with timer.stage("model"):  # loading and the first pass: once per process and weights file
            load_segmenter(opts)
        with timer.stage("segment"):
            labels = segment_scene(pts, opts, seg_info, voxels=(flt.voxels, flt.inverse))
    fn = METHODS[opts.method]
    takes_labels = _takes(fn, "labels")
    if labels is not None and (labels > 0).sum() < 3 and not takes_labels:
        raise PinposeError("NO_SEGMENT", "the network found no pin or lug plate in the cloud")
    if takes_labels:  # the whole cloud and the network's labels (None without segmentation)
        kw = {}
        if _takes(fn, "voxels") and "pool_inverse" in seg_info:  # the voxels the labels were decided on
            kw["voxels"] = (seg_info["pool_index"], seg_info["pool_inverse"])
        found = fn(pts, opts, timer, labels=labels, **kw)
    else:  # the paper's data1: the points labelled pin or lug plate
        if labels is not None:
            with timer.stage("region"):
                pts = pts[labels > 0]
        found = fn(pts, opts, timer)
    with timer.stage("pose"):
        pins = [make_pin_pose(f["center_mm"], f["rotation"], f["quality"], i, t_base) for i, f in enumerate(found)]
        for p, f in zip(pins, found):
            p.status = f.get("status", "ok")
            p.reason = f.get("reason")
            p.confidence = f.get("confidence")
            if p.reason and f.get("quality"):
                p.reason_detail = confidence.why(f["quality"], opts.min_pin_diameter_mm, opts.max_pin_diameter_mm) or None
    timer.ms["total"] = (time.perf_counter() - t0) * 1e3
    return LocateResult(method=opts.method, pins=pins, timing_ms=timer.ms, n_points=n_in, warnings=warnings,
                        stray_share=round(flt.share, 5), stray_points=n_strays,
                        stray_share_max=round(flt.gate, 5))


def _takes(fn: MethodFn, name: str) -> bool:
    """Whether the method ``fn`` has a parameter ``name`` (``labels``, ``voxels``)."""
    import inspect

    return name in inspect.signature(fn).parameters



def _load_optional_methods() -> None:
    """Import modules that register further methods (robust, baselines) when present."""
    import importlib
    import importlib.util

    for name in ("pinpose.robust", "pinpose.baselines"):
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name)

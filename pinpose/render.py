"""Pictures an operator can check at a glance (matplotlib, headless: the Agg backend, files only).

* :func:`render_locate` — the scene from the camera's viewpoint, coloured by segment (plate,
  pin band by slab, background), each pin's plate outline, the densest slab or the fitted pin
  circle, the end-face centre,
  the X'Y'Z' axes and the numbers; the stray returns the pipeline dropped, as such
  (:func:`dropped_strays`); a zoom panel beside it for each pin that is small in the view
  (:func:`zoom_windows`).
* :func:`render_slices` — points per slab (the paper's Eq. 14 histogram), the chosen slab marked.
* :func:`render_cloud` — any cloud, coloured by labels when given, with truth markers
  (``pinpose view``).

Everything is derived from the cloud and the :class:`~pinpose.pose.LocateResult` (or its JSON
dict): the plate is the dense layer of points perpendicular to the pin's normal, the band and
slabs are cut with the result's own ``pin_range_mm`` and ``slab_edges_mm``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from .errors import PinposeError
from .pin import grid_components

MAX_DRAWN_POINTS = 80_000
#: :func:`render_locate`: a pin whose face (twice its band's 95th-percentile radius, as the axes
#: are sized) spans less than this share of the view gets a zoom panel beside it (pins whose panels would overlap share one), at most
#: ``MAX_ZOOMS`` panels, the first pins of the result first; each draws up to ``MAX_ZOOM_POINTS``.
ZOOM_BELOW = 0.15
MAX_ZOOMS = 3
MAX_ZOOM_POINTS = 60_000
SEGMENT_COLOURS = {0: "#b0b0b0", 1: "#4c72b0", 2: "#dd8452"}
SEGMENT_NAMES = {0: "background", 1: "lug plate", 2: "pin"}
AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # X' red, Y' green, Z' blue


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _as_dict(result: Any) -> dict:
    if result is None:
        return {}
    if hasattr(result, "model_dump"):
        return result.model_dump()
    return dict(result)


def parse_intrinsics(text: str | Sequence[float] | None) -> Optional[tuple[float, float, float, float]]:
    """``"fx,fy,cx,cy"`` (pixels) → four floats, or ``None``; ``BAD_ARGUMENT`` when malformed."""
    if text is None:
        return None
    if isinstance(text, str):
        try:
            vals = [float(t) for t in text.split(",")]
        except ValueError:
            vals = []
    else:
        vals = [float(v) for v in text]
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise PinposeError("BAD_ARGUMENT", f"intrinsics are fx,fy,cx,cy in pixels with fx, fy > 0; got {text!r}")
    return tuple(vals)  # type: ignore[return-value]


class _Camera:
    """Pinhole projection: pixels with intrinsics, else normalised image coordinates (x/z, y/z)."""

    def __init__(self, intrinsics=None):
        self.k = parse_intrinsics(intrinsics) if intrinsics is not None else None

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(pts, dtype=float))
        z = np.where(np.abs(pts[:, 2]) < 1e-9, 1e-9, pts[:, 2])
        u, v = pts[:, 0] / z, pts[:, 1] / z
        if self.k is not None:
            fx, fy, cx, cy = self.k
            u, v = fx * u + cx, fy * v + cy
        return np.column_stack([u, v])

    @property
    def unit(self) -> str:
        return "pixels" if self.k is not None else "x/z, y/z"


def _subsample(n: int, limit: int = MAX_DRAWN_POINTS, seed: int = 0) -> np.ndarray:
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, limit, replace=False))


def segment_points(points: np.ndarray, pin: dict, plate_tol_mm: float = 1.5) -> dict:
    """Split a cloud with one located pin into plate / band / slab parts.

    Returns ``{"height": (N,), "plate": bool (N,), "band": bool (N,), "slab": int (N,) (-1 outside),
    "plate_offset_mm": float}``. Heights are above the plate, positive toward the camera. The band is
    the points between the pin range's ends; for a pin without slabs (robust) only those near its
    axis (:func:`_band_reach_mm`: a member at the pin's height is not the pin).
    """
    n = np.asarray(pin["normal"], dtype=float)
    c = np.asarray(pin["center_mm"], dtype=float)
    d = (points - c) @ n  # positive away from the camera; the plate sits near +protrusion
    q = pin.get("quality", {}) or {}
    lo, hi = q.get("pin_range_mm") or (0.0, 0.0)
    # the plate is the densest layer behind the end face (the mode of d over d > 0), looked for near
    # the height the method measured when it reports one: a larger flat behind the face (a member,
    # another plate) can hold more points than the pin's own plate
    expected = q.get("end_face_height_mm")
    edges_mm, best = q.get("slab_edges_mm"), q.get("slab_index")
    if expected is None and edges_mm and best is not None:
        expected = 0.5 * (edges_mm[best] + edges_mm[best + 1])  # the paper's centre: the densest slab's middle
    lo_d, hi_d = (0.0, max(float(hi) + 10.0, 1.0)) if expected is None else (max(0.0, expected - 4.0), expected + 4.0)
    behind = d[(d > max(0.5, lo_d)) & (d < hi_d)]
    if len(behind):
        span = hi_d - lo_d
        hist, edges = np.histogram(behind, bins=max(8, int(span / 0.5)), range=(lo_d, hi_d))
        k = int(np.argmax(hist))
        sel = behind[(behind >= edges[k] - 1.0) & (behind <= edges[k + 1] + 1.0)]
        offset = float(np.median(sel)) if len(sel) else float(edges[k])
    else:
        offset = 0.0
    height = offset - d
    plate = np.abs(height) <= plate_tol_mm
    band = (height > lo) & (height < hi) & ~plate if hi > lo else np.zeros(len(points), bool)
    reach = _band_reach_mm(q) if not edges_mm else None
    if reach is not None:  # robust: the pin is a cylinder about its axis, not every point at its
        # height (a member or a plate edge at that height is not the pin); the paper's band is what its
        # slabs counted, drawn as such
        radial = np.linalg.norm((points - c) - np.outer(d, n), axis=1)
        band &= radial <= reach
    slab = np.full(len(points), -1)
    if edges_mm:
        e = np.asarray(edges_mm, dtype=float)
        idx = np.clip(np.searchsorted(e, height, side="right") - 1, 0, len(e) - 2)
        slab[band] = idx[band]
    return {"height": height, "plate": plate, "band": band, "slab": slab, "plate_offset_mm": offset}


def _band_reach_mm(quality: dict) -> float | None:
    """How far from a robust pin's axis its band is drawn, mm: 0.6 of the fitted diameter + 2 mm (a
    mushroomed lip spreads past the fitted rim); with no rim circle (``diameter_mm`` NaN: a face cut
    by the image's edge, a refused candidate) 1.2 of how far its face's points reach
    (``end_face_extent_mm``) + 2 mm; None when neither is known (every point at the pin's heights)."""
    for key, share in (("diameter_mm", 0.6), ("end_face_extent_mm", 1.2)):
        v = quality.get(key)
        if v is not None and np.isfinite(v) and v > 0:
            return share * float(v) + 2.0
    return None


def own_plate(points: np.ndarray, plate: np.ndarray, pin: dict, others: Sequence[dict] = (),
              cell_mm: float = 8.0) -> np.ndarray:
    """The part of a pin's plate layer ``plate`` (bool, N) that is this pin's own plate.

    Points nearer another located pin's centre belong to that pin (two joints along one member
    have coplanar plates); of the rest, the connected patch (``cell_mm`` grid in the plate plane,
    thin strips dropped) holding most plate points around the pin is kept, so a coplanar face
    elsewhere in the scene, or a coplanar edge touching the plate, is not outlined.
    """
    idx = np.flatnonzero(plate)
    if len(idx) < 10:
        return plate
    c = np.asarray(pin["center_mm"], dtype=float)
    p = points[idx]
    d2 = ((p - c) ** 2).sum(axis=1)
    for o in others:
        keep = d2 <= ((p - np.asarray(o["center_mm"], dtype=float)) ** 2).sum(axis=1)
        idx, p, d2 = idx[keep], p[keep], d2[keep]
    if len(idx) < 10:
        return np.zeros(len(points), bool)
    R = np.asarray(pin["rotation"], dtype=float)
    comp, n = grid_components((p - c) @ R[:, :2], cell_mm, diagonal=False, close=True, thin=True)
    # the patch with most of the plate points around the pin (its bore is a hole in it; the single
    # nearest point may be a stray one at the plate's height, a washer's or a flying pixel)
    diameter = float((pin.get("quality") or {}).get("diameter_mm") or 0.0)
    reach = max(60.0, diameter if np.isfinite(diameter) else 0.0)
    around = comp[(d2 <= reach * reach) & (comp > 0)]
    if len(around):
        idx = idx[comp == np.bincount(around).argmax()]
    elif n > 0:
        idx = idx[comp == comp[int(np.argmin(np.where(comp > 0, d2, np.inf)))]]
    out = np.zeros(len(points), bool)
    out[idx] = True
    return out


def _plate_outline(points: np.ndarray, plate: np.ndarray, pin: dict, offset: float) -> Optional[np.ndarray]:
    """3-D polygon (closed) of the plate's convex hull in the fitted plane."""
    from scipy.spatial import ConvexHull, QhullError

    if plate.sum() < 10:
        return None
    R = np.asarray(pin["rotation"], dtype=float)
    c = np.asarray(pin["center_mm"], dtype=float)
    local = (points[plate] - c) @ R  # columns X', Y', Z'
    xy = local[:, :2]
    try:
        hull = ConvexHull(xy)
    except (QhullError, ValueError):
        return None
    ring = xy[np.r_[hull.vertices, hull.vertices[0]]]
    ring3 = np.column_stack([ring, np.full(len(ring), offset)])
    return c + ring3 @ R.T


def _numbers(result: dict, pin: dict) -> str:
    e = pin["euler_deg"]
    cx, cy, cz = pin["center_mm"]
    lines = [
        f"pin {pin.get('id', 0)} ({result.get('method', '?')}, {pin.get('status', 'ok')}"
        + (f": {pin['reason']}" if pin.get("reason") else "")
        + (f", {pin['reason_detail']})" if pin.get("reason_detail") else ")"),
        f"centre  X {cx:9.2f}  Y {cy:9.2f}  Z {cz:9.2f} mm",
        f"roll {e['roll']:8.2f}  pitch {e['pitch']:8.2f}  yaw {e['yaw']:8.2f} deg",
    ]
    base = pin.get("base")
    if base:
        p = base.get("pose_mm_deg") or [*base["center_mm"], base["euler_deg"]["roll"], base["euler_deg"]["pitch"],
                                        base["euler_deg"]["yaw"]]
        lines.append("base  " + ", ".join(f"{v:.2f}" for v in p) + "  (X,Y,Z mm, Rx,Ry,Rz deg)")
    q = pin.get("quality", {}) or {}
    bits = []
    if "plane_rmse_mm" in q:
        bits.append(f"plane RMSE {q['plane_rmse_mm']:.3f} mm, {q.get('plane_inliers', '?')} inliers")
    if "slab_points" in q:
        bits.append(f"end-face slab {q['slab_points']} pts")
    if pin.get("confidence") is not None:
        bits.append(f"confidence {pin['confidence']:.2f}")
    if bits:
        lines.append("; ".join(bits))
    return "\n".join(lines)


def _axes_length(points: np.ndarray, pin: dict, band: np.ndarray) -> float:
    c = np.asarray(pin["center_mm"], dtype=float)
    if band.any():
        r = np.linalg.norm(np.cross(points[band] - c, np.asarray(pin["normal"], dtype=float)), axis=1)
        return float(np.clip(np.percentile(r, 95) * 2.2, 25.0, 150.0))  # past the rim, labels clear of it
    return 40.0


def _rim_circle(pin: dict, n: int = 120) -> Optional[np.ndarray]:
    """3-D points of the pin's fitted circle (``quality.diameter_mm``) around its centre, in the
    plane of X' and Y'; ``None`` when the method reports no diameter (``paper``)."""
    q = pin.get("quality", {}) or {}
    dia = q.get("diameter_mm")
    if dia is None or not np.isfinite(dia) or dia <= 0:
        return None
    R = np.asarray(pin["rotation"], dtype=float)
    t = np.linspace(0, 2 * np.pi, n)
    ring = 0.5 * dia * (np.outer(np.cos(t), R[:, 0]) + np.outer(np.sin(t), R[:, 1]))
    return np.asarray(pin["center_mm"], dtype=float) + ring


def _draw_axes(ax, cam: _Camera, pin: dict, length: float) -> None:
    from matplotlib import patheffects  # noqa: PLC0415

    c = np.asarray(pin["center_mm"], dtype=float)
    R = np.asarray(pin["rotation"], dtype=float)
    o = cam(c)[0]
    tips = [cam(c - R[:, k] * length if k == 2 else c + R[:, k] * length)[0] for k in range(3)]
    in_plane = max(float(np.linalg.norm(tips[0] - o)), float(np.linalg.norm(tips[1] - o)), 1e-9)
    for k, (name, colour) in enumerate(zip(("X'", "Y'", "Z'"), AXIS_COLOURS)):
        tip = tips[k]
        # Z' points away from the camera (into the plate); draw it reversed, toward the viewer,
        # so it does not vanish behind the centre, and say so.
        ax.annotate("", xy=tip, xytext=o, arrowprops=dict(arrowstyle="-|>", color=colour, lw=2.2), zorder=6)
        label = f" {name}" + (" (−)" if k == 2 else "")
        style = dict(color=colour, fontsize=10, fontweight="bold", zorder=7, annotation_clip=True,
                     path_effects=[patheffects.withStroke(linewidth=3, foreground="white")])  # readable on any colour
        if k == 2 and np.linalg.norm(tip - o) < 0.35 * in_plane:
            # seen almost end-on, Z' (−) ends on the centre marker: its label goes beside it
            ax.annotate(label, xy=o, xytext=(14, 14), textcoords="offset points", **style)
        else:
            ax.annotate(label, xy=tip, **style)


def render_locate(points: np.ndarray, result: Any, path: str | Path, labels: Optional[np.ndarray] = None,
                  intrinsics=None, title: Optional[str] = None, dpi: int = 120,
                  truth: Optional[dict] = None, dropped: Optional[np.ndarray] = None) -> Path:
    """Draw a located scene from the camera's viewpoint and write a PNG.

    Parameters
    ----------
    points : (N, 3) array
        The cloud that was located (mm, camera frame).
    result : LocateResult or its ``model_dump()`` dict
    path : output ``.png``
    labels : (N,) array, optional
        Segment labels (0 background, 1 plate, 2 pin) to colour by instead of the geometric split.
    intrinsics : "fx,fy,cx,cy" or 4 floats, optional
        Draw in pixels; otherwise in normalised image coordinates.
    truth : dict, optional
        A truth.json (``{"pins": [{"center_mm", "normal"}, ...]}``): drawn in magenta.
    dropped : bool array over the finite points, optional
        The points the located result did not use: the stray returns the ``strays`` stage dropped
        (:func:`dropped_strays`). Drawn as such, and left out of the plate and pin colouring (one
        floating above the plate would otherwise take the pin's colour).
    """
    plt = _plt()
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    res = _as_dict(result)
    cam = _Camera(intrinsics)
    strays_uv = None
    if dropped is not None and np.any(dropped):
        dropped = np.asarray(dropped, bool).reshape(-1)
        if len(dropped) != len(pts):
            raise PinposeError("BAD_ARGUMENT", f"dropped: {len(dropped)} flags for {len(pts)} finite points")
        if labels is not None and len(labels) == len(pts):
            labels = np.asarray(labels).reshape(-1)[~dropped]
        strays_uv = cam(pts[dropped][_subsample(int(dropped.sum()), 20000)])
        pts = pts[~dropped]
    pins = res.get("pins") or []
    uv_all = cam(pts)
    parts = [segment_points(pts, p) for p in pins]
    shapes = [pin_shapes(pts, pin, part, [o for o in pins if o is not pin]) for pin, part in zip(pins, parts)]
    windows = zoom_windows(uv_all, cam, pins, [sh["axes_mm"] for sh in shapes])
    if windows:
        fig = plt.figure(figsize=(14.5, 7.5))
        grid = fig.add_gridspec(len(windows), 2, width_ratios=(3.0, 1.15))
        ax = fig.add_subplot(grid[:, 0])
        zooms = [fig.add_subplot(grid[k, 1]) for k in range(len(windows))]
    else:
        fig, ax = plt.subplots(figsize=(10, 7.5))
        zooms = []
    view = dict(cam=cam, pts=pts, uv_all=uv_all, labels=labels, pins=pins, parts=parts, shapes=shapes,
                strays_uv=strays_uv,
                n_dropped=int(np.count_nonzero(dropped)) if strays_uv is not None else 0, truth=truth)
    _draw_view(ax, keep=_subsample(len(pts)), main=True, **view)
    for k, (zax, (lo, hi, members)) in enumerate(zip(zooms, windows)):
        inside = np.flatnonzero(((uv_all >= lo) & (uv_all <= hi)).all(axis=1))
        _draw_view(zax, keep=inside[_subsample(len(inside), MAX_ZOOM_POINTS, seed=k + 1)], **view)
        zax.set_xlim(lo[0], hi[0])
        zax.set_ylim(hi[1], lo[1])  # image rows go down
        zax.set_aspect("equal")
        zax.tick_params(labelsize=7)
        names = ", ".join(f"pin {pins[i].get('id', i)}" for i in members)
        zax.set_title(f"{names} (zoom ×{_zoom_factor(uv_all, lo, hi):.0f})", fontsize=9)
        box = ax.indicate_inset((lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]), inset_ax=zax, edgecolor="0.25", lw=1.0)
        (box[0] if isinstance(box, tuple) else box).set_clip_on(True)  # a window past the view's edge: cut there
    if pins:
        text = "\n\n".join(_numbers(res, p) for p in pins)
        # below the picture, not on it: a pin in the image's corner (one refused for running out of
        # the frame) stays visible
        # anchored under the x axis's label (not at a fixed axes fraction, which a wide or tall picture
        # put over the label)
        ax.annotate(text, xy=(0.0, 0.0), xycoords=(ax.transAxes, ax.xaxis.label), xytext=(0, -8),
                    textcoords="offset points", va="top", ha="left", family="monospace", fontsize=8.5,
                    bbox=dict(boxstyle="round", fc="white", ec="0.6", alpha=0.9), zorder=10, annotation_clip=False)
    else:
        ax.text(0.5, 0.5, "no pin located", transform=ax.transAxes, ha="center", fontsize=14, color="red")
    ax.set_aspect("equal")
    ax.invert_yaxis()  # image rows go down (OpenCV +Y)
    ax.set_xlabel(f"image u ({cam.unit})")
    ax.set_ylabel(f"image v ({cam.unit})")
    ax.set_title(title or "pinpose locate — camera view")
    _legend(ax, host=zooms[0] if zooms else None)
    return _save(fig, plt, path, dpi)


def pin_shapes(points: np.ndarray, pin: dict, part: dict, others: Sequence[dict] = ()) -> dict:
    """What :func:`render_locate` draws of one pin, computed once for the view and its zoom panels:
    the plate outline (``ring``, 3-D points or None: :func:`own_plate` without ``others``' parts),
    the fitted rim circle (``circle``, :func:`_rim_circle`) and the frame's axes length
    (``axes_mm``, :func:`_axes_length`); ``part`` is the pin's :func:`segment_points`."""
    return {"ring": _plate_outline(points, own_plate(points, part["plate"], pin, others), pin, part["plate_offset_mm"]),
            "circle": _rim_circle(pin), "axes_mm": _axes_length(points, pin, part["band"])}


def zoom_windows(uv: np.ndarray, cam: _Camera, pins: Sequence[dict],
                 axes_mm: Sequence[float]) -> list[tuple[np.ndarray, np.ndarray, list[int]]]:
    """The zoom panels of a located scene: a square window around each pin that is small in the view.

    Parameters
    ----------
    uv : (N, 2) ndarray
        The points' projections (the view).
    cam : _Camera
        The projection.
    pins : sequence of dict
        The result's pins (``center_mm``).
    axes_mm : sequence of float
        Each pin's frame axes length (:func:`_axes_length`: 2.2 times its face's radius, 25-150 mm).

    Returns
    -------
    list of (lo, hi, members)
        Each window's lower and upper corners in the view's units and the indices of the pins in
        it; empty when every pin's face spans ``ZOOM_BELOW`` of the view or more (or the view is
        empty). A window reaches 1.35 axes lengths from its pin's centre; windows that overlap
        become one (their union, made square).
    """
    if not len(pins) or len(uv) < 2:
        return []
    span = float(np.ptp(np.percentile(uv, [1, 99], axis=0), axis=0).max())
    boxes = []
    for i, (pin, length) in enumerate(zip(pins, axes_mm)):
        c = np.asarray(pin["center_mm"], dtype=float)
        if not np.isfinite(c).all() or c[2] <= 0:
            continue
        o = cam(c)[0]
        axes = float(np.linalg.norm(cam(c + np.array([length, 0.0, 0.0]))[0] - o))  # the axes, projected
        if 0 < 2 * axes / 2.2 < ZOOM_BELOW * span:  # the face's diameter in the view
            boxes.append((o - 1.35 * axes, o + 1.35 * axes, [i]))
    while (pair := _overlapping(boxes)) is not None:
        a, b = pair
        (lo_a, hi_a, m_a), (lo_b, hi_b, m_b) = boxes[a], boxes.pop(b)
        lo, hi = np.minimum(lo_a, lo_b), np.maximum(hi_a, hi_b)
        mid, half = (lo + hi) / 2, float((hi - lo).max()) / 2
        boxes[a] = (mid - half, mid + half, sorted(m_a + m_b))
    boxes.sort(key=lambda w: w[2][0])
    return boxes[:MAX_ZOOMS]


def _overlapping(boxes: Sequence[tuple]) -> tuple[int, int] | None:
    """The first pair ``(a, b)``, ``a < b``, of boxes ``(lo, hi, ...)`` that overlap, or None."""
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            if (boxes[a][0] <= boxes[b][1]).all() and (boxes[b][0] <= boxes[a][1]).all():
                return a, b
    return None


def _zoom_factor(uv: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """How many times a zoom window magnifies the view (the view's width over the window's)."""
    return float(np.ptp(np.percentile(uv, [1, 99], axis=0)[:, 0])) / max(float(hi[0] - lo[0]), 1e-12)


def _draw_view(ax, cam: _Camera, pts: np.ndarray, uv_all: np.ndarray, keep: np.ndarray, labels, pins: list,
               parts: list, shapes: list, strays_uv, n_dropped: int, truth: Optional[dict], main: bool = False) -> None:
    """Draw the located scene on ``ax``: the points ``keep`` (indices into ``pts``, ``uv_all`` their
    projections) by segment, each pin's band, end face, plate outline, circle, centre and axes
    (``parts``: each pin's :func:`segment_points`, ``shapes`` its :func:`pin_shapes`), the dropped
    stray returns and the truth (:func:`render_locate` and each of its zoom panels). ``main``: the
    whole view, which keeps the scene's extent; a truth pin outside it is marked at its edge."""
    plt = _plt()
    uv = uv_all[keep]
    if labels is not None:
        _scatter_labels(ax, uv, labels, keep, len(pts), counts=False)
    else:
        plate = np.zeros(len(pts), bool)
        band = np.zeros(len(pts), bool)
        for s in parts:
            plate |= s["plate"]
            band |= s["band"]
        other = ~(plate | band)
        ax.scatter(uv[other[keep], 0], uv[other[keep], 1], s=0.8, c=SEGMENT_COLOURS[0], lw=0, label="other", rasterized=True)
        ax.scatter(uv[plate[keep], 0], uv[plate[keep], 1], s=0.8, c=SEGMENT_COLOURS[1], lw=0, label="lug plate (fitted plane)",
                   rasterized=True)
    cmap = plt.get_cmap("viridis")
    for pin, s, shape in zip(pins, parts, shapes):
        q = pin.get("quality", {}) or {}
        n_slabs = max(1, len(q.get("slab_edges_mm") or [0, 0]) - 1)
        best = q.get("slab_index")
        if labels is None:
            m = s["band"][keep] & (s["slab"][keep] != best)
            if m.any() and q.get("slab_edges_mm"):
                ax.scatter(uv[m, 0], uv[m, 1], s=1.5, c=s["slab"][keep][m], cmap=cmap, vmin=0, vmax=max(1, n_slabs - 1),
                           lw=0, label="pin band, by slab", rasterized=True)
            elif m.any():  # no slabs (robust): the band between the pin range's ends, one colour
                ax.scatter(uv[m, 0], uv[m, 1], s=1.5, color=cmap(0.15), lw=0, label="pin (within its pin range)",
                           rasterized=True)
        if best is not None:
            m = s["band"] & (s["slab"] == best)
            if m.any():
                suv = cam(pts[m][_subsample(int(m.sum()), 20000)])
                ax.scatter(suv[:, 0], suv[:, 1], s=3.0, c="#e31a1c", lw=0, label="densest slab (end face)", zorder=4,
                           rasterized=True)
        if shape["ring"] is not None:
            r = cam(shape["ring"])
            ax.plot(r[:, 0], r[:, 1], "-", color="#08306b", lw=1.6, label="plate outline", zorder=5)
        if shape["circle"] is not None:
            r = cam(shape["circle"])
            ax.plot(r[:, 0], r[:, 1], "--", color="#e31a1c", lw=1.4, label="fitted pin circle", zorder=6)
        o = cam(np.asarray(pin["center_mm"]))[0]
        if pin.get("status", "ok") == "ok":
            ax.plot(*o, marker="+", ms=22, mew=2.5, color="black", zorder=8)
            ax.plot(*o, marker="o", ms=7, mfc="yellow", mec="black", zorder=9, label="end-face centre")
            _draw_axes(ax, cam, pin, shape["axes_mm"])
        else:  # no pose to act on: where it was found, and why not (the numbers below)
            ax.plot(*o, marker="X", ms=11, mfc="white", mec="#e31a1c", mew=1.8, zorder=9,
                    label="rejected pin (no pose)")
    if strays_uv is not None:
        ax.scatter(strays_uv[:, 0], strays_uv[:, 1], s=1.2, c="#17becf", lw=0, zorder=0.5,
                   label=f"stray return, dropped ({n_dropped})", rasterized=True)
    limits = (ax.get_xlim(), ax.get_ylim()) if main else None
    _draw_truth(ax, cam, truth, limits)


def dropped_strays(points: np.ndarray, result: Any) -> Optional[np.ndarray]:
    """The points of ``points`` that the ``strays`` stage dropped before ``result`` was located.

    Parameters
    ----------
    points : (N, 3) array, mm: the cloud handed to ``locate`` (its non-finite rows are skipped,
        as ``locate`` skips them).
    result : its LocateResult or ``model_dump()`` dict.

    Returns
    -------
    (M,) bool over the finite points, or None when nothing was dropped. Where the stage dropped
    points it dropped every voxel alone in its block (:func:`pinpose.strays.stray_points`, no
    sampling): the same test run again gives the same points.
    """
    from . import strays

    if not int(_as_dict(result).get("stray_points") or 0):
        return None
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    return ~strays.filter_cloud(pts, mode="on").keep


def _scatter_labels(ax, uv: np.ndarray, labels: np.ndarray, keep: np.ndarray, n_points: int, counts: bool) -> None:
    """Draw the kept points coloured by segment label (legend entries with point counts if asked)."""
    lab = np.asarray(labels).reshape(-1)
    if len(lab) != n_points:
        raise PinposeError("BAD_LABELS", f"{len(lab)} labels for {n_points} points")
    for value, colour in SEGMENT_COLOURS.items():
        m = lab[keep] == value
        if m.any():
            name = f"{SEGMENT_NAMES[value]} ({int((lab == value).sum())})" if counts else SEGMENT_NAMES[value]
            ax.scatter(uv[m, 0], uv[m, 1], s=1.0, c=colour, lw=0, label=name, rasterized=True)


def _legend(ax, host=None) -> None:
    """A legend of ``ax``'s entries, one per name, with readable marker sizes (scatter dots are
    tiny), beside ``host`` (default ``ax``: the zoom panels' column when there is one)."""
    handles, names = ax.get_legend_handles_labels()
    if not handles:
        return
    uniq = dict(zip(names, handles))
    # beside the picture, not on it: a pin near the image's edge stays visible
    leg = (host or ax).legend(uniq.values(), uniq.keys(), loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                    fontsize=8, framealpha=0.9)
    for h in getattr(leg, "legend_handles", getattr(leg, "legendHandles", [])):
        if hasattr(h, "set_sizes"):
            h.set_sizes([25.0])


def render_slices(result: Any, path: str | Path, dpi: int = 120) -> Path:
    """Bar chart of points per slab for each pin (the chosen, densest slab in red) → PNG."""
    plt = _plt()
    res = _as_dict(result)
    pins = [p for p in res.get("pins") or [] if (p.get("quality") or {}).get("slab_counts") is not None]
    if not pins:
        raise PinposeError("BAD_ARGUMENT", "the result has no slab histogram (slab_counts) to draw")
    fig, axes = plt.subplots(len(pins), 1, figsize=(8, 3.6 * len(pins)), squeeze=False)
    for ax, pin in zip(axes[:, 0], pins):
        q = pin["quality"]
        counts = np.asarray(q["slab_counts"], dtype=float)
        edges = np.asarray(q.get("slab_edges_mm") or np.arange(len(counts) + 1), dtype=float)
        best = q.get("slab_index", int(np.argmax(counts)))
        colours = ["#e31a1c" if k == best else "#4c72b0" for k in range(len(counts))]
        ax.bar(edges[:-1], counts, width=np.diff(edges), align="edge", color=colours, edgecolor="white")
        for k, c in enumerate(counts):
            ax.text((edges[k] + edges[k + 1]) / 2, c, f"{int(c)}", ha="center", va="bottom", fontsize=8)
        thick = float(np.diff(edges).mean()) if len(edges) > 1 else float("nan")
        ax.set_xlabel("height above the lug plate (mm)")
        ax.set_ylabel("points in slab")
        ax.set_title(f"pin {pin.get('id', 0)}: {len(counts)} slabs of {thick:.2f} mm in "
                     f"({edges[0]:.1f}, {edges[-1]:.1f}) mm; chosen slab {best} "
                     f"({edges[best]:.1f}–{edges[best + 1]:.1f} mm, {int(counts[best])} points)", fontsize=9)
        ax.set_xticks(edges)
        ax.tick_params(axis="x", labelsize=7)
        ax.margins(y=0.15)
    fig.suptitle("pinpose — end-face slabs (Eq. 14): the densest slab is the end face", fontsize=10)
    return _save(fig, plt, path, dpi)


def render_cloud(points: np.ndarray, path: str | Path, labels: Optional[np.ndarray] = None,
                 truth: Optional[dict] = None, result: Any = None, intrinsics=None,
                 title: Optional[str] = None, dpi: int = 120) -> Path:
    """Any cloud from the camera's viewpoint (labels and truth optional), plus a result if given."""
    if result is not None and (_as_dict(result).get("pins")):
        return render_locate(points, result, path, labels=labels, intrinsics=intrinsics, title=title, dpi=dpi,
                             truth=truth)
    plt = _plt()
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    cam = _Camera(intrinsics)
    keep = _subsample(len(pts))
    uv = cam(pts[keep])
    fig, ax = plt.subplots(figsize=(10, 7.5))
    if labels is not None:
        _scatter_labels(ax, uv, labels, keep, len(pts), counts=True)
    else:
        sc = ax.scatter(uv[:, 0], uv[:, 1], s=1.0, c=pts[keep, 2], cmap="viridis_r", lw=0, rasterized=True)
        fig.colorbar(sc, ax=ax, label="depth Z (mm)", shrink=0.7)
    _draw_truth(ax, cam, truth, (ax.get_xlim(), ax.get_ylim()))
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.set_xlabel(f"image u ({cam.unit})")
    ax.set_ylabel(f"image v ({cam.unit})")
    ax.set_title(title or f"pinpose view — {len(pts)} points")
    _legend(ax)
    return _save(fig, plt, path, dpi)


def _draw_truth(ax, cam: _Camera, truth: Optional[dict], limits: Optional[tuple] = None) -> None:
    """Each truth pin's centre and normal, in magenta. With ``limits`` (the view's x and y limits)
    the view keeps them, and a truth pin outside it is marked at the edge nearest it (a triangle
    pointing to it) instead of widening the view: a further joint's pin out of the image once
    squeezed the scene to a third of the picture's height."""
    for tp in (truth or {}).get("pins", []):
        c = np.asarray(tp["center_mm"], dtype=float)
        o = cam(c)[0]
        if limits is not None and not _inside(o, limits):
            _edge_marker(ax, o, limits)
            continue
        ax.plot(*o, marker="x", ms=14, mew=2.5, color="magenta", zorder=11, label="truth centre")
        n = np.asarray(tp.get("normal", [0, 0, 1]), dtype=float)
        tip = cam(c - 40.0 * n)[0]
        # arrow and label clipped to their axes: a truth pin outside a zoom panel (or the view) would
        # otherwise draw them outside it, and the picture's tight bounding box would grow to take
        # the label in (a light 82000 scene's picture came out 4733 pixels tall)
        arrow = ax.annotate("", xy=tip, xytext=o, arrowprops=dict(arrowstyle="-|>", color="magenta", lw=1.5, ls="--"),
                            zorder=11)
        arrow.arrow_patch.set_clip_on(True)
        arrow.arrow_patch.set_clip_box(ax.bbox)
        ax.text(*tip, " truth −normal", color="magenta", fontsize=8, clip_on=True)
    if limits is not None:  # the view as it was: the markers at its edge do not widen it
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])


def _inside(o: np.ndarray, limits: tuple) -> bool:
    (x0, x1), (y0, y1) = limits
    return min(x0, x1) <= o[0] <= max(x0, x1) and min(y0, y1) <= o[1] <= max(y0, y1)


def _edge_marker(ax, o: np.ndarray, limits: tuple) -> None:
    """A truth pin at ``o``, outside the view ``limits``: a magenta triangle on the view's edge
    nearest it, pointing to it (:func:`_draw_truth` then sets the limits back)."""
    (x0, x1), (y0, y1) = (sorted(limits[0]), sorted(limits[1]))
    p = np.array([min(max(o[0], x0), x1), min(max(o[1], y0), y1)])
    d = o - p
    # the side it lies past most (in view widths); image rows go down, so +v draws downward
    if abs(d[0]) / (x1 - x0) >= abs(d[1]) / (y1 - y0):
        marker = ">" if d[0] > 0 else "<"
    else:
        marker = "v" if d[1] > 0 else "^"
    ax.plot(*p, marker=marker, ms=11, color="magenta", mec="black", mew=0.6, zorder=11, clip_on=False,
            label="truth centre out of view")


def _save(fig, plt, path, dpi) -> Path:
    from .io import atomic_write  # noqa: PLC0415

    out = Path(path)
    if out.suffix.lower() != ".png":
        raise PinposeError("BAD_ARGUMENT", f"pictures are written as PNG; got {out.name!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    try:
        with atomic_write(out, "wb") as fh:  # never a half-written picture
            fig.savefig(fh, dpi=dpi, format="png", bbox_inches="tight")
    finally:
        plt.close(fig)
    return out

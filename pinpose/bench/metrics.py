"""Errors of one pose against truth.json, and the benchmark's aggregates.

Attitude errors are per axis of the paper's frame: the frame is built from the normal
(:func:`pinpose.frame.frame_from_normal`, ``X'`` from the camera's X axis) for the prediction and
for the truth alike, and ``Rx, Ry, Rz`` are its ZYX Euler angles (roll, pitch, yaw, Eq. 7–9 as
corrected); an error is the difference wrapped to (−180°, 180°]. The paper's attitude is a function
of the plate normal only, so every method is scored on its normal whatever rotation it returns
about it. Positions are the camera-frame X, Y, Z of the end-face centre.

Success at ``(tol_mm, tol_deg)`` (the paper's §3.6: 1.5 mm and 1.5°, the tool's clearance): every
one of ``|dX|, |dY|, |dZ|`` within ``tol_mm`` and every one of ``|dRx|, |dRy|, |dRz|`` within
``tol_deg``. A reported failure (an error, or a pose the method itself rejected) is not a success.
"""

from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np

from ..frame import rim_in_view

AXES_MM = ("X", "Y", "Z")
AXES_DEG = ("Rx", "Ry", "Rz")
TOLERANCES = ((1.5, 1.5), (0.5, 0.5))


def wrap_deg(a):
    """Angle(s) wrapped to (−180, 180]."""
    a = np.asarray(a, dtype=np.float64)
    w = (a + 180.0) % 360.0 - 180.0
    return np.where(w == -180.0, 180.0, w)


def attitude_deg(normal) -> np.ndarray:
    """(Rx, Ry, Rz) = (roll, pitch, yaw) in degrees of the paper's frame built from ``normal``."""
    from ..frame import euler_zyx_deg, frame_from_normal

    e = euler_zyx_deg(frame_from_normal(np.asarray(normal, dtype=np.float64)).rotation)
    return np.array([e["roll"], e["pitch"], e["yaw"]])


def pose_errors(center_mm, normal, truth_pin: dict) -> dict:
    """Signed errors (prediction − truth) ``X, Y, Z`` (mm), ``Rx, Ry, Rz`` (deg), ``centre`` (|·|, mm), ``normal`` (deg)."""
    c = np.asarray(center_mm, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    tc = np.asarray(truth_pin["center_mm"], dtype=np.float64)
    tn = np.asarray(truth_pin["normal"], dtype=np.float64)
    tn = tn / np.linalg.norm(tn)
    d = c - tc
    da = wrap_deg(attitude_deg(n) - attitude_deg(tn))
    out = {k: float(v) for k, v in zip(AXES_MM, d)}
    out.update({k: float(v) for k, v in zip(AXES_DEG, da)})
    out["centre"] = float(np.linalg.norm(d))
    out["normal"] = float(np.degrees(np.arccos(np.clip(n @ tn, -1.0, 1.0))))
    return out


def rim_in_frame(pin: dict, camera: dict, n: int = 72) -> Optional[float]:
    """Share of a truth pin's end-face rim that the camera's image holds (0–1), or None.

    The rim is the circle of ``pin["diameter_mm"]`` about ``pin["center_mm"]`` in the plane normal
    to ``pin["axis"]`` (camera frame, mm), sampled at ``n`` angles and projected with the pinhole
    ``camera`` of truth.json (``fx, fy, cx, cy, width, height``, pixels); a sample counts when it
    lies in front of the camera and within the image. Occlusion is not considered: this measures
    the frame, not the view. None when the truth lacks a field.
    """
    try:
        c = np.asarray(pin["center_mm"], dtype=np.float64)
        a = np.asarray(pin.get("axis", pin.get("normal")), dtype=np.float64)
        r = 0.5 * float(pin["diameter_mm"])
        fx, fy, cx, cy = (float(camera[k]) for k in ("fx", "fy", "cx", "cy"))
        w, h = float(camera["width"]), float(camera["height"])
    except (KeyError, TypeError, ValueError):
        return None
    # pixel centres run 0..w-1: a rim point within half a pixel of the outer ones is in the image
    bounds = np.array([[(-0.5 - cx) / fx, (-0.5 - cy) / fy], [(w - 0.5 - cx) / fx, (h - 0.5 - cy) / fy]])
    return rim_in_view(c, a, r, bounds, n)


def is_success(rec: dict, tol_mm: float, tol_deg: float) -> bool:
    """True when the record is an accepted pose within the tolerances on every axis."""
    e = rec.get("errors")
    if rec.get("status") != "ok" or not e:
        return False
    return all(abs(e[k]) <= tol_mm for k in AXES_MM) and all(abs(e[k]) <= tol_deg for k in AXES_DEG)


def _pct(x: Sequence[float], q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def summarize(records: Sequence[dict]) -> dict:
    """Aggregates of one method's records (one per pin).

    ``n`` (pins in view; ``not_visible`` ones, too few returns or the end face wholly outside the
    image, are counted apart and left out); ``failures`` (reported: errors and rejections) with
    counts by code; ``success`` at each tolerance (fraction of all pins); ``mse``/``mae`` per axis
    over the poses returned; medians and 90th percentiles of the centre and normal errors; time per
    stage (median, p90, ms); ``accepted_no_pin`` and ``accepted_out_of_view``: accepted poses far
    from every truth pin, and at a pin out of view only (summed over the records that carry them,
    each scene's first record of a whole-scene run).
    """
    extra = {k: int(sum(r.get(src, 0) or 0 for r in records))
             for k, src in (("accepted_no_pin", "unmatched_accepted"), ("accepted_out_of_view", "accepted_out_of_view"))}
    hidden = sum(r.get("status") == "not_visible" for r in records)
    records = [r for r in records if r.get("status") != "not_visible"]
    n = len(records)
    posed = [r for r in records if r.get("errors") and r.get("status") == "ok"]
    codes: dict[str, int] = {}
    for r in records:
        if r.get("status") != "ok":
            codes[r.get("code") or "REJECTED"] = codes.get(r.get("code") or "REJECTED", 0) + 1
    out = {"n": n, "not_visible": hidden, "posed": len(posed), "failures": n - len(posed), "failure_codes": codes,
           **extra, "success": {}}
    for tm, td in TOLERANCES:
        k = sum(is_success(r, tm, td) for r in records)
        out["success"][f"{tm:g}/{td:g}"] = {"count": int(k), "rate": k / n if n else float("nan")}
    out["mse"], out["mae"] = {}, {}
    for k in AXES_MM + AXES_DEG:
        v = np.array([r["errors"][k] for r in posed], dtype=np.float64)
        out["mse"][k] = float(np.mean(v**2)) if len(v) else float("nan")
        out["mae"][k] = float(np.mean(np.abs(v))) if len(v) else float("nan")
    for k in ("centre", "normal"):
        v = [r["errors"][k] for r in posed]
        out[f"{k}_median"] = _pct(v, 50)
        out[f"{k}_p90"] = _pct(v, 90)
    out["time_ms"] = time_stats(records)
    return out


def time_stats(records: Iterable[dict]) -> dict:
    """Median and p90 (ms) of every timed stage over the records that ran it ("total" = end to end)."""
    stages: dict[str, list[float]] = {}
    for r in records:
        for k, v in (r.get("timing_ms") or {}).items():
            stages.setdefault(k, []).append(float(v))
    return {k: {"median": _pct(v, 50), "p90": _pct(v, 90), "n": len(v)} for k, v in stages.items()}


def condition_groups(records: Sequence[dict], tags: Optional[Sequence[str]] = None) -> dict[str, list[dict]]:
    """Records by condition tag (a pin with two tags is in both groups) plus ``clean`` (no tag)."""
    groups: dict[str, list[dict]] = {"clean": []}
    for t in tags or ():
        groups.setdefault(t, [])
    for r in records:
        conds = r.get("conditions") or []
        if not conds:
            groups["clean"].append(r)
        for t in conds:
            groups.setdefault(t, []).append(r)
    return groups


def summarize_all(records_by_method: dict[str, list[dict]]) -> dict:
    """``{"overall": {method: summary}, "by_condition": {tag: {method: summary}}}``."""
    try:
        from ..synth.damage import TAGS
    except ImportError:  # pragma: no cover
        TAGS = ()
    overall = {m: summarize(r) for m, r in records_by_method.items()}
    tags = ["clean", *TAGS]
    by: dict[str, dict] = {}
    for m, recs in records_by_method.items():
        recs = [r for r in recs if r.get("status") != "not_visible"]
        for t, g in condition_groups(recs, TAGS).items():
            if g:
                by.setdefault(t, {})[m] = summarize(g)
    ordered = {t: by[t] for t in tags if t in by}
    ordered.update({t: v for t, v in by.items() if t not in ordered})
    return {"overall": overall, "by_condition": ordered}

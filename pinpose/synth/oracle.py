"""The paper pipeline on a scene's true labels ("oracle" segmentation), and its errors against the truth."""

from __future__ import annotations

import numpy as np


def pin_cloud(points: np.ndarray, labels: np.ndarray, instances: np.ndarray, pin_id: int = 0) -> np.ndarray:
    """The paper's data1 for one pin: its own pin and lug-plate points (true labels)."""
    return points[(labels > 0) & (instances == pin_id)]


def pose_errors(center_mm, normal, truth_pin: dict) -> tuple[float, float]:
    """Centre error (mm, Euclidean) and normal error (deg) against a truth.json pin entry
    (the benchmark's :func:`pinpose.bench.metrics.pose_errors`)."""
    from ..bench.metrics import pose_errors as errors

    e = errors(center_mm, normal, truth_pin)
    return e["centre"], e["normal"]


def oracle(points: np.ndarray, labels: np.ndarray, instances: np.ndarray, truth: dict, pin_id: int = 0,
           method: str = "paper", seed: int = 0) -> dict:
    """Run :func:`pinpose.locate` on the true pin + plate points with the true pin range.

    Returns ``{"ok": bool, "center_err_mm", "normal_err_deg", "code"}`` (``ok`` False when the
    pipeline raised; errors are then NaN).
    """
    from .. import locate
    from ..errors import PinposeError

    tp = truth["pins"][pin_id]
    try:
        res = locate(pin_cloud(points, labels, instances, pin_id), segmentation="none", method=method,
                     pin_range_mm=tuple(tp["pin_range_mm"]), seed=seed)
        p = res.pins[0]
    except PinposeError as exc:
        return {"ok": False, "center_err_mm": float("nan"), "normal_err_deg": float("nan"), "code": exc.code}
    e_c, e_n = pose_errors(p.center_mm, p.normal, tp)
    return {"ok": True, "center_err_mm": e_c, "normal_err_deg": e_n, "code": None}

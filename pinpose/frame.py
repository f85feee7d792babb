"""Stage 3 — the plate frame from its normal and its attitude (paper Eq. 2–9).

``Z' = n``, ``X' = (v × Z') / |v × Z'|`` with ``v = (1, 0, 0)``, ``Y' = Z' × X'``, ``R = [X' Y' Z']``;
yaw ``α = atan2(r21, r11)``, pitch ``β = atan2(-r31, √(r11² + r21²))`` (Eq. 8 as it should read),
roll ``γ = atan2(r32, r33)``: SciPy's intrinsic ``"ZYX"`` read as (yaw, pitch, roll).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

REFERENCE_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0])}
#: Within this angle of ±v the cross product is ill-conditioned and the Y axis is used instead.
FALLBACK_ANGLE_DEG = 5.0


@dataclass
class Frame:
    """Plate frame: ``rotation`` has columns X', Y', Z' in camera coordinates."""

    rotation: np.ndarray
    reference_axis: str

    @property
    def euler_deg(self) -> dict[str, float]:
        return euler_zyx_deg(self.rotation)

    @property
    def quaternion_xyzw(self) -> list[float]:
        return quaternion_xyzw(self.rotation)


def frame_from_normal(normal: np.ndarray, fallback_deg: float = FALLBACK_ANGLE_DEG) -> Frame:
    """Rotation ``[X' Y' Z']`` with ``Z'`` = the unit normal and ``X'`` from the camera's X axis.

    When the normal lies within ``fallback_deg`` of ±X the camera's Y axis is the reference
    instead, and ``reference_axis`` says ``"y"``.
    """
    z = np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    name = "x"
    if abs(z @ REFERENCE_AXES["x"]) > np.cos(np.radians(fallback_deg)):
        name = "y"
    x = np.cross(REFERENCE_AXES[name], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return Frame(np.column_stack([x, y, z]), name)


def euler_zyx_deg(rotation: np.ndarray) -> dict[str, float]:
    """Roll, pitch, yaw (deg) of a rotation matrix by the paper's Eq. 7–9 (pitch as corrected)."""
    r = np.asarray(rotation)
    yaw = np.arctan2(r[1, 0], r[0, 0])
    pitch = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    roll = np.arctan2(r[2, 1], r[2, 2])
    return {"roll": float(np.degrees(roll)), "pitch": float(np.degrees(pitch)), "yaw": float(np.degrees(yaw))}


def quaternion_xyzw(rotation: np.ndarray) -> list[float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix, scalar part non-negative."""
    q = Rotation.from_matrix(np.asarray(rotation)).as_quat()
    return [float(v) for v in (q if q[3] >= 0 else -q)]


def rim_in_view(center_mm: np.ndarray, axis: np.ndarray, radius_mm: float, bounds: np.ndarray | None,
                n: int = 72) -> float | None:
    """Share of the circle (``radius_mm`` about ``center_mm``, normal to ``axis``; camera frame)
    whose points lie in front of the camera and within ``bounds`` (normalised image coordinates,
    :func:`pinpose.robust.view_bounds`, or a camera's image). None without bounds or radius."""
    if bounds is None or not np.isfinite(radius_mm) or radius_mm <= 0:
        return None
    uv = frame_from_normal(axis).rotation[:, :2]  # two unit vectors across the axis
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    p = np.asarray(center_mm, dtype=np.float64) + radius_mm * (np.c_[np.cos(th), np.sin(th)] @ uv.T)
    z = p[:, 2]
    front = z > 0
    xy = p[front, :2] / z[front, None]
    inside = np.all((xy >= bounds[0]) & (xy <= bounds[1]), axis=1)
    return float(np.count_nonzero(inside) / n)

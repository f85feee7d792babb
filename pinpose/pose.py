"""Stage 6 — results (pydantic models, the JSON of ``locate --json``) and camera → base transforms."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np
from pydantic import BaseModel, Field

from .errors import PinposeError
from .frame import euler_zyx_deg, quaternion_xyzw
from .strays import STRAY_SHARE_MAX


class EulerDeg(BaseModel):
    """ZYX Euler angles in degrees (roll about X, pitch about Y, yaw about Z)."""

    roll: float
    pitch: float
    yaw: float


class BasePose(BaseModel):
    """The pose in the robot base frame."""

    center_mm: list[float]
    normal: list[float]
    rotation: list[list[float]]
    euler_deg: EulerDeg
    quaternion_xyzw: list[float]
    #: ``[X, Y, Z, Rx, Ry, Rz]`` in mm and deg, as the paper's Table 8 prints a pose
    #: (Rx = roll, Ry = pitch, Rz = yaw of the same ZYX decomposition).
    pose_mm_deg: list[float]


class PinPose(BaseModel):
    """One pin's end-face pose in the camera frame (and the base frame when calibrated)."""

    id: int = 0
    status: Literal["ok", "rejected"] = "ok"
    reason: Optional[str] = None
    #: for a rejected pin, the figure that refused it (``"rim_fraction 0.25 < 0.42"``,
    #: :func:`pinpose.confidence.why`); None when accepted or when the method gives no reason
    reason_detail: Optional[str] = None
    center_mm: list[float]
    normal: list[float]
    euler_deg: EulerDeg
    quaternion_xyzw: list[float]
    rotation: list[list[float]]
    base: Optional[BasePose] = None
    confidence: Optional[float] = None
    quality: dict[str, Any] = Field(default_factory=dict)


class LocateResult(BaseModel):
    """What :func:`pinpose.locate` returns; ``model_dump()`` is the ``locate --json`` object."""

    status: Literal["ok"] = "ok"
    method: str
    pins: list[PinPose]
    timing_ms: dict[str, float]
    n_points: int = 0
    warnings: list[str] = Field(default_factory=list)
    #: the estimated share of the scan's points that are stray returns (:mod:`pinpose.strays`), and
    #: how many points were dropped as such (0 unless the share exceeds ``stray_share_max``, the
    #: gate of this scan's density, or ``strays`` is "on")
    stray_share: float = 0.0
    stray_points: int = 0
    stray_share_max: float = STRAY_SHARE_MAX
    #: true when this answer is a second try with the lone points dropped: the share was under the
    #: gate (nothing dropped) and the first try accepted no pin (``strays="retry"``, stop 31)
    stray_retry: bool = False


def make_pin_pose(center_mm: np.ndarray, rotation: np.ndarray, quality: dict, pin_id: int = 0,
                  base_from_camera: Optional[np.ndarray] = None) -> PinPose:
    """Build a :class:`PinPose` from a centre and a frame (columns X', Y', Z' = normal)."""
    r = np.asarray(rotation, dtype=np.float64)
    base = base_pose(center_mm, r, base_from_camera) if base_from_camera is not None else None
    return PinPose(
        id=pin_id,
        center_mm=[float(v) for v in center_mm],
        normal=[float(v) for v in r[:, 2]],
        euler_deg=EulerDeg(**euler_zyx_deg(r)),
        quaternion_xyzw=quaternion_xyzw(r),
        rotation=r.tolist(),
        base=base,
        quality=quality,
    )


def base_pose(center_mm: np.ndarray, rotation: np.ndarray, base_from_camera: np.ndarray) -> BasePose:
    """Transform a camera-frame pose into the robot base frame with the 4×4 ``base_from_camera`` (mm)."""
    t = np.asarray(base_from_camera, dtype=np.float64)
    c = t[:3, :3] @ np.asarray(center_mm) + t[:3, 3]
    r = t[:3, :3] @ np.asarray(rotation)
    e = euler_zyx_deg(r)
    return BasePose(
        center_mm=c.tolist(),
        normal=r[:, 2].tolist(),
        rotation=r.tolist(),
        euler_deg=EulerDeg(**e),
        quaternion_xyzw=quaternion_xyzw(r),
        pose_mm_deg=[*c.tolist(), e["roll"], e["pitch"], e["yaw"]],
    )


def check_transform(matrix: Any, source: str = "transform") -> np.ndarray:
    """Validate a 4×4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    try:
        t = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise PinposeError("BAD_CALIBRATION", f"{source}: matrix is not numeric") from None
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise PinposeError("BAD_CALIBRATION", f"{source}: expected a finite 4×4 matrix, got shape {t.shape}")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise PinposeError("BAD_CALIBRATION", f"{source}: not a rigid transform: the 3×3 block is not a rotation (orthonormal, det +1)")
    if not np.allclose(t[3], [0, 0, 0, 1], atol=1e-9):
        raise PinposeError("BAD_CALIBRATION", f"{source}: not a rigid transform: last row must be 0 0 0 1")
    return t


def load_transform(path: str | Path) -> np.ndarray:
    """Read the camera → robot base matrix (mm) of a calibration JSON (``{"matrix": 4×4}``)."""
    from .calib import load_hand_eye

    return load_hand_eye(path)["matrix"]

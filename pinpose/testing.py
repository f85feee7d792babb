"""Analytic scenes with exact truth, for tests, examples and quick checks.

A square lug plate with a bore and a cylindrical pin protruding toward the camera, ray-cast
analytically from a pinhole camera at the origin (OpenCV frame). The full simulator with
members, clutter, damage and a structured-light sensor model lives in :mod:`pinpose.synth`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def plate_pose(distance_mm: float, tilt_deg: tuple[float, float, float], offset_mm=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (local → camera) and origin of the plate frame.

    The local frame has its origin at the bore centre on the outer plate face and its +z toward
    the camera; ``tilt_deg = (rx, ry, rz)`` turns the plate (extrinsic xyz, deg) from facing the
    camera squarely.
    """
    facing = np.diag([1.0, -1.0, -1.0])  # local +z toward the camera (camera looks along +Z)
    rot = Rotation.from_euler("xyz", tilt_deg, degrees=True).as_matrix() @ facing
    origin = np.array([offset_mm[0], offset_mm[1], distance_mm], dtype=np.float64)
    return rot, origin


def _ray_grid(width: int, height: int, hfov_deg: float) -> np.ndarray:
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d = np.stack([(u - width / 2) / f, (v - height / 2) / f, np.ones_like(u)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def analytic_scene(
    seed: int = 0,
    diameter_mm: float = 60.0,
    protrusion_mm: float = 35.0,
    distance_mm: float = 500.0,
    tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0),
    offset_mm: tuple[float, float] = (0.0, 0.0),
    plate_mm: float = 220.0,
    bore_clearance_mm: float = 1.0,
    noise_mm: float = 0.3,
    width: int = 640,
    height: int = 480,
    hfov_deg: float = 40.0,
    section_mm: tuple[float, float] | None = None,
) -> dict:
    """Ray-cast a plate-and-pin scene; with ``section_mm`` (width, depth) a rectangular post of that
    section stands in the bore instead of the round pin (a member's square end, no pin).

    Returns
    -------
    dict
        ``points`` (N, 3) mm, ``labels`` (N,) uint8 (1 plate, 2 pin), ``center_mm`` (end-face centre),
        ``normal`` (plate normal away from the camera), ``pin_range_mm`` (protrusion ± 6).
    """
    rng = np.random.default_rng(seed)
    rot, origin = plate_pose(distance_mm, tilt_deg, offset_mm)
    rays = _ray_grid(width, height, hfov_deg)
    c = rot.T @ (-origin)  # camera centre in the local frame
    d = rays @ rot  # ray directions in the local frame
    r_pin, p = diameter_mm / 2, protrusion_mm
    t_best = np.full(len(d), np.inf)
    label = np.zeros(len(d), np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        # plate face z = 0 outside the bore
        t = -c[2] / d[:, 2]
        q = c + t[:, None] * d
        ok = (t > 0) & (np.abs(q[:, 0]) < plate_mm / 2) & (np.abs(q[:, 1]) < plate_mm / 2)
        if section_mm is None:  # the post stands on the plate, the pin in its bore
            ok &= np.hypot(q[:, 0], q[:, 1]) > r_pin + bore_clearance_mm
        _take(t_best, label, t, ok, 1)
        if section_mm is not None:
            _rectangular_post(c, d, np.asarray(section_mm, float) / 2, p, t_best, label)
        else:
            _round_pin(c, d, r_pin, p, t_best, label)
    hit = np.isfinite(t_best)
    t_hit = t_best[hit] + rng.normal(0.0, noise_mm, hit.sum())
    points = rays[hit] * t_hit[:, None]
    return {
        "points": points,
        "labels": label[hit],
        "center_mm": origin + rot @ np.array([0.0, 0.0, p]),
        "normal": -rot[:, 2],
        "pin_range_mm": (max(0.5, p - 6.0), p + 6.0),
        "diameter_mm": diameter_mm,
        "protrusion_mm": protrusion_mm,
    }


def _round_pin(c: np.ndarray, d: np.ndarray, r_pin: float, p: float, t_best: np.ndarray, label: np.ndarray) -> None:
    """Ray-cast the round pin (radius ``r_pin``, end face at z = ``p``) into ``t_best``/``label``."""
    # end face z = p
    t = (p - c[2]) / d[:, 2]
    q = c + t[:, None] * d
    _take(t_best, label, t, (t > 0) & (np.hypot(q[:, 0], q[:, 1]) <= r_pin), 2)
    # side x² + y² = r², 0 < z < p
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (c[0] * d[:, 0] + c[1] * d[:, 1])
    cc = c[0] ** 2 + c[1] ** 2 - r_pin**2
    disc = b**2 - 4 * a * cc
    t = (-b - np.sqrt(disc)) / (2 * a)
    z = c[2] + t * d[:, 2]
    _take(t_best, label, t, (disc > 0) & (t > 0) & (z > 0) & (z < p), 2)


def _rectangular_post(c: np.ndarray, d: np.ndarray, half: np.ndarray, p: float, t_best: np.ndarray,
                      label: np.ndarray) -> None:
    """Ray-cast a rectangular post (half sides ``half``, top at z = ``p``) into ``t_best``/``label``."""
    t = (p - c[2]) / d[:, 2]
    q = c + t[:, None] * d
    _take(t_best, label, t, (t > 0) & (np.abs(q[:, 0]) <= half[0]) & (np.abs(q[:, 1]) <= half[1]), 2)
    for k in (0, 1):  # the walls x = ±half[0] and y = ±half[1], 0 < z < p
        for sign in (-1.0, 1.0):
            t = (sign * half[k] - c[k]) / d[:, k]
            q = c + t[:, None] * d
            _take(t_best, label, t, (t > 0) & (np.abs(q[:, 1 - k]) <= half[1 - k]) & (q[:, 2] > 0) & (q[:, 2] < p), 2)


def _take(t_best: np.ndarray, label: np.ndarray, t: np.ndarray, ok: np.ndarray, value: int) -> None:
    closer = ok & (t < t_best)
    t_best[closer] = t[closer]
    label[closer] = value

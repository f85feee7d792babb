"""Stage 4 — the pin above the plate (paper Eq. 10–15): height band and slabs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plane import Plane, signed_distance


@dataclass
class Slabs:
    """Slabs of the pin band, from the plate outward (Eq. 14 with the corrected upper bound).

    Attributes
    ----------
    edges_mm : ndarray, shape (n + 1,)
        Slab boundaries as heights above the plate: ``a + k (b - a) / n``.
    counts : ndarray of int, shape (n,)
        Points per slab.
    index : ndarray of int, shape (M,)
        Slab of each band point (0 … n-1).
    """

    edges_mm: np.ndarray
    counts: np.ndarray
    index: np.ndarray

    @property
    def best(self) -> int:
        """The slab with most points (the paper's end face); ties go to the one nearest the plate."""
        return int(np.argmax(self.counts))


def height_above_plate(points: np.ndarray, plane: Plane) -> np.ndarray:
    """Height (mm) of each point above the plate, positive toward the camera (where the pin sticks out)."""
    return -signed_distance(points, plane.normal, plane.point)


def band_mask(height_mm: np.ndarray, a: float, b: float, exclude: np.ndarray | None = None) -> np.ndarray:
    """Points with ``a < height < b`` (Eq. 12), minus ``exclude`` (the plane inliers, Eq. 10)."""
    mask = (height_mm > a) & (height_mm < b)
    if exclude is not None:
        mask &= ~exclude
    return mask


def slice_band(height_mm: np.ndarray, a: float, b: float, thickness_mm: float) -> Slabs:
    """Cut ``(a, b)`` into ``n = ceil((b - a) / thickness)`` equal slabs and count the points in each.

    The slabs are equal (Eq. 14), so their thickness is ``(b - a) / n`` ≤ ``thickness_mm``.
    """
    n = max(1, int(np.ceil((b - a) / thickness_mm - 1e-9)))
    edges = a + (b - a) * np.arange(n + 1) / n
    index = np.clip(np.searchsorted(edges, height_mm, side="right") - 1, 0, n - 1)
    counts = np.bincount(index, minlength=n)
    return Slabs(edges, counts, index)

"""Stage 5 — the end-face centre: the paper's slab centroid (Eq. 16–18)."""

from __future__ import annotations

import numpy as np


def slab_centroid(points: np.ndarray) -> np.ndarray:
    """Mean of the points of the chosen slab (Eq. 16–18), mm."""
    return np.asarray(points, dtype=np.float64).mean(axis=0)

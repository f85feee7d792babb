"""Stage 2 — the lug plate plane (paper §2.2, §3.3): RANSAC, least-squares refinement, orientation."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .arrays import col_mean
from .errors import PinposeError


@dataclass
class Plane:
    """A fitted plane ``n · (p - point) = 0``.

    Attributes
    ----------
    normal : ndarray, shape (3,)
        Unit normal pointing away from the camera (into the plate: the tool's approach direction).
    point : ndarray, shape (3,)
        A point on the plane (the inliers' centroid), mm.
    inliers : ndarray of bool, shape (N,)
        Points within the threshold of the refined plane.
    rmse_mm : float
        Root-mean-square distance of the inliers to the refined plane.
    ransac_iterations : int
        Iterations run.
    iterations_needed : float
        Eq. 19 at the measured inlier ratio (p = 0.99, s = 3).
    sampling : int
        1 when ``inliers`` covers every point of the cloud fitted; ``k`` when it covers every k-th
        (the robust method's local planes), and ``inlier_count`` is then the sampled count × k.
    """

    normal: np.ndarray
    point: np.ndarray
    inliers: np.ndarray
    rmse_mm: float
    ransac_iterations: int
    iterations_needed: float
    #: ``inliers`` marks every ``sampling``-th point of the cloud fitted (1: every point).
    sampling: int = 1

    @property
    def offset(self) -> float:
        """``D`` of ``Ax + By + Cz + D = 0`` with ``(A, B, C)`` the unit normal."""
        return float(-self.normal @ self.point)

    @property
    def inlier_count(self) -> int:
        """Inliers in the cloud (the sampled count times ``sampling`` when a sample was fitted)."""
        return int(self.inliers.sum()) * self.sampling

    def quality(self) -> dict:
        """The plane's figures as ``locate`` reports them (inliers, ratio, RMSE, iterations run and needed)."""
        return {
            "plane_inliers": self.inlier_count,
            "plane_inlier_ratio": float(self.inliers.mean()),
            "plane_rmse_mm": self.rmse_mm,
            "ransac_iterations": self.ransac_iterations,
            "ransac_iterations_needed": self.iterations_needed,
            "plane_sampling": self.sampling,
        }


def iterations_needed(inlier_ratio: float, p: float = 0.99, s: int = 3) -> float:
    """RANSAC iterations for success probability ``p`` (paper Eq. 19).

    ``N = log(1 - p) / log(1 - (1 - ε)^s)`` with outlier ratio ``ε = 1 - inlier_ratio``.
    The paper's ε = 0.3 gives 10.96.
    """
    w = float(inlier_ratio) ** s
    if w >= 1.0:
        return 1.0
    if w <= 0.0:
        return math.inf
    return math.log(1.0 - p) / math.log(1.0 - w)


def signed_distance(points: np.ndarray, normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Signed distance (mm) of each point to the plane; positive on the side ``normal`` points to."""
    return np.asarray(points) @ normal - float(np.dot(point, normal))


def orient_away_from_camera(normal: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Flip ``normal`` so that it points away from the camera at the origin (``n · point > 0``)."""
    n = np.asarray(normal, dtype=np.float64)
    return -n if float(n @ point) < 0 else n


def refine_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total least-squares plane through ``points``: returns ``(unit normal, centroid)``.

    The normal is the eigenvector of the smallest eigenvalue of the 3×3 scatter matrix (the same
    answer as the SVD of the centred points, in O(N) with a 3×3 eigenproblem).
    """
    centroid = col_mean(points)
    c = points - centroid
    _, vecs = np.linalg.eigh(c.T @ c)
    n = vecs[:, 0]
    return n / np.linalg.norm(n), centroid


#: RANSAC hypotheses are scored on at most this many points (a seeded random subset).
SCORE_POINTS = 30_000


def ransac_plane(points: np.ndarray, threshold_mm: float, iterations: int, seed: int) -> np.ndarray:
    """3-point RANSAC plane (as Open3D's ``segment_plane``) driven by ``numpy.random.default_rng(seed)``.

    Open3D 0.20's ``segment_plane`` is not reproducible for a fixed ``o3d.utility.random.seed``
    (measured: one seed gave two different planes over 40 runs), so the sampling is done here;
    hypotheses are scored on a fixed random subset of at most ``SCORE_POINTS`` points and the
    winner's inliers are taken over all points. Returns inlier indices.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    n = len(pts)
    rng = np.random.default_rng(int(seed))
    tri = pts[rng.integers(0, n, size=(int(iterations), 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals = normals[ok] / norm[ok, None]
    offsets = -(normals * tri[ok, 0]).sum(axis=1)
    if len(normals) == 0:
        return np.zeros(0, dtype=np.int64)
    score_pts = pts if n <= SCORE_POINTS else pts[rng.choice(n, SCORE_POINTS, replace=False)]
    centre = col_mean(score_pts)  # float32 scoring is exact enough once centred
    local_t = np.ascontiguousarray((score_pts - centre).T, dtype=np.float32)  # (3, M): rows of distances
    off32 = (offsets + normals @ centre).astype(np.float32)
    nrm32 = normals.astype(np.float32)
    block = max(1, int(2e6 // local_t.shape[1]))
    counts = np.empty(len(normals), dtype=np.int64)
    for i in range(0, len(normals), block):
        d = nrm32[i : i + block] @ local_t  # one hypothesis per row: the count runs along memory
        d += off32[i : i + block, None]
        np.abs(d, out=d)
        # a count per row: np.count_nonzero(..., axis=1) goes through a bool sum, four times slower
        counts[i : i + block] = [np.count_nonzero(row) for row in d <= threshold_mm]
    best = int(np.argmax(counts))  # ties: the first drawn
    return np.flatnonzero(np.abs(pts @ normals[best] + offsets[best]) <= threshold_mm)


def fit_plane(
    points: np.ndarray, threshold_mm: float = 1.0, iterations: int = 50, seed: int = 0, min_inliers: int = 30
) -> Plane:
    """Fit the lug plate plane: RANSAC, then SVD refinement on the inliers, normal away from the camera.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Pin + plate points in mm (camera at the origin).
    threshold_mm, iterations : float, int
        RANSAC inlier distance and iteration count (paper: 1 mm, 50).
    seed : int
        Seed of the RANSAC sampling.
    min_inliers : int
        Fewer inliers raise ``NO_PLANE``.

    Returns
    -------
    Plane
    """
    if len(points) < 3:
        raise PinposeError("TOO_FEW_POINTS", f"{len(points)} points; at least 3 are needed for a plane")
    idx = ransac_plane(points, threshold_mm, iterations, seed)
    if len(idx) < max(3, min_inliers):
        raise PinposeError(
            "NO_PLANE", f"no plane with enough inliers: best had {len(idx)} within {threshold_mm} mm (need {min_inliers})"
        )
    normal, centroid = refine_plane(points[idx])
    normal = orient_away_from_camera(normal, centroid)
    dist = signed_distance(points, normal, centroid)
    inliers = np.abs(dist) <= threshold_mm
    if inliers.sum() < max(3, min_inliers):
        raise PinposeError("NO_PLANE", f"refined plane keeps only {int(inliers.sum())} inliers (need {min_inliers})")
    rmse = float(np.sqrt(np.mean(dist[inliers] ** 2)))
    return Plane(normal, centroid, inliers, rmse, int(iterations), iterations_needed(inliers.mean()))

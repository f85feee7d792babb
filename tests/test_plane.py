import numpy as np
import pytest

from pinpose.errors import PinposeError
from pinpose.plane import fit_plane, iterations_needed, orient_away_from_camera


def _plate(n=5000, noise=0.3, normal=(0.2, -0.1, 1.0), seed=0, outliers=0):
    rng = np.random.default_rng(seed)
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(normal, [1, 0, 0]); u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    xy = rng.uniform(-100, 100, size=(n, 2))
    pts = np.array([0, 0, 500.0]) + xy[:, :1] * u + xy[:, 1:] * v + rng.normal(0, noise, (n, 1)) * normal
    if outliers:
        pts = np.vstack([pts, rng.uniform([-100, -100, 400], [100, 100, 600], (outliers, 3))])
    return pts, normal


def test_eq19_paper_value():
    assert iterations_needed(0.7) == pytest.approx(10.96, abs=0.01)
    assert iterations_needed(1.0) == 1.0


def test_plane_fit_recovers_normal_away_from_camera():
    pts, normal = _plate(outliers=1500)
    pl = fit_plane(pts, 1.0, 50, seed=0)
    assert np.degrees(np.arccos(pl.normal @ normal)) < 0.2
    assert pl.normal @ pl.point > 0  # away from the camera at the origin
    assert pl.rmse_mm == pytest.approx(0.3, abs=0.08)
    assert 4000 < pl.inlier_count < 5200
    assert pl.iterations_needed < 50


def test_plane_fit_is_deterministic_with_seed():
    pts, _ = _plate(outliers=2000, seed=3)
    a = fit_plane(pts, 1.0, 50, seed=5)
    b = fit_plane(pts, 1.0, 50, seed=5)
    assert np.array_equal(a.inliers, b.inliers)
    assert np.array_equal(a.normal, b.normal)


def test_orientation_flip():
    assert np.allclose(orient_away_from_camera(np.array([0, 0, -1.0]), np.array([0, 0, 500.0])), [0, 0, 1])


def test_no_plane_with_enough_inliers():
    rng = np.random.default_rng(0)
    blob = rng.uniform(-100, 100, (300, 3)) + [0, 0, 500]
    with pytest.raises(PinposeError) as exc:
        fit_plane(blob, 0.05, 50, seed=0, min_inliers=30)
    assert exc.value.code == "NO_PLANE"

import numpy as np
import pytest

from pinpose.errors import PinposeError
from pinpose import plane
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


def _flat_face(rng, n=6000, r=13.0, noise=0.05):
    """Points of a 26 mm disc in z = 0 with ``noise`` mm of depth noise."""
    rr = r * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[rr * np.cos(a), rr * np.sin(a), rng.normal(0, noise, n)]


def test_band_plane_leaves_out_what_stands_on_one_side_of_the_flat():
    """A face layer holding a grease skirt above the face (one side) and the chamfer's top below
    its rim (the other): a fit of every point leans toward them; the band's refit finds the flat."""
    rng = np.random.default_rng(3)
    face = _flat_face(rng)
    u = rng.uniform(-1, 1, (1500, 2)) * 4 + [6.0, 0.0]  # a skirt around a blob at x = 6
    skirt = np.c_[u, rng.uniform(0.3, 1.1, len(u))]
    a = rng.uniform(np.pi / 2, 3 * np.pi / 2, 1200)  # the chamfer seen on the -x side only
    rr = rng.uniform(13.0, 14.0, len(a))
    chamfer = np.c_[rr * np.cos(a), rr * np.sin(a), -(rr - 13.0) - 0.1]
    pts = np.r_[face, skirt, chamfer] + [0.0, 0.0, 500.0]
    up = np.array([0.0, 0.0, 1.0])
    tls, _ = plane.refine_plane(pts)
    n, c, kept = plane.band_plane(pts, 0.3)
    assert np.degrees(np.arccos(abs(tls @ up))) > 1.0
    assert np.degrees(np.arccos(abs(n @ up))) < 0.2  # what lies within the band still counts
    assert abs(c[2] - 500.0) < 0.02
    assert kept[: len(face)].mean() > 0.99 and kept[len(face):].mean() < 0.5


def test_band_plane_of_a_clean_tilted_flat_is_the_plain_fit():
    """Without outliers the band changes nothing: a flat tilted 2 deg keeps its tilt."""
    rng = np.random.default_rng(4)
    t = np.radians(2.0)
    rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    pts = _flat_face(rng) @ rot.T
    n, _, kept = plane.band_plane(pts, 0.3)
    tls, _ = plane.refine_plane(pts)
    assert kept.all()
    assert np.degrees(np.arccos(min(1.0, abs(n @ tls)))) < 1e-6
    assert abs(np.degrees(np.arccos(abs(n[2]))) - 2.0) < 0.02

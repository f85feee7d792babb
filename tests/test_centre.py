import numpy as np
import pytest

from pinpose.centre import arc_coverage, circle_hyper, circle_jackknife, circle_rival, fit_circle, rim_samples, sector_order, slab_centroid


def _arc(n, arc_deg, radius=30.0, centre=(5.0, -3.0), noise=0.3, seed=0, start_deg=0.0):
    rng = np.random.default_rng(seed)
    t = np.radians(start_deg + rng.uniform(0, arc_deg, n))
    xy = np.column_stack([np.cos(t), np.sin(t)]) * radius + centre
    return xy + rng.normal(0, noise, (n, 2))


def _kasa(xy):
    a = np.column_stack([xy, np.ones(len(xy))])
    sol = np.linalg.lstsq(a, (xy**2).sum(1), rcond=None)[0]
    c = sol[:2] / 2
    return c, np.sqrt(sol[2] + c @ c)


def test_hyper_is_not_biased_on_a_partial_arc_where_kasa_shrinks():
    rk, rh = [], []
    for s in range(40):
        xy = _arc(300, 60, seed=s)
        rk.append(_kasa(xy)[1])
        rh.append(circle_hyper(xy)[1])
    assert np.mean(rk) < 30 - 1.0  # Kasa shrinks the circle on a 60° arc
    assert abs(np.mean(rh) - 30) < 0.4


def test_fit_circle_rejects_outliers_and_reports_coverage():
    rng = np.random.default_rng(1)
    xy = np.vstack([_arc(400, 200), rng.uniform(-40, 40, (150, 2))])
    f = fit_circle(xy, 0.8, (10, 60), seed=0)
    assert np.linalg.norm(f["centre"] - [5, -3]) < 0.1
    assert f["radius"] == pytest.approx(30, abs=0.1)
    assert 0.5 < f["coverage"] < 0.62
    assert f["inliers"][:400].mean() > 0.9


def test_rim_samples_of_a_disk_with_a_missing_sector():
    rng = np.random.default_rng(2)
    r = 30 * np.sqrt(rng.uniform(0, 1, 20000))
    t = rng.uniform(0, 2 * np.pi, 20000)
    disk = np.column_stack([r * np.cos(t), r * np.sin(t)])
    disk = disk[~((t > 0.5) & (t < 2.0))]  # a 86° sector returns nothing
    rim = rim_samples(disk, np.median(disk, axis=0))
    f = fit_circle(rim, 0.8, (10, 60), seed=0)
    assert np.linalg.norm(f["centre"]) < 0.3
    assert np.linalg.norm(slab_centroid(disk)) > 3  # the centroid is pulled away
    assert arc_coverage(rim[f["inliers"]], f["centre"]) < 0.85


def test_the_geometric_circle_fit_is_the_least_squares_minimum():
    """The hand-written Levenberg–Marquardt refinement finds the minimum SciPy's finds, on a 60°
    arc with 0.3 mm noise started off by millimetres, with the same covariance."""
    from scipy.optimize import least_squares

    from pinpose.centre import circle_geometric

    rng = np.random.default_rng(4)
    t = rng.uniform(0.0, np.pi / 3, 150)
    xy = np.column_stack([30 * np.cos(t) + 5.0, 30 * np.sin(t) - 2.0]) + rng.normal(0, 0.3, (150, 2))
    c, r, rms, cov = circle_geometric(xy, np.array([7.0, 1.0]), 26.0)

    def res(p):
        return np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1]) - p[2]

    ref = least_squares(res, [7.0, 1.0, 26.0], method="lm", xtol=1e-12, ftol=1e-12)
    assert np.allclose(c, ref.x[:2], atol=1e-5) and abs(r - ref.x[2]) < 1e-5
    assert rms == pytest.approx(np.sqrt(np.mean(ref.fun ** 2)), rel=1e-6)
    assert np.allclose(cov, rms**2 * np.linalg.inv(ref.jac.T @ ref.jac), rtol=1e-3)


@pytest.mark.parametrize("n", [0, 1, 7, 5000])
def test_sector_order_is_lexsorts_order_ties_included(n):
    rng = np.random.default_rng(n)
    sector = rng.integers(0, 180, n)
    radius = np.round(rng.random(n) * 5.0, 1)  # many equal radii: ties keep the input order
    assert np.array_equal(sector_order(sector, radius, 180), np.lexsort((radius, sector)))


def _seen_at_an_angle(erosion_mm, n=180, radius=25.0, centre=(3.0, -2.0), noise=0.05, seed=0, toward=(1.0, 0.5)):
    """Rim samples of a circle whose far half (away from ``toward``) lies eroded inside it."""
    from pinpose.centre import silhouette_weight

    rng = np.random.default_rng(seed)
    t = np.linspace(-np.pi, np.pi, n, endpoint=False)
    xy = np.column_stack([np.cos(t), np.sin(t)]) * radius + centre
    w = silhouette_weight(xy, np.asarray(centre), np.asarray(toward))
    d = (xy - centre) / radius
    return xy - d * (erosion_mm * w)[:, None] + rng.normal(0, noise, (n, 2)), np.asarray(toward)


def test_a_silhouettes_erosion_pulls_the_plain_circle_toward_the_camera_and_the_refit_undoes_it():
    from pinpose.centre import refine_silhouette

    xy, toward = _seen_at_an_angle(0.6)
    plain = fit_circle(xy, 0.8, (10, 60), seed=0)
    t = toward / np.linalg.norm(toward)
    assert (plain["centre"] - [3.0, -2.0]) @ t > 0.15  # toward the camera, by about a third of the erosion
    fit = refine_silhouette(xy, plain, toward)
    assert np.linalg.norm(fit["centre"] - [3.0, -2.0]) < 0.03
    assert fit["erosion_mm"] == pytest.approx(0.6, abs=0.05)
    assert fit["radius"] == pytest.approx(25.0, abs=0.03)


def test_no_erosion_leaves_the_circle_and_too_few_far_samples_leave_it_unchanged():
    from pinpose.centre import refine_silhouette

    xy, toward = _seen_at_an_angle(0.0, seed=1)
    plain = fit_circle(xy, 0.8, (10, 60), seed=0)
    fit = refine_silhouette(xy, plain, toward)
    assert np.linalg.norm(fit["centre"] - plain["centre"]) < 0.02 and fit["erosion_mm"] < 0.03
    if fit["erosion_mm"] > 0:  # refitted: one parameter more to pin down, the same residuals
        assert fit["centre_sd_mm"] > plain["centre_sd_mm"]
    # the camera's half alone: the erosion cannot be told from the centre
    xy, toward = _seen_at_an_angle(0.6, seed=2)
    near = xy[(xy - [3.0, -2.0]) @ toward > 0]
    plain = fit_circle(near, 0.8, (10, 60), seed=0)
    fit = refine_silhouette(near, plain, toward)
    assert fit["erosion_mm"] == 0.0 and np.array_equal(fit["centre"], plain["centre"])
    # an erosion that comes out negative (the far half outside the near half's circle) is no
    # silhouette's: the plain circle stays
    xy, toward = _seen_at_an_angle(-0.6, seed=3)
    plain = fit_circle(xy, 0.8, (10, 60), seed=0)
    fit = refine_silhouette(xy, plain, toward)
    assert fit["erosion_mm"] == 0.0 and np.array_equal(fit["centre"], plain["centre"])


def test_the_jackknife_is_small_on_one_circle_and_large_on_two_outlines():
    rng = np.random.default_rng(3)
    t = np.linspace(-1.2, 1.2, 90)  # a 140 degree arc
    one = np.column_stack([10 * np.cos(t), 10 * np.sin(t)]) + rng.normal(0, 0.1, (90, 2))
    c, r = circle_hyper(one)
    assert circle_jackknife(one, c, r) < 0.3
    # the arc's last third runs on a wider outline (grease beside the rim): one circle through
    # both moves a millimetre or more when either is left out
    two = one.copy()
    two[60:] *= 12.5 / 10
    c, r = circle_hyper(two)
    assert circle_jackknife(two, c, r) > 1.0
    assert circle_jackknife(one[:8], c, r) is None


def test_a_rival_circle_is_the_faces_own_edge_inside_a_circle_pulled_off_it():
    rng = np.random.default_rng(4)
    t = np.linspace(0, 2 * np.pi, 144, endpoint=False)
    face = np.column_stack([10 * np.cos(t), 10 * np.sin(t)]) + rng.normal(0, 0.05, (144, 2))
    # a circle 2 mm to the right, 11.5 mm across its radius, holds the face's edge on the right and
    # an outline beside the face on the upper right (grease); the face's left edge lies inside it
    pulled_c, pulled_r = np.array([1.5, 0.0]), 11.5
    rival = circle_rival(face, pulled_c, pulled_r)
    assert rival is not None and abs(rival["offset_mm"] - 1.5) < 0.2 and abs(rival["radius"] - 10) < 0.2
    assert rival["support"] > 0.8
    assert circle_rival(face, np.zeros(2), 10.0) is None  # its own circle: no run inside it
    # a cut face: the chord's samples lie inside the right circle and fit no pin-sized circle
    cut = face[face[:, 0] < 6.0]
    chord = np.column_stack([np.full(30, 6.0), np.linspace(-7.5, 7.5, 30)])
    assert circle_rival(np.vstack([cut, chord]), np.zeros(2), 10.0) is None

"""Stage 5 — the end-face centre: the paper's slab centroid (Eq. 16–18)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import eig

from .arrays import stable_argsort_small


def slab_centroid(points: np.ndarray) -> np.ndarray:
    """Mean of the points of the chosen slab (Eq. 16–18), mm."""
    return np.asarray(points, dtype=np.float64).mean(axis=0)


# ---------------------------------------------------------------------------------------------
# the robust method: the rim circle (RANSAC → Hyper → geometric Levenberg–Marquardt)
# ---------------------------------------------------------------------------------------------
def circle_from_3(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circumcircles of point triples ``p`` (K, 3, 2): centres (K, 2) and radii (K,); NaN when collinear."""
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    sa, sb, sc = (a**2).sum(1), (b**2).sum(1), (c**2).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
        uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    centre = np.column_stack([ux, uy])
    return centre, np.linalg.norm(a - centre, axis=1)


def circle_ransac(
    xy: np.ndarray, threshold_mm: float, radius_range_mm: tuple[float, float], iterations: int = 300,
    rng: np.random.Generator | None = None, max_eval: int = 1200,
) -> np.ndarray:
    """RANSAC circle: inlier mask of the 3-point circle with most points within ``threshold_mm``.

    Candidate circles outside ``radius_range_mm`` are ignored. Scoring uses at most ``max_eval``
    points (a random subset) and the winner's inliers are taken over all points.
    """
    rng = rng or np.random.default_rng(0)
    n = len(xy)
    if n < 3:
        return np.zeros(n, bool)
    triples = xy[rng.integers(0, n, size=(iterations, 3))]
    centres, radii = circle_from_3(triples)
    ok = np.isfinite(radii) & (radii >= radius_range_mm[0]) & (radii <= radius_range_mm[1])
    if not ok.any():
        return np.zeros(n, bool)
    centres, radii = centres[ok], radii[ok]
    sub = xy if n <= max_eval else xy[rng.choice(n, max_eval, replace=False)]
    # | |q - c| - r | < t  ⇔  max(r - t, 0)² < |q - c|² < (r + t)², with |q - c|² = |q|² - 2 q·c + |c|²
    # as one matrix product: no (circles × points × 2) difference array and no square roots
    mean = sub.mean(axis=0)
    q, c = sub - mean, centres - mean
    d2 = (q * q).sum(axis=1)[None, :] - 2.0 * (c @ q.T)
    d2 += (c * c).sum(axis=1)[:, None]
    lo, hi = np.maximum(radii - threshold_mm, 0.0) ** 2, (radii + threshold_mm) ** 2
    best = int(np.argmax(((d2 > lo[:, None]) & (d2 < hi[:, None])).sum(axis=1)))
    d = xy - centres[best]
    return np.abs(np.hypot(d[:, 0], d[:, 1]) - radii[best]) < threshold_mm


def circle_hyper(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Hyper algebraic circle fit (Al-Sharadqah & Chernov): unbiased to second order, unlike Kasa.

    Returns ``(centre (2,), radius)``.
    """
    mean = xy.mean(axis=0)
    x, y = (xy - mean).T
    z = x * x + y * y
    zmat = np.column_stack([z, x, y, np.ones_like(x)])
    m = zmat.T @ zmat / len(x)
    zbar = z.mean()
    nmat = np.array([[8 * zbar, 0, 0, 2], [0, 1, 0, 0], [0, 0, 1, 0], [2, 0, 0, 0]], dtype=np.float64)
    vals, vecs = eig(m, nmat)
    vals = np.real(vals)
    cand = [i for i in range(4) if np.isfinite(vals[i]) and vals[i] >= -1e-12 and abs(np.real(vecs[0, i])) > 1e-15]
    i = min(cand, key=lambda k: vals[k])
    a = np.real(vecs[:, i])
    centre = np.array([-a[1] / (2 * a[0]), -a[2] / (2 * a[0])])
    radius = float(np.sqrt(a[1] ** 2 + a[2] ** 2 - 4 * a[0] * a[3]) / (2 * abs(a[0])))
    return centre + mean, radius


def levenberg_marquardt(residual_jacobian, p0: np.ndarray, max_iterations: int = 100
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise ``|res(p)|²`` from ``p0`` by Levenberg–Marquardt with Marquardt's diagonal damping.

    ``residual_jacobian(p)`` returns the residuals (N,) and their Jacobian (N, len(p)). It stops
    when a step lowers the cost by less than 1e-10 of it or moves no parameter by more than 1e-9 of
    its size. Returns the parameters, the residuals and the Jacobian there.
    """
    p = np.asarray(p0, dtype=np.float64).copy()
    res, jac = residual_jacobian(p)
    cost, damping = float(res @ res), 1e-3
    for _ in range(max_iterations):
        jtj, grad = jac.T @ jac, jac.T @ res
        try:
            step = np.linalg.solve(jtj + damping * np.diag(np.diag(jtj)), -grad)
        except np.linalg.LinAlgError:
            break
        trial = p + step
        res_t, jac_t = residual_jacobian(trial)
        cost_t = float(res_t @ res_t)
        if cost_t <= cost:
            done = cost - cost_t <= 1e-10 * cost or np.abs(step).max() <= 1e-9 * (np.abs(trial).max() + 1e-9)
            p, res, jac, cost = trial, res_t, jac_t, cost_t
            damping = max(0.1 * damping, 1e-12)
            if done:
                break
        else:
            damping *= 10.0
            if damping > 1e10:
                break
    return p, res, jac


def _circle_residual(xy: np.ndarray, weight: np.ndarray | None):
    """``p -> (res, jac)`` of ``|q - c| - r (+ δ·weight)`` over ``xy``, p = (cx, cy, r[, δ])."""
    def residual_jacobian(p):  # d(|q - c| - r)/d(cx, cy, r) = (-(q - c)/|q - c|, -1); d/dδ = weight
        dx, dy = xy[:, 0] - p[0], xy[:, 1] - p[1]
        dist = np.maximum(np.hypot(dx, dy), 1e-12)
        jac = np.empty((len(xy), len(p)))
        jac[:, 0] = -dx / dist
        jac[:, 1] = -dy / dist
        jac[:, 2] = -1.0
        res = dist - p[2]
        if weight is not None:
            jac[:, 3] = weight
            res = res + p[3] * weight
        return res, jac
    return residual_jacobian


def _covariance(res: np.ndarray, jac: np.ndarray) -> tuple[float, np.ndarray]:
    """RMS residual and the parameters' covariance ``rms² (JᵀJ)⁻¹`` (inf where singular)."""
    rms = float(np.sqrt(float(res @ res) / max(len(res), 1)))
    try:
        cov = max(rms, 1e-3) ** 2 * np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((jac.shape[1],) * 2, np.inf)
    return rms, cov


def circle_geometric(xy: np.ndarray, centre: np.ndarray, radius: float,
                     max_iterations: int = 100) -> tuple[np.ndarray, float, float, np.ndarray]:
    """Orthogonal-distance circle refinement (Levenberg–Marquardt, :func:`levenberg_marquardt`).

    Minimises the sum of squared distances ``(|q - c| - r)²`` from ``(centre, radius)``, with the
    analytic Jacobian. Written out rather than through :func:`scipy.optimize.least_squares` (same
    minimum to 1e-6 mm on the rim and side-wall fits of real scenes, half the time: its per-call
    overhead is most of a fit on 100–200 points).

    Returns centre, radius, RMS residual and the 3×3 covariance of (cx, cy, r) from the Jacobian
    (``rms² (JᵀJ)⁻¹``), which says how well a partial arc pins the centre down.
    """
    xy = np.asarray(xy, dtype=np.float64)
    p, res, jac = levenberg_marquardt(_circle_residual(xy, None), np.r_[centre, radius], max_iterations)
    rms, cov = _covariance(res, jac)
    return p[:2], float(p[2]), rms, cov


def circle_eroded(xy: np.ndarray, centre: np.ndarray, radius: float, weight: np.ndarray,
                  max_iterations: int = 100) -> tuple[np.ndarray, float, float, float, np.ndarray]:
    """:func:`circle_geometric` with the samples eroded: each sample lies ``δ·weight`` inside the
    circle, ``δ`` (mm) fitted with the centre and radius.

    Returns centre, radius, ``δ``, RMS residual and the 4×4 covariance of (cx, cy, r, δ).
    """
    xy = np.asarray(xy, dtype=np.float64)
    weight = np.asarray(weight, dtype=np.float64)
    p, res, jac = levenberg_marquardt(_circle_residual(xy, weight), np.r_[centre, radius, 0.0], max_iterations)
    rms, cov = _covariance(res, jac)
    return p[:2], float(p[2]), float(p[3]), rms, cov


def silhouette_weight(xy: np.ndarray, centre: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Per rim sample, how squarely it faces away from the camera: ``max(0, -cos)`` of its angle
    round ``centre`` from ``toward`` (the camera's direction in the face's plane); 0 on the half
    the camera looks at, 1 opposite it."""
    d = xy - centre
    t = toward / max(float(np.hypot(*toward)), 1e-12)
    return np.clip(-(d @ t) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12), 0.0, None)


def refine_silhouette(xy: np.ndarray, fit: dict, toward: np.ndarray, max_erosion_mm: float = 1.0,
                      min_samples: int = 5) -> dict | None:
    """Refit a rim circle whose far side is a silhouette, eroded by the camera.

    Seen at an angle, a face's rim is two different edges: on the half toward the camera the face
    bends over into its chamfer and wall, which the camera sees, so the outermost face points lie
    at the rim; on the far half the face stands in front of the plate, and the outermost points
    the camera returns there lie inside the rim (the pixel grid's last hit short of the silhouette,
    mixed and flying pixels at the depth jump, a camera's edge filter). The plain circle is pulled
    toward the camera by about half that erosion. This fits the erosion ``δ`` with the circle: the
    samples ``xy[fit["inliers"]]`` are taken to lie ``δ·w`` inside it, ``w`` their
    :func:`silhouette_weight`.

    Parameters
    ----------
    xy : (N, 2) the rim samples the circle ``fit`` (:func:`fit_circle`'s) was fitted on, mm.
    toward : (2,) the camera's direction from the centre, in the same plane.
    max_erosion_mm : an erosion outside ``(0, max_erosion_mm]`` is no silhouette's: the fit is
        returned unchanged (with ``erosion_mm`` 0).
    min_samples : fewer inliers than this on either half (weight above 0.5, weight 0) leave the
        fit unchanged: the erosion cannot be told from the centre.

    Returns
    -------
    dict or None : ``fit`` with ``centre``, ``radius``, ``rms`` and ``centre_sd_mm`` of the eroded
        fit (the last from the 4×4 covariance) and ``erosion_mm`` (``δ``); ``fit`` itself with
        ``erosion_mm`` 0 where it is kept; None for no ``fit``.
    """
    if fit is None:
        return None
    p = xy[fit["inliers"]]
    weight = silhouette_weight(p, fit["centre"], np.asarray(toward, dtype=np.float64))
    if np.count_nonzero(weight > 0.5) < min_samples or np.count_nonzero(weight == 0.0) < min_samples:
        return {**fit, "erosion_mm": 0.0}
    c, r, delta, rms, cov = circle_eroded(p, fit["centre"], fit["radius"], weight)
    if not (0.0 < delta <= max_erosion_mm) or not np.all(np.isfinite(cov[:2, :2])):
        return {**fit, "erosion_mm": 0.0}
    return {**fit, "centre": c, "radius": r, "rms": rms, "erosion_mm": delta,
            "centre_sd_mm": float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))}


def polar(xy: np.ndarray, centre: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Sector index (of ``bins`` equal sectors, the first starting at angle -π) and radius (mm)
    of each point of ``xy`` around ``centre``: the sectors of :func:`arc_coverage` and
    :func:`rim_samples`."""
    d = xy - centre
    k = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * bins).astype(np.intp) % bins
    return k, np.hypot(d[:, 0], d[:, 1])


def sector_order(sector: np.ndarray, radius: np.ndarray, bins: int) -> np.ndarray:
    """The order of points by sector, then by radius, ties in input order: ``np.lexsort((radius,
    sector))``, as a stable sort by radius and then a stable radix sort by sector
    (:func:`pinpose.arrays.stable_argsort_small`; a third faster than ``lexsort`` on a face's points)."""
    order = np.argsort(radius, kind="stable")
    return order[stable_argsort_small(sector[order], bins)]


def arc_coverage(xy: np.ndarray, centre: np.ndarray, bins: int = 36) -> float:
    """Fraction of ``bins`` equal angular sectors around ``centre`` that hold at least one point."""
    idx, _ = polar(xy, centre, bins)
    return float(len(np.unique(idx)) / bins)


def fit_circle(xy: np.ndarray, threshold_mm: float = 0.8, radius_range_mm: tuple[float, float] = (10.0, 60.0),
               seed: int = 0, iterations: int = 200, coverage_bins: int = 36) -> dict | None:
    """Robust circle: RANSAC inliers → Hyper fit → geometric refinement on the inliers (re-selected once).

    Returns ``None`` when fewer than 8 inliers are found, else a dict with ``centre``, ``radius``,
    ``rms``, ``inliers`` (mask), ``coverage`` (fraction of ``coverage_bins`` equal sectors, 10° by
    default, that hold an inlier: points sampled one per sector, as the rim is, need no finer
    sectors than theirs) and ``centre_sd_mm`` (the centre's standard deviation from the fit's
    covariance).
    """
    rng = np.random.default_rng(seed)
    inl = circle_ransac(xy, threshold_mm, radius_range_mm, iterations, rng)
    if inl.sum() < 8:
        return None
    c, r = circle_hyper(xy[inl])
    c, r, rms, cov = circle_geometric(xy[inl], c, r)
    for _ in range(2):  # re-select the inliers around the refined circle (a fit on the same set again changes nothing)
        new = np.abs(np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) - r) < threshold_mm
        if new.sum() < 8 or np.array_equal(new, inl):
            break
        inl = new
        c, r, rms, cov = circle_geometric(xy[inl], c, r)
    if not (radius_range_mm[0] * 0.8 <= r <= radius_range_mm[1] * 1.2):
        return None
    return {"centre": c, "radius": r, "rms": rms, "inliers": inl, "coverage": arc_coverage(xy[inl], c, coverage_bins),
            "centre_sd_mm": float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))}


def circle_jackknife(xy: np.ndarray, centre: np.ndarray, radius: float, parts: int = 3) -> float | None:
    """How far a circle's centre moves when a contiguous part of its arc is left out (mm).

    The samples ``xy`` (a fitted circle's inliers) are ordered round ``centre``, starting after
    their widest angular gap, and cut into ``parts`` runs of equal count; the circle is refitted
    geometrically (:func:`circle_geometric`, from ``centre`` and ``radius``) without each run in
    turn. Returns the largest distance of a refitted centre from ``centre``; None with fewer than
    ``4 * parts`` samples. One circle through every sample moves little (noise, amplified on a
    short arc); samples from two outlines, a rim and something beside it, pull the refits apart.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) < 4 * parts:
        return None
    d = xy - centre
    a = np.arctan2(d[:, 1], d[:, 0])
    order = np.argsort(a, kind="stable")
    ang = a[order]
    gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
    order = np.roll(order, -(int(np.argmax(gaps)) + 1))
    runs = np.array_split(order, parts)
    shift = 0.0
    for k in range(parts):
        keep = np.concatenate([runs[j] for j in range(parts) if j != k])
        c, _, _, _ = circle_geometric(xy[keep], centre, radius)
        shift = max(shift, float(np.hypot(*(c - centre))))
    return shift


def circle_rival(xy: np.ndarray, centre: np.ndarray, radius: float, short_mm: float = 0.8,
                 threshold_mm: float = 0.8, min_run: int = 8,
                 radius_range_mm: tuple[float, float] = (7.0, 60.0)) -> dict | None:
    """A second circle among a circle's samples: the one through its longest run of samples inside it.

    The samples ``xy`` are ordered round ``centre``; the longest run of consecutive samples (round
    the circle) that lie more than ``short_mm`` inside ``radius`` is fitted with a circle of its
    own (Hyper, then geometric). A face's own edge inside a circle pulled off it by something beside
    the rim is such a run, and its circle passes through the rest of the face's edge too; a chord
    (a cut face) fits no circle of a pin's size, and a dropout's ragged edge few other samples.

    Returns
    -------
    dict or None : ``offset_mm`` (the rival centre's distance from ``centre``), ``radius``,
        ``support`` (the share of all samples within ``threshold_mm`` of the rival circle) and
        ``run`` (the run's length); None with no run of ``min_run`` samples or a rival radius
        outside ``radius_range_mm``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) < min_run:
        return None
    d = xy - centre
    order = np.argsort(np.arctan2(d[:, 1], d[:, 0]), kind="stable")
    short = (radius - np.hypot(d[order, 0], d[order, 1])) > short_mm
    if not short.any():
        return None
    if short.all():
        run = order
    else:  # the longest run round the circle: start after a sample that is not short
        start = int(np.argmin(short)) + 1
        s_r, o_r = np.roll(short, -start), np.roll(order, -start)
        edges = np.flatnonzero(np.diff(np.r_[0, s_r.astype(np.int8), 0]))
        begins, ends = edges[::2], edges[1::2]
        k = int(np.argmax(ends - begins))
        run = o_r[begins[k]:ends[k]]
    if len(run) < min_run:
        return None
    c, r = circle_hyper(xy[run])
    if not np.isfinite(r) or not (radius_range_mm[0] <= r <= radius_range_mm[1]):
        return None
    c, r, _, _ = circle_geometric(xy[run], c, r)
    if not (radius_range_mm[0] <= r <= radius_range_mm[1]):
        return None
    support = float(np.mean(np.abs(np.hypot(*(xy - c).T) - r) < threshold_mm))
    return {"offset_mm": float(np.hypot(*(c - centre))), "radius": float(r), "support": support, "run": int(len(run))}


def pull_in(xy: np.ndarray, centre: np.ndarray, by_mm: np.ndarray) -> np.ndarray:
    """Move each point toward ``centre`` by ``by_mm`` (never past it)."""
    d = xy - centre
    r = np.hypot(d[:, 0], d[:, 1])
    scale = np.clip(1.0 - by_mm / np.maximum(r, 1e-9), 0.0, 1.0)
    return centre + d * scale[:, None]


def rim_samples(xy: np.ndarray, centre: np.ndarray, bins: int = 180, quantile: float = 0.97) -> np.ndarray:
    """The face's rim: in each of ``bins`` angular sectors around ``centre``, the point at the
    ``quantile`` of the sector's radii (the outermost point when the sector holds few points; a
    high quantile rather than the maximum keeps single flying pixels off the rim)."""
    idx, rad = polar(xy, centre, bins)
    order = sector_order(idx, rad, bins)
    sorted_idx = idx[order]
    starts = np.flatnonzero(np.r_[True, sorted_idx[1:] != sorted_idx[:-1]])
    ends = np.r_[starts[1:], len(order)]
    pick = starts + np.floor(quantile * (ends - starts - 1)).astype(int)
    return xy[order[pick]]

import numpy as np
import pytest

import pinpose
from pinpose import robust
from pinpose.centre import polar
from pinpose.pin import find_end_face_height
from pinpose.testing import analytic_scene, plate_pose

from conftest import angle_deg, two_joints


def _err(p, s):
    return float(np.linalg.norm(np.subtract(p.center_mm, s["center_mm"])))


@pytest.mark.parametrize("tilt", [0, 15, 30, 40])
def test_robust_is_accurate_at_oblique_views_without_a_pin_range(tilt):
    s = analytic_scene(seed=tilt, tilt_deg=(tilt, 0.3 * tilt, 10), diameter_mm=55, protrusion_mm=30, width=480, height=360)
    r = pinpose.locate(s["points"], method="robust", segmentation="none")
    p = r.pins[0]
    assert p.status == "ok" and p.confidence > 0.5
    assert _err(p, s) < 0.3
    assert angle_deg(p.normal, s["normal"]) < 0.3
    assert p.quality["diameter_mm"] == pytest.approx(55, abs=1.0)
    assert p.quality["pin_range_mm"][0] < 30 < p.quality["pin_range_mm"][1]


def test_robust_with_a_missing_sector_of_the_end_face():
    s = analytic_scene(seed=5, tilt_deg=(20, 0, 0), diameter_mm=60, protrusion_mm=35, width=480, height=360)
    pts = s["points"]
    rot_n = s["normal"]
    d = pts - s["center_mm"]
    on_face = np.abs(d @ rot_n) < 1.5
    u = np.cross(rot_n, [1, 0, 0]); u /= np.linalg.norm(u)
    v = np.cross(rot_n, u)
    ang = np.arctan2(d @ v, d @ u)
    hole = on_face & (ang > 0.2) & (ang < 1.6)  # ~80° of the face returns nothing
    pts = pts[~hole]
    paper = pinpose.locate(pts, method="paper", segmentation="none", pin_range_mm=s["pin_range_mm"]).pins[0]
    robust = pinpose.locate(pts, method="robust", segmentation="none").pins[0]
    assert _err(robust, s) < 0.4
    assert _err(paper, s) > 2 * _err(robust, s)


def test_two_pins_sorted_by_angle_from_the_optical_axis():
    a = analytic_scene(seed=1, offset_mm=(-150, 0), tilt_deg=(5, 0, 0), plate_mm=200, width=640, height=360, hfov_deg=60)
    b = analytic_scene(seed=2, offset_mm=(60, 0), tilt_deg=(5, 0, 0), plate_mm=200, width=640, height=360, hfov_deg=60,
                       diameter_mm=45, protrusion_mm=25)
    pts = np.vstack([a["points"][a["points"][:, 0] < -45], b["points"][b["points"][:, 0] > -35]])
    r = pinpose.locate(pts, method="robust", segmentation="none")
    assert len(r.pins) == 2
    assert _err(r.pins[0], b) < 0.5 and _err(r.pins[1], a) < 0.5
    assert r.pins[0].quality["diameter_mm"] == pytest.approx(45, abs=1.0)


def test_end_face_height_ignores_a_washer():
    rng = np.random.default_rng(0)
    face = rng.normal(32, 0.3, 3000)
    side = rng.uniform(0, 32, 400)
    washer = rng.normal(5, 0.3, 3500)  # a bigger ring, lower than the face
    assert find_end_face_height(np.concatenate([face, side, washer])) == pytest.approx(32, abs=0.2)


def test_end_face_height_ignores_a_washer_much_wider_than_the_pin():
    """A small pin in a heavy washer: the washer's annulus holds six times the face's points (at 0.3
    of the largest peak the washer's top was taken for the face, 13 mm low); a few stray returns
    spread above the face form no peak of their own."""
    rng = np.random.default_rng(1)
    face = rng.normal(20, 0.3, 600)
    side = rng.uniform(7, 20, 150)
    washer = rng.normal(7, 0.3, 3600)
    stray = rng.uniform(21, 60, 60)
    assert find_end_face_height(np.concatenate([face, side, washer, stray])) == pytest.approx(20, abs=0.2)


def test_end_face_height_ignores_a_larger_washer_just_below_the_face():
    """A small pin standing 5 mm over its washer's top: the washer is the larger peak and less than
    6 mm below (where a face under grease would be), but the face is a sharp flat layer over the
    thin side wall, so it stays the face."""
    rng = np.random.default_rng(2)
    face = rng.normal(12, 0.3, 600)
    side = rng.uniform(7, 12, 60)
    washer = rng.normal(7, 0.3, 3000)
    assert find_end_face_height(np.concatenate([face, side, washer])) == pytest.approx(12, abs=0.2)


def test_end_face_height_looks_through_a_grease_layer():
    rng = np.random.default_rng(0)
    face = rng.normal(32, 0.3, 3000)
    grease = rng.normal(35, 0.5, 1200)
    assert find_end_face_height(np.concatenate([face, grease, rng.uniform(0, 32, 300)])) == pytest.approx(32, abs=0.2)


def test_end_face_height_over_its_chamfer_and_a_thick_washer():
    """A small pin standing 3.6 mm over a thick washer: its chamfer fills the 1-3 mm under the face,
    so the face is no sharp peak over that window, but its points are a flat layer (within
    0.75 mm) and it stays the face; the washer's far larger top, 3.6 mm lower, is not taken."""
    import math

    rng = np.random.default_rng(4)
    face = rng.normal(11.5, 0.15, 3000)
    chamfer = rng.uniform(9.2, 11.3, 1200)
    washer = rng.normal(7.9, 0.15, 25000)
    wall = rng.uniform(0.0, 7.9, 800)
    h = np.concatenate([face, chamfer, washer, wall])
    assert find_end_face_height(h) == pytest.approx(11.5, abs=0.3)
    assert find_end_face_height(h, core_ratio=math.inf) == pytest.approx(7.9, abs=0.3)  # stop 25's rule


def test_end_face_height_looks_through_grease_domes():
    """Grease blobs are domes: they spread their points over their whole height (a plateau with
    noise maxima, no sharp layer), so a noise maximum on top of them does not win over the face
    just below, which holds more points."""
    rng = np.random.default_rng(3)
    face = rng.normal(32, 0.3, 2500)
    domes = rng.uniform(32.3, 36.5, 1800)
    side = rng.uniform(0, 32, 300)
    assert find_end_face_height(np.concatenate([face, domes, side])) == pytest.approx(32, abs=0.3)


def test_sparse_pin_scores_lower_and_bad_figures_are_rejected(scene):
    from pinpose.confidence import score

    pts = scene["points"]
    dense = pinpose.locate(pts, method="robust", segmentation="none").pins[0]
    keep = (scene["labels"] == 1) | (np.random.default_rng(0).uniform(size=len(pts)) < 0.04)
    sparse = pinpose.locate(pts[keep], method="robust", segmentation="none").pins[0]
    assert sparse.confidence < dense.confidence
    conf, reason = score({**dense.quality, "rim_fraction": 0.05})
    assert conf == 0.0 and reason == "RIM_NOT_SEEN"
    # a well-seen side wall does not stand in for the end face's own rim
    side_only = {**dense.quality, "rim_fraction": 0.58, "face_rim_fraction": 0.0, "centre_source": "side_wall"}
    assert score(side_only) == (0.0, "RIM_NOT_SEEN")
    conf, reason = score({**dense.quality, "circle_rms_mm": 1.4, "plane_rmse_mm": 1.8})
    assert conf < 0.5 and reason == "LOW_CONFIDENCE"


def test_plate_without_pin_is_refused(scene):
    from pinpose.errors import PinposeError

    with pytest.raises(PinposeError) as exc:
        pinpose.locate(scene["points"][scene["labels"] == 1], method="robust", segmentation="none")
    assert exc.value.code == "NO_PIN"


def test_end_face_height_of_a_noise_free_face():
    assert find_end_face_height(np.full(500, 35.0)) == pytest.approx(35.0)
    assert find_end_face_height(np.r_[np.full(500, 35.0), np.linspace(0, 35, 50)]) == pytest.approx(35.0)


def test_network_labels_mark_the_region_and_veto_non_pins(scene):
    from pinpose.errors import PinposeError
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.robust import locate_robust

    rng = np.random.default_rng(0)
    pts = scene["points"]
    clutter = rng.uniform([-300, -300, 700], [300, 300, 900], (20000, 3))  # a background the network rejects
    allp = np.vstack([pts, clutter])
    ragged = np.r_[scene["labels"], np.zeros(len(clutter), np.uint8)]
    flip = rng.uniform(size=len(pts)) < 0.3  # 30% of the pin / plate points mislabelled
    ragged[: len(pts)][flip] = rng.integers(0, 3, flip.sum())
    opts = make_options(method="robust")
    found = locate_robust(allp, opts, Timer(), labels=ragged)
    assert np.linalg.norm(found[0]["center_mm"] - scene["center_mm"]) < 0.3
    assert found[0]["quality"]["network_pin_vote"] > 0.5
    assert found[0]["quality"]["search"] == "network_roi"
    no_pin = np.where(ragged == 2, 1, ragged).astype(np.uint8)[: len(pts)]  # the network sees plate but no pin
    # the network's region gives no pin: the whole cloud is searched by geometry
    again = locate_robust(pts, opts, Timer(), labels=no_pin)
    assert again[0]["quality"]["search"] == "whole_cloud" and "network_pin_vote" not in again[0]["quality"]
    assert np.linalg.norm(again[0]["center_mm"] - scene["center_mm"]) < 0.3
    nothing = locate_robust(pts, opts, Timer(), labels=np.zeros(len(pts), np.uint8))  # the network sees nothing
    assert nothing[0]["quality"]["search"] == "whole_cloud"


def test_without_the_geometry_fallback_the_network_veto_stands(scene, monkeypatch):
    from pinpose import robust
    from pinpose.errors import PinposeError
    from pinpose.options import make_options
    from pinpose.pipeline import Timer

    monkeypatch.setattr(robust, "GEOMETRY_FALLBACK", False)
    no_pin = np.where(scene["labels"] == 2, 1, scene["labels"]).astype(np.uint8)
    with pytest.raises(PinposeError) as exc:
        robust.locate_robust(scene["points"], make_options(method="robust"), Timer(), labels=no_pin)
    assert exc.value.code == "NO_PIN"


def test_a_washer_taken_for_the_end_face_is_refused():
    """A ring (washer / retaining ring) has no points near its centre: END_FACE_IS_A_RING."""
    from pinpose import confidence

    good = {"plane_inliers": 5000, "end_face_points": 2000, "rim_fraction": 0.9, "end_face_height_mm": 20.0,
            "centre_source": "face_rim", "end_face_fill": 1.02, "circle_rms_mm": 0.2}
    assert confidence.score(good) == (1.0, None)
    assert confidence.score({**good, "end_face_fill": 0.02}) == (0.0, "END_FACE_IS_A_RING")
    assert confidence.score({**good, "end_face_fill": 2.3}) == (0.0, "END_FACE_NOT_A_DISC")
    assert confidence.score({**good, "end_face_fill": None})[1] is None  # not measured: no verdict


def test_end_face_fill_of_a_real_face(scene):
    p = pinpose.locate(scene["points"], method="robust", segmentation="none").pins[0]
    assert 0.7 < p.quality["end_face_fill"] < 1.4 and p.quality["plane_sampling"] >= 1
    assert p.quality["face_beyond_rim"] < 0.05  # nothing at the face's height outside its rim


def test_end_face_fill_counts_what_stands_on_the_face():
    """Grease over the face's middle hides the face: no ring. A washer's bore holds nothing at the
    face's height and a pin's shaft there stands far higher: still a ring."""
    g = np.mgrid[-20:20:0.4, -20:20:0.4].reshape(2, -1).T
    r = np.hypot(*g.T)
    w_face, half = 30.0, 1.2
    disc, ring = g[r < 15], g[(r > 9.5) & (r < 15)]
    blob = g[r <= 9.5]  # a cap of grease over the face's middle, 1.5-4 mm high
    blob_w = w_face + 1.5 + 2.5 * np.sqrt(np.clip(1 - (np.hypot(*blob.T) / 9.5) ** 2, 0, 1))
    fill = lambda face, uv, w: robust.end_face_fill(np.hypot(*face.T), uv, w, np.zeros(2), 15.0, w_face, half)
    assert fill(disc, disc, np.full(len(disc), w_face)) == pytest.approx(1.0, abs=0.05)
    assert fill(ring, ring, np.full(len(ring), w_face)) < 0.1  # an empty bore
    uv, w = np.vstack([ring, blob]), np.r_[np.full(len(ring), w_face), blob_w]
    assert fill(ring, uv, w) == pytest.approx(1.0, abs=0.05)  # grease on the face
    shaft_w = np.full(len(blob), w_face + 12.0)  # what the bore holds stands 12 mm higher
    assert fill(ring, uv, np.r_[np.full(len(ring), w_face), shaft_w]) < 0.1
    bolt_w = w_face + 5.3 + np.random.default_rng(0).normal(0, 0.15, len(blob))  # a bolt's flat end
    assert fill(ring, uv, np.r_[np.full(len(ring), w_face), bolt_w]) < 0.1  # through a nut: a ring


def test_grease_over_the_middle_of_the_face_is_no_ring():
    """Grease blobs 1.5-4 mm high over the face's middle (the face under them unseen): located, and
    not refused as a washer (END_FACE_IS_A_RING)."""
    s = analytic_scene(seed=8, tilt_deg=(15, 5, 0), diameter_mm=32, protrusion_mm=22, distance_mm=400,
                       plate_mm=140, width=640, height=480)
    n, c = s["normal"], s["center_mm"]
    u = np.cross(n, [1.0, 0, 0]); u /= np.linalg.norm(u)
    v = np.cross(n, u)
    d = s["points"] - c
    covered = (np.abs(d @ n) < 1.0) & (np.hypot(d @ u, d @ v) < 10.0)
    rng = np.random.default_rng(2)
    k = int(covered.sum())
    rad = 10.0 * np.sqrt(rng.uniform(0, 1, k))
    a = rng.uniform(0, 2 * np.pi, k)
    hgt = 1.5 + 2.5 * np.sqrt(1 - (rad / 10.0) ** 2)
    blob = c + (rad * np.cos(a))[:, None] * u + (rad * np.sin(a))[:, None] * v - hgt[:, None] * n
    p = pinpose.locate(np.vstack([s["points"][~covered], blob]), method="robust", segmentation="none").pins[0]
    assert p.status == "ok" and _err(p, s) < 0.3
    assert 0.7 < p.quality["end_face_fill"] < 1.4


def test_a_disc_cut_from_a_larger_flat_is_not_an_end_face():
    """face_beyond_rim: about 0 when the face ends at its rim, about 1 when the flat goes on."""
    from pinpose import confidence
    from pinpose.robust import face_beyond_rim, pin_coordinates

    rng = np.random.default_rng(5)
    axis = np.array([0.0, 0.0, 1.0])  # the plate normal, away from the camera
    origin = np.zeros(3)  # on the plate
    _, _, rot = pin_coordinates(origin[None], origin, axis)

    def disc(r_max, n, height_mm):  # a flat disc of uniform density, height_mm toward the camera
        r, a = r_max * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
        uv = np.c_[r * np.cos(a), r * np.sin(a)]
        return origin + uv @ rot[:, :2].T - axis * height_mm + rng.normal(0, 0.1, (n, 3))

    face = disc(25.0, 4000, 20.0)
    larger_flat = disc(45.0, 13000, 20.0)  # the same height and density, going on to 45 mm
    washer = disc(45.0, 13000, 5.0)
    washer = washer[np.hypot(*(washer @ rot[:, :2]).T) > 25.0]  # around the pin, 15 mm lower
    args = (origin, axis, rot, np.zeros(2), 25.0, 20.0, 1.2, len(face))
    assert face_beyond_rim(np.vstack([face, washer]), *args) < 0.02
    assert face_beyond_rim(larger_flat, *args) > 0.7
    assert face_beyond_rim(None, *args) is None
    good = {"plane_inliers": 5000, "end_face_points": 2000, "rim_fraction": 0.9, "end_face_height_mm": 20.0,
            "centre_source": "face_rim", "end_face_fill": 1.02, "circle_rms_mm": 0.2, "face_beyond_rim": 0.0}
    assert confidence.score(good) == (1.0, None)
    assert confidence.score({**good, "face_beyond_rim": 0.8}) == (0.0, "END_FACE_UNBOUNDED")


def test_a_flat_going_on_past_one_side_of_the_rim_is_not_an_end_face():
    """face_beyond_rim by sector: a bar's rounded end (the flat goes on past one side) passes the
    whole ring's limit but fills the ring's sectors on that side."""
    from pinpose import confidence
    from pinpose.robust import face_beyond_rim, pin_coordinates

    rng = np.random.default_rng(6)
    axis, origin = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    _, _, rot = pin_coordinates(origin[None], origin, axis)
    density = 4000 / (np.pi * 25.0**2)
    uv = rng.uniform([-25, -25], [80, 25], (int(density * 105 * 50), 2))  # a 50 mm bar, its end round
    uv = uv[(uv[:, 0] >= 0) | (np.hypot(*uv.T) <= 25.0)]
    bar_end = origin + uv @ rot[:, :2].T - axis * 20.0 + rng.normal(0, 0.1, (len(uv), 3))
    n_face = int(np.count_nonzero(np.hypot(*uv.T) <= 25.0))
    args = (origin, axis, rot, np.zeros(2), 25.0, 20.0, 1.2, n_face)
    whole = face_beyond_rim(bar_end, *args)
    sectors = face_beyond_rim(bar_end, *args, sectors=8)
    assert 0.15 < whole < 0.3  # the whole ring's limit lets it pass ...
    assert sectors.shape == (8,) and sectors.max() > 0.8  # ... its sectors toward the bar do not
    assert sectors[[3, 4]].max() < 0.05  # the round end: nothing past the rim there
    assert np.isclose(sectors.mean(), whole)  # equal sectors: their mean is the whole ring's ratio
    good = {"plane_inliers": 5000, "end_face_points": 2000, "rim_fraction": 0.9, "end_face_height_mm": 20.0,
            "centre_source": "face_rim", "end_face_fill": 1.02, "circle_rms_mm": 0.2, "face_beyond_rim": whole}
    assert confidence.score(good) == (1.0, None)
    assert confidence.score({**good, "face_beyond_rim_sector": float(sectors.max())}) == (0.0, "END_FACE_UNBOUNDED")
    # the limit (stop 31: 0.35) sits above every correct pose of the development records (0.27)
    assert confidence.score({**good, "face_beyond_rim_sector": 0.3}) == (1.0, None)
    assert confidence.score({**good, "face_beyond_rim_sector": 0.38}) == (0.0, "END_FACE_UNBOUNDED")


def test_a_rim_seen_in_part_is_accepted_when_the_side_wall_agrees():
    """A face rim seen over a third of its circle is refused alone, accepted when the side wall
    (a second, independent circle) puts the centre within a millimetre of it."""
    from pinpose import confidence

    partial = {"plane_inliers": 5000, "end_face_points": 3000, "end_face_height_mm": 30.0, "end_face_fill": 0.8,
               "circle_rms_mm": 0.1, "centroid_offset_mm": 15.0, "face_beyond_rim": 0.0,
               "face_rim_fraction": 0.36, "rim_fraction": 0.36, "side_wall_fraction": 0.0,
               "centre_source": "face_rim", "rim_wall_disagreement_mm": 0.0, "rim_in_view": 1.0}
    assert confidence.score(partial) == (0.0, "RIM_NOT_SEEN")
    assert confidence.score({**partial, "rim_in_view": 0.4}) == (0.0, "END_FACE_OUT_OF_FRAME")
    # no rim circle at all: the face's outermost points at the view's edge say where the rest went
    none = {**partial, "centre_source": "centroid", "rim_fraction": 0.0, "face_rim_fraction": 0.0,
            "rim_in_view": None, "rim_at_view_edge": 0.3}
    assert confidence.score(none) == (0.0, "END_FACE_OUT_OF_FRAME")
    assert confidence.score({**none, "rim_at_view_edge": 0.0}) == (0.0, "RIM_NOT_SEEN")
    assert confidence.score({**none, "rim_at_view_edge": None}) == (0.0, "RIM_NOT_SEEN")
    both = {**partial, "centre_source": "face_rim+side_wall", "side_wall_fraction": 0.4,
            "rim_fraction": 0.4, "rim_wall_disagreement_mm": 0.6}
    assert confidence.corroborated(both)
    assert confidence.score(both) == (1.0, None)
    assert confidence.score({**both, "rim_in_view": 0.4}) == (1.0, None)
    # cues that disagree, or a wall seen too little, corroborate nothing
    assert confidence.score({**both, "rim_wall_disagreement_mm": 1.5}) == (0.0, "RIM_NOT_SEEN")
    assert confidence.score({**both, "side_wall_fraction": 0.15}) == (0.0, "RIM_NOT_SEEN")
    assert confidence.score({**both, "side_wall_fraction": 0.22, "face_rim_fraction": 0.22})[1] is None  # 20 % each suffice
    assert confidence.score({**both, "face_rim_fraction": 0.1}) == (0.0, "RIM_NOT_SEEN")
    # the other limits still hold
    assert confidence.score({**both, "end_face_fill": 0.1}) == (0.0, "END_FACE_IS_A_RING")


def test_in_box_matches_the_reference_test():
    from pinpose.robust import in_box

    rng = np.random.default_rng(3)
    pts = rng.uniform(-100, 100, (20000, 3))
    pts[:50] = np.round(pts[:50] / 10) * 10  # points on the box faces
    lo, hi = np.array([-30.0, -10.0, 0.0]), np.array([40.0, 20.0, 50.0])
    ref = np.flatnonzero(np.all((pts >= lo) & (pts < hi), axis=1))
    assert np.array_equal(in_box(pts, lo, hi), ref) and len(ref) > 100


def test_a_region_dominated_by_another_face_still_gives_the_pin(scene):
    """A joint region with more of another steel face than of plate: the dominant plane of the
    region is that face, not the plate; the network's plate points give the right one."""
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.robust import locate_robust

    rng = np.random.default_rng(1)
    pts, lab = scene["points"], scene["labels"]
    c = scene["center_mm"]
    n_plate = int((lab == 1).sum())
    # a dense wall through the joint, tilted 50 degrees to the plate, three times the plate's points
    uv = rng.uniform(-120, 120, (3 * n_plate, 2))
    t = np.radians(50)
    wall = c + np.column_stack([uv[:, 0], uv[:, 1] * np.cos(t), 40 + uv[:, 1] * np.sin(t)])
    wall += rng.normal(0, 0.2, wall.shape)
    allp = np.vstack([pts, wall])
    labels = np.r_[lab, np.zeros(len(wall), np.uint8)]
    found = locate_robust(allp, make_options(method="robust"), Timer(), labels=labels)
    ok = [f for f in found if f["status"] == "ok"]
    assert ok and np.linalg.norm(ok[0]["center_mm"] - c) < 0.3


def test_a_pin_touching_a_bar_is_split_out_by_the_network_labels(scene, monkeypatch):
    """A keeper bar lying against the pin joins it in one off-plate group too wide for a pin; the
    points the network calls pin pick the pin out of it, and the geometry measures it."""
    import pinpose.robust as robust
    from pinpose.errors import PinposeError
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.plane import signed_distance

    pts, lab, c, n = scene["points"], scene["labels"], scene["center_mm"], scene["normal"]
    rng = np.random.default_rng(2)
    # the plate frame: n away from the camera, two in-plane axes
    e1 = np.cross(n, [1.0, 0, 0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    base = c + n * scene["protrusion_mm"]  # the pin's axis point on the plate
    # sparser than the end face, so the group's own dominant plane is the face and a search of
    # the group for pins standing off that plane finds none
    x, y = np.meshgrid(np.arange(scene["diameter_mm"] / 2 - 1, 260, 2.5), np.arange(-12, 12, 2.5))
    x = np.r_[x.ravel(), -x.ravel()]  # a strap on either side of the pin
    y = np.r_[y.ravel(), y.ravel()]
    bar = base + x.reshape(-1, 1) * e1 + y.reshape(-1, 1) * e2 - 12.0 * n  # its top 12 mm off the plate
    bar += rng.normal(0, 0.1, bar.shape)
    allp = np.vstack([pts, bar])
    labels = np.r_[lab, np.zeros(len(bar), np.uint8)]
    opts = make_options(method="robust")
    found = robust.locate_robust(allp, opts, Timer(), labels=labels)
    ok = [f for f in found if f["status"] == "ok"]
    assert ok and ok[0]["quality"]["search"] == "network_roi"
    assert np.linalg.norm(ok[0]["center_mm"] - c) < 0.3
    assert abs(signed_distance(bar[:1], n, base)[0] + 12.0) < 0.5  # the bar is where the test says
    monkeypatch.setattr(robust, "voted_pins", lambda *a, **k: [])
    monkeypatch.setattr(robust, "GEOMETRY_FALLBACK", False)
    with pytest.raises(PinposeError, match="no pin"):  # without the split the pin is lost
        robust.locate_robust(allp, opts, Timer(), labels=labels)


def test_a_pin_cut_by_the_image_edge_is_refused_as_out_of_frame():
    s = analytic_scene(seed=3)
    pts = s["points"]
    c = s["center_mm"]
    x0 = (c[0] - 0.45 * s["diameter_mm"] / 2) / c[2]  # an image column through the end face: ~35 % of the rim left of it
    left = pts[:, 0] / pts[:, 2] < x0
    cut = pinpose.locate(pts[left], method="robust", segmentation="none").pins[0]  # the frame ends there
    assert cut.status == "rejected" and cut.reason == "END_FACE_OUT_OF_FRAME"
    assert cut.quality["rim_in_view"] < 0.5 and cut.quality["rim_fraction"] < 0.42
    # the same part of the face missing inside the view (the plate beyond it still seen): not the frame
    hidden = pinpose.locate(pts[left | (s["labels"] == 1)], method="robust", segmentation="none").pins[0]
    assert hidden.status == "rejected" and hidden.reason == "RIM_NOT_SEEN"
    assert hidden.quality["rim_in_view"] == 1.0
    whole = pinpose.locate(pts, method="robust", segmentation="none").pins[0]
    assert whole.status == "ok" and whole.quality["rim_in_view"] == 1.0


def test_the_image_edge_is_not_taken_for_the_rim(monkeypatch):
    s = analytic_scene(seed=3)
    pts, c = s["points"], s["center_mm"]
    x0 = (c[0] - 0.45 * s["diameter_mm"] / 2) / c[2]  # the frame ends across the face: ~35 % of the rim in view
    cut = pts[pts[:, 0] / pts[:, 2] < x0]
    p = pinpose.locate(cut, method="robust", segmentation="none").pins[0]
    # only the rim in view counts as seen, and the circle is the rim's: the cut's straight edge is no part of it
    assert p.quality["face_rim_fraction"] <= p.quality["rim_in_view"]
    assert 0.2 < p.quality["rim_at_view_edge"] < 0.5  # the sectors that end at the cut
    whole = pinpose.locate(pts, method="robust", segmentation="none").pins[0]
    assert whole.quality["rim_at_view_edge"] == 0.0
    assert abs(whole.quality["end_face_extent_mm"] - 0.5 * s["diameter_mm"]) < 2.0
    assert np.linalg.norm(np.subtract(p.center_mm, c)) < 0.2 and abs(p.quality["diameter_mm"] - 60.0) < 0.7
    monkeypatch.setattr(robust, "at_view_edge", lambda q, b, margin_mm=3.0: np.zeros(len(q), bool))
    blind = pinpose.locate(cut, method="robust", segmentation="none").pins[0]
    # the cut's edge counted as rim: more "rim" seen and a circle pulled off the pin's
    assert blind.quality["face_rim_fraction"] > p.quality["face_rim_fraction"]
    assert np.linalg.norm(np.subtract(blind.center_mm, c)) > 2 * np.linalg.norm(np.subtract(p.center_mm, c))


def test_at_view_edge_marks_points_within_the_margin_of_the_views_extent():
    bounds = np.array([[-0.5, -0.4], [0.5, 0.4]])
    z = 600.0
    p = np.array([[-0.5 * z + 1.0, 0.0, z], [0.5 * z - 5.0, 0.0, z], [0.0, 0.4 * z - 2.9, z], [0.0, 0.0, z]])
    assert robust.at_view_edge(p, bounds).tolist() == [True, False, True, False]
    assert robust.at_view_edge(p, bounds, margin_mm=6.0).tolist() == [True, True, True, False]


def test_stray_pin_labels_away_from_the_joint_fall_back_to_the_networks_plate(scene, monkeypatch):
    """The network calls the plate plate, misses the pin and calls a few points elsewhere pin: the
    region around those finds nothing, and the plate's region, searched by geometry, finds the pin
    before the whole cloud is searched."""
    import pinpose.robust as robust
    from pinpose.options import make_options
    from pinpose.pipeline import Timer

    pts, lab, c = scene["points"], scene["labels"], scene["center_mm"]
    labels = np.where(lab == 1, 1, 0).astype(np.uint8)
    far = np.linalg.norm(pts - c, axis=1)
    stray = np.argsort(-far * (lab == 1))[:80]  # plate points at the corner farthest from the pin
    labels[stray] = 2
    assert far[stray].min() > robust.PIN_ROI_MM + scene["diameter_mm"]
    found = robust.locate_robust(pts, make_options(method="robust"), Timer(), labels=labels)
    ok = [f for f in found if f["status"] == "ok"]
    assert len(ok) == 1 and ok[0]["quality"]["search"] == "network_plate"
    assert np.linalg.norm(ok[0]["center_mm"] - c) < 0.3
    monkeypatch.setattr(robust, "PLATE_FALLBACK", False)  # without it only the whole cloud finds it
    found = robust.locate_robust(pts, make_options(method="robust"), Timer(), labels=labels)
    assert [f["quality"]["search"] for f in found if f["status"] == "ok"] == ["whole_cloud"]


def test_a_further_joints_pin_with_its_plate_around_it_is_not_vetoed():
    """A second joint's plate stands off the first: its pin and the plate around it make one group
    of pin size, mostly plate; the network's pin labels on its upper half still count."""
    import pinpose.robust as robust
    from pinpose.options import make_options
    from pinpose.pipeline import Timer

    a = analytic_scene(seed=4, offset_mm=(-60.0, 0.0))
    b = analytic_scene(seed=5, diameter_mm=50.0, protrusion_mm=30.0, distance_mm=470.0, offset_mm=(120.0, 0.0),
                       plate_mm=120.0)
    # b's plate stands 30 mm in front of a's; the network calls b's pin plate but for its end face
    hb = -(b["points"] - b["center_mm"]) @ b["normal"] + 30.0  # height above b's plate
    lab_b = np.where((b["labels"] == 2) & (hb > 25.0), 2, np.minimum(b["labels"], 1)).astype(np.uint8)
    pts = np.vstack([a["points"], b["points"]])
    labels = np.r_[a["labels"], lab_b]
    grp = b["labels"] > 0
    assert robust.pin_vote(lab_b[grp]) < robust.MIN_PIN_VOTE  # the whole group would be vetoed
    found = robust.locate_robust(pts, make_options(method="robust"), Timer(), labels=labels)
    ok = [f for f in found if f["status"] == "ok"]
    assert len(ok) == 2
    for s in (a, b):
        assert min(np.linalg.norm(f["center_mm"] - s["center_mm"]) for f in ok) < 0.3


def test_a_sparse_whole_face_shows_its_whole_rim():
    """Far or dark, a face has a few hundred points and its rim is sampled in fewer than 36
    sectors: the share of the rim seen is counted in those sectors, so a whole face is not
    refused for a rim it could not show."""
    s = analytic_scene(seed=1, width=240, height=180, distance_mm=900, tilt_deg=(10.0, 5.0, 0.0))
    p = pinpose.locate(s["points"], method="robust", segmentation="none").pins[0]
    assert p.quality["end_face_points"] < 24 * 25  # the rim is sampled in 24 sectors
    assert p.quality["rim_fraction"] > 24 / 36  # more than 36 sectors of 10° could ever hold
    assert p.status == "ok" and np.linalg.norm(np.subtract(p.center_mm, s["center_mm"])) < 1.0


def test_every_reason_code_is_explained_and_the_summary_says_it(tmp_path):
    import subprocess
    import sys

    from pinpose import confidence
    from pinpose.io import write_ply

    codes = ({lim.code for lim in confidence.HARD_LIMITS} | {r.code for r in confidence.RULES}
             | {"END_FACE_OUT_OF_FRAME", "LOW_CONFIDENCE"})
    assert codes <= set(confidence.REASON_TEXT)
    s = analytic_scene(seed=3)
    pts, c = s["points"], s["center_mm"]
    x0 = (c[0] - 0.45 * s["diameter_mm"] / 2) / c[2]
    write_ply(tmp_path / "cut.ply", pts[pts[:, 0] / pts[:, 2] < x0])
    r = subprocess.run([sys.executable, "-m", "pinpose", "locate", str(tmp_path / "cut.ply"), "--segmentation", "none"],
                       capture_output=True, text=True, timeout=120)
    out = " ".join(r.stdout.split())  # the summary wraps lines
    assert "END_FACE_OUT_OF_FRAME: the end face runs out of the image: aim the camera at the pin" in out, r.stdout
    assert "rim_fraction 0.25 < 0.42" in out, r.stdout  # and the figure that refused it


def test_explain_agrees_with_score_on_random_poses():
    """The first failed limit or rule of :func:`explain` is :func:`score`'s reason, and with none
    the product of its ramp factors is the confidence, over figures drawn around their limits."""
    from pinpose import confidence

    rng = np.random.default_rng(7)
    limits = {lim.key: lim.limit for lim in confidence.HARD_LIMITS}
    keys = sorted(set(limits) | {r.key for r in confidence.RAMPS} | {"face_outside", "rim_short_share", "end_face_rectangularity",
                                                                     "side_wall_fraction", "rim_wall_disagreement_mm"})
    for _ in range(400):
        q = {k: float(limits.get(k, 1.0) * rng.uniform(0.3, 2.5)) for k in keys if rng.uniform() < 0.9}
        q["centre_source"] = str(rng.choice(["face_rim", "face_rim+side_wall", "side_wall", "centroid"]))
        q["geometry_only"] = bool(rng.uniform() < 0.3)
        mpd = None if rng.uniform() < 0.5 else float(rng.uniform(15, 40))
        conf, code = confidence.score(q, mpd)
        checks = confidence.explain(q, mpd)
        failed = [c.code for c in checks if c.kind != "ramp" and not c.passed]
        if failed:
            assert (conf, code) == (0.0, failed[0])
        else:
            assert conf == pytest.approx(float(np.prod([c.factor for c in checks if c.kind == "ramp"])))
            assert code == (None if conf >= confidence.THRESHOLD else "LOW_CONFIDENCE")
        assert (confidence.why(q, mpd) == "") == (code is None)


def test_explain_gives_every_verdict_in_order_and_why_names_the_one_that_refused():
    from pinpose import confidence

    good = {"plane_inliers": 5000, "plane_rmse_mm": 0.2, "end_face_points": 900, "rim_fraction": 0.95,
            "face_rim_fraction": 0.95, "end_face_height_mm": 30.0, "pin_span_mm": 50.0, "end_face_fill": 1.0,
            "face_beyond_rim": 0.0, "end_face_extent_ratio": 1.0, "face_beyond_rim_sector": 0.0,
            "centre_source": "face_rim", "circle_rms_mm": 0.2, "centroid_offset_mm": 0.5, "tilt_deg": 0.3,
            "face_outside": 0.0, "rim_short_share": 0.0}
    checks = confidence.explain(good)
    assert all(c.passed for c in checks) and confidence.why(good) == ""
    # the limits, then the rules, then the ramps, each once
    kinds = [c.kind for c in checks]
    assert kinds == sorted(kinds, key=["limit", "rule", "ramp"].index)
    assert sum(k == "limit" for k in kinds) == len(confidence.HARD_LIMITS)
    assert sum(k == "rule" for k in kinds) == len(confidence.RULES)
    # a refusal's figure, with the limit that applied to this pose
    assert confidence.why({**good, "pin_span_mm": 25.0}) == ""
    assert confidence.why({**good, "pin_span_mm": 25.0}, min_pin_diameter_mm=30.0) == "pin_span_mm 25 < 30"
    assert confidence.score({**good, "pin_span_mm": 25.0}, 30.0) == (0.0, "TOO_SMALL")
    # a part larger than any pin of the cell, only where a largest pin is given
    big = {**good, "diameter_mm": 98.7}
    assert confidence.score(big)[1] is None and confidence.score(big, max_pin_diameter_mm=70.0) == (0.0, "TOO_LARGE")
    assert confidence.why(big, max_pin_diameter_mm=70.0) == "diameter_mm 98.7 > 70"
    assert sum(c.kind == "limit" for c in confidence.explain(big, max_pin_diameter_mm=70.0)) == len(confidence.HARD_LIMITS) + 1
    ring = {**good, "end_face_fill": 0.45}
    assert confidence.why(ring) == "" and confidence.why({**ring, "geometry_only": True}) == "end_face_fill 0.45 < 0.5"
    # a rule names its figures; low confidence names the ramps below 1 and their factors
    wide = {**good, "face_outside": 0.35, "end_face_extent_ratio": 1.9}
    assert confidence.score(wide) == (0.0, "END_FACE_UNBOUNDED")
    assert confidence.why(wide) == "face_outside 0.35, end_face_extent_ratio 1.9"
    noisy = {**good, "circle_rms_mm": 1.2, "plane_rmse_mm": 1.5}
    conf, code = confidence.score(noisy)
    assert code == "LOW_CONFIDENCE"
    assert confidence.why(noisy) == ("plane_rmse_mm 1.5 (good 0.6, bad 2) → 0.36; "
                                     "circle_rms_mm 1.2 (good 0.4, bad 1.5) → 0.27")
    # a rim corroborated by the side wall: no rim limits apply, nor the rim ramp
    both = {**good, "centre_source": "face_rim+side_wall", "rim_fraction": 0.3, "face_rim_fraction": 0.3,
            "side_wall_fraction": 0.3, "rim_wall_disagreement_mm": 0.5}
    assert "rim_fraction" not in {c.keys[0] for c in confidence.explain(both) if c.kind != "rule"}
    assert confidence.score(both) == (1.0, None)


def _mushroomed_short_pin(seed: int, tilt=(25.0, 10.0, 0.0)) -> dict:
    """A pin 18 mm proud whose top 6 mm are beaten out: 2 mm on average, 1 to 3 mm around the rim
    (a hammered end is rarely beaten out evenly), and its face spread with the lip."""
    s = analytic_scene(seed=seed, diameter_mm=64.0, protrusion_mm=18.0, tilt_deg=tilt, noise_mm=0.05)
    rot, origin = plate_pose(500.0, tilt)
    loc = (s["points"] - origin) @ rot
    r, th = np.hypot(loc[:, 0], loc[:, 1]), np.arctan2(loc[:, 1], loc[:, 0])
    flare = 2.0 + 1.0 * np.cos(th - 0.7)
    lip = (s["labels"] == 2) & (loc[:, 2] > 12.0)
    grow = np.where(loc[:, 2] > 17.7, r / 32.0, ((loc[:, 2] - 12.0) / 6.0) ** 2) * flare
    loc[:, :2] *= np.where(lip, (r + grow) / np.maximum(r, 1e-9), 1.0)[:, None]
    s["points"] = loc @ rot.T + origin
    return s


def test_a_short_mushroomed_pin_is_measured_on_its_shaft():
    """The rim of a beaten-out face is not concentric with the pin (0.8 mm off here); on a short
    pin the side wall below the lip, not the lip, gives the axis."""
    for seed in range(3):
        s = _mushroomed_short_pin(seed)
        p = pinpose.locate(s["points"], method="robust", segmentation="none").pins[0]
        assert p.status == "ok"
        assert "side_wall" in p.quality["centre_source"]
        assert abs(p.quality["diameter_mm"] - 64.0) < 0.2  # the shaft's, not the lip's
        assert np.linalg.norm(np.subtract(p.center_mm, s["center_mm"])) < 0.3


@pytest.mark.parametrize("share, kept", [(0.9, True), (0.2, False)])
def test_further_joints_are_searched_and_kept_when_the_network_confirms_them(scene, monkeypatch, share, kept):
    from pinpose import robust
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.segment import infer

    pts, labels, second = two_joints(scene)
    asked = []

    def fake_share(points, center_mm, normal, radius_mm, weights=None, seed=0):
        asked.append(np.asarray(center_mm))
        return share, 300

    monkeypatch.setattr(infer, "pin_share_at", fake_share)
    default = robust.locate_robust(pts, make_options(method="robust"), Timer(), labels=labels)
    assert [f["status"] for f in default] == ["ok"] and not asked  # the network's joint only; nothing asked
    found = robust.locate_robust(pts, make_options(method="robust", further_joints=True), Timer(), labels=labels)
    ok = [f for f in found if f["status"] == "ok"]
    assert len(asked) == 1 and np.linalg.norm(asked[0] - second) < 0.5  # only the pin the network had not found
    assert len(ok) == (2 if kept else 1)
    assert np.linalg.norm(ok[0]["center_mm"] - scene["center_mm"]) < 0.3  # the one nearest the optical axis first
    if kept:
        assert np.linalg.norm(ok[1]["center_mm"] - second) < 0.3
        assert ok[1]["quality"]["search"] == "whole_cloud" and ok[1]["quality"]["network_pin_share"] == share


def test_the_network_centred_on_a_pin_calls_its_face_pin():
    from pinpose.segment.infer import pin_share_at

    s = analytic_scene(seed=3)
    n, c = np.asarray(s["normal"], float), np.asarray(s["center_mm"], float)
    share, count = pin_share_at(s["points"], c, n, 0.5 * s["diameter_mm"])
    assert share > 0.8 and count > 100
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    on_plate = c + 110.0 * u + s["protrusion_mm"] * n  # a disc of the plate beside the pin
    assert pin_share_at(s["points"], on_plate, n, 0.5 * s["diameter_mm"])[0] < 0.2


def test_the_network_region_found_on_the_segmentations_voxels(scene):
    """``joint_region`` on one point per 2 mm voxel (the voxels the labels were decided on, as
    ``locate`` hands them over) is the per-point region to within a voxel at its edge, and every
    point of a voxel is in or out together."""
    from pinpose.robust import PIN_ROI_MM, joint_region
    from pinpose.segment.data import scene_pools

    rng = np.random.default_rng(2)
    pts = np.vstack([scene["points"], rng.uniform([-400, -400, 600], [400, 400, 900], (40000, 3))])
    rep, _, _, inv = scene_pools(pts, return_inverse=True)
    labels = np.r_[scene["labels"], np.zeros(40000, np.uint8)][rep][inv]  # one label per voxel, as the network gives
    exact = joint_region(pts, labels)
    pooled = joint_region(pts, labels, voxels=(rep, inv))
    from scipy.spatial import cKDTree

    differ = np.setxor1d(exact, pooled)
    assert len(differ) < 0.03 * len(exact)
    d, _ = cKDTree(pts[labels == 2]).query(pts[differ])  # only at the region's edge (cells of 10 mm)
    assert (np.abs(d - PIN_ROI_MM) < 25.0).all()
    member = np.zeros(len(pts), bool)
    member[pooled] = True
    per_voxel = np.bincount(inv, weights=member, minlength=len(rep)) / np.bincount(inv, minlength=len(rep))
    assert set(np.unique(per_voxel)) <= {0.0, 1.0}


def test_a_small_pin_whose_face_is_under_12_mm_in_radius_is_located():
    """The circle fits take faces down to 7 mm in radius (a 24 mm pin with a 3 mm chamfer is 9 mm)."""
    s = analytic_scene(seed=3, tilt_deg=(15, 5, 0), diameter_mm=22, protrusion_mm=18, distance_mm=350,
                       plate_mm=120, width=640, height=480)
    p = pinpose.locate(s["points"], method="robust", segmentation="none").pins[0]
    assert p.status == "ok" and _err(p, s) < 0.3
    assert p.quality["diameter_mm"] == pytest.approx(22, abs=1.0)


def test_a_bolt_sized_cylinder_is_too_small_for_a_pin():
    s = analytic_scene(seed=4, tilt_deg=(15, 5, 0), diameter_mm=16, protrusion_mm=18, distance_mm=350,
                       plate_mm=120, width=640, height=480)
    p = pinpose.locate(s["points"], method="robust", segmentation="none").pins[0]
    assert p.status == "rejected" and p.reason == "TOO_SMALL"
    assert p.quality["pin_span_mm"] < 21


def _ring(radius, n, start_deg=0.0):
    a = np.radians(start_deg) + np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / n
    return radius * np.c_[np.cos(a), np.sin(a)]


def test_covered_rim_flags_samples_with_something_standing_on_them():
    rim = _ring(15.0, 36)
    rng = np.random.default_rng(0)
    a = rng.uniform(0, np.radians(60), 400)  # grease over the first 60° of the rim
    r = rng.uniform(14.0, 19.0, 400)
    above = np.c_[r * np.cos(a), r * np.sin(a)]
    flagged = robust.covered_rim(rim, above, np.zeros(2), 36, robust.COVER_ABOVE_MM)
    ang = np.degrees(np.arctan2(rim[:, 1], rim[:, 0])) % 360
    assert flagged[(ang > 5) & (ang < 55)].all() and not flagged[(ang > 70) & (ang < 350)].any()
    inside = np.c_[np.full(50, 5.0), np.zeros(50)]  # a blob in the face's middle, far inside the rim
    assert not robust.covered_rim(rim, inside, np.zeros(2), 36, robust.COVER_ABOVE_MM).any()


def test_detached_rim_flags_a_band_cut_off_from_the_face_by_a_gap():
    g = np.mgrid[-16:16:0.3, -16:16:0.3].reshape(2, -1).T
    r = np.hypot(*g.T)
    ang = np.degrees(np.arctan2(g[:, 1], g[:, 0])) % 360
    face = g[(r < 12.0) | ((r > 14.5) & (r < 16.0) & (ang < 60))]  # a band past a 2.5 mm gap, over 60°
    from pinpose import centre as ctr
    rim = ctr.rim_samples(face, np.zeros(2), bins=90)
    flagged = robust.detached_rim(rim, polar(face, np.zeros(2), 90), np.zeros(2), 90, 0.3)
    ra = np.degrees(np.arctan2(rim[:, 1], rim[:, 0])) % 360
    assert flagged[(ra > 5) & (ra < 55)].all() and not flagged[(ra > 65) & (ra < 355)].any()


def test_under_face_tells_a_shaft_under_a_lip_from_a_gap():
    g = np.mgrid[-17:17:0.3, -17:17:0.3].reshape(2, -1).T
    face = g[np.hypot(*g.T) < 16.5]  # a face flared to 16.5 mm over a 15 mm shaft
    shaft = _ring(15.0, 200)
    assert robust.under_face(shaft, polar(face, np.zeros(2), 90), np.zeros(2), 90).all()
    ring_face = g[(np.hypot(*g.T) < 12.0)]  # a face that ends at 12 mm: the same points lie in its gap
    assert not robust.under_face(shaft, polar(ring_face, np.zeros(2), 90), np.zeros(2), 90).any()


def test_grease_over_the_rim_does_not_move_the_centre():
    """A blob on the face's edge: a band at the face's height past the rim, its top above the face."""
    s = analytic_scene(seed=7, tilt_deg=(20, 0, 0), diameter_mm=34, protrusion_mm=20, distance_mm=400,
                       plate_mm=140, width=640, height=480)
    n = s["normal"]
    u = np.cross(n, [1.0, 0, 0]); u /= np.linalg.norm(u)
    v = np.cross(n, u)
    rng = np.random.default_rng(1)
    k = 3000
    a = rng.uniform(0.3, 1.5, k)  # about 70° of the rim
    r = np.r_[rng.uniform(18.0, 20.5, k // 2), rng.uniform(15.5, 18.0, k - k // 2)]
    h = np.r_[rng.normal(0, 0.1, k // 2), rng.uniform(2.0, 3.0, k - k // 2)]  # at the face; above it
    blob = s["center_mm"] + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v - h[:, None] * n
    p = pinpose.locate(np.vstack([s["points"], blob]), method="robust", segmentation="none").pins[0]
    assert p.status == "ok" and _err(p, s) < 0.3
    assert p.quality["rim_covered"] > 0.1


def _revolved(profile, step=0.4, seed=0):
    """Points on surfaces of revolution about the camera's z axis (a pin or a bolt seen end on):
    ``profile`` lists (r0, z0, r1, z1) segments (mm), sampled at random about one point per
    ``step``² of area, flat ones included; plus a 160 mm plate at z = 500 around them, and the
    disc inside the first segment's r0 at its z0 (the end face). 0.05 mm noise."""
    rng = np.random.default_rng(seed)
    g = np.mgrid[-80:80:step, -80:80:step].reshape(2, -1).T
    r_out = max(max(a, c) for a, _, c, _ in profile)
    plate = g[np.hypot(*g.T) > r_out]
    face_r, face_z = profile[0][0], profile[0][1]
    disc = g[np.hypot(*g.T) < face_r]
    pts = [np.c_[plate, np.full(len(plate), 500.0)], np.c_[disc, np.full(len(disc), face_z)]]
    for r0, z0, r1, z1 in profile:
        area = np.pi * (r0 + r1) * np.hypot(r1 - r0, z1 - z0)
        n = int(area / step**2)
        t = rng.uniform(0, 1, n)
        if r1 != r0:  # a flat or a cone: uniform in area
            t = (np.sqrt(r0**2 + t * (r1**2 - r0**2)) - r0) / (r1 - r0)
        r, z = r0 + t * (r1 - r0), z0 + t * (z1 - z0)
        a = rng.uniform(0, 2 * np.pi, n)
        pts.append(np.c_[r * np.cos(a), r * np.sin(a), z])
    p = np.vstack(pts)
    return p + rng.normal(0, 0.05, p.shape)


def test_a_bolt_end_on_its_hex_head_is_too_small_but_a_chamfered_small_pin_is_not():
    """The pin's size is measured at its top: a 17 mm bolt end standing 10 mm on a 26 mm head is
    17 mm; a 24 mm pin whose chamfered face is 18 mm across is 24 mm."""
    bolt = _revolved([(8.5, 480.0, 8.5, 490.0),     # the bolt's end, its face at z = 480
                      (8.5, 490.0, 13.0, 490.0),    # the head's top
                      (13.0, 490.0, 13.0, 500.0)])  # the head's side
    p = pinpose.locate(bolt, method="robust", segmentation="none").pins[0]
    assert p.status == "rejected" and p.reason == "TOO_SMALL"
    assert p.quality["pin_span_mm"] == pytest.approx(17, abs=1.0)
    pin = _revolved([(9.0, 480.0, 12.0, 483.0), (12.0, 483.0, 12.0, 500.0)])  # a 3 mm chamfer
    q = pinpose.locate(pin, method="robust", segmentation="none").pins[0]
    assert q.status == "ok" and np.linalg.norm(np.subtract(q.center_mm, [0, 0, 480])) < 0.3
    assert q.quality["pin_span_mm"] == pytest.approx(24, abs=1.0)


def test_min_pin_diameter_sets_the_too_small_limit():
    """A cell with 16 mm pins lowers the limit; one with only large pins can raise it."""
    s = analytic_scene(seed=4, tilt_deg=(15, 5, 0), diameter_mm=16, protrusion_mm=18, distance_mm=350,
                       plate_mm=120, width=640, height=480)
    p = pinpose.locate(s["points"], method="robust", segmentation="none", min_pin_diameter_mm=14).pins[0]
    assert p.status == "ok" and _err(p, s) < 0.3
    big = analytic_scene(seed=3, tilt_deg=(15, 5, 0), diameter_mm=22, protrusion_mm=18, distance_mm=350,
                         plate_mm=120, width=640, height=480)
    q = pinpose.locate(big["points"], method="robust", segmentation="none", min_pin_diameter_mm=30).pins[0]
    assert q.status == "rejected" and q.reason == "TOO_SMALL"
    with pytest.raises(pinpose.PinposeError):
        pinpose.locate(big["points"], method="robust", segmentation="none", min_pin_diameter_mm=-1)


def test_max_pin_diameter_refuses_a_part_larger_than_any_pin():
    """A cell whose pins are at most 50 mm refuses a 60 mm round part TOO_LARGE; at 70 mm it is a pin."""
    s = analytic_scene(seed=5, tilt_deg=(10, -5, 0), diameter_mm=60, protrusion_mm=30)
    p = pinpose.locate(s["points"], method="robust", segmentation="none", max_pin_diameter_mm=70).pins[0]
    assert p.status == "ok" and _err(p, s) < 0.3
    q = pinpose.locate(s["points"], method="robust", segmentation="none", max_pin_diameter_mm=50).pins[0]
    assert q.status == "rejected" and q.reason == "TOO_LARGE" and q.reason_detail.endswith("> 50")
    for bad in (-5, 20):  # not positive; not above min_pin_diameter_mm (21)
        with pytest.raises(pinpose.PinposeError) as e:
            pinpose.locate(s["points"], method="robust", segmentation="none", max_pin_diameter_mm=bad)
        assert e.value.code == "BAD_ARGUMENT"


def test_rim_short_share_sees_a_circle_pulled_off_the_face_but_not_a_missing_part():
    """A circle pulled 2 mm off a face seen over 216° of its rim leaves the rim 0.8-3 mm inside it
    on the far side; a chord or a sector cut from the face leaves samples inside its (right) circle
    too, but deeper, and they do not count."""
    a = np.radians(np.arange(-108, 108, 2.0))
    rim = 12.0 * np.c_[np.cos(a), np.sin(a)]
    assert robust.rim_short_share(rim, {"centre": np.zeros(2), "radius": 12.0}) == 0.0
    pulled = {"centre": np.array([2.0, 0.0]), "radius": 12.5}
    assert robust.rim_short_share(rim, pulled) > 0.5
    assert robust.rim_short_share(rim, None) is None
    rng = np.random.default_rng(0)
    g = np.mgrid[-14:14:0.4, -14:14:0.4].reshape(2, -1).T
    r, ang = np.hypot(*g.T), np.arctan2(g[:, 1], g[:, 0])
    for face in (g[(r < 12) & (g[:, 0] < 0.2 * 12)], g[(r < 12) & (g[:, 0] < 0.5 * 12)],  # chords: 38 % and 20 % cut
                 g[(r < 12) & ((ang < 0.3) | (ang > 1.9))]):  # a sector of 92°
        face = face + rng.normal(0, 0.1, face.shape)
        w = 30.0 + rng.normal(0, 0.1, len(face))
        out = robust.face_rim_circle(face, w, face, w, 1.0, 0)
        assert np.hypot(*out["fit"]["centre"]) < 0.3 and out["short_share"] < 0.02


def test_a_face_circle_on_part_of_the_rim_that_the_face_falls_short_of_is_refused():
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.6, "rim_fraction": 0.6, "rim_short_share": 0.12,
         "circle_rms_mm": 0.2, "end_face_points": 2000, "plane_inliers": 5000, "end_face_height_mm": 30.0}
    assert confidence.score(q) == (0.0, "RIM_AMBIGUOUS")
    assert confidence.score({**q, "rim_short_share": 0.01})[1] is None
    # fresh-then-development seed 86000 scene 34 (greased light pin, accepted 1.88 mm off before
    # stop 35): one counted sample of 44
    assert confidence.score({**q, "rim_short_share": 1 / 44, "face_rim_fraction": 0.47, "rim_fraction": 0.47}) \
        == (0.0, "RIM_AMBIGUOUS")
    assert confidence.score({**q, "face_rim_fraction": 0.9, "rim_fraction": 0.9})[1] is None  # the whole rim pins it down
    assert confidence.score({**q, "centre_source": "face_rim+side_wall"})[1] is None  # the side wall takes part


def test_a_partial_face_circle_on_a_sparse_face_with_its_centroid_far_off_is_refused():
    """Fresh seed 81000 scene 0's figures (far, dark: 475 face points, 58 % of the face rim, the
    centroid 12.1 mm off the circle; accepted 3.0 mm off before stop 34): refused RIM_AMBIGUOUS.
    A dense partial face with the same rim and offset (a sector missing) stays, as does a sparse
    face whose centroid agrees, or whose rim the side wall corroborates."""
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.58, "rim_fraction": 0.58, "rim_short_share": 0.0,
         "circle_rms_mm": 0.33, "end_face_points": 475, "plane_inliers": 1291, "end_face_height_mm": 35.1,
         "centroid_offset_mm": 12.1, "end_face_fill": 0.76}
    assert confidence.score(q) == (0.0, "RIM_AMBIGUOUS")
    assert confidence.score({**q, "end_face_points": 5228})[1] is None  # a partial face, densely seen
    assert confidence.score({**q, "centroid_offset_mm": 1.3})[1] is None  # the centroid agrees
    assert confidence.score({**q, "face_rim_fraction": 0.9, "rim_fraction": 0.9})[1] is None
    assert confidence.score({**q, "centre_source": "face_rim+side_wall"})[1] is None
    assert "end_face_points" in confidence.why(q)


def test_a_partial_face_circle_that_moves_with_a_third_of_its_arc_left_out_is_refused():
    """Fresh-then-development seed 100000 scene 16's figures (a greased light pin, 53 % of the face
    rim, accepted 1.89 mm off at confidence 1.0 before stop 37: its circle through the rim and grease
    beside it moved 1.06 mm with a third of its arc left out): refused RIM_AMBIGUOUS. The most a
    correct development pose in the rule's scope moved (0.69 mm) stays, as does the same circle on
    a well-seen rim or corroborated by the side wall."""
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.53, "rim_fraction": 0.53, "rim_short_share": 0.008,
         "circle_rms_mm": 0.10, "end_face_points": 7138, "plane_inliers": 60000, "end_face_height_mm": 14.2,
         "centroid_offset_mm": 2.6, "end_face_fill": 0.97, "rim_jackknife_mm": 1.06}
    assert confidence.score(q) == (0.0, "RIM_AMBIGUOUS")
    assert "rim_jackknife_mm" in confidence.why(q)
    assert confidence.score({**q, "rim_jackknife_mm": 0.69})[1] is None
    assert confidence.score({**q, "rim_jackknife_mm": None})[1] is None  # not measured: no verdict
    assert confidence.score({**q, "face_rim_fraction": 0.9, "rim_fraction": 0.9})[1] is None
    assert confidence.score({**q, "centre_source": "face_rim+side_wall"})[1] is None


def test_a_partial_face_circle_with_a_rival_a_few_millimetres_off_is_refused():
    """Fresh-then-development seed 104000 scene 39's figures (a greased light pin, 47 % of the face
    rim, accepted 2.03 mm off before stop 37; a rival circle through the face's own edge 2.30 mm
    off): refused RIM_AMBIGUOUS. A rival far off (a chord's circle), none, a well-seen rim or a
    corroborated one: no verdict."""
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.47, "rim_fraction": 0.47, "rim_short_share": 0.0,
         "circle_rms_mm": 0.23, "end_face_points": 14621, "plane_inliers": 60000, "end_face_height_mm": 10.7,
         "centroid_offset_mm": 2.1, "end_face_fill": 0.87, "rim_jackknife_mm": 0.28, "rim_rival_offset_mm": 2.30}
    assert confidence.score(q) == (0.0, "RIM_AMBIGUOUS")
    assert "rim_rival_offset_mm" in confidence.why(q)
    assert confidence.score({**q, "rim_rival_offset_mm": 16.96})[1] is None
    assert confidence.score({**q, "rim_rival_offset_mm": None})[1] is None
    assert confidence.score({**q, "face_rim_fraction": 0.9, "rim_fraction": 0.9})[1] is None
    assert confidence.score({**q, "centre_source": "face_rim+side_wall"})[1] is None


def test_the_face_rim_circle_reports_how_far_it_moves_with_a_third_of_its_arc_left_out():
    rng = np.random.default_rng(1)
    g = np.mgrid[-14:14:0.4, -14:14:0.4].reshape(2, -1).T
    face = g[np.hypot(*g.T) < 12] + rng.normal(0, 0.05, (np.count_nonzero(np.hypot(*g.T) < 12), 2))
    w = 30.0 + rng.normal(0, 0.05, len(face))
    out = robust.face_rim_circle(face, w, face, w, 1.0, 0)
    assert 0.0 <= out["fit"]["jackknife_mm"] < 0.2


def test_scan_subset_of_a_mask_is_every_kth_of_the_masked_points():
    rng = np.random.default_rng(5)
    pts = rng.random((10_001, 3))
    where = rng.random(len(pts)) < 0.4
    k, sub = robust.scan_subset(pts, 500, where)
    assert k == -(-int(where.sum()) // 500)
    assert np.array_equal(sub, pts[where][::k])


def test_a_face_circle_on_part_of_a_wider_flat_is_refused_unbounded():
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.53, "rim_fraction": 0.53, "rim_short_share": 0.0,
         "circle_rms_mm": 0.36, "end_face_points": 12795, "plane_inliers": 86160, "end_face_height_mm": 58.2,
         "face_outside": 0.35, "end_face_extent_ratio": 1.98}  # a member's end, seed 43000 scene 82
    assert confidence.score(q) == (0.0, "END_FACE_UNBOUNDED")
    # greased small pins: many face points past the circle, or a face reaching far, never both
    assert confidence.score({**q, "end_face_extent_ratio": 1.44})[1] is None
    assert confidence.score({**q, "face_outside": 0.15})[1] is None
    assert confidence.score({**q, "face_outside": None})[1] is None


def test_where_the_network_saw_no_pin_a_half_filled_face_is_a_ring():
    from pinpose import confidence

    q = {"centre_source": "face_rim+side_wall", "face_rim_fraction": 1.0, "rim_fraction": 1.0, "side_wall_fraction": 1.0,
         "circle_rms_mm": 0.2, "end_face_points": 5000, "plane_inliers": 50000, "end_face_height_mm": 16.3,
         "end_face_fill": 0.40, "geometry_only": False}  # a wide washer's top, seed 44000 scene 10
    assert confidence.score(q)[1] is None  # the network's pin vote stands beside it
    assert confidence.score({**q, "geometry_only": True}) == (0.0, "END_FACE_IS_A_RING")
    assert confidence.score({**q, "geometry_only": True, "end_face_fill": 0.64})[1] is None


def test_centre_sd_grows_as_less_of_the_rim_is_seen():
    """quality.centre_sd_mm: the circle fits' own 1-sigma centre uncertainty, small on a whole rim,
    larger on half of it, and as large as the error it makes on less (no circle: None)."""
    s = analytic_scene(seed=3, width=320, height=240)
    pts, c = s["points"], s["center_mm"]
    sds = []
    for frac in (None, -0.1, 0.2):  # the whole face, the image's edge past its centre, then short of it
        cut = pts if frac is None else pts[pts[:, 0] / pts[:, 2] < (c[0] - frac * s["diameter_mm"] / 2) / c[2]]
        p = pinpose.locate(cut, method="robust", segmentation="none").pins[0]
        sds.append(p.quality["centre_sd_mm"])
    assert sds[0] < 0.1 < sds[1] < sds[2]
    cut = pts[pts[:, 0] / pts[:, 2] < (c[0] - 0.45 * s["diameter_mm"] / 2) / c[2]]
    assert pinpose.locate(cut, method="robust", segmentation="none").pins[0].quality["centre_sd_mm"] is None


def test_a_face_seen_at_an_angle_is_refitted_for_its_silhouettes_erosion(monkeypatch):
    """A clean simulator scene seen 28° off the pin's axis: the face rim's far half is a
    silhouette, whose last returns fall short of the rim; the refit finds that erosion and moves
    the centre back toward the truth. With the refit off (``SILHOUETTE_MIN_DEG`` above any view)
    the same pin comes back unrefitted, ``rim_erosion_mm`` 0."""
    from pinpose.synth import make_scene

    sc = make_scene(1, conditions=[], n_joints=1, nthreads=1)
    truth = np.asarray(sc.truth["pins"][0]["center_mm"])
    on = pinpose.locate(sc.points, method="robust", segmentation="none").pins[0]
    monkeypatch.setattr(robust, "SILHOUETTE_MIN_DEG", 181.0)
    off = pinpose.locate(sc.points, method="robust", segmentation="none").pins[0]
    assert on.status == off.status == "ok"
    assert off.quality["rim_erosion_mm"] == 0.0 and 0.05 < on.quality["rim_erosion_mm"] < 0.5
    err_on, err_off = (float(np.linalg.norm(np.subtract(p.center_mm, truth))) for p in (on, off))
    assert err_on < err_off - 0.03


def test_a_group_no_pin_is_measured_on_is_searched_with_a_plane_of_its_own(monkeypatch):
    """A further joint whose pin and the part of its plate in view form one off-plate group no
    wider than a pin with its washer: measured as one pin, no end face is found on it; searched
    again with a plane of its own (RECURSE_UNMEASURED), its pin is found. The development scene it
    was made for (light pins, seed 70000 scene 52, pin 1), its points rounded to float32 as in its
    file, searched by geometry on the segmentation's 2 mm pool."""
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.segment import data as D
    from pinpose.synth.dataset import split_scene

    s = split_scene(70000, 52, camera="user-3mp", family="light", nthreads=1)
    pts = s.points.astype(np.float32).astype(np.float64)
    pool = pts[D.scene_pools(pts, D.N_POINTS)[0]]
    far = np.asarray(s.truth["pins"][1]["center_mm"])
    opts = make_options(method="robust", seed=0, ransac_iterations=200)

    def centres():
        found, _ = robust.find_pins(pool, opts, Timer(), bounds=robust.view_bounds(pool))
        return [np.linalg.norm(np.subtract(f["center_mm"], far)) for f in found]

    assert robust.RECURSE_UNMEASURED
    assert min(centres()) < 1.0
    monkeypatch.setattr(robust, "RECURSE_UNMEASURED", False)  # the rule until stop 33: missed
    assert min(centres()) > 100.0


def test_a_deep_search_finds_plates_that_lie_behind_its_planes():
    """Three small pins at 1.1 m whose plates lie behind the planes the search meets first (a wall,
    the members' faces): at the usual depth they are skipped as 'behind the plate'; the deep search
    (robust's whole-cloud fallback) searches those groups again and one level deeper, and finds all
    three. The development scene it was made for (light pins seen by a standard camera, seed 77000
    scene 46), its points rounded to float32 as in its file."""
    from pinpose.options import make_options
    from pinpose.pipeline import Timer
    from pinpose.synth.dataset import split_scene

    s = split_scene(77000, 46, family="light", nthreads=1)
    pts = s.points.astype(np.float32).astype(np.float64)
    truth = [np.asarray(p["center_mm"]) for p in s.truth["pins"]]
    opts = make_options(method="robust", seed=0)
    bounds = robust.view_bounds(pts)

    def found(deep):
        pins, _ = robust.find_pins(pts, opts, Timer(), bounds=bounds, deep=deep)
        return sum(any(np.linalg.norm(np.subtract(f["center_mm"], t)) < 1.5 for f in pins) for t in truth)

    assert len(truth) == 3
    assert found(False) == 0
    assert found(True) == 3


def test_rectangularity_of_discs_polygons_and_rectangles():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-1, 1, (20000, 2))
    disc = xy[np.hypot(*xy.T) < 1]
    turn = np.array([[0.8, 0.6], [-0.6, 0.8]])
    assert robust.rectangularity(disc) == pytest.approx(np.pi / 4, abs=0.01)
    assert robust.rectangularity(disc[disc[:, 0] > 0.3]) < 0.86  # a disc cut by a chord
    assert robust.rectangularity((xy * [13.0, 7.5]) @ turn) > 0.99  # a turned rectangle
    t = np.linspace(0, 2 * np.pi, 7)[:-1]
    assert robust.rectangularity(np.c_[np.cos(t), np.sin(t)]) == pytest.approx(0.75)  # a regular hexagon
    assert robust.rectangularity(xy[:2]) is None and robust.rectangularity(np.c_[t, 2 * t]) is None  # a line


@pytest.mark.parametrize("section, tilt", [((22.0, 22.0), (10.0, -20.0, 0.0)), ((40.0, 40.0), (25.0, 0.0, 10.0))])
def test_a_square_posts_end_is_refused_as_no_disc(section, tilt):
    """A member's square end standing off a plate (fresh seed 82000 scene 13: a 26 x 15 mm post
    accepted at no pin before stop 35) is refused END_FACE_NOT_A_DISC; a round pin of its width
    seen so is accepted."""
    kw = dict(seed=1, protrusion_mm=60.0, distance_mm=400.0, tilt_deg=tilt, width=1280, height=960)
    post = pinpose.locate(analytic_scene(section_mm=section, **kw)["points"], segmentation="none").pins
    assert [(p.status, p.reason) for p in post] == [("rejected", "END_FACE_NOT_A_DISC")]
    assert post[0].quality["end_face_rectangularity"] > 0.95
    s = analytic_scene(diameter_mm=section[0], **kw)
    pins = pinpose.locate(s["points"], segmentation="none").pins
    assert [p.status for p in pins] == ["ok"] and pins[0].quality["end_face_rectangularity"] < 0.82
    assert _err(pins[0], s) < 0.5


def test_a_rectangular_face_past_its_circle_is_refused_but_a_slit_disc_is_not():
    from pinpose import confidence

    q = {"centre_source": "face_rim", "face_rim_fraction": 0.5, "rim_fraction": 0.5, "circle_rms_mm": 0.36,
         "end_face_points": 9739, "plane_inliers": 513931, "end_face_height_mm": 134.1, "pin_span_mm": 31.4,
         "end_face_fill": 0.81, "face_outside": 0.08, "end_face_extent_ratio": 1.34, "end_face_rectangularity": 0.98}
    assert confidence.score(q) == (0.0, "END_FACE_NOT_A_DISC")  # seed 82000 scene 13's figures
    assert confidence.why(q) == "end_face_rectangularity 0.98, end_face_extent_ratio 1.34"
    assert confidence.score({**q, "end_face_extent_ratio": 1.0})[1] is None  # a disc seen through a slit
    assert confidence.score({**q, "end_face_rectangularity": 0.86})[1] is None  # a greased light pin
    assert confidence.score({**q, "end_face_rectangularity": None})[1] is None  # not measured


def _box_surface(lo, hi, step=0.7):
    """Points on an axis-aligned box's top and walls (local plate frame, mm)."""
    xs, ys, zs = (np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi))
    x, y = np.meshgrid(xs, ys, indexing="ij")
    out = [np.c_[x.ravel(), y.ravel(), np.full(x.size, hi[2])]]
    for xw in (lo[0], hi[0]):
        y, z = np.meshgrid(ys, zs, indexing="ij")
        out.append(np.c_[np.full(y.size, xw), y.ravel(), z.ravel()])
    for yw in (lo[1], hi[1]):
        x, z = np.meshgrid(xs, zs, indexing="ij")
        out.append(np.c_[x.ravel(), np.full(x.size, yw), z.ravel()])
    return np.vstack(out)


def test_a_pin_in_one_group_with_a_taller_part_is_found_under_it(monkeypatch):
    """A pin joined in the plate's plane (a bar lying between) to a taller square post: the group's
    highest face, the post's, is measured and refused; the group is searched again without the
    post's column and the pin is found (stop 35: three pins so missed on development splits with
    clutter). Without that search, the pin is missed."""
    tilt = (10.0, 5.0, 0.0)
    s = analytic_scene(seed=1, diameter_mm=40.0, protrusion_mm=25.0, distance_mm=450.0, tilt_deg=tilt,
                       width=1280, height=960)
    rot, origin = plate_pose(450.0, tilt)
    local = np.vstack([_box_surface((42, -12, 0), (66, 12, 70)),  # the post, 70 mm tall
                       _box_surface((18, -5, 0), (44, 5, 5))])  # the bar, 5 mm thick
    pts = np.vstack([s["points"], origin + local @ rot.T + np.random.default_rng(0).normal(0, 0.2, local.shape)])
    pins = pinpose.locate(pts, segmentation="none").pins
    assert [(p.status, p.reason) for p in pins] == [("ok", None), ("rejected", "END_FACE_NOT_A_DISC")]
    assert _err(pins[0], s) < 0.3
    monkeypatch.setattr(robust, "PEEL_REFUSED", False)
    assert [p.reason for p in pinpose.locate(pts, segmentation="none").pins] == ["END_FACE_NOT_A_DISC"]


def test_part_column_takes_the_top_patch_nearest_the_centre_and_its_walls():
    rng = np.random.default_rng(2)
    post = rng.uniform([40, -10], [60, 10], (800, 2))  # a post's top at 70 mm
    pin_face = rng.uniform(-15, 15, (1500, 2))  # another face at the same height
    wall = np.c_[np.full(100, 61.5), rng.uniform(-10, 10, 100)]  # the post's wall seen just outside
    bar = np.c_[rng.uniform(16, 38, 300), rng.uniform(-4, 4, 300)]  # low steel between them
    uv = np.vstack([post, pin_face, wall, bar])
    top = np.r_[np.ones(len(post) + len(pin_face), bool), np.zeros(len(wall) + len(bar), bool)]
    col = robust.part_column(uv, top, np.array([50.0, 0.0]))
    n1, n2, n3 = len(post), len(post) + len(pin_face), len(post) + len(pin_face) + len(wall)
    assert col[:n1].all() and col[n2:n3].all()  # the post's top and the wall beside it
    assert not col[n1:n2].any() and col[n3:].mean() < 0.3  # not the other face, little of the bar
    assert not robust.part_column(uv, np.zeros(len(uv), bool), np.zeros(2)).any()

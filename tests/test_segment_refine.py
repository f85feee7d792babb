from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pinpose.segment.refine import drop_stray_pins, refine_labels, refine_plate
from pinpose.testing import analytic_scene


def _iou(truth, pred, cls):
    t, p = truth == cls, pred == cls
    return (t & p).sum() / max((t | p).sum(), 1)


def _plate_frame(s):
    """The analytic joint's end-face centre, its normal toward the camera and two unit vectors in
    the plate's plane."""
    c, n = np.asarray(s["center_mm"]), -np.asarray(s["normal"])
    u = np.cross(n, [1.0, 0.0, 0.0]); u /= np.linalg.norm(u)
    return c, n, u, np.cross(n, u)


def _network_like_labels():
    """An analytic joint whose network labels go wrong the way the coarse pass does: the plate
    far from the pin called background, and steel behind and beside the joint called plate."""
    s = analytic_scene(seed=3, plate_mm=300.0, tilt_deg=(15.0, -10.0, 0.0), noise_mm=0.2)
    pts, truth = s["points"], s["labels"].astype(np.uint8)
    rng = np.random.default_rng(0)
    c, n, u, v = _plate_frame(s)  # n: toward the camera
    # the inner clevis plate 30 mm behind the outer one, seen where it reaches past the outer
    # plate's outline, and a bar off to the side: background
    a, b = rng.uniform(-250, 250, (2, 60000))
    behind = c - n * (30.0 + 35.0) + a[:, None] * u + b[:, None] * v
    plate_uv = np.column_stack([(pts[truth == 1] - c) @ u, (pts[truth == 1] - c) @ v])
    hidden = np.isfinite(cKDTree(plate_uv).query(np.column_stack([a, b]), k=1, distance_upper_bound=5.0)[0])
    behind = behind[~hidden][:20000]
    bar = c + np.array([260.0, 0.0, 40.0]) + rng.normal(0, 8, (5000, 3))
    pts = np.vstack([pts, behind, bar])
    truth = np.r_[truth, np.zeros(len(behind) + len(bar), np.uint8)]
    net = truth.copy()
    far = np.linalg.norm(np.cross(pts - c, n), axis=1) > 90.0
    net[(truth == 1) & far] = 0  # the coarse pass loses the plate away from the pin
    net[len(s["points"]): len(s["points"]) + 8000] = 1  # part of the inner plate called plate
    net[-2000:] = 1  # and part of the bar
    return pts, truth, net, s


def test_plate_labels_follow_the_plate_that_carries_the_pin():
    pts, truth, net, s = _network_like_labels()
    assert _iou(truth, net, 1) < 0.6
    out = refine_plate(pts, net, seed=0)
    assert _iou(truth, out, 1) > 0.97
    # pin labels change only on the plate itself (the pin's foot at the plate's level)
    changed = (out == 2) != (net == 2)
    assert changed.sum() < 0.02 * (net == 2).sum()
    assert out.dtype == np.uint8 and out.shape == net.shape
    assert np.array_equal(out, refine_plate(pts, net, seed=0))  # seeded


def test_without_a_pin_standing_on_it_no_plane_is_grown():
    pts, truth, net, _ = _network_like_labels()
    no_pin = np.where(net == 2, 0, net).astype(np.uint8)
    assert np.array_equal(refine_plate(pts, no_pin, seed=0), no_pin)


def test_small_stray_pin_clusters_become_background():
    pts, truth, net, _ = _network_like_labels()
    rng = np.random.default_rng(1)
    stray = np.asarray(pts[truth == 2].mean(0)) + np.array([0.0, 200.0, 30.0]) + rng.normal(0, 3, (150, 3))
    pts2 = np.vstack([pts, stray])
    net2 = np.r_[net, np.full(len(stray), 2, np.uint8)]
    out = drop_stray_pins(pts2, net2)
    assert (out[-len(stray):] == 0).all()  # the stray patch
    assert np.array_equal(out[: len(net)], net)  # the pin itself is kept
    both = refine_labels(pts2, net2)
    assert (both[-len(stray):] == 0).all() and _iou(np.r_[truth, np.zeros(len(stray), np.uint8)], both, 1) > 0.97


def test_a_stray_pin_patch_does_not_keep_far_steel_called_plate():
    """Other steel at the end face's height far from the joint, called plate, with a stray pin
    patch on it: the patch is no pin, so it protects none of the plate labels around it."""
    pts, truth, net, s = _network_like_labels()
    c, n, u, v = _plate_frame(s)  # n: toward the camera; c: the end face's centre
    rng = np.random.default_rng(2)
    a, b = rng.uniform(-40, 40, (2, 3000))
    flat = c + 350.0 * u + a[:, None] * u + b[:, None] * v + rng.normal(0, 0.2, (3000, 1)) * n
    pts2 = np.vstack([pts, flat])
    net2 = np.r_[net, np.ones(len(flat), np.uint8)]
    net2[-60:] = 2  # a stray pin patch on it
    out = refine_labels(pts2, net2)
    assert (out[-len(flat):] == 0).all()
    assert _iou(np.r_[truth, np.zeros(len(flat), np.uint8)], out, 1) > 0.97


def test_the_plate_beyond_a_shadow_is_plate_too():
    """A strip with no returns (a shadow, a bar lying across) cuts the plate in two; the far part,
    which the pin does not stand on, is half plate to the network and all plate after."""
    pts, truth, net, s = _network_like_labels()
    c, n, u, _ = _plate_frame(s)
    along = (pts - c) @ u
    keep = ~((along > 95.0) & (along < 110.0))  # the shadow
    pts, truth, net = pts[keep], truth[keep], net[keep].copy()
    beyond = (truth == 1) & ((pts - c) @ u > 110.0)
    net[beyond] = np.where(np.arange(beyond.sum()) % 2 == 0, 1, 0)
    out = refine_plate(pts, net, seed=0)
    assert (out[beyond] == 1).mean() > 0.98


def test_a_washer_between_the_pin_and_its_plate_does_not_hide_the_plate():
    """Seen head-on, a washer hides the plate for a centimetre around the pin: the pin's points,
    projected onto the plate, do not touch it, yet it is the plate the pin stands on."""
    pts, truth, net, s = _network_like_labels()
    c, n = np.asarray(s["center_mm"]), np.asarray(s["normal"])
    radial = np.linalg.norm(np.cross(pts - c, n), axis=1)
    hidden = (truth == 1) & (radial < 32.0 + 14.0)
    pts, truth, net = pts[~hidden], truth[~hidden], net[~hidden]
    assert _iou(truth, refine_plate(pts, net, seed=0), 1) > 0.97


def test_the_plates_own_edge_stays_plate():
    """The plate's edge (its thickness, seen obliquely) is off its plane but part of it; steel 65 mm
    behind it that the network calls plate is not."""
    pts, truth, net, s = _network_like_labels()
    c, n, u, v = _plate_frame(s)  # n: toward the camera
    # the plate's outline: its outermost point in each of 360 directions around its centre
    plate_pts = pts[truth == 1]
    mid = plate_pts.mean(0)
    a = np.arctan2((plate_pts - mid) @ v, (plate_pts - mid) @ u)
    r = np.hypot((plate_pts - mid) @ v, (plate_pts - mid) @ u)
    sector = ((a + np.pi) / (2 * np.pi) * 360).astype(int) % 360
    outline = np.array([plate_pts[sector == k][np.argmax(r[sector == k])] for k in np.unique(sector)])
    # and its edge: 2 to 25 mm behind the outline, 20 points per outline point
    rng = np.random.default_rng(2)
    deep = rng.uniform(2.0, 25.0, (len(outline), 20))
    edge = (outline[:, None, :] - deep[..., None] * n).reshape(-1, 3)
    pts2 = np.vstack([pts, edge])
    truth2 = np.r_[truth, np.ones(len(edge), np.uint8)]
    net2 = np.r_[net, np.ones(len(edge), np.uint8)]
    out = refine_plate(pts2, net2, seed=0)
    assert (out[-len(edge):] == 1).mean() > 0.95
    # the steel behind, but for the band along the outline that looks like the plate's edge
    assert (out[len(s["points"]): len(s["points"]) + 8000] == 0).mean() > 0.95


def _with_a_wall_called_plate():
    """``_network_like_labels`` plus a large wall beside the joint, every point of it called plate
    by the network (more votes than the real plate). Returns points, truth, network labels, the
    wall's points and the analytic scene."""
    pts, truth, net, s = _network_like_labels()
    rng = np.random.default_rng(4)
    c = np.asarray(s["center_mm"])
    wall = c + np.array([400.0, 0.0, 300.0]) + np.column_stack(
        [np.zeros(150000), rng.uniform(-250, 250, 150000), rng.uniform(-250, 250, 150000)])
    return (np.vstack([pts, wall]), np.r_[truth, np.zeros(len(wall), np.uint8)],
            np.r_[net, np.ones(len(wall), np.uint8)], wall, s)


def test_other_steel_called_plate_does_not_hide_the_pins_plate():
    """The network calls a large wall plate, more of it than of the real plate: the pin does not
    stand on the wall, so the plane it comes out of is taken next."""
    pts2, truth2, net2, wall, s = _with_a_wall_called_plate()
    assert (net2 == 1).sum() > 2 * ((net2 == 1) & (truth2 == 1)).sum()  # the wall holds most votes
    out = refine_plate(pts2, net2, seed=0)
    assert _iou(truth2, out, 1) > 0.95
    assert (out[-len(wall):] == 0).all()
    assert np.array_equal(refine_plate(pts2, net2, seed=0, max_planes=1), net2)  # the wall alone: unchanged


def test_pin_labels_behind_the_plate_are_background():
    """The pin seen stands out of its plate toward the camera; steel behind the plate that the
    network calls pin is not the pin."""
    pts, truth, net, s = _network_like_labels()
    behind = np.arange(len(s["points"]), len(s["points"]) + 20000)[10000:10400]  # 30 mm behind the plate
    net2 = net.copy()
    net2[behind] = 2
    out = refine_plate(pts, net2, seed=0)
    assert (out[behind] == 0).all()
    assert _iou(truth, out, 2) > 0.97


def _half_pin_called_plate():
    """The network's labels of a pin seen on one side only: half the pin (face and side wall,
    split through its axis) called plate."""
    pts, truth, net, s = _network_like_labels()
    c, n, u, _ = _plate_frame(s)  # n: toward the camera
    net = net.copy()
    net[(truth == 2) & ((pts - c) @ u > 0)] = 1
    return pts, truth, net, s


def test_a_pin_called_plate_on_one_side_grows_back():
    pts, truth, net, s = _half_pin_called_plate()
    assert _iou(truth, net, 2) < 0.6
    out = refine_labels(pts, net, seed=0)
    assert _iou(truth, out, 2) > 0.95
    assert ((out == 2) & (truth == 1)).sum() < 0.01 * (truth == 2).sum()  # the plate stays plate
    assert np.array_equal(out, refine_labels(pts, net, seed=0))  # seeded
    # without the growth the pin stays half plate
    assert _iou(truth, refine_labels(pts, net, seed=0, grow=False), 2) < 0.65


def test_a_washer_under_the_pin_stays_plate_when_the_pin_grows():
    """A washer (5 mm thick) on the plate around the pin is plate, to the truth and the network;
    the pin grows over its own footprint down to just above the washer's top."""
    pts, truth, net, s = _half_pin_called_plate()
    c, n, u, v = _plate_frame(s)
    foot = c - n * 35.0  # the pin stands 35 mm out of the plate
    rng = np.random.default_rng(5)
    r = np.sqrt(rng.uniform(31.0**2, 45.0**2, 6000))
    a = rng.uniform(0, 2 * np.pi, 6000)
    top = foot + n * 5.0 + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v
    pts2 = np.vstack([pts, top + rng.normal(0, 0.2, top.shape)])
    truth2 = np.r_[truth, np.ones(len(top), np.uint8)]
    net2 = np.r_[net, np.ones(len(top), np.uint8)]
    out = refine_labels(pts2, net2, seed=0)
    assert not (out[-len(top):] == 2).any()
    assert _iou(truth2, out, 2) > 0.95


def test_a_pin_the_network_called_plate_is_found_standing_on_its_plate():
    pts, truth, net, s = _network_like_labels()
    all_plate = np.where(net == 2, 1, net).astype(np.uint8)
    out = refine_labels(pts, all_plate, seed=0)
    assert _iou(truth, out, 2) > 0.9
    # a plate with nothing standing on it gets no pin
    flat = truth != 2
    assert not (refine_labels(pts[flat], all_plate[flat], seed=0) == 2).any()


def _with_a_box_called_pin(seed):
    """The joint of :func:`_network_like_labels` and beside it a box's face, 80 mm square, that the
    network calls pin (a fine crop opened on other steel): points, truth, labels, the face."""
    pts, truth, net, s = _network_like_labels()
    rng = np.random.default_rng(seed)
    face = np.asarray(s["center_mm"]) + np.array([160.0, 0.0, 30.0]) + np.column_stack(
        [rng.uniform(-40, 40, 8000), rng.uniform(-40, 40, 8000), rng.normal(0, 0.2, 8000)])
    return (np.vstack([pts, face]), np.r_[truth, np.zeros(len(face), np.uint8)],
            np.r_[net, np.full(len(face), 2, np.uint8)], face)


def test_a_box_the_network_calls_pin_is_background():
    """A fine crop opened on other steel reads a box there as a pin: its face, 80 mm across, is a
    square, not a disc, so its pin labels go; the pin's stay."""
    pts2, truth2, net2, face = _with_a_box_called_pin(seed=6)
    out = refine_labels(pts2, net2, seed=0)
    assert (out[-len(face):] == 0).all()
    assert _iou(truth2, out, 2) > 0.97
    assert (refine_labels(pts2, net2, seed=0, round_pins=False)[-len(face):] == 2).all()


def test_when_the_only_pin_labels_are_on_a_box_the_pin_is_found_among_the_plate_labels():
    pts2, truth2, net2, face = _with_a_box_called_pin(seed=7)
    net2 = np.where((net2 == 2) & (truth2 == 2), 1, net2).astype(np.uint8)  # the pin: plate
    out = refine_labels(pts2, net2, seed=0)
    assert (out[-len(face):] == 0).all()
    assert _iou(truth2, out, 2) > 0.9


def test_a_pin_face_with_a_sector_missing_stays_pin():
    """A real pin's face with a wedge missing (the 2 mm pool of development scene 26, seed 2500,
    projected onto its face plane): seen from its centroid, which the missing wedge pulls off the
    axis, only 49 % of its outline lies on a circle; seen from that circle's centre, 90 %. Its pin
    labels stay; a box's square face of the same size still goes."""
    from pinpose import centre
    from pinpose.segment.refine import ROUND_SHARE, _round_outline, drop_unround_pins

    uv = np.load(Path(__file__).parent / "data" / "partial_face_uv.npy").astype(np.float64)
    first = centre.fit_circle(centre.rim_samples(uv, uv.mean(0), bins=72), threshold_mm=1.5, radius_range_mm=(8.0, 70.0))
    assert first["inliers"].mean() < ROUND_SHARE
    assert _round_outline(uv)
    face = np.column_stack([uv, np.full(len(uv), 600.0)])  # a face seen head-on, 600 mm away
    assert (drop_unround_pins(face, np.full(len(face), 2, np.uint8)) == 2).all()
    g = np.mgrid[-26:26:2.0, -26:26:2.0].reshape(2, -1).T  # a 52 mm square on the same 2 mm grid
    box = np.column_stack([g, np.full(len(g), 600.0)])
    assert not _round_outline(g)
    assert (drop_unround_pins(box, np.full(len(box), 2, np.uint8)) == 0).all()


def test_a_sparse_disc_stays_pin_and_a_sparse_square_goes():
    """A far, dark pin's face (development seed 8500 scene 147: 436 points on the 2 mm pool over a
    60 mm face) leaves many of its outline's directions short of the rim: only about 40 % of the
    outline lies within 1.5 mm of one circle. Judged with the inward tolerance its point density
    explains (:func:`sparse_round_share`), a disc of that density stays pin; squares and a
    rectangle of the same size and density still go, and the tolerance is not used on a face too
    sparse to tell."""
    from pinpose.segment.refine import (SPARSE_ROUND_SHARE, _round_outline, drop_unround_pins, outline_fits,
                                        sparse_round_share)

    rng = np.random.default_rng(3)
    d = rng.uniform(-30, 30, (3000, 2))
    disc = d[np.hypot(*d.T) < 30.0][:450] + rng.normal(0, 0.3, (450, 2))
    first = next(outline_fits(disc))
    assert first["inliers"].mean() < 0.5  # the 1.5 mm rule alone would drop it
    face = np.column_stack([disc, 600.0 + rng.normal(0, 0.3, len(disc))])
    assert (drop_unround_pins(face, np.full(len(face), 2, np.uint8)) == 2).all()
    for k, size in enumerate([(26, 26), (30, 30), (30, 21)]):
        sq = np.random.default_rng(10 + k).uniform(-1, 1, (500, 2)) * size
        assert not _round_outline(sq)
        box = np.column_stack([sq, np.full(len(sq), 600.0)])
        assert (drop_unround_pins(box, np.full(len(box), 2, np.uint8)) == 0).all()
    assert np.isnan(sparse_round_share(disc[:150], np.zeros(2)))  # too sparse to judge
    assert sparse_round_share(disc, np.zeros(2)) >= SPARSE_ROUND_SHARE


def test_a_pin_seen_from_the_side_is_judged_by_its_face_not_its_wall():
    """A pin cluster whose biggest plane is a flat of its side wall (at right angles to its plate):
    without the plate's normal that flat, a rectangle, is judged and the pin goes; with it the face
    (the layer nearest the camera along the normal) is, a disc, and the pin stays."""
    from pinpose.segment.refine import drop_unround_pins

    g = np.mgrid[-30:30:2.0, -30:30:2.0].reshape(2, -1).T + 0.5
    disc = g[np.hypot(*g.T) < 30.0]
    face = np.column_stack([disc, np.full(len(disc), 600.0)])  # the face, 600 mm away, normal along z
    w = np.mgrid[-30:30:1.0, 0:50:1.0].reshape(2, -1).T  # a 60 x 50 mm flat of the wall, behind the face
    wall = np.column_stack([w[:, 0], np.full(len(w), -30.0), 600.0 + 1.0 + w[:, 1]])
    pts = np.vstack([face, wall])
    lab = np.full(len(pts), 2, np.uint8)
    assert (drop_unround_pins(pts, lab) == 0).all()
    assert (drop_unround_pins(pts, lab, axis=np.array([0.0, 0.0, 1.0])) == 2).all()


def test_a_plate_found_by_geometry_is_tried_before_the_planes_of_plate_votes():
    """``plates``: the plane geometry found under a confirmed pin is the first plane tried; with
    the plane of most votes alone (a wall) the labels stay as they are, with the pin's own plate
    given they follow it. A given plane the pin does not stand on changes nothing."""
    pts2, truth2, net2, wall, s = _with_a_wall_called_plate()
    normal = np.asarray(s["normal"], float)  # away from the camera
    on_plate = np.asarray(s["center_mm"], float) + s["protrusion_mm"] * normal  # the plate's face, behind the end face
    assert np.array_equal(refine_plate(pts2, net2, seed=0, max_planes=1), net2)
    out = refine_plate(pts2, net2, seed=0, max_planes=1, plates=[(normal, on_plate)])
    assert _iou(truth2, out, 1) > 0.95 and (out[-len(wall):] == 0).all()
    wall_plane = (np.array([1.0, 0.0, 0.0]), wall[0])
    assert np.array_equal(refine_plate(pts2, net2, seed=0, max_planes=1, plates=[wall_plane]), net2)
    lab = refine_labels(pts2, net2, seed=0, plates=[(normal, on_plate)])
    assert _iou(truth2, lab, 1) > 0.95


def test_a_plate_of_votes_in_front_of_the_geometric_plane_is_the_pins_plate():
    """A pin's local plane can be the inner plate of a clevis, behind its own: a plate of votes
    parallel to it and nearer the camera wins; one behind it, tilted or at the same depth does not."""
    from pinpose.segment.refine import _in_front, _PlateFit

    def fit(normal, centre, n_on=100):
        normal = np.asarray(normal, float) / np.linalg.norm(normal)
        return _PlateFit(np.arange(n_on), normal, np.asarray(centre, float), np.eye(3)[:, :2], np.arange(n_on))

    geometric = fit([0, 0, 1], [0, 0, 626.0])
    assert _in_front(fit([0, 0, 1], [30, 0, 600.0]), geometric)  # 26 mm nearer the camera
    assert not _in_front(fit([0, 0, 1], [0, 0, 667.0]), geometric)  # behind it (a member)
    assert not _in_front(fit([0, 0, 1], [0, 0, 625.0]), geometric)  # the same plate
    assert not _in_front(fit([0, 0.2, 1], [0, 0, 600.0]), geometric)  # 11° off: another plane
    assert not _in_front(fit([0, 0, 1], [0, 0, 600.0], n_on=0), geometric)  # carries no pin
    assert not _in_front(None, geometric)

"""Stray returns: found by their empty 3x3x3 blocks, dropped only from a scan that holds them."""

import numpy as np
import pytest

import pinpose
from pinpose import strays
from pinpose.segment.data import FINE_VOXEL_MM, voxel_downsample
from pinpose.testing import analytic_scene


def _with_stray_returns(points, fraction, seed):
    """``fraction`` of the points moved up to 60 mm along their rays (a camera without an outlier
    filter); also which were moved well off every surface (more than 10 mm)."""
    rng = np.random.default_rng(seed)
    pick = rng.random(len(points)) < fraction
    z = points[:, 2].copy()
    z[pick] += rng.uniform(-60.0, 60.0, int(pick.sum()))
    moved = points * (z / points[:, 2])[:, None]
    return moved, pick, pick & (np.abs(z - points[:, 2]) > 10.0)


def test_stray_points_are_the_isolated_ones():
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(0, 60, 1.2), np.arange(0, 60, 1.2)), -1).reshape(-1, 2)
    surface = np.column_stack([g, rng.normal(0, 0.3, len(g))])  # a plane sampled at 1.2 mm
    surface = surface[rng.random(len(surface)) > 0.45]  # 45 % dropout
    stray = np.column_stack([rng.uniform(0, 60, (30, 2)), rng.uniform(15, 60, 30)])  # far off it
    pts = np.vstack([surface, stray])
    mask = strays.stray_points(pts, 3.0)
    assert not mask[: len(surface)].any() and mask[len(surface):].mean() > 0.9
    # block_counts against a brute-force count of the 3x3x3 blocks
    cell = np.floor((pts - pts.min(0)) / 3.0).astype(int)
    brute = np.array([(np.abs(cell - c).max(1) <= 1).sum() for c in cell[::37]])
    assert np.array_equal(strays.block_counts(pts, 3.0)[::37], brute)
    assert np.array_equal(mask, strays.block_counts(pts, 3.0) < 3)  # the shortcut, the same answer
    w = rng.integers(1, 4, len(pts))  # weighted: a voxel stands for its points
    assert np.array_equal(strays.stray_points(pts, 3.0, weights=w), strays.block_counts(pts, 3.0, weights=w) < 3)
    assert strays.stray_points(np.zeros((0, 3))).shape == (0,)
    # a cloud thinned to 7 mm before it came here: every point looks alone, so none is called stray
    sparse = np.column_stack([rng.uniform(0, 600, (5000, 2)), np.zeros(5000)])
    assert not strays.stray_points(sparse, 3.0).any()


def test_a_scan_with_stray_returns_has_them_dropped_and_a_clean_one_is_untouched():
    s = analytic_scene(seed=2, tilt_deg=(15.0, 5.0, 0.0), width=960, height=720)
    clean = strays.filter_cloud(s["points"])
    assert not clean.active and clean.keep.all() and clean.share < strays.STRAY_SHARE_MAX
    vox, inv = voxel_downsample(s["points"], FINE_VOXEL_MM, return_inverse=True)
    assert np.array_equal(clean.voxels, vox) and np.array_equal(clean.inverse, inv)  # the segmentation's own pool

    pts, pick, far = _with_stray_returns(s["points"], 0.01, seed=2)
    f = strays.filter_cloud(pts)
    assert f.active and strays.STRAY_SHARE_MAX < f.share < 0.012  # most of the 1 % moved (those moved little stay by a surface)
    assert (~f.keep[far]).mean() > 0.85 and f.keep[~pick].mean() > 0.998
    # the voxels come with the kept points: each kept point's voxel holds it, first point first
    kept = pts[f.keep]
    assert len(f.inverse) == len(kept) and f.inverse.max() == len(f.voxels) - 1
    key = np.floor((pts - pts.min(0)) / FINE_VOXEL_MM).astype(np.int64)[f.keep]
    assert np.array_equal(key[f.voxels][f.inverse], key)
    first = np.full(len(f.voxels), len(kept))
    np.minimum.at(first, f.inverse, np.arange(len(kept)))
    assert np.array_equal(first, f.voxels)
    # the modes: off keeps them (and does not look), on drops them whatever their share
    off = strays.filter_cloud(pts, mode="off")
    assert not off.active and off.keep.all() and off.share == 0.0
    on = strays.filter_cloud(s["points"], mode="on")
    assert on.active and on.keep.mean() > 0.99
    # deterministic: the share's sample takes the seed
    assert strays.filter_cloud(pts, seed=3).share == strays.filter_cloud(pts, seed=3).share
    # a second look at one scan with its first look's voxels (retry's second try) is the same look
    for scan_, mode in ((s["points"], "on"), (pts, "auto"), (pts, "on")):
        fresh, again = strays.filter_cloud(scan_, mode), strays.filter_cloud(scan_, mode, grid=clean.grid if scan_ is s["points"] else f.grid)
        assert fresh.active == again.active and fresh.share == again.share and fresh.gate == again.gate
        assert all(np.array_equal(a, b) for a, b in zip(fresh[:2] + fresh[3:5], again[:2] + again[3:5]))
    with pytest.raises(ValueError):
        strays.has_strays(0.1, "sometimes")


def test_the_gate_follows_the_scans_density():
    """A dense scan is filtered at a lower share than a sparse one: 0.5 % stray returns on a
    0.3-megapixel scan (share about 0.48 %, under the sparse scans' 0.6 %) are found and dropped."""
    assert strays.share_gate(1.0) == strays.STRAY_SHARE_MAX and strays.share_gate(1e6) == strays.STRAY_SHARE_MIN
    d = np.array([20.0, 100.0, 150.0, 250.0, 400.0, 800.0])
    g = np.array([strays.share_gate(x) for x in d])
    assert np.all(np.diff(g) <= 0) and np.isclose(strays.share_gate(200.0), strays.STRAY_BLOCK_SHARE / 200.0)
    s = analytic_scene(seed=2, tilt_deg=(15.0, 5.0, 0.0), width=960, height=720)
    clean = strays.filter_cloud(s["points"])
    assert strays.STRAY_SHARE_MIN < clean.gate < strays.STRAY_SHARE_MAX and not clean.active
    pts, pick, far = _with_stray_returns(s["points"], 0.005, seed=2)
    f = strays.filter_cloud(pts)
    assert f.gate < f.share < strays.STRAY_SHARE_MAX and f.active and (~f.keep[far]).mean() > 0.85
    assert abs(f.gate - clean.gate) < 0.1 * clean.gate  # stray returns hardly move the density
    res = pinpose.locate(pts, method="robust", segmentation="none")
    assert res.stray_share_max == round(f.gate, 5) and res.stray_points == (~f.keep).sum()


def test_a_sparse_cloud_is_never_filtered():
    rng = np.random.default_rng(1)
    sparse = np.column_stack([rng.uniform(-600, 600, (30000, 2)), np.full(30000, 800.0)])  # 7 mm apart
    f = strays.filter_cloud(sparse, mode="on")
    assert not f.active and f.keep.all() and f.share == 0.0


def test_locate_drops_stray_returns_and_says_so():
    """1 % of a 0.7-megapixel scan's points floating off the surfaces: locate drops them before the
    pin search, says how many in the result, warns, and the pose is as exact as without them;
    with ``strays="off"`` the pin is lost among them."""
    s = analytic_scene(seed=3, tilt_deg=(20, 5, 10), diameter_mm=55, protrusion_mm=30, width=960, height=720)
    pts, _, far = _with_stray_returns(s["points"], 0.01, seed=3)
    res = pinpose.locate(pts, method="robust", segmentation="none")
    assert res.stray_points >= far.sum() * 0.85 and res.stray_share > strays.STRAY_SHARE_MAX
    assert res.n_points == len(pts) and any("stray returns" in w for w in res.warnings)
    p = res.pins[0]
    assert p.status == "ok" and np.linalg.norm(np.subtract(p.center_mm, s["center_mm"])) < 0.2
    assert "stray_share" in res.model_dump() and "stray_points" in res.model_dump()
    plain = pinpose.locate(s["points"], method="robust", segmentation="none")
    assert plain.stray_points == 0 and plain.warnings == [] and plain.stray_share < strays.STRAY_SHARE_MAX
    try:  # kept, they join the off-plate groups and stand over the face
        found = pinpose.locate(pts, method="robust", segmentation="none", strays="off").pins
    except pinpose.PinposeError as exc:
        assert exc.code == "NO_PIN"
        found = []
    assert not any(q.status == "ok" and np.linalg.norm(np.subtract(q.center_mm, s["center_mm"])) < 1.5 for q in found)
    with pytest.raises(pinpose.PinposeError) as e:
        pinpose.locate(pts, method="robust", segmentation="none", strays="maybe")
    assert e.value.code == "BAD_ARGUMENT"


def test_the_shipped_network_finds_the_pin_among_stray_returns():
    """With the network: the stray points are labelled background, the pin's points pin."""
    from pinpose.segment import segment_points
    from pinpose.segment.infer import default_weights_path

    if not default_weights_path().exists():
        pytest.skip("no shipped weights in this checkout")
    s = analytic_scene(seed=4, tilt_deg=(10.0, -5.0, 0.0), width=960, height=720)
    pts, pick, far = _with_stray_returns(s["points"], 0.01, seed=4)
    info = {}
    lab = segment_points(pts, info=info)
    assert lab.shape == (len(pts),) and info["stray_points"] > 0.85 * far.sum()
    pin = (s["labels"] == 2) & ~pick
    assert (lab[pin] == 2).mean() > 0.9 and (lab[far] == 0).mean() > 0.95
    # the paper method keeps only the points labelled pin or plate: its stray_points still counts
    # the stray returns dropped, not the background it left out (stop 29 counted the background)
    res = pinpose.locate(pts, method="paper", pin_range_mm=(29.0, 41.0))
    assert res.stray_points == info["stray_points"] and any("stray returns" in w for w in res.warnings)
    assert pinpose.locate(s["points"], method="paper", pin_range_mm=(29.0, 41.0)).stray_points == 0


def test_the_render_draws_the_dropped_stray_returns_as_such(tmp_path):
    """``pinpose locate --render``: the points the result did without are found again (the same
    test, no sampling) and drawn as stray returns, not coloured as plate or pin."""
    from pinpose import render

    s = analytic_scene(seed=5, tilt_deg=(10.0, 5.0, 0.0), width=960, height=720)
    pts, _, far = _with_stray_returns(s["points"], 0.01, seed=5)
    res = pinpose.locate(pts, method="robust", segmentation="none")
    dropped = render.dropped_strays(pts, res)
    assert dropped.sum() == res.stray_points > 0.85 * far.sum()
    assert render.dropped_strays(pts, res.model_dump()).sum() == res.stray_points  # from the JSON too
    png = render.render_locate(pts, res, tmp_path / "strays.png", dropped=dropped)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    clean = pinpose.locate(s["points"], method="robust", segmentation="none")
    assert render.dropped_strays(s["points"], clean) is None
    with pytest.raises(pinpose.PinposeError) as e:
        render.render_locate(pts, res, tmp_path / "bad.png", dropped=dropped[:-1])
    assert e.value.code == "BAD_ARGUMENT"


def test_a_sparse_surface_is_no_stray_return_but_a_point_off_a_surface_on_its_ray_is():
    """Alone in its 2 mm block is not enough: a dark surface's sparse returns have nothing on their
    rays, a stray return has the surface its pixel saw."""
    g = np.arange(-50.0, 50.0, 0.5)
    dense = np.column_stack([*(a.ravel() for a in np.meshgrid(g, g)), np.full(len(g) ** 2, 500.0)])
    s = np.arange(-100.0, 100.0, 4.0)
    sparse = np.column_stack([*(a.ravel() + 300.0 for a in np.meshgrid(s, s)), np.full(len(s) ** 2, 1000.0)])
    pts = np.vstack([dense, sparse])
    vox, inv = voxel_downsample(pts, FINE_VOXEL_MM, return_inverse=True)
    counts = np.bincount(inv)
    alone = strays.stray_points(pts[vox], weights=counts)
    assert alone[inv][len(dense):].all() and not alone[inv][: len(dense)].any()  # the block test alone
    assert strays.scan(pts[vox], counts).share == 0.0  # ... but no surface on their rays
    ahead = np.array([[10.0, 5.0, 470.0], [-20.0, 30.0, 560.0]])  # on rays through the dense plane
    loose = np.array([[0.0, 400.0, 700.0]])  # nothing on its ray
    hit = strays.surface_on_ray(np.vstack([ahead, loose]), pts[vox], counts)
    assert hit.tolist() == [True, True, False]
    assert strays.surface_on_ray(np.zeros((0, 3)), pts[vox], counts).shape == (0,)


def test_the_cli_warns_of_stray_returns(tmp_path):
    """``pinpose locate`` prints the warning under its table, and the JSON carries the counts."""
    import json
    import subprocess
    import sys

    from pinpose.io import write_ply

    s = analytic_scene(seed=3, tilt_deg=(20, 5, 10), diameter_mm=55, protrusion_mm=30, width=960, height=720)
    pts, _, _ = _with_stray_returns(s["points"], 0.01, seed=3)
    write_ply(tmp_path / "strays.ply", pts)
    run = [sys.executable, "-m", "pinpose", "locate", str(tmp_path / "strays.ply"), "--segmentation", "none"]
    r = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "warning:" in r.stdout and "stray returns" in r.stdout and "gate" in r.stdout  # the scan's gate named
    r = subprocess.run([*run, "--json"], capture_output=True, text=True, timeout=120)
    d = json.loads(r.stdout)
    assert d["stray_points"] > 0 and d["stray_share"] > strays.STRAY_SHARE_MAX and d["pins"][0]["status"] == "ok"
    assert strays.STRAY_SHARE_MIN <= d["stray_share_max"] <= strays.STRAY_SHARE_MAX


def test_a_scan_that_kept_its_lone_points_and_found_nothing_is_tried_again_without_them():
    """``strays="retry"``, share under the gate: where the first answer accepts no pin, locate tries
    once more with the lone points dropped and returns that answer when it accepts one (said in
    ``stray_retry``, a warning and ``timing_ms["first_try"]``); otherwise the first answer stands,
    and ``"auto"`` (the default) and ``"off"`` never try again. The method is a registered one that accepts only a cloud
    that lost points, so each path is taken for certain."""
    from pinpose.pipeline import METHODS, SEGMENT_REQUESTS, register_method

    s = analytic_scene(seed=3, tilt_deg=(20, 5, 10), diameter_mm=55, protrusion_mm=30, width=960, height=720)
    pts, _, _ = _with_stray_returns(s["points"], 0.002, seed=3)
    flt = strays.filter_cloud(pts, "auto", 0)
    assert not flt.active and flt.share < flt.gate  # under this scan's gate: kept at first
    calls = []

    def only_without_strays(points, opts, timer, fail="rejected"):
        calls.append(len(points))
        if len(points) < len(pts):
            return [{"center_mm": points.mean(0), "rotation": np.eye(3), "quality": {}}]
        if fail == "raise":
            raise pinpose.PinposeError("NO_PIN", "nothing here")
        return [{"center_mm": points.mean(0), "rotation": np.eye(3), "quality": {}, "status": "rejected",
                 "reason": "LOW_CONFIDENCE"}]

    try:
        register_method("_only_clean")(only_without_strays)
        res = pinpose.locate(pts, method="_only_clean", segmentation="none", strays="retry")
        assert res.stray_retry and res.pins[0].status == "ok" and calls[0] == len(pts) and calls[1] < len(pts)
        assert 0 < res.stray_points < len(pts) * 0.002 and res.stray_share_max == round(flt.gate, 5)
        assert any("second try" in w for w in res.warnings) and res.timing_ms["total"] >= res.timing_ms["first_try"] > 0
        assert res.model_dump()["stray_retry"] is True
        for mode in ("auto", "off"):
            calls.clear()
            first = pinpose.locate(pts, method="_only_clean", segmentation="none", strays=mode)
            assert not first.stray_retry and first.pins[0].status == "rejected" and len(calls) == 1
        calls.clear()  # a clean scan has no lone points to drop: no second try, the first answer stands
        clean = pinpose.locate(s["points"], method="_only_clean", segmentation="none", strays="retry")
        assert clean.pins[0].status == "rejected" and not clean.stray_retry and len(calls) == 1
        METHODS["_only_clean"] = lambda points, opts, timer: only_without_strays(points, opts, timer, "raise")
        assert pinpose.locate(pts, method="_only_clean", segmentation="none", strays="retry").stray_retry  # NO_PIN first
        METHODS["_only_clean"] = lambda points, opts, timer: [] if len(points) < len(pts) else only_without_strays(points, opts, timer, "raise")
        with pytest.raises(pinpose.PinposeError) as e:  # both tries find nothing: the first error
            pinpose.locate(pts, method="_only_clean", segmentation="none", strays="retry")
        assert e.value.code == "NO_PIN" and e.value.message == "nothing here"
    finally:
        METHODS.pop("_only_clean", None)
        SEGMENT_REQUESTS.pop("_only_clean", None)

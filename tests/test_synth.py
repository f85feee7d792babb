"""Synthetic scene engine: determinism, on-disk contract, what each condition tag does, the oracle."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinpose.synth import TAGS, make_scene
from pinpose.synth.damage import in_partial_region, parse_conditions
from pinpose.synth.oracle import oracle, pin_cloud

CAM = "test-lowres"


def scene(seed, conditions=(), **kw):
    return make_scene(seed, conditions=list(conditions), camera=CAM, nthreads=1, **kw)


def pin_local(s, pin=0, label=2):
    tp = s.truth["pins"][pin]
    T = np.array(tp["T_cam_pin"])
    pts = s.points[(s.labels == label) & (s.instances == pin)]
    return (pts - T[:3, 3]) @ T[:3, :3], tp


def angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_deterministic_and_seed_dependent():
    a, b, c = scene(5, ["hammered", "clutter"]), scene(5, ["hammered", "clutter"]), scene(6, ["hammered", "clutter"])
    assert np.array_equal(a.points, b.points) and np.array_equal(a.labels, b.labels)
    assert json.dumps(a.truth, sort_keys=True) == json.dumps(b.truth, sort_keys=True)
    assert len(a.points) != len(c.points) or not np.array_equal(a.points, c.points)


def test_scene_invariants():
    s = make_scene(3, camera=CAM, nthreads=1)
    H, W = s.grid.shape[:2]
    flat = s.grid.reshape(-1, 3)
    assert np.array_equal(flat[np.isfinite(flat[:, 0])], s.points)
    assert s.points.dtype == np.float64 and s.labels.dtype == np.uint8 and s.instances.dtype == np.int16
    assert set(np.unique(s.labels)) <= {0, 1, 2} and (s.labels == 2).sum() > 100 and (s.labels == 1).sum() > 1000
    assert (s.instances[s.labels > 0] >= 0).all() and (s.instances[s.labels == 0] == -1).all()
    for p in s.truth["pins"]:
        assert np.dot(p["normal"], p["center_mm"]) > 0  # away from the camera
        assert np.allclose(p["plate_normal"], -np.array(p["normal"]))
        assert p["pin_range_mm"] == [p["protrusion_mm"] - 6, p["protrusion_mm"] + 6]
        assert 40 <= p["diameter_mm"] <= 90 and 15 <= p["protrusion_mm"] <= 60
    T = np.array(s.truth["T_base_cam"])
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)


def test_camera_and_presets():
    from pinpose.synth.sensor import PRESETS, RANDOM_PRESETS, make_camera

    for name in RANDOM_PRESETS:
        p = PRESETS[name]
        assert 1.2e6 <= p["width"] * p["height"] <= 2.4e6 and 50 <= p["hfov_deg"] <= 65
        assert 80 <= p["baseline_mm"] <= 250
        assert make_camera(name).fx > 0
    for seed in range(6):
        v = scene(100 + seed).truth["view"]
        assert 350 <= v["distance_mm"] <= 800 and v["view_angle_deg"] <= 45.0


def test_pin_families():
    """``light``: smaller pins in thinner plates; the default family draws exactly what it always did."""
    from pinpose.errors import PinposeError

    a, b = scene(7), scene(7, family="standard")
    assert np.array_equal(a.points, b.points) and a.truth["pin_family"] == "standard"
    for seed in range(4):
        s = scene(40 + seed, family="light")
        assert s.truth["pin_family"] == "light"
        for p in s.truth["pins"]:
            assert 24 <= p["diameter_mm"] <= 40 and 10 <= p["plate_thickness_mm"] <= 18 and 10 <= p["protrusion_mm"] <= 30
        assert (s.labels == 2).sum() > 30
    with pytest.raises(PinposeError) as e:
        scene(1, family="heavy")
    assert e.value.code == "BAD_ARGUMENT" and "light" in e.value.message


def test_parse_conditions():
    assert parse_conditions(None) == ("random", ())
    assert parse_conditions("clean") == ("clean", ())
    assert parse_conditions("far,dark") == ("forced", ("far", "dark"))
    assert parse_conditions("random:far") == ("pool", ("far",))
    from pinpose.errors import PinposeError

    with pytest.raises(PinposeError):
        parse_conditions("rusty")


def test_random_tags_mostly_one_or_two():
    from pinpose.synth.damage import draw_conditions

    rng = np.random.default_rng(0)
    counts = np.bincount([len(draw_conditions(rng)) for _ in range(400)], minlength=4)
    assert counts[1] + counts[2] > 0.6 * 400 and counts[0] > 0
    seen = {t for _ in range(200) for t in draw_conditions(rng)}
    assert seen == set(TAGS)


def test_partial_end_face_hole_is_where_truth_says():
    found = 0
    for seed in range(10, 16):
        s = scene(seed, ["partial_end_face"])
        L, tp = pin_local(s)
        reg = tp["missing_end_face"]
        assert "partial_end_face" in tp["conditions"] and 0.1 <= reg["fraction"] <= 0.4
        face = (np.abs(L[:, 2] - tp["protrusion_mm"]) < 0.8) & (np.hypot(L[:, 0], L[:, 1]) < tp["diameter_mm"] / 2 - 3)
        inside = in_partial_region(L[face, :2], reg)
        if face.sum() > 200:
            found += 1
            # nothing returns from the missing part (a flying pixel may land there), plenty from the rest
            assert inside.sum() <= 0.01 * face.sum()
            assert (~inside).sum() > 0.4 * face.sum()
    assert found >= 3


def test_oil_stains_drop_returns():
    ratios = []
    for seed in range(20, 24):
        s = scene(seed, ["oil_stains"])
        tp = s.truth["pins"][0]
        T = np.array(tp["T_cam_pin"])  # joint ≈ pin frame (no tilt here)
        mine = (s.labels > 0) & (s.instances == 0)
        L = (s.points[mine] - T[:3, 3]) @ T[:3, :3]
        for st in tp["oil_stains"]:
            d = np.linalg.norm(L - np.array(st["center"]), axis=1)
            inside, ring = (d < st["radius_mm"] * 0.9).sum(), ((d > st["radius_mm"] * 1.1) & (d < st["radius_mm"] * 1.5)).sum()
            if ring > 100:
                ratios.append(inside / (ring / (1.5**2 - 1.1**2) * 0.9**2))
    assert len(ratios) >= 3 and np.median(ratios) < 0.3


def test_hammered_flares_rim_and_grease_sits_on_pin():
    s = scene(30, ["hammered"])
    L, tp = pin_local(s)
    r = np.hypot(L[:, 0], L[:, 1])
    top = L[:, 2] > tp["protrusion_mm"] - 4
    assert tp["hammered"]["flare_mm"] >= 1 and (r[top] > tp["diameter_mm"] / 2 + 0.7).sum() > 5
    g = scene(31, ["grease"])
    L, tp = pin_local(g)
    r = np.hypot(L[:, 0], L[:, 1])
    above = (L[:, 2] > tp["protrusion_mm"] + 0.8) & (r < tp["diameter_mm"] / 2)
    outside = (r > tp["diameter_mm"] / 2 + 0.8) & (L[:, 2] > 2) & (L[:, 2] < tp["protrusion_mm"] - 3)
    assert tp["grease_blobs"] >= 3 and above.sum() + outside.sum() > 20


def test_tilted_pin_far_dark_clutter():
    t = scene(40, ["tilted_pin"]).truth["pins"][0]
    assert 0.3 - 1e-6 <= angle_deg(t["axis"], t["normal"]) <= 1.0 + 1e-6
    c = scene(40).truth["pins"][0]
    assert angle_deg(c["axis"], c["normal"]) < 1e-6
    assert scene(41, ["far"]).truth["view"]["distance_mm"] >= 800
    dark, light = scene(42, ["dark"]), scene(42)
    rate = lambda s: s.truth["sensor"]["points"] / s.truth["sensor"]["hits_in_range"]
    assert rate(dark) < 0.8 * rate(light)
    cl = scene(43, ["clutter"])
    kinds = {p.kind for p in cl.parts}
    assert kinds & {"bolt", "brace", "grating", "cable", "floor", "keeper"}
    assert not kinds & {"bolt", "brace", "grating", "cable", "floor", "keeper"} & {p.kind for p in scene(43).parts}


def test_every_tag_appears_in_a_random_dataset(tmp_path):
    from pinpose.synth.dataset import write_dataset

    m = write_dataset(tmp_path / "ds", 8, seed=1, conditions="cycle", camera=CAM, nthreads=1)
    assert all(m["counts"]["by_condition"][t] == 1 for t in TAGS)


def test_dataset_bytes_and_contract(tmp_path):
    from typer.testing import CliRunner

    from pinpose.cli import app
    from pinpose.io import load_cloud

    r = CliRunner()
    args = ["synth", "--n", "2", "--seed", "9", "--camera", CAM, "--format", "ply,pcd"]
    assert r.invoke(app, args + ["--out", str(tmp_path / "a")]).exit_code == 0
    assert r.invoke(app, args + ["--out", str(tmp_path / "b"), "--workers", "2"]).exit_code == 0
    for name in ("manifest.json", "scene_0001/cloud.ply", "scene_0001/cloud.pcd", "scene_0001/labels.npy",
                 "scene_0001/instances.npy", "scene_0001/truth.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    d = tmp_path / "a" / "scene_0000"
    ply, pcd = load_cloud(d / "cloud.ply"), load_cloud(d / "cloud.pcd")
    assert pcd.organized_shape is not None and np.array_equal(ply.points, pcd.points)
    assert len(np.load(d / "labels.npy")) == len(ply.points) == len(np.load(d / "instances.npy"))
    truth = json.loads((d / "truth.json").read_text())
    assert {"scene", "seed", "conditions", "units", "camera", "T_world_cam", "T_base_cam", "pins"} <= set(truth)
    res = r.invoke(app, ["synth", "--preview", str(d), "--out", str(tmp_path / "p.png")])
    assert res.exit_code == 0 and (tmp_path / "p.png").stat().st_size > 10_000
    assert r.invoke(app, ["synth", "--out", str(tmp_path / "c"), "--conditions", "rusty"]).exit_code == 2
    assert r.invoke(app, ["synth", "--out", str(tmp_path / "c"), "--camera", "nope"]).exit_code == 2


# ----------------------------------------------------------------------------------- oracle
@pytest.fixture(scope="module")
def clean30():
    return [scene(1000 + i) for i in range(30)]


def test_truth_matches_true_end_face_points():
    """The truth is exact: with a noise-free sensor the area-weighted centroid of the true end-face
    points lies on the truth centre, and the true plate points lie on the truth plane."""
    from pinpose.synth.sensor import SensorParams

    for i in range(30):
        s = scene(1000 + i, sensor=SensorParams.ideal())
        L, tp = pin_local(s)
        sel = (np.abs(L[:, 2] - tp["protrusion_mm"]) < 0.8) & (np.hypot(L[:, 0], L[:, 1]) < tp["diameter_mm"] / 2 - tp["chamfer_mm"] - 0.5)
        P = s.points[(s.labels == 2) & (s.instances == 0)][sel]
        t = np.linalg.norm(P, axis=1)
        # each point stands for its pixel's footprint on the face: solid angle cos³φ/f² · t² / cos(incidence)
        w = (P[:, 2] / t) ** 3 * t**2 / np.abs(P @ np.array(tp["normal"]) / t)
        c = (L[sel] * w[:, None]).sum(0) / w.sum()
        assert np.hypot(c[0], c[1]) < 0.25 and abs(c[2] - tp["protrusion_mm"]) < 0.01
        Lp, _ = pin_local(s, label=1)
        face = np.abs(Lp[:, 2]) < 1.5
        assert face.sum() > 500 and np.percentile(np.abs(Lp[face, 2]), 98) < 0.01  # (the bore wall aside)


def test_oracle_paper_pipeline_on_clean_scenes(clean30):
    """The paper pipeline on the true labels: the plate normal within 0.5° on every scene; the
    centre is biased (perspective point density, chamfer/side points in the densest slab), so
    here only its median is bounded; the issue's 0.5 mm on each scene is the xfail test below."""
    errs = []
    for s in clean30:
        r = oracle(s.points, s.labels, s.instances, s.truth)
        assert r["ok"], r
        assert r["normal_err_deg"] < 0.5
        errs.append(r["center_err_mm"])
    assert np.median(errs) < 3.0  # a regression guard, not the issue criterion (xfail below)


@pytest.mark.xfail(reason="paper slab centroid is biased by perspective density and chamfer/side points at oblique views",
                   strict=False)
def test_oracle_paper_centre_all_clean_scenes(clean30):
    errs = [oracle(s.points, s.labels, s.instances, s.truth)["center_err_mm"] for s in clean30]
    assert max(errs) < 0.5


def test_synth_cli_family_and_camera_errors(tmp_path):
    from typer.testing import CliRunner

    from pinpose.cli import app

    r = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--n", "1", "--family", "heavy"])
    assert r.exit_code == 2 and "unknown pin family" in r.output
    r = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--n", "1", "--camera", "nope"])
    assert r.exit_code == 2 and "user-3mp" in r.output
    r = CliRunner().invoke(app, ["synth", "--out", str(tmp_path / "d"), "--n", "1", "--aim-spread", "1.2"])
    assert r.exit_code == 2 and "--aim-spread" in r.output and not (tmp_path / "d" / "manifest.json").exists()


def test_aim_spread_moves_the_joint_off_centre_and_nothing_else():
    """A wider aim spread draws the same scene (pins, sensor) with the joint further from the optical axis."""
    from pinpose.errors import PinposeError

    def off_axis_deg(s):
        c = np.array(s.truth["pins"][0]["center_mm"])
        return angle_deg(c, [0, 0, 1])

    narrow = [make_scene(40 + k, camera=CAM, nthreads=1) for k in range(6)]
    wide = [make_scene(40 + k, camera=CAM, nthreads=1, aim_spread=0.9) for k in range(6)]
    for a, b in zip(narrow, wide):
        pa, pb = a.truth["pins"][0], b.truth["pins"][0]
        assert pa["diameter_mm"] == pb["diameter_mm"] and pa["protrusion_mm"] == pb["protrusion_mm"]
        assert a.truth["conditions"] == b.truth["conditions"]
    ratio = [off_axis_deg(b) / max(off_axis_deg(a), 1e-6) for a, b in zip(narrow, wide)]
    assert np.median(ratio) > 2.0  # the same draw, scaled by 0.9 / 0.3 (visibility resampling aside)
    with pytest.raises(PinposeError, match="aim spread"):
        make_scene(1, camera=CAM, nthreads=1, aim_spread=1.5)

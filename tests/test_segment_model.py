"""The network: shapes for every grouping, it learns, its weights round-trip safely."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F


pytestmark = pytest.mark.usefixtures("one_torch_thread")


from pinpose.errors import PinposeError
from pinpose.segment import data as D
from pinpose.segment import ops
from pinpose.segment.fake import make_fake_dataset, make_fake_scene
from pinpose.segment.infer import segment
from pinpose.segment.metrics import SegMeter, binary, confusion, scores
from pinpose.segment.model import ModelConfig, build_model, load_weights, save_weights
from pinpose.segment.train import PRESETS
from pinpose.testing import analytic_scene

from conftest import angle_deg

TINY = PRESETS["tiny"]


@pytest.fixture(scope="module")
def fake_dir(tmp_path_factory):
    return make_fake_dataset(tmp_path_factory.mktemp("fake"), 4, seed=5)


@pytest.mark.parametrize("variant", ["ssg", "msg", "mrg"])
def test_shapes_per_variant(variant):
    torch.manual_seed(0)
    m = build_model(variant=variant, **TINY).eval()
    x = torch.randn(2, 256, 3)
    with torch.inference_mode():
        y = m(x)
    assert y.shape == (2, 3, 256)
    assert torch.isfinite(y).all()


def test_backends_give_same_logits():
    if "open3d" not in ops.available_backends():
        pytest.skip("open3d ops missing")
    torch.manual_seed(1)
    m = build_model(**TINY).eval()
    x = torch.randn(1, 300, 3)
    try:
        ops.set_backend("open3d")
        a = m(x)
        ops.set_backend("torch")
        b = m(x)
    finally:
        ops.set_backend("auto")
    assert torch.allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("variant", ["ssg", "msg", "mrg"])
def test_shared_geometry_gives_the_logits_of_separate_passes(variant):
    # the moved-origin passes: one point set, several centres; sampling and grouping are
    # translation-invariant, so computing them once for the batch changes no logit
    torch.manual_seed(2)
    m = build_model(variant=variant, **TINY).eval()
    pts = torch.rand(1, 400, 3) * 4 - 2
    x = torch.cat([pts, pts - 0.5, pts + torch.tensor([0.8, -0.3, 0.1])])
    with torch.inference_mode():
        shared = m(x, shared_geometry=True)
        separate = torch.cat([m(x[i : i + 1]) for i in range(3)])
    assert torch.allclose(shared, separate, atol=1e-4)


def test_tiny_model_learns_fake_scenes(fake_dir):
    torch.manual_seed(0)
    ds = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(), seed=0)
    m = build_model(**TINY)
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    xs, ys = zip(*(ds[i] for i in range(4)))
    x, y = torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))
    losses = []
    for _ in range(25):
        loss = F.cross_entropy(m(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3]), losses


def test_weights_roundtrip_safetensors_and_pt(tmp_path):
    torch.manual_seed(2)
    m = build_model(variant="mrg", **TINY).eval()
    x = torch.randn(1, 200, 3)
    ref = m(x)
    save_weights(tmp_path / "w.safetensors", m, {"note": "test"})
    m2, meta = load_weights(tmp_path / "w.safetensors")
    assert meta == {"note": "test"} and m2.config == m.config
    assert torch.equal(m2(x), ref)
    torch.save({"model": m.state_dict(), "config": m.config.to_json(), "meta": "{}"}, tmp_path / "c.pt")
    m3, _ = load_weights(tmp_path / "c.pt")  # torch.load(weights_only=True) inside
    assert torch.equal(m3(x), ref)
    (tmp_path / "bad.safetensors").write_bytes(b"not weights")
    with pytest.raises(PinposeError) as e:
        load_weights(tmp_path / "bad.safetensors")
    assert e.value.code == "BAD_FILE"
    assert ModelConfig.from_json(m.config.to_json()) == m.config


def test_views_and_normalisation():
    sc = make_fake_scene(3)
    pts = sc["points"]
    fine, coarse, v = D.scene_pools(pts, 4096)
    assert v >= D.FINE_VOXEL_MM and len(coarse) <= 1.1 * 4096 and len(fine) >= len(coarse)
    cv = D.coarse_view(pts, 4096, np.random.default_rng(0))
    assert cv.xyz.shape == (4096, 3) and cv.xyz.dtype == np.float32
    np.testing.assert_allclose(cv.xyz, (pts[cv.index] - cv.center_mm) / D.SCALE_MM, atol=1e-5)
    c = np.array(sc["truth"]["pins"][0]["center_mm"])
    fv = D.fine_view(pts, c, 2048, np.random.default_rng(0))
    assert np.linalg.norm(pts[fv.index] - c, axis=1).max() < D.CROP_RADIUS_MM
    assert D.fine_view(pts, c + 1e5, 2048) is None
    # same seed, same view
    assert np.array_equal(D.coarse_view(pts, 4096, np.random.default_rng(7)).index, D.coarse_view(pts, 4096, np.random.default_rng(7)).index)


def test_segment_labels_every_point_and_checks_input():
    sc = make_fake_scene(4)
    m = build_model(**TINY)
    lab = segment(sc["points"], model=m, n_points=512, seed=1)
    assert lab.dtype == np.uint8 and lab.shape == (len(sc["points"]),) and lab.max() <= 2
    assert np.array_equal(lab, segment(sc["points"], model=m, n_points=512, seed=1))
    info = {}
    lab2 = segment(sc["points"], model=m, n_points=512, seed=1, tiles=2, info=info)
    assert lab2.shape == lab.shape and len(info["joints_mm"]) <= 4 + 2
    lab3 = segment(sc["points"], model=m, n_points=512, seed=1, tta=2, fine_tta=2)  # test-time rotations
    assert lab3.shape == lab.shape and lab3.max() <= 2
    for bad, code in [(np.zeros((0, 3)), "EMPTY_CLOUD"), (np.full((100, 3), np.nan), "BAD_ARGUMENT"), (np.zeros((5, 3)), "TOO_FEW_POINTS")]:
        with pytest.raises(PinposeError) as e:
            segment(bad, model=m)
        assert e.value.code == code


def test_cover_joint_spacing():
    from pinpose.segment.infer import cover_joint

    pts = np.random.default_rng(0).uniform(-300, 300, (4000, 3)) * [1, 1, 0]
    extra = cover_joint(pts, [np.zeros(3)], 6, 100.0)
    assert 1 <= len(extra) <= 6
    cs = [np.zeros(3), *extra]
    assert min(np.linalg.norm(a - b) for i, a in enumerate(cs) for b in cs[:i]) > 100.0


def test_metrics():
    t = np.array([0, 0, 1, 1, 2, 2])
    p = np.array([0, 1, 1, 1, 2, 0])
    s = scores(confusion(t, p))
    assert s["oa"] == pytest.approx(4 / 6)
    assert s["iou"] == pytest.approx([1 / 3, 2 / 3, 1 / 2])
    assert s["acc"] == pytest.approx([1 / 2, 1, 1 / 2])
    assert s["class_avg_iou"] == pytest.approx(np.mean([1 / 3, 2 / 3, 1 / 2]))
    assert binary(confusion(t, p)).sum() == 6
    meter = SegMeter()
    meter.add(t, p, ["dark"])
    meter.add(t, t, ["clean", "far"])
    out = meter.summary()
    assert out["miou"] == pytest.approx((s["class_avg_iou"] + 1) / 2)
    assert out["by_condition"]["clean"]["miou"] == 1.0 and set(out["by_condition"]) == {"clean", "dark", "far"}


def test_shipped_weights_load_and_segment_points():
    from pinpose.segment import segment_points
    from pinpose.segment.infer import default_weights_path, get_model

    if not default_weights_path().exists():
        pytest.skip("no shipped weights in this checkout")
    m1, meta = get_model()
    m2, _ = get_model()
    assert m1 is m2  # loaded once, cached
    assert meta.get("n_points") == D.N_POINTS and m1.config.num_classes == 3
    sc = make_fake_scene(8)
    lab = segment_points(sc["points"][::4])
    assert lab.dtype == np.uint8 and len(lab) == len(sc["points"][::4])


def test_coarse_views_are_shifted_only_when_augmented(fake_dir):
    """--coarse-shift-mm: training coarse views have their origin off the scene's mean (so the
    network cannot learn "the pin is at the centre"); validation views never do."""
    rng = np.random.default_rng(0)
    offs = np.array([D.coarse_shift(D.Augment(coarse_shift_mm=300.0), rng) for _ in range(400)])
    r = np.hypot(offs[:, 0], offs[:, 1])
    assert r.max() <= 300.0 and r.max() > 250.0 and np.abs(offs[:, 2]).max() <= 100.0
    assert np.allclose(D.coarse_shift(D.Augment(), rng), 0) and np.allclose(D.coarse_shift(None, rng), 0)
    shifted = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(coarse_shift_mm=300.0, rotate=False, scale=(1, 1)),
                           p_fine=0.0, seed=1)
    plain = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(rotate=False, scale=(1, 1)), p_fine=0.0, seed=1)
    mean_shift = [np.linalg.norm(shifted[i][0].mean(0)) for i in range(len(shifted))]
    mean_plain = [np.linalg.norm(plain[i][0].mean(0)) for i in range(len(plain))]
    assert max(mean_plain) < 0.3 and max(mean_shift) > 0.5  # normalised units (SCALE_MM = 100 mm)


def test_stray_return_augmentation(fake_dir):
    """--stray-returns: views given stray returns carry extra background points off the surfaces,
    at the drawn share; with it off the views are exactly those of before (no random draw)."""
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-200, 200, 4000), rng.uniform(-200, 200, 4000), np.full(4000, 700.0)])
    keep = np.arange(4000)
    extra = D.stray_returns(pts, keep, 0.2, 150.0, rng)
    assert len(extra) == 1000  # 20 % of the result
    off = np.abs(extra[:, 2] - 700.0)
    assert np.mean(off > 5.0) > 0.85 and np.quantile(off, 0.8) < 160.0  # along the rays, 8-150 mm (a tenth anywhere)
    assert len(D.stray_returns(pts, keep, 0.0, 150.0, rng)) == 0
    lab = np.ones(4000, np.uint8)
    p2, l2, k2 = D._with_strays(pts, lab, keep, D.Augment(stray_prob=1.0, stray_share_max=0.4), rng, fine=False)
    assert len(p2) == len(l2) == len(k2) > 4000 and (l2[4000:] == 0).all() and (l2[:4000] == 1).all()
    assert D._with_strays(pts, lab, keep, D.Augment(), rng, fine=False)[0] is pts
    base = dict(rotate=False, scale=(1, 1), jitter_mm=0.0, dropout=0.0, crop_prob=0.0)
    plain = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(**base), p_fine=0.0, seed=1)
    off_ = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(**base, stray_prob=0.0), p_fine=0.0, seed=1)
    stray = D.SegDataset(fake_dir, n_points=512, augment=D.Augment(**base, stray_prob=1.0), p_fine=0.0, seed=1)
    for i in range(len(plain)):
        assert np.array_equal(plain[i][0], off_[i][0]) and np.array_equal(plain[i][1], off_[i][1])
    bg_plain = np.mean([(plain[i][1] == 0).mean() for i in range(len(plain))])
    bg_stray = np.mean([(stray[i][1] == 0).mean() for i in range(len(stray))])
    assert bg_stray > bg_plain + 0.05


class _CentreModel(torch.nn.Module):
    """A stand-in network with the bias the real one learnt: it calls pin whatever lies within
    100 mm of the view's origin, background elsewhere."""

    def __init__(self):
        super().__init__()
        self.config = ModelConfig(**{k: v for k, v in TINY.items() if k in ModelConfig.__dataclass_fields__})

    def forward(self, x, shared_geometry=False):
        near = (x[..., :3].norm(dim=-1) < 1.0).float()  # (B, N), normalised units of 100 mm
        return torch.stack([1 - near, torch.zeros_like(near), 2 * near], dim=1)


def test_off_centre_origins_add_joints_far_from_the_first():
    """segment(origins=K): K more coarse passes with the origin moved over the scene; each adds the
    pin clusters it sees far (> half a crop) from the joints found already."""
    from pinpose.segment.infer import off_centre_joints

    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-600, 600, (30000, 2)), np.full(30000, 800.0)])
    m = _CentreModel()
    cview = D.coarse_view(pts, 4096, np.random.default_rng(0))
    cidx = np.unique(cview.index)
    first = [cview.center_mm.copy()]
    new = off_centre_joints(m, pts, cview, cidx, first, 3, 0.5, max(2.5 * cview.voxel_mm, 12.0))
    assert 1 <= len(new) <= 3
    for c in new:
        assert np.linalg.norm(c - first[0]) > 0.5 * D.CROP_RADIUS_MM
    info = {}
    lab = segment(pts, model=m, n_points=4096, origins=3, info=info)
    assert lab.shape == (len(pts),) and len(info["joints_mm"]) == 1 + len(new)
    assert np.array_equal(lab, segment(pts, model=m, n_points=4096, origins=3))  # deterministic
    segment(pts, model=m, n_points=4096, origins=0, info=(plain := {}))
    assert len(plain["joints_mm"]) == 1
    segment(pts, model=m, n_points=4096, info=(default := {}))  # DEFAULT_ORIGINS (4) passes
    assert len(default["joints_mm"]) > 1


def test_voxel_downsample_keeps_the_first_point_of_each_voxel():
    rng = np.random.default_rng(4)
    pts = np.round(rng.uniform(0, 40, (5000, 3)), 1)
    first, inv = D.voxel_downsample(pts, 4.0, return_inverse=True)
    k = np.floor((pts - pts.min(0)) / 4.0).astype(int)
    keys = [tuple(r) for r in k]
    expect = sorted({kk: i for i, kk in reversed(list(enumerate(keys)))}.values())  # first index per voxel
    assert first.tolist() == expect and np.array_equal(D.voxel_downsample(pts, 4.0), first)
    assert all(keys[first[inv[i]]] == keys[i] for i in range(0, 5000, 7))  # every point maps to its voxel
    g = D.voxel_grid(pts, 4.0)  # the same voxels, with their sorted keys and counts for neighbour lookups
    assert np.array_equal(g.first, first) and np.array_equal(g.inverse, inv)
    assert np.array_equal(g.counts, np.bincount(inv)) and np.all(np.diff(g.keys) > 0)
    ijk = (k[first] + 1)  # a border of one empty voxel all round
    assert np.array_equal(g.keys[g.at], (ijk[:, 0] * g.dims[1] + ijk[:, 1]) * g.dims[2] + ijk[:, 2])
    assert np.all(ijk.max(0) + 1 < g.dims)


def test_the_segmentation_search_gives_a_missed_joint_a_crop_and_its_plate():
    """``searched_views``: a pin geometry finds where the labels so far have none gets a fine crop
    centred on it, kept because the (shipped) network calls its face pin there, and its local
    plate is handed to the refinement; a pin the labels have from a crop centred on it is
    confirmed without a crop; with no crop allowed, an unconfirmed pin gives nothing."""
    from pinpose.segment import data as D
    from pinpose.segment.infer import fine_looker, get_model, searched_views

    s = analytic_scene(seed=3, tilt_deg=(12.0, -8.0, 0.0))
    pts, c, normal = s["points"], np.asarray(s["center_mm"], float), np.asarray(s["normal"], float)
    model, _ = get_model()
    fine = D.voxel_downsample(pts, D.FINE_VOXEL_MM)
    pool = pts[fine]

    def look():  # one fine pass per call, each from a fresh seed-0 sampling
        return fine_looker(model, pts, D.N_POINTS, np.random.default_rng(0), candidates=fine)

    crops, plates = searched_views(look(), pool, np.zeros(len(pool), np.uint8), [], 0, 2)
    assert len(crops) == 1 and len(plates) == 1
    view, lab = crops[0]
    assert np.linalg.norm(view.center_mm - c) < 1.0 and len(lab) == len(view.index)
    assert angle_deg(plates[0][0], normal) < 0.5
    assert abs((np.asarray(plates[0][1]) - c) @ normal - s["protrusion_mm"]) < 1.0  # the plate's face
    covered = D.fine_view(pts, c, D.N_POINTS, np.random.default_rng(0), candidates=fine)
    crops, plates = searched_views(look(), pool, s["labels"][fine], [covered], 0, 2)
    assert crops == [] and len(plates) == 1
    assert searched_views(look(), pool, np.zeros(len(pool), np.uint8), [], 0, 0) == ([], [])


def test_segment_info_gives_what_the_refinement_got():
    """``info``'s pool and search plates let a caller refine the unrefined labels itself
    (bench/refine_reach.py) and get exactly what ``segment(refine=True)`` gives."""
    from pinpose.segment.infer import get_model, segment
    from pinpose.segment.refine import refine_labels

    s = analytic_scene(seed=3, tilt_deg=(12.0, -8.0, 0.0))
    model, _ = get_model()
    info: dict = {}
    raw = segment(s["points"], model=model, refine=False, info=info)
    assert len(info["plates"]) == 1 and angle_deg(info["plates"][0][0], s["normal"]) < 0.5
    pool = s["points"][info["pool_index"]]
    again = refine_labels(pool, raw[info["pool_index"]], seed=0, plates=info["plates"])[info["pool_inverse"]]
    assert np.array_equal(again, segment(s["points"], model=model))


def test_the_segmentation_search_crops_a_pin_refused_only_for_running_out_of_the_image(monkeypatch):
    """A pin that geometry refuses because its face runs out of the image is a pin all the same
    (``SEARCH_REFUSED``): it gets its crop; one refused for anything else does not."""
    from pinpose import robust
    from pinpose.segment import data as D
    from pinpose.segment.infer import fine_looker, get_model, searched_views

    s = analytic_scene(seed=3, tilt_deg=(12.0, -8.0, 0.0))
    pts, c = s["points"], np.asarray(s["center_mm"], float)
    model, _ = get_model()
    fine = D.voxel_downsample(pts, D.FINE_VOXEL_MM)
    pool = pts[fine]

    def look():  # one fine pass per call, each from a fresh seed-0 sampling
        return fine_looker(model, pts, D.N_POINTS, np.random.default_rng(0), candidates=fine)

    score = robust.score_pins
    for reason, crops_expected in (("END_FACE_OUT_OF_FRAME", 1), ("RIM_NOT_SEEN", 0)):
        def refused(found, *a, _reason=reason, **k):
            return [{**r, "status": "rejected", "reason": _reason, "confidence": 0.0} for r in score(found, *a, **k)]
        monkeypatch.setattr(robust, "score_pins", refused)
        crops, plates = searched_views(look(), pool, np.zeros(len(pool), np.uint8), [], 0, 2)
        assert len(crops) == crops_expected and len(plates) == crops_expected, reason
        if crops:
            assert np.linalg.norm(crops[0][0].center_mm - c) < 1.0
    # a refused pin needs a clearer word from the network than an accepted one
    from pinpose.segment import infer

    monkeypatch.setattr(robust, "score_pins", lambda found, *a, **k: [
        {**r, "status": "rejected", "reason": "END_FACE_OUT_OF_FRAME", "confidence": 0.0} for r in score(found, *a, **k)])
    monkeypatch.setattr(infer, "SEARCH_REFUSED_MIN_SHARE", 1.01)
    assert searched_views(look(), pool, np.zeros(len(pool), np.uint8), [], 0, 2) == ([], [])


def test_the_segmentation_search_fits_its_planes_with_more_iterations(monkeypatch):
    """The search only finds joints for crops, and its planes take ``SEARCH_RANSAC_ITERATIONS``
    (200: Eq. 19's count for a plane of 30 % of a group's points), not the paper's 50 of the pose's
    plate plane (stop 32: at 50 a development scene's depth-1 plane was a slanted member and a
    clean pin at the image's edge was missed)."""
    from pinpose import robust
    from pinpose.segment import data as D
    from pinpose.segment import infer

    s = analytic_scene(seed=3, tilt_deg=(12.0, -8.0, 0.0))
    pts = s["points"]
    model, _ = infer.get_model()
    fine = D.voxel_downsample(pts, D.FINE_VOXEL_MM)
    seen = []
    find = robust.find_pins

    def spy(points, opts, *a, **k):
        seen.append(opts.ransac_iterations)
        return find(points, opts, *a, **k)

    monkeypatch.setattr(robust, "find_pins", spy)
    look = infer.fine_looker(model, pts, D.N_POINTS, np.random.default_rng(0), candidates=fine)
    crops, _ = infer.searched_views(look, pts[fine], np.zeros(len(fine), np.uint8), [], 0, 2)
    assert seen and set(seen) == {infer.SEARCH_RANSAC_ITERATIONS} and infer.SEARCH_RANSAC_ITERATIONS == 200
    assert len(crops) == 1  # the pin found as before


class _ScriptedNet(torch.nn.Module):
    """A stand-in network: its n-th call calls pin the points of the given share of its input
    (in input order), the rest plate; it counts its calls."""

    class config:  # noqa: N801 (the attribute predict_views reads)
        in_channels = 0

    def __init__(self, shares):
        super().__init__()
        self.shares, self.calls = list(shares), 0

    def forward(self, x, shared_geometry=False):
        b, n = x.shape[0], x.shape[1]
        out = torch.zeros(b, 3, n)
        for i in range(b):
            share = self.shares[min(self.calls, len(self.shares) - 1)]
            self.calls += 1
            pin = torch.rand(n, generator=torch.Generator().manual_seed(self.calls)) < share
            out[i, 1] = 1.0
            out[i, 2, pin] = 2.0
        return out


def test_a_centred_pass_in_doubt_is_decided_by_five():
    """A look whose share of the face called pin is in doubt (strictly between 0.05 and 0.95) is
    re-sampled four times and each point takes its majority label; a clear one is one pass; the
    extra samplings come from their own generator (the look's own is drawn once either way)."""
    from pinpose.segment import infer

    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2 * np.pi, 4000)
    r = 20.0 * np.sqrt(rng.uniform(0, 1, 4000))
    pts = np.c_[r * np.cos(t), r * np.sin(t), np.full(4000, 600.0)]
    c, n = np.array([0.0, 0.0, 600.0]), np.array([0.0, 0.0, 1.0])
    states = set()
    for first, more, want_calls, want in ((0.2, 1.0, 5, 1.0), (0.6, 0.0, 5, 0.0), (1.0, 0.0, 1, 1.0), (0.0, 1.0, 1, 0.0)):
        net = _ScriptedNet([first, more])
        look_rng = np.random.default_rng(1)
        view, lab, share, count = infer.centred_pass(net, pts, c, n, 20.0, 1024, look_rng,
                                                     doubt_rng=np.random.default_rng(2))
        assert net.calls == want_calls and count > 100
        assert share == pytest.approx(want, abs=0.02)
        assert lab.shape == view.index.shape and ((lab == 2).mean() > 0.5) == (want > 0.5)
        states.add(str(look_rng.bit_generator.state))
    assert len(states) == 1  # the look's generator moved the same whether the pass was in doubt or not
    net = _ScriptedNet([0.3, 1.0])
    assert infer.centred_pass(net, pts, c, n, 20.0, 1024, np.random.default_rng(1), doubt_passes=1)[2] < 0.5
    assert net.calls == 1  # doubt_passes=1: the first pass alone, as before stop 33


def test_majority_labels_ties_go_to_the_first_pass():
    from pinpose.segment.infer import majority_labels

    idx = np.array([3, 5, 9, 12])
    first = np.array([2, 1, 0, 2], np.uint8)
    others = [(np.array([3, 5, 9, 40]), np.array([1, 2, 2, 2], np.uint8)),
              (np.array([5, 9]), np.array([2, 2], np.uint8))]
    # 3: pin vs plate, a tie (first's pin); 5: plate, pin, pin -> pin; 9: bg, pin, pin -> pin;
    # 12: seen once -> pin; 40 is not in the crop
    assert majority_labels(idx, first, others).tolist() == [2, 2, 2, 2]
    assert majority_labels(idx, first, []).tolist() == first.tolist()

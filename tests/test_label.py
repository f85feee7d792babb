"""`pinpose label import | boxes | propose`, the dataset layout they write, and every bad-file error."""

import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from pinpose import label as L
from pinpose.cli import app
from pinpose.errors import PinposeError
from pinpose.io import load_cloud, write_pcd, write_ply
from pinpose.testing import analytic_scene

runner = CliRunner()


@pytest.fixture(scope="module")
def user_scan():
    """A small plate + pin scene plus background (a beam face beside it, a wall behind), true labels 0/1/2."""
    s = analytic_scene(seed=3, width=120, height=90, tilt_deg=(6.0, -4.0, 15.0), noise_mm=0.3)
    rng = np.random.default_rng(0)
    beam = np.column_stack([rng.uniform(200, 260, 400), rng.uniform(-100, 100, 400), 480 + rng.normal(0, 0.3, 400)])
    wall = np.column_stack([rng.uniform(-330, -250, 300), rng.uniform(-150, 150, 300), np.full(300, 800.0)])
    pts = np.vstack([s["points"], beam, wall])
    lab = np.concatenate([s["labels"], np.zeros(700, np.uint8)])
    order = rng.permutation(len(pts))  # classes interleaved in file order, as a real scan's are
    return {"points": pts[order], "labels": lab[order], "center_mm": s["center_mm"], "normal": s["normal"]}


@pytest.fixture()
def files(tmp_path, user_scan):
    """The scan as PLY and a CloudCompare-style labelled PLY (float32 scalar_label: 3 pin, 2 plate, 7 other)."""
    pts, lab = user_scan["points"], user_scan["labels"]
    scan = tmp_path / "scan 01.ply"
    write_ply(scan, pts)
    cc = np.choose(lab, [7.0, 2.0, 3.0]).astype(np.float32)
    labelled = tmp_path / "scan_01_labelled.ply"
    write_ply(labelled, pts, {"scalar_label": cc, "scalar_Intensity": rng_f32(len(pts))})
    return scan, labelled


def rng_f32(n):
    return np.random.default_rng(1).uniform(0, 255, n).astype(np.float32)


def box_for(user_scan, size=(260.0, 260.0, 120.0)):
    return {"center_mm": user_scan["center_mm"].tolist(), "size_mm": list(size), "rotation_deg": [6.0, -4.0, 15.0]}


# --------------------------------------------------------------------------------------- --map
def test_parse_map():
    assert L.parse_map("3:pin, 2:plate,0:background") == {3.0: 2, 2.0: 1, 0.0: 0}
    m = L.parse_map("nan:bg,*:background,5:lug")
    assert m["*"] == 0 and m[5.0] == 1 and any(isinstance(k, float) and np.isnan(k) for k in m)
    assert L.parse_map(None) == {0.0: 0, 1.0: 1, 2.0: 2}
    for bad in ("3", "3:pin:2", "x:pin", "3:beam", "3:pin,3:plate", " , ", "inf:pin"):
        with pytest.raises(PinposeError) as e:
            L.parse_map(bad)
        assert e.value.code == "BAD_ARGUMENT", bad


# --------------------------------------------------------------------------------------- import
def test_import_cloudcompare_ply(files, user_scan):
    scan, labelled = files
    pts, lab = L.import_labels(scan, labelled, "3:pin,2:plate,7:background")
    assert lab.dtype == np.uint8 and np.array_equal(lab, user_scan["labels"])
    assert np.allclose(pts, user_scan["points"], atol=1e-3)


def test_import_field_choice(tmp_path, files, user_scan):
    scan, _ = files
    lab = user_scan["labels"].astype(np.float32)
    p = tmp_path / "l.ply"
    write_ply(p, user_scan["points"], {"label": lab})  # default name `label`, values ours already
    assert np.array_equal(L.import_labels(scan, p, None)[1], user_scan["labels"])
    p2 = tmp_path / "l2.ply"
    write_ply(p2, user_scan["points"], {"Classification": lab + 10})
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, p2, None)
    assert e.value.code == "BAD_LABELS" and "Classification" in e.value.message and "--field" in e.value.message
    got = L.import_labels(scan, p2, "10:background,11:plate,12:pin", field="classification")[1]
    assert np.array_equal(got, user_scan["labels"])


def test_unknown_values_are_an_error(files, user_scan):
    scan, labelled = files
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, labelled, "3:pin,2:plate")
    assert e.value.code == "BAD_LABELS" and "7 (700 points)" in e.value.message and "*:background" in e.value.message
    _, lab = L.import_labels(scan, labelled, "3:pin,2:plate,*:background")
    assert np.array_equal(lab, user_scan["labels"])
    with pytest.raises(PinposeError) as e:  # the wrong field: many distinct values
        L.import_labels(scan, labelled, "3:pin", field="scalar_Intensity")
    assert e.value.code == "BAD_LABELS" and "right --field" in e.value.message


def test_npy_labels_and_wrong_length(tmp_path, files, user_scan):
    scan, _ = files
    npy = tmp_path / "l.npy"
    np.save(npy, user_scan["labels"].astype(np.int64))
    assert np.array_equal(L.import_labels(scan, npy)[1], user_scan["labels"])
    np.save(npy, user_scan["labels"][:-5])
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, npy)
    n = len(user_scan["labels"])
    assert e.value.code == "BAD_LABELS" and f"{n - 5} labels" in e.value.message and str(n) in e.value.message
    np.save(npy, np.zeros((n, 3)))
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, npy)
    assert e.value.code == "BAD_LABELS"
    (tmp_path / "l.txt").write_text("0\n")
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, tmp_path / "l.txt")
    assert e.value.code == "UNKNOWN_FORMAT"
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, tmp_path / "missing.npy")
    assert e.value.code == "FILE_NOT_FOUND"
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, tmp_path / "bad.ply")
    assert e.value.code == "BAD_FILE"


def test_organized_scan_per_pixel_labels(tmp_path):
    grid = np.full((4, 5, 3), np.nan)
    yy, xx = np.mgrid[0:4, 0:5]
    grid[..., 0], grid[..., 1], grid[..., 2] = xx * 10.0, yy * 10.0, 500.0 + xx
    grid[1, 2] = np.nan
    per_pixel = (xx % 3).astype(np.uint8)
    pcd = tmp_path / "scan.pcd"
    write_pcd(pcd, grid)
    np.save(tmp_path / "px.npy", per_pixel)
    _, lab = L.import_labels(pcd, tmp_path / "px.npy")
    assert len(lab) == 19 and np.array_equal(lab, np.delete(per_pixel.reshape(-1), 1 * 5 + 2))


def test_labelled_ply_matched_by_coordinates(tmp_path, files, user_scan):
    scan, _ = files
    pts, lab = user_scan["points"], user_scan["labels"]
    rev = tmp_path / "reordered.ply"
    write_ply(rev, pts[::-1], {"scalar_label": lab[::-1].astype(np.float32)})
    assert np.array_equal(L.import_labels(scan, rev)[1], lab)
    crop = tmp_path / "cropped.ply"
    write_ply(crop, pts[100:], {"scalar_label": lab[100:].astype(np.float32)})
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, crop)
    assert e.value.code == "BAD_LABELS" and "100 of the scan's" in e.value.message
    moved = tmp_path / "shifted.ply"
    write_ply(moved, pts + [1000.0, 0, 0], {"scalar_label": lab.astype(np.float32)})
    with pytest.raises(PinposeError) as e:
        L.import_labels(scan, moved)
    assert e.value.code == "BAD_LABELS" and "global shift" in e.value.message


# --------------------------------------------------------------------------------------- boxes
def test_boxes_three_classes(user_scan):
    pts, truth = user_scan["points"], user_scan["labels"]
    lab, info = L.boxes_labels(pts, [box_for(user_scan)], return_info=True)
    assert (lab == truth).mean() > 0.995
    assert (lab[truth == 2] == 2).mean() > 0.97 and (lab[truth == 0] == 0).all()
    assert info[0]["pin"] > 0 and not info[0]["warnings"]
    # two boxes, one around the beam only: a plane with nothing above it, and a warning, no pin there
    beam_box = {"center_mm": [230, 0, 480], "size_mm": [80, 220, 40]}
    lab2, info2 = L.boxes_labels(pts, {"boxes": [box_for(user_scan), beam_box]}, return_info=True)
    assert (lab2[truth == 2] == 2).mean() > 0.97 and "no pin" in info2[1]["warnings"][0]


def test_box_geometry_and_errors(tmp_path, user_scan):
    b = L.make_box({"center": [0, 0, 0], "size": [10, 2, 2], "rotation_deg": [0, 0, 90]})
    assert b.contains(np.array([[0, 4, 0], [4, 0, 0]])).tolist() == [True, False]
    with pytest.raises(PinposeError) as e:
        L.boxes_labels(user_scan["points"], [{"center_mm": [0, 0, 5000], "size_mm": [10, 10, 10]}])
    assert e.value.code == "BAD_ARGUMENT" and "holds no points" in e.value.message
    with pytest.raises(PinposeError) as e:
        L.boxes_labels(user_scan["points"], [{"center_mm": user_scan["center_mm"].tolist(), "size_mm": [1, 1, 1]}])
    assert e.value.code == "BAD_ARGUMENT"
    for bad in ([], [{"center_mm": [0, 0]}], [{"center_mm": [0, 0, 0], "size_mm": [1, 0, 1]}],
                [{"center_mm": [0, 0, 0], "size_mm": [1, 1, 1], "rot": 3}], ["box"]):
        with pytest.raises(PinposeError) as e:
            L.parse_boxes(bad)
        assert e.value.code == "BAD_ARGUMENT", bad
    (tmp_path / "b.json").write_text("{not json")
    with pytest.raises(PinposeError) as e:
        L.load_boxes(tmp_path / "b.json")
    assert e.value.code == "BAD_ARGUMENT"


# --------------------------------------------------------------------------------------- dataset layout
def test_write_scene_is_what_training_reads(tmp_path, user_scan):
    from pinpose.segment.data import list_scenes, load_scene

    pts, lab = user_scan["points"], user_scan["labels"]
    d, manifest = L.add_scene(tmp_path / "ds", "scan_01", pts, lab, meta={"how": "test"})
    assert sorted(p.name for p in d.iterdir()) == ["cloud.ply", "instances.npy", "labels.npy", "truth.json"]
    assert np.load(d / "labels.npy").dtype == np.uint8 and np.load(d / "instances.npy").dtype == np.int16
    inst = np.load(d / "instances.npy")
    assert (inst[lab > 0] == 0).all() and (inst[lab == 0] == -1).all()
    t = json.loads((d / "truth.json").read_text())
    assert t["pose_truth"] is False and t["pins"] == [] and len(t["label_pins"]) == 1 and t["scene"] == "scan_01"
    sc = load_scene(d)  # the training reader
    assert np.array_equal(sc.labels, lab) and np.allclose(sc.points, pts, atol=1e-3)
    assert list_scenes(tmp_path / "ds") == [d]
    truth = {"pins": [{"id": 0, "center_mm": user_scan["center_mm"].tolist(), "normal": user_scan["normal"].tolist()}]}
    _, manifest = L.add_scene(tmp_path / "ds", "scan_02", pts, lab, truth=truth)
    assert manifest["format"] == "pinpose-labels/1" and manifest["counts"]["scenes"] == 2
    assert manifest["counts"]["with_pose_truth"] == 1
    assert json.loads((tmp_path / "ds" / "scan_02" / "truth.json").read_text())["pose_truth"] is True
    with pytest.raises(PinposeError) as e:
        L.write_scene(tmp_path / "ds" / "x", pts, lab[:-1])
    assert e.value.code == "BAD_LABELS"
    with pytest.raises(PinposeError) as e:
        L.write_scene(tmp_path / "ds" / "x", pts, np.full(len(pts), 3))
    assert e.value.code == "BAD_LABELS"
    (tmp_path / "synth").mkdir()
    (tmp_path / "synth" / "manifest.json").write_text('{"format": "pinpose-synth/1"}')
    with pytest.raises(PinposeError) as e:
        L.add_scene(tmp_path / "synth", "a", pts, lab)
    assert e.value.code == "BAD_ARGUMENT" and "pinpose-synth/1" in e.value.message
    with pytest.raises(PinposeError):
        L.add_scene(tmp_path / "ds", ".segcache", pts, lab)


def test_two_pins_get_two_instances():
    a = analytic_scene(seed=0, width=100, height=80, offset_mm=(-90.0, 0.0))
    b = analytic_scene(seed=1, width=100, height=80, offset_mm=(90.0, 0.0))
    pts, lab = np.vstack([a["points"], b["points"]]), np.concatenate([a["labels"], b["labels"]])
    inst, pins = L.instances_from_labels(pts, lab)
    assert len(pins) == 2
    na = len(a["points"])
    assert len(set(inst[:na][a["labels"] == 2])) == 1 and len(set(inst[na:][b["labels"] == 2])) == 1
    assert inst[:na][a["labels"] == 2][0] != inst[na:][b["labels"] == 2][0]


# --------------------------------------------------------------------------------------- propose
def _fake_segmenter(truth):
    """A network that misses the outer plate and the pin's top rows, and calls some beam points plate."""

    def seg(points_mm, weights=None, seed=0):
        lab = truth.copy()
        r = np.linalg.norm(points_mm[:, :2] - np.median(points_mm[truth == 2, :2], 0), axis=1)
        lab[(truth == 1) & (r > 90)] = 0
        lab[(truth == 2) & (np.arange(len(lab)) % 4 == 0)] = 1
        return lab

    return seg


def test_propose_improves_on_the_network(monkeypatch, user_scan):
    import pinpose.segment

    truth = user_scan["labels"]
    monkeypatch.setattr(pinpose.segment, "segment_points", _fake_segmenter(truth))
    prop = L.propose_labels(user_scan["points"])
    acc_model = (prop["model_labels"] == truth).mean()
    acc = (prop["labels"] == truth).mean()
    assert acc > 0.99 > acc_model
    assert len(prop["pins"]) == 1
    assert np.linalg.norm(np.array(prop["pins"][0]["center_mm"]) - user_scan["center_mm"]) < 3.0


def test_propose_without_the_model(monkeypatch, user_scan):
    monkeypatch.setitem(sys.modules, "pinpose.segment", None)  # as if the package were not installed
    with pytest.raises(PinposeError) as e:
        L.propose_labels(user_scan["points"])
    assert e.value.code == "NOT_AVAILABLE" and "--no-model" in e.value.message


# --------------------------------------------------------------------------------------- CLI
def test_cli_import_boxes_propose(tmp_path, files, user_scan, monkeypatch):
    import pinpose.segment

    scan, labelled = files
    ds = tmp_path / "ds"
    r = runner.invoke(app, ["label", "import", str(scan), "--labels", str(labelled), "--map", "3:pin,2:plate,7:background",
                            "--out", str(ds)])
    assert r.exit_code == 0, r.output
    assert (ds / "scan_01" / "preview.png").stat().st_size > 1000
    assert np.array_equal(np.load(ds / "scan_01" / "labels.npy"), user_scan["labels"])
    r = runner.invoke(app, ["label", "import", str(scan), "--labels", str(labelled), "--out", str(ds)])
    assert r.exit_code == 2 and "BAD_LABELS" in r.output
    r = runner.invoke(app, ["label", "import", str(scan), "--labels", str(labelled), "--map", "3=pin", "--out", str(ds)])
    assert r.exit_code == 2 and "BAD_ARGUMENT" in r.output

    boxes = tmp_path / "boxes.json"
    boxes.write_text(json.dumps({"boxes": [box_for(user_scan)]}))
    r = runner.invoke(app, ["label", "boxes", str(scan), "--box", str(boxes), "--out", str(ds), "--name", "boxed",
                            "--no-render"])
    assert r.exit_code == 0, r.output
    assert (np.load(ds / "boxed" / "labels.npy") == user_scan["labels"]).mean() > 0.995
    assert json.loads((ds / "manifest.json").read_text())["counts"]["scenes"] == 2
    boxes.write_text(json.dumps([{"center_mm": [0, 0, 9000], "size_mm": [5, 5, 5]}]))
    r = runner.invoke(app, ["label", "boxes", str(scan), "--box", str(boxes), "--out", str(ds)])
    assert r.exit_code == 2 and "BAD_ARGUMENT" in r.output and "no points" in r.output

    monkeypatch.setattr(pinpose.segment, "segment_points", _fake_segmenter(user_scan["labels"]))
    rev = tmp_path / "review"
    r = runner.invoke(app, ["label", "propose", str(scan), "--out", str(rev)])
    assert r.exit_code == 0, r.output
    rep = json.loads((rev / "scan_01.proposal.json").read_text())
    assert rep["classes"]["pin"] > 0 and len(rep["pins"]) == 1 and (rev / "scan_01.proposed.png").exists()
    # accepting the proposal goes back in through import (the PLY as CloudCompare would re-export it)
    r = runner.invoke(app, ["label", "import", str(scan), "--labels", str(rev / "scan_01.proposed.ply"),
                            "--out", str(ds), "--name", "accepted", "--no-render"])
    assert r.exit_code == 0, r.output
    assert np.array_equal(np.load(ds / "accepted" / "labels.npy"), np.load(rev / "scan_01.proposed.npy"))


def test_washer_is_plate_and_standoffs_background():
    """As the synthetic labels have it: a washer round the pin is plate, a raised block beside it background."""
    from pinpose.testing import plate_pose

    tilt = (5.0, 3.0, 0.0)
    s = analytic_scene(seed=4, width=160, height=120, tilt_deg=tilt)
    rot, origin = plate_pose(500.0, tilt)
    rng = np.random.default_rng(2)
    a, r = rng.uniform(0, 2 * np.pi, 600), np.sqrt(rng.uniform(34.0**2, 41.0**2, 600))  # 4 mm clear of the pin
    washer = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(600, 4.0)])
    block = np.column_stack([rng.uniform(60, 90, 400), rng.uniform(60, 90, 400), np.full(400, 12.0)])
    local = np.vstack([washer, block]) + rng.normal(0, 0.2, (1000, 3))
    extra = local @ rot.T + origin
    pts = np.vstack([s["points"], extra])
    lab = L.boxes_labels(pts, [{"center_mm": origin.tolist(), "size_mm": [240, 240, 100], "rotation_deg": list(tilt)}])
    n = len(s["points"])
    assert (lab[:n][s["labels"] == 2] == 2).mean() > 0.98
    assert (lab[n:n + 600] == 1).mean() > 0.95 and (lab[n + 600:] == 0).mean() > 0.95

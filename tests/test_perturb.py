"""pinpose.synth.perturb: camera effects put on a rendered scene (real simulator scenes)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinpose.synth import make_scene, perturb
from pinpose.synth.dataset import load_scene, write_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def scene():
    return make_scene(7, conditions=[], camera="test-lowres", nthreads=1)


def capture(s) -> perturb.Capture:
    return perturb.Capture.of_scene(s.points, s.truth["camera"], s.labels, s.instances)


def rays(points):
    return points[:, :2] / points[:, 2:3]


def test_pixels_are_the_grid_cells_the_points_came_from(scene):
    cap = capture(scene)
    H, W = cap.shape
    finite = np.flatnonzero(np.isfinite(scene.grid.reshape(-1, 3)).all(1))
    assert np.array_equal(cap.rows * W + cap.cols, finite)  # row-major, one point per pixel


def test_quantize_rounds_depth_along_the_rays(scene):
    cap = capture(scene)
    q = perturb.quantize(cap, 1.0)
    assert np.allclose(q.points[:, 2], np.rint(q.points[:, 2]))
    assert np.abs(q.points[:, 2] - cap.points[:, 2]).max() <= 0.5 + 1e-9
    assert np.allclose(rays(q.points), rays(cap.points))  # same pixels
    assert np.array_equal(q.labels, cap.labels)
    with pytest.raises(ValueError):
        perturb.quantize(cap, 0.0)


def test_edge_filter_drops_the_rim_and_keeps_the_face_inside(scene):
    cap = capture(scene)
    out = perturb.edge_filter(cap, 2)
    assert 0 < len(out.points) < len(cap.points)
    edges = perturb.depth_edges(cap, 5.0)
    assert edges[cap.rows[cap.labels == 2], cap.cols[cap.labels == 2]].any()  # the face's rim is an edge
    er, ec = np.nonzero(edges)
    kept = set(zip(out.rows.tolist(), out.cols.tolist()))
    assert not any((r + dr, c + dc) in kept for r, c in zip(er[:200], ec[:200]) for dr in (-1, 0, 1)
                   for dc in (-1, 0, 1))
    pin_before, pin_after = (cap.labels == 2).sum(), (out.labels == 2).sum()
    assert 0.3 * pin_before < pin_after < pin_before


def test_smooth_lowers_the_noise_on_the_plate(scene):
    cap = capture(scene)
    out = perturb.smooth(cap, 1.5)

    def roughness(c):  # median second difference of depth along rows of plate pixels (the slope cancels)
        img = np.full(c.shape, np.nan)
        plate = c.labels == 1
        img[c.rows[plate], c.cols[plate]] = c.points[plate, 2]
        return np.nanmedian(np.abs(np.diff(img, n=2, axis=1)))

    assert roughness(out) < 0.5 * roughness(cap)
    assert np.allclose(rays(out.points), rays(cap.points))


def test_bin_noise_outliers_and_multipath(scene):
    cap = capture(scene)
    b = perturb.bin_pixels(cap, 2)
    assert abs(len(b.points) / len(cap.points) - 0.25) < 0.05
    rng = np.random.default_rng(0)
    n = perturb.noise(cap, 0.3, rng)
    assert 0.25 < np.std(n.points[:, 2] - cap.points[:, 2]) < 0.35
    o = perturb.outliers(cap, 0.01, np.random.default_rng(0))
    moved = np.abs(o.points[:, 2] - cap.points[:, 2]) > 1e-9
    assert 0.005 < moved.mean() < 0.015
    m = perturb.multipath(cap, 1.5)
    dz = m.points[:, 2] - cap.points[:, 2]
    assert (dz[cap.labels != 1] == 0).all() and (dz[cap.labels == 1] > 0).all() and dz.max() <= 1.5
    plate = np.flatnonzero(cap.labels == 1)
    pin_px = np.column_stack([cap.rows[cap.labels == 2], cap.cols[cap.labels == 2]]).mean(0)
    d = np.hypot(cap.rows[plate] - pin_px[0], cap.cols[plate] - pin_px[1])
    assert dz[plate][d < np.percentile(d, 5)].mean() > 5 * dz[plate][d > np.percentile(d, 50)].mean()


def test_apply_is_seeded_and_parse_spec_is_strict(scene):
    cap = capture(scene)
    spec = perturb.parse_spec("quantize=1,noise=0.2")
    assert spec == [("quantize", 1.0), ("noise", 0.2)]
    a, b = perturb.apply(cap, spec, seed=3), perturb.apply(cap, spec, seed=3)
    assert np.array_equal(a.points, b.points)
    assert not np.array_equal(a.points, perturb.apply(cap, spec, seed=4).points)
    assert perturb.parse_spec("none") == []
    with pytest.raises(ValueError, match="known: quantize"):
        perturb.parse_spec("blur=2")
    with pytest.raises(ValueError, match="needs a number"):
        perturb.parse_spec("edge")


def test_sensor_stress_make_writes_a_perturbed_dataset(tmp_path):
    write_dataset(tmp_path / "src", 2, seed=5, camera="test-lowres", workers=1)
    out = tmp_path / "q"
    cmd = [sys.executable, str(ROOT / "bench" / "sensor_stress.py"), "make", "--data", str(tmp_path / "src"),
           "--out", str(out), "--effects", "quantize=1,bin=2", "--limit", "1"]
    subprocess.run(cmd, check=True, capture_output=True)
    src, got = load_scene(tmp_path / "src" / "scene_0000"), load_scene(out / "scene_0000")
    assert not (out / "scene_0001").exists()
    assert np.allclose(got["points"][:, 2], np.rint(got["points"][:, 2]), atol=1e-3)  # float32 PLY
    assert len(got["points"]) == len(got["labels"]) == len(got["instances"]) < 0.3 * len(src["points"])
    assert got["truth"]["pins"] == src["truth"]["pins"] and got["truth"]["perturbation"]["effects"] == "quantize=1,bin=2"
    assert [s["scene"] for s in json.loads((out / "manifest.json").read_text())["scenes"]] == ["scene_0000"]
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode != 0 and "not empty" in (again.stderr + again.stdout)

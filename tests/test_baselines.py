"""The model-based baselines (FPFH + RANSAC, FPFH + ICP, PPF) on small analytic scenes."""

import json
import subprocess
import sys

import numpy as np
import pytest

import pinpose
from pinpose.errors import PinposeError
from pinpose.io import write_ply
from pinpose.testing import analytic_scene

from conftest import angle_deg

DIMS = (50.0, 30.0)


@pytest.fixture(scope="module")
def oblique():
    """A clean, complete pin seen 18° off its axis (its side visible), 320×240 pixels."""
    return analytic_scene(seed=5, diameter_mm=DIMS[0], protrusion_mm=DIMS[1], distance_mm=420,
                          tilt_deg=(14.0, -11.0, 40.0), offset_mm=(15.0, -10.0), width=320, height=240)


def test_model_geometry():
    from pinpose.baselines.model import make_model, pose_from_transform

    m = make_model(60, 35, spacing_mm=2.0)
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1)
    r = np.hypot(m.points[:, 0], m.points[:, 1])
    face = np.isclose(m.points[:, 2], 35)
    plate = np.isclose(m.points[:, 2], 0)
    side = ~face & ~plate
    assert face.any() and plate.any() and side.any()
    assert r[face].max() <= 30 + 1e-9 and r[plate].min() > 30
    assert np.allclose(r[side], 30)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # model +z toward a camera looking along +Z
    T[:3, 3] = [1, 2, 500]
    c, n = pose_from_transform(T, m)
    assert np.allclose(c, [1, 2, 465]) and np.allclose(n, [0, 0, 1])


@pytest.mark.parametrize("method", ["fpfh-icp", "ppf"])
def test_refined_baselines_succeed_on_clean_complete_pin(oblique, method):
    r = pinpose.locate(oblique["points"], method=method, segmentation="none", model_dims_mm=DIMS)
    p = r.pins[0]
    assert np.linalg.norm(np.subtract(p.center_mm, oblique["center_mm"])) < 1.0
    assert angle_deg(p.normal, oblique["normal"]) < 1.0
    assert r.method == method and "global" in r.timing_ms and "refine" in r.timing_ms


def test_fpfh_ransac_is_coarse_but_near(oblique):
    p = pinpose.locate(oblique["points"], method="fpfh-ransac", segmentation="none", model_dims_mm=DIMS).pins[0]
    assert np.linalg.norm(np.subtract(p.center_mm, oblique["center_mm"])) < 10.0
    assert angle_deg(p.normal, oblique["normal"]) < 10.0
    assert p.quality["ransac_correspondences"] >= 10


def test_wrong_model_dims_bias_the_baseline(oblique):
    """The model is the baselines' prior: a pin 6 mm shorter than modelled moves the centre."""
    p = pinpose.locate(oblique["points"], method="fpfh-icp", segmentation="none", model_dims_mm=(DIMS[0], DIMS[1] + 6)).pins[0]
    assert np.linalg.norm(np.subtract(p.center_mm, oblique["center_mm"])) > 1.5


def test_ppf_detector_is_cached_per_geometry(oblique):
    from pinpose.baselines.ppf import trained_detector

    a = trained_detector(DIMS)
    b = trained_detector(DIMS)
    assert a[2] is b[2] and b[-1] is False


def test_too_few_points_is_a_clear_error():
    pts = np.random.default_rng(0).normal(size=(20, 3)) + [0, 0, 500]
    for method in ("fpfh-ransac", "ppf"):
        with pytest.raises(PinposeError) as e:
            pinpose.locate(pts, method=method, segmentation="none")
        assert e.value.code in ("TOO_FEW_POINTS", "NO_MATCH")


def test_cli_model_dims(tmp_path, oblique):
    write_ply(tmp_path / "s.ply", oblique["points"])
    r = subprocess.run([sys.executable, "-m", "pinpose", "locate", str(tmp_path / "s.ply"), "--method", "fpfh-icp",
                        "--model-dims", f"{DIMS[0]}:{DIMS[1]}", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["pins"][0]["quality"]["model_dims_mm"] == list(DIMS)
    assert np.linalg.norm(np.subtract(d["pins"][0]["center_mm"], oblique["center_mm"])) < 1.0
    bad = subprocess.run([sys.executable, "-m", "pinpose", "locate", str(tmp_path / "s.ply"), "--method", "ppf",
                          "--model-dims", "60", "--json"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and json.loads(bad.stdout)["code"] == "BAD_ARGUMENT"

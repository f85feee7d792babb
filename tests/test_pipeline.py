"""End-to-end accuracy of the paper pipeline on analytic scenes with exact truth."""

import numpy as np
import pytest

import pinpose
from pinpose.errors import PinposeError
from pinpose.testing import analytic_scene

from conftest import angle_deg


@pytest.mark.parametrize("case", range(8))
def test_paper_method_accuracy_near_head_on(case):
    rng = np.random.default_rng(100 + case)
    tilt = rng.uniform(0, 8)
    az = rng.uniform(0, 2 * np.pi)
    s = analytic_scene(
        seed=case, diameter_mm=rng.uniform(40, 90), protrusion_mm=rng.uniform(15, 60),
        distance_mm=rng.uniform(400, 700), tilt_deg=(tilt * np.cos(az), tilt * np.sin(az), rng.uniform(0, 360)),
        offset_mm=tuple(rng.uniform(-40, 40, 2)), noise_mm=rng.uniform(0.2, 0.5), width=480, height=360,
    )
    r = pinpose.locate(s["points"], method="paper", segmentation="none", pin_range_mm=s["pin_range_mm"], seed=case)
    p = r.pins[0]
    assert np.linalg.norm(np.subtract(p.center_mm, s["center_mm"])) < 0.5
    assert angle_deg(p.normal, s["normal"]) < 0.5
    assert set(r.timing_ms) >= {"plane", "frame", "pin", "centre", "pose", "total"}


def test_paper_centroid_is_biased_by_side_points_at_oblique_views():
    """A measured limitation, kept visible: the slab centroid drifts toward the seen side of the pin."""
    s = analytic_scene(seed=3, tilt_deg=(30, 0, 0), width=480, height=360)
    p = pinpose.locate(s["points"], method="paper", segmentation="none", pin_range_mm=s["pin_range_mm"]).pins[0]
    err = np.linalg.norm(np.subtract(p.center_mm, s["center_mm"]))
    assert 0.4 < err < 3.0
    assert angle_deg(p.normal, s["normal"]) < 0.2


def test_result_json_shape(scene):
    r = pinpose.locate(scene["points"], method="paper", segmentation="none", pin_range_mm=scene["pin_range_mm"])
    d = r.model_dump()
    assert d["status"] == "ok"
    pin = d["pins"][0]
    for key in ("center_mm", "normal", "euler_deg", "quaternion_xyzw", "rotation", "base", "quality"):
        assert key in pin
    assert set(pin["euler_deg"]) == {"roll", "pitch", "yaw"}
    assert pin["base"] is None
    assert np.linalg.norm(pin["normal"]) == pytest.approx(1.0)
    assert pin["quality"]["plane_inliers"] > 0 and pin["quality"]["plane_rmse_mm"] > 0


def test_base_frame_transform(scene):
    from scipy.spatial.transform import Rotation

    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", [180, 0, -90], degrees=True).as_matrix()
    t[:3, 3] = [-500, -1250, 300]
    r = pinpose.locate(scene["points"], method="paper", segmentation="none", pin_range_mm=scene["pin_range_mm"], base_from_camera=t)
    p = r.pins[0]
    assert np.allclose(p.base.center_mm, t[:3, :3] @ np.array(p.center_mm) + t[:3, 3])
    assert np.allclose(p.base.rotation, t[:3, :3] @ np.array(p.rotation))
    assert p.base.pose_mm_deg[:3] == pytest.approx(p.base.center_mm)
    assert p.base.pose_mm_deg[3:] == pytest.approx([p.base.euler_deg.roll, p.base.euler_deg.pitch, p.base.euler_deg.yaw])


def test_same_seed_same_answer(scene):
    a = pinpose.locate(scene["points"], method="paper", segmentation="none", pin_range_mm=scene["pin_range_mm"], seed=4).pins[0]
    b = pinpose.locate(scene["points"], method="paper", segmentation="none", pin_range_mm=scene["pin_range_mm"], seed=4).pins[0]
    assert a.center_mm == b.center_mm and a.normal == b.normal


@pytest.mark.parametrize(
    "kwargs, code",
    [
        ({"pin_range_mm": (40, 20)}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 20)}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "slice_thickness_mm": 0}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "slice_thickness_mm": -2}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "ransac_threshold_mm": 0}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "method": "nope"}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "segment_origins": -1}, "BAD_ARGUMENT"),
        ({"pin_range_mm": (20, 40), "segment_origins": 99}, "BAD_ARGUMENT"),
        ({}, "BAD_ARGUMENT"),  # the paper method needs its pin range
        ({"pin_range_mm": (200, 300)}, "NO_PIN"),
    ],
)
def test_bad_arguments(scene, kwargs, code):
    with pytest.raises(PinposeError) as exc:
        pinpose.locate(scene["points"], **{"method": "paper", **kwargs})
    assert exc.value.code == code


def test_bad_point_arrays():
    cases = [
        (np.zeros((0, 3)), "EMPTY_CLOUD"),
        (np.full((10, 3), np.nan), "NO_FINITE_POINTS"),
        (np.array([[0, 0, 500.0], [1, 0, 500]]), "TOO_FEW_POINTS"),
        (np.outer(np.linspace(0, 100, 50), [1, 2, 3]) + [0, 0, 500], "DEGENERATE_CLOUD"),
        (np.zeros(5), "BAD_ARGUMENT"),
    ]
    for pts, code in cases:
        with pytest.raises(PinposeError) as exc:
            pinpose.locate(pts, method="paper", segmentation="none", pin_range_mm=(20, 40))
        assert exc.value.code == code, pts.shape


def test_each_method_asks_the_network_for_its_origins(monkeypatch):
    """segment_origins=None: the method's choice (None, the segmentation's default, for every
    method shipped); a number overrides it. segment_search is passed as it is (default on)."""
    import pinpose.segment
    from pinpose import pipeline
    from pinpose.options import make_options

    seen = []
    monkeypatch.setattr(pinpose.segment, "segment_points",
                        lambda pts, weights=None, seed=0, origins=None, refine=True, search=None, info=None,
                        strays="auto", voxels=None:
                        seen.append((origins, refine, search)) or np.zeros(len(pts), np.uint8))
    pts = np.zeros((10, 3))
    import pinpose.robust  # noqa: F401  (registers robust)

    # robust reads the labels as votes around its own planes: it asks for them unrefined
    for kw, want in [({"method": "robust"}, (None, False, True)), ({"method": "paper"}, (None, True, True)),
                     ({"method": "robust", "segment_origins": 0}, (0, False, True)),
                     ({"method": "paper", "segment_origins": 2}, (2, True, True)),
                     ({"method": "paper", "segment_search": False}, (None, True, False))]:
        pipeline.segment_scene(pts, make_options(**kw))
        assert seen[-1] == want

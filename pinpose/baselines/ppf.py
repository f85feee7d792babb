"""PPF: Drost et al.'s point-pair-feature matcher (OpenCV contrib ``cv2.ppf_match_3d``) + its ICP.

The pin + lug-plate model (:mod:`pinpose.baselines.model`) is sampled to about
:data:`MODEL_POINTS` points and trained once per geometry (cached for the life of the process).
The scene's segmented cloud is sampled at the same spacing with normals (Open3D, oriented toward
the camera); ``PPF3DDetector.match`` votes, the best :data:`TOP_POSES` pose clusters are refined
by OpenCV's point-to-plane ``ICP`` and the one with the lowest residual is kept.

Why ~500 and not ~1000 model points: OpenCV's trainer inserts every model point pair into a
hash table whose insert walks the whole bucket chain, and the flat plate and end face put huge
numbers of pairs in the same buckets, so training grows far faster than the square of the
points (measured here: 500 points ≈ 1 s, 860 ≈ 18 s, 1300 ≈ 130 s). Pins of every size then
train in about a second, which a benchmark with a different pin in every scene needs.

OpenCV's ``PPF3DDetector.match`` aborts the process ("double free or corruption") on some clouds
(measured: test scene 170 of seed 9000, with opencv-contrib 4.14 and 5.1 alike); ``pinpose bench
--workers 2`` or more runs each scene in a worker process and records such a crash as the
method's ``CRASHED`` failure on that scene instead of losing the run.
"""

from __future__ import annotations

import numpy as np

from ..errors import PinposeError
from ..frame import frame_from_normal
from ..pipeline import register_method
from .model import downsample_with_normals, make_model, model_dims, pose_from_transform

#: Points of the sampled model the detector is trained on.
MODEL_POINTS = 500
#: Radial width (mm) of the modelled plate annulus around the bore.
PLATE_RING_MM = 20.0
#: Every k-th sampled scene point is a voting reference point (OpenCV's relativeSceneSampleStep = 1/k).
SCENE_REFERENCE_STEP = 5
#: Pose clusters refined by ICP.
TOP_POSES = 5
#: OpenCV ICP: iterations, tolerance, rejection scale, pyramid levels (8, the sample's, fails on clouds this small).
ICP_PARAMS = (100, 0.005, 2.5, 4)
#: ICP refines a denser copy of the model against the scene sampled at this spacing (mm): voting needs
#: a sparse model, the final fit does not.
REFINE_SPACING_MM = 2.0

_detectors: dict[tuple, tuple] = {}


def model_spacing(diameter: float, protrusion: float, n_points: int = MODEL_POINTS) -> float:
    """Sampling step (mm) that puts about ``n_points`` points on the model's surfaces."""
    r = diameter / 2
    area = np.pi * ((r + PLATE_RING_MM) ** 2 - (r + 1.0) ** 2) + np.pi * r * r + 2 * np.pi * r * protrusion
    return float(np.sqrt(area / n_points))


def trained_detector(dims: tuple[float, float]):
    """``(model, dense_model_pc (N×6 float32, for ICP), detector, spacing_mm, trained_now)``, trained once per geometry."""
    import cv2

    key = (round(dims[0], 3), round(dims[1], 3))
    if key in _detectors:
        return (*_detectors[key], False)
    d, p = dims
    sp = model_spacing(d, p)
    model = make_model(d, p, spacing_mm=sp, plate_radius_factor=(d / 2 + PLATE_RING_MM) / (d / 2))
    pc = np.ascontiguousarray(np.hstack([model.points, model.normals]), dtype=np.float32)
    det = cv2.ppf_match_3d.PPF3DDetector(0.9 * sp / model.extent_mm, 0.05)
    det.trainModel(pc)
    dense = make_model(d, p, spacing_mm=REFINE_SPACING_MM, plate_radius_factor=(d / 2 + PLATE_RING_MM) / (d / 2))
    dense_pc = np.ascontiguousarray(np.hstack([dense.points, dense.normals]), dtype=np.float32)
    _detectors[key] = (model, dense_pc, det, sp)
    return (*_detectors[key], True)


def scene_cloud(points: np.ndarray, spacing: float) -> np.ndarray:
    """Scene sampled on a ``spacing`` voxel grid with normals toward the camera, N×6 float32."""
    down = downsample_with_normals(points, spacing)
    return np.ascontiguousarray(np.hstack([np.asarray(down.points), np.asarray(down.normals)]), dtype=np.float32)


def _best_pose(candidates: list, model_pts: np.ndarray, scene_pts: np.ndarray) -> tuple[np.ndarray, float]:
    """The candidate pose putting the most model points within 1.5 refine spacings of a scene point."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(scene_pts, dtype=np.float64))
    best, best_f = candidates[0], -1.0
    for T in candidates:
        d, _ = tree.query(model_pts @ T[:3, :3].T + T[:3, 3], distance_upper_bound=1.5 * REFINE_SPACING_MM)
        f = float(np.isfinite(d).mean())
        if f > best_f:
            best, best_f = T, f
    return best, best_f


@register_method("ppf")
def locate_ppf(points: np.ndarray, opts, timer) -> list[dict]:
    """Point-pair-feature voting (Drost) then OpenCV ICP; centre and normal from the model's pose."""
    import cv2

    dims = model_dims(opts)
    with timer.stage("train"):
        model, model_pc, det, sp, trained_now = trained_detector(dims)
    with timer.stage("features"):
        scene = scene_cloud(points, sp)
        scene_dense = scene_cloud(points, REFINE_SPACING_MM)
    with timer.stage("global"):
        cv2.setRNGSeed(int(opts.seed))
        poses = det.match(scene, 1.0 / SCENE_REFERENCE_STEP, 0.9 * sp / model.extent_mm)
    if not poses:
        raise PinposeError("NO_MATCH", "PPF voting found no pose")
    voted = [np.array(q.pose, dtype=np.float64) for q in poses[:TOP_POSES]]
    with timer.stage("refine"):
        _, top = cv2.ppf_match_3d.ICP(*ICP_PARAMS).registerModelToScene(model_pc, scene_dense, list(poses[:TOP_POSES]))
        refined = [np.array(q.pose, dtype=np.float64) for q in top
                   if np.isfinite(q.residual) and q.residual < 1e6 and np.isfinite(q.pose).all()]
        # OpenCV's ICP now and then runs away (its residual stays small on the few points it keeps), so the
        # candidates, voted and refined, are ranked by the share of model points that land on the scene
        best, fitness = _best_pose(voted + refined, model_pc[:, :3].astype(np.float64), scene_dense[:, :3])
    centre, normal = pose_from_transform(best, model)
    fr = frame_from_normal(normal)
    quality = {"model_dims_mm": list(dims), "model_points": int(len(model.points)), "refine_model_points": int(len(model_pc)), "spacing_mm": sp,
               "scene_points": int(len(scene)), "poses": len(poses), "votes_top": int(poses[0].numVotes),
               "fitness": fitness, "trained_now": trained_now,
               "reference_axis": fr.reference_axis}
    return [{"center_mm": centre, "rotation": fr.rotation, "quality": quality}]

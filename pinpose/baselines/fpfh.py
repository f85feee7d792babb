"""FPFH + RANSAC and FPFH + RANSAC + ICP: model-based registration baselines (paper §3.6, Table 10).

The pin + lug-plate model (:mod:`pinpose.baselines.model`) is registered to the scene's
segmented cloud with Open3D, with the parameters of Open3D's global-registration tutorial
expressed in the voxel size ``v``: normals within ``2v`` (30 neighbours), FPFH within ``5v``
(100 neighbours), RANSAC on mutual feature matches with a ``1.5v`` inlier distance, the
edge-length (0.9) and distance (``1.5v``) checkers, 100000 iterations at 0.999 confidence;
``fpfh-icp`` then refines with point-to-plane ICP at ``0.4v``. Only ``v`` was tuned (on the
seed-7000 tuning split, see docs/results.md); Open3D's RNG is seeded with ``opts.seed``.
"""

from __future__ import annotations

import numpy as np

from ..errors import PinposeError
from ..frame import frame_from_normal
from ..pipeline import register_method
from .model import PinModel, downsample_with_normals, make_model, model_dims, pose_from_transform

#: Voxel size (mm) of both clouds; the one tuned parameter (see docs/results.md).
VOXEL_MM = 4.0
#: Fewer RANSAC inlier correspondences than this is reported as NO_MATCH.
MIN_CORRESPONDENCES = 10

_model_cache: dict[tuple, tuple] = {}


def _o3d():
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def _features(pcd, voxel: float):
    o3d = _o3d()
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))


def prepared_model(dims: tuple[float, float], voxel: float):
    """Down-sampled model cloud with normals and its FPFH features, cached per geometry and voxel."""
    key = (round(dims[0], 3), round(dims[1], 3), round(voxel, 4))
    if key not in _model_cache:
        o3d = _o3d()
        model = make_model(*dims, spacing_mm=min(1.0, voxel / 3))
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model.points))
        pcd.normals = o3d.utility.Vector3dVector(model.normals)
        down = pcd.voxel_down_sample(voxel)
        down.normalize_normals()
        _model_cache[key] = (model, down, _features(down, voxel))
    return _model_cache[key]


def prepared_scene(points: np.ndarray, voxel: float):
    """Down-sampled scene cloud, normals within 2v oriented toward the camera, and its FPFH."""
    down = downsample_with_normals(points, voxel)
    return down, _features(down, voxel)


def register(points: np.ndarray, dims: tuple[float, float], voxel: float, seed: int, refine: bool, timer) -> dict:
    """Register the model to ``points``; the dict of a method's result plus ``transform``."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    with timer.stage("features"):
        model, m_down, m_fpfh = prepared_model(dims, voxel)
        s_down, s_fpfh = prepared_scene(points, voxel)
    with timer.stage("global"):
        o3d.utility.random.seed(int(seed))
        dist = 1.5 * voxel
        glob = reg.registration_ransac_based_on_feature_matching(
            m_down, s_down, m_fpfh, s_fpfh, True, dist,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(100000, 0.999))
    n_corr = len(glob.correspondence_set)
    if n_corr < MIN_CORRESPONDENCES:
        raise PinposeError("NO_MATCH", f"FPFH + RANSAC found {n_corr} inlier correspondences (need {MIN_CORRESPONDENCES})")
    T = T_global = np.asarray(glob.transformation)
    quality = {"voxel_mm": voxel, "model_dims_mm": list(dims), "model_points": len(m_down.points),
               "scene_points": len(s_down.points), "ransac_fitness": float(glob.fitness),
               "ransac_inlier_rmse_mm": float(glob.inlier_rmse), "ransac_correspondences": n_corr}
    if refine:
        with timer.stage("refine"):
            icp = reg.registration_icp(m_down, s_down, 0.4 * voxel, T, reg.TransformationEstimationPointToPlane())
        T = np.asarray(icp.transformation)
        quality.update(icp_fitness=float(icp.fitness), icp_inlier_rmse_mm=float(icp.inlier_rmse),
                       icp_correspondences=len(icp.correspondence_set))
    centre, normal = pose_from_transform(T, model)
    fr = frame_from_normal(normal)
    quality["reference_axis"] = fr.reference_axis
    return {"center_mm": centre, "rotation": fr.rotation, "quality": quality, "transform": T, "global_transform": T_global}


def _method(points, opts, timer, refine: bool) -> list[dict]:
    out = register(points, model_dims(opts), VOXEL_MM, opts.seed, refine, timer)
    out.pop("transform")
    out.pop("global_transform")
    return [out]


@register_method("fpfh-ransac")
def locate_fpfh_ransac(points: np.ndarray, opts, timer) -> list[dict]:
    """Model registered by FPFH features + RANSAC (Open3D); centre and normal from the model's pose."""
    return _method(points, opts, timer, refine=False)


@register_method("fpfh-icp")
def locate_fpfh_icp(points: np.ndarray, opts, timer) -> list[dict]:
    """FPFH + RANSAC followed by point-to-plane ICP at 0.4 × voxel."""
    return _method(points, opts, timer, refine=True)


__all__ = ["VOXEL_MM", "register", "prepared_model", "prepared_scene", "PinModel"]

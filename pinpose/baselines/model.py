"""The baselines' "CAD model": a pin and its lug plate sampled from nominal dimensions.

The model frame is the one of :func:`pinpose.testing.plate_pose`: origin at the bore centre on
the outer plate face, ``+z`` out of the plate toward the camera, the end face at
``z = protrusion``. The model holds the outer plate face as an annulus around the bore (out to
``plate_radius_factor`` × the pin radius), the pin's side from the plate to the end face and the
end-face disc, with outward normals, sampled on a regular grid of ``spacing_mm``.

A registered model (4×4 ``T`` taking model to camera coordinates) gives the end-face centre
``T @ (0, 0, protrusion)`` and the plate normal away from the camera ``-R @ z``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: A typical derrick pin when ``--model-dims`` is not given: 60 mm diameter, 35 mm protrusion.
DEFAULT_DIMS_MM: tuple[float, float] = (60.0, 35.0)


@dataclass(frozen=True)
class PinModel:
    """Sampled model: ``points`` and unit outward ``normals`` (N, 3), model frame, mm."""

    points: np.ndarray
    normals: np.ndarray
    diameter_mm: float
    protrusion_mm: float

    @property
    def center_local(self) -> np.ndarray:
        """End-face centre in the model frame."""
        return np.array([0.0, 0.0, self.protrusion_mm])

    @property
    def extent_mm(self) -> float:
        """Largest distance between two model points (the PPF 'model diameter')."""
        lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        return float(np.linalg.norm(hi - lo))


def pose_from_transform(T: np.ndarray, model: PinModel) -> tuple[np.ndarray, np.ndarray]:
    """End-face centre and plate normal (away from the camera) of a model placed by ``T`` (model → camera)."""
    T = np.asarray(T, dtype=np.float64)
    centre = T[:3, :3] @ model.center_local + T[:3, 3]
    normal = -T[:3, 2] / np.linalg.norm(T[:3, 2])
    return centre, normal


def _disc_grid(r_in: float, r_out: float, spacing: float) -> np.ndarray:
    """Points of a square grid (``spacing``) inside the annulus ``r_in < r <= r_out`` (z = 0)."""
    n = int(np.ceil(r_out / spacing))
    g = (np.arange(-n, n + 1) * spacing).astype(np.float64)
    x, y = np.meshgrid(g, g)
    r = np.hypot(x, y)
    keep = (r > r_in) & (r <= r_out)
    return np.column_stack([x[keep], y[keep], np.zeros(keep.sum())])


def make_model(diameter_mm: float = DEFAULT_DIMS_MM[0], protrusion_mm: float = DEFAULT_DIMS_MM[1],
               spacing_mm: float = 1.0, plate_radius_factor: float = 2.0, bore_clearance_mm: float = 1.0) -> PinModel:
    """Sample the pin + lug-plate model.

    Parameters
    ----------
    diameter_mm, protrusion_mm : float
        Nominal pin diameter and height of the end face above the outer plate face.
    spacing_mm : float
        Sampling step on every surface.
    plate_radius_factor : float
        Outer radius of the modelled plate annulus in pin radii (2: the plate reaches one
        diameter from the axis, inside any real lug).
    bore_clearance_mm : float
        Radial gap between the pin and the plate's bore.
    """
    if not (diameter_mm > 0 and protrusion_mm > 0 and spacing_mm > 0):
        raise ValueError("diameter, protrusion and spacing must be > 0")
    r = diameter_mm / 2.0
    p = protrusion_mm
    plate = _disc_grid(r + bore_clearance_mm, plate_radius_factor * r, spacing_mm)
    face = _disc_grid(-1.0, r, spacing_mm)
    face[:, 2] = p
    n_theta = max(12, int(np.ceil(2 * np.pi * r / spacing_mm)))
    n_z = max(2, int(np.ceil(p / spacing_mm)))
    th = 2 * np.pi * (np.arange(n_theta) + 0.5) / n_theta
    zz = (np.arange(n_z) + 0.5) * (p / n_z)
    T, Z = np.meshgrid(th, zz)
    side = np.column_stack([r * np.cos(T.ravel()), r * np.sin(T.ravel()), Z.ravel()])
    side_n = np.column_stack([np.cos(T.ravel()), np.sin(T.ravel()), np.zeros(T.size)])
    up = np.tile([0.0, 0.0, 1.0], (len(plate) + len(face), 1))
    points = np.concatenate([plate, face, side])
    normals = np.concatenate([up, side_n])
    return PinModel(points, normals, float(diameter_mm), float(protrusion_mm))


def model_dims(opts) -> tuple[float, float]:
    """``opts.model_dims_mm`` or the default 60:35."""
    dims = getattr(opts, "model_dims_mm", None)
    return (float(dims[0]), float(dims[1])) if dims is not None else DEFAULT_DIMS_MM


def downsample_with_normals(points: np.ndarray, voxel_mm: float, min_points: int = 30):
    """The scene as the baselines see it: an Open3D cloud on a ``voxel_mm`` grid with normals
    (radius 2 voxels) oriented toward the camera; ``TOO_FEW_POINTS`` below ``min_points``."""
    import open3d as o3d

    from ..errors import PinposeError

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    down = pcd.voxel_down_sample(voxel_mm)
    if len(down.points) < min_points:
        raise PinposeError("TOO_FEW_POINTS",
                           f"{len(down.points)} points after a {voxel_mm:.1f} mm voxel grid (need {min_points})")
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_mm, max_nn=30))
    down.orient_normals_towards_camera_location(np.zeros(3))
    return down

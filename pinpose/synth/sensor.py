"""Structured-light camera model: pinhole camera + offset projector, ray cast with Open3D.

A pixel returns a point only when (1) its camera ray hits something inside the working range,
(2) the projector sees the same point (structured-light shadows), (3) the surface is not too
oblique to either, and (4) enough light comes back (albedo × incidence / distance², speckle,
blotchy dropout). Depth noise is along the ray with σ ∝ z²; pixels on depth edges may become
flying pixels (a mix of the two depths). Camera frame: OpenCV (+X right, +Y down, +Z forward).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, asdict
from typing import Callable, Optional

import numpy as np

from .geometry import Part

#: Presets shaped like industrial structured-light cameras' data sheets (not any one model).
PRESETS: dict[str, dict] = {
    "compact-1.3mp": {"width": 1280, "height": 1024, "hfov_deg": 60.0, "range_mm": (300, 1100),
                      "baseline_mm": 90.0, "baseline_dir_deg": 0.0, "noise_k": 3.2e-7},
    "mid-1.9mp": {"width": 1600, "height": 1200, "hfov_deg": 55.0, "range_mm": (350, 1300),
                  "baseline_mm": 150.0, "baseline_dir_deg": 0.0, "noise_k": 2.6e-7},
    "wide-2.3mp": {"width": 1920, "height": 1200, "hfov_deg": 64.0, "range_mm": (400, 1500),
                   "baseline_mm": 230.0, "baseline_dir_deg": 0.0, "noise_k": 2.4e-7},
    "long-2.0mp": {"width": 1632, "height": 1248, "hfov_deg": 50.0, "range_mm": (450, 1500),
                   "baseline_mm": 250.0, "baseline_dir_deg": 90.0, "noise_k": 2.2e-7},
    # never drawn at random: "another site's camera" for the fine-tuning evidence (45° projector)
    "user-3mp": {"width": 2048, "height": 1536, "hfov_deg": 46.0, "range_mm": (300, 950),
                 "baseline_mm": 120.0, "baseline_dir_deg": 45.0, "noise_k": 3.6e-7},
    # small and fast, for tests and quick looks; never drawn at random
    "test-lowres": {"width": 480, "height": 360, "hfov_deg": 56.0, "range_mm": (300, 1500),
                    "baseline_mm": 150.0, "baseline_dir_deg": 0.0, "noise_k": 2.8e-7},
}
RANDOM_PRESETS = ("compact-1.3mp", "mid-1.9mp", "wide-2.3mp", "long-2.0mp")


@dataclass
class Camera:
    """Pinhole intrinsics and the projector offset, camera frame, mm."""

    preset: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_mm: float
    projector_mm: tuple  # projector centre in the camera frame
    range_mm: tuple
    noise_k: float  # σ = noise_k · z²  (mm, z in mm)

    def to_json(self) -> dict:
        d = asdict(self)
        d["projector_mm"] = [float(v) for v in self.projector_mm]
        d["range_mm"] = [float(v) for v in self.range_mm]
        return d


def make_camera(preset: str) -> Camera:
    """The :class:`Camera` of a preset name (see :data:`PRESETS`)."""
    p = PRESETS[preset]
    w, h = p["width"], p["height"]
    fx = (w / 2) / np.tan(np.radians(p["hfov_deg"]) / 2)
    b = np.radians(p["baseline_dir_deg"])
    proj = (p["baseline_mm"] * np.cos(b), p["baseline_mm"] * np.sin(b), 0.0)
    return Camera(preset, w, h, float(fx), float(fx), (w - 1) / 2, (h - 1) / 2, p["baseline_mm"], proj,
                  tuple(p["range_mm"]), p["noise_k"])


def pixel_rays(cam: Camera) -> np.ndarray:
    """Unit ray directions (H·W, 3) float32 of every pixel, row-major (cached per camera)."""
    return _rays(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)[0]


@functools.lru_cache(maxsize=4)
def _rays(w: int, h: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1).reshape(-1, 3)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    rays = np.concatenate([np.zeros_like(d), d], 1)
    d.flags.writeable = False
    rays.flags.writeable = False
    return d, rays


@dataclass
class SensorParams:
    """Per-scene sensor randomisation (drawn by :func:`sample_sensor`)."""

    noise_scale: float = 1.0
    albedo: float = 0.8
    speckle: float = 0.01
    blotch: float = 0.01
    graze_lo_deg: float = 74.0
    graze_hi_deg: float = 86.0
    flying_p: float = 0.4
    dark: bool = False

    @classmethod
    def ideal(cls) -> "SensorParams":
        """No noise, no dropout, no flying pixels (shadows and the working range still apply)."""
        return cls(noise_scale=0.0, albedo=10.0, speckle=0.0, blotch=0.0, graze_lo_deg=89.0, graze_hi_deg=89.9,
                   flying_p=0.0)


def sample_sensor(rng: np.random.Generator, dark: bool) -> SensorParams:
    """Random sensor behaviour; ``dark`` lowers albedo and adds dropout and noise."""
    return SensorParams(
        noise_scale=float(rng.uniform(0.8, 1.3) * (1.6 if dark else 1.0)),
        albedo=float(rng.uniform(0.08, 0.22) if dark else rng.uniform(0.5, 1.0)),
        speckle=float(rng.uniform(0.15, 0.45) if dark else rng.uniform(0.002, 0.03)),
        blotch=float(rng.uniform(0.08, 0.25) if dark else rng.uniform(0.0, 0.03)),
        graze_lo_deg=float(rng.uniform(68, 78)),
        graze_hi_deg=float(rng.uniform(82, 88)),
        flying_p=float(rng.uniform(0.15, 0.6)),
        dark=dark,
    )


def blotch_field(rng: np.random.Generator, h: int, w: int, fraction: float, cell: int = 24) -> np.ndarray:
    """Boolean (H, W) mask of smooth blotches covering about ``fraction`` of the image."""
    if fraction <= 0:
        return np.zeros((h, w), bool)
    gh, gw = h // cell + 2, w // cell + 2
    g = rng.normal(size=(gh, gw))
    # bilinear upsample
    yy = np.linspace(0, gh - 1.001, h)
    xx = np.linspace(0, gw - 1.001, w)
    y0, x0 = yy.astype(int), xx.astype(int)
    fy, fx = (yy - y0)[:, None], (xx - x0)[None, :]
    f = (g[y0][:, x0] * (1 - fy) * (1 - fx) + g[y0 + 1][:, x0] * fy * (1 - fx)
         + g[y0][:, x0 + 1] * (1 - fy) * fx + g[y0 + 1][:, x0 + 1] * fy * fx)
    return f > np.quantile(g, 1 - fraction)


def smoothstep(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 below ``lo``, 1 above ``hi``, smooth in between."""
    s = np.clip((x - lo) / (hi - lo), 0, 1)
    return s * s * (3 - 2 * s)


@dataclass
class Render:
    """What the sensor returned: organized grid and per-pixel labels."""

    grid: np.ndarray  # (H, W, 3) float64 mm, NaN where nothing returned
    labels: np.ndarray  # (H, W) uint8
    instances: np.ndarray  # (H, W) int16
    part_index: np.ndarray  # (H, W) int32, -1 where nothing returned
    stats: dict


def build_raycaster(parts: list[Part], T_cam_world: np.ndarray):
    """An Open3D RaycastingScene of the parts in the camera frame; returns (scene, geometry id → part index)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    lookup = {}
    R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
    for i, p in enumerate(parts):
        v = (p.vertices @ R.T + t).astype(np.float32)
        gid = scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(p.triangles.astype(np.uint32)))
        lookup[int(gid)] = i
    return scene, lookup


def render(parts: list[Part], cam: Camera, T_world_cam: np.ndarray, sp: SensorParams, rng: np.random.Generator,
           drop_fn: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None, nthreads: int = 0) -> Render:
    """Simulate one structured-light capture.

    Parameters
    ----------
    parts : list of Part
        Scene meshes in the world frame.
    cam : Camera
    T_world_cam : ndarray (4, 4)
        Camera pose (camera → world).
    sp : SensorParams
    rng : numpy.random.Generator
    drop_fn : callable, optional
        ``drop_fn(points_world (M, 3), part_index (M,)) -> bool (M,)``: returns that the scene's
        damage (oil, missing face sector, cross hole) removes.
    nthreads : int
        Open3D ray-casting threads (0: all).
    """
    import open3d as o3d

    T_cam_world = np.linalg.inv(T_world_cam)
    scene, lookup = build_raycaster(parts, T_cam_world)
    H, W = cam.height, cam.width
    d_all, rays = _rays(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    t_all = hit["t_hit"].numpy()
    valid = np.isfinite(t_all)
    z_all = np.where(valid, t_all * d_all[:, 2], np.float32(np.inf))
    valid &= (z_all >= cam.range_mm[0]) & (z_all <= cam.range_mm[1])
    stats = {"rays": int(H * W), "hits_in_range": int(valid.sum())}

    idx = np.flatnonzero(valid)
    d = d_all[idx]
    t = t_all[idx]
    P = d * t[:, None]  # float32, camera frame
    n = hit["primitive_normals"].numpy()[idx]
    gid = hit["geometry_ids"].numpy()[idx]
    lut = np.full(max(lookup) + 1, -1, np.int32)
    lut[list(lookup)] = list(lookup.values())
    part_idx = lut[gid]
    proj = np.asarray(cam.projector_mm, dtype=np.float32)
    to_proj = proj - P
    dist_p = np.sqrt(np.einsum("ij,ij->i", to_proj, to_proj))
    up = to_proj / dist_p[:, None]
    ndc = np.einsum("ij,ij->i", n, d)
    ndp = np.einsum("ij,ij->i", n, up)
    cos_c, cos_p = np.abs(ndc), np.abs(ndp)

    # cheap per-pixel dropouts first, then the projector-shadow test on what is left
    graze = smoothstep(np.degrees(np.arccos(np.minimum(np.minimum(cos_c, cos_p), 1))), sp.graze_lo_deg, sp.graze_hi_deg)
    intensity = sp.albedo * cos_p * (800.0 / dist_p) ** 2
    p_ret = (1 - graze) * smoothstep(intensity, 0.03, 0.12) * (1 - sp.speckle)
    keep = rng.uniform(size=len(idx)).astype(np.float32) < p_ret
    keep &= ~blotch_field(rng, H, W, sp.blotch).reshape(-1)[idx]
    keep &= (ndc < 0) == (ndp > 0)  # the projector lights the side the camera sees
    if drop_fn is not None and len(idx):
        P_w = P.astype(np.float64) @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        keep &= ~drop_fn(P_w, part_idx)
    cand = np.flatnonzero(keep)
    origin = P[cand] - d[cand] * np.float32(0.05)  # step back toward the camera, off the surface
    prays = np.concatenate([origin, proj - origin], 1)
    occluded = scene.test_occlusions(o3d.core.Tensor(prays), tnear=1e-4, tfar=0.9999, nthreads=nthreads).numpy()
    keep[cand[occluded]] = False
    stats["projector_shadow"] = int(occluded.sum())
    stats["dropped"] = int((~keep).sum())

    # depth noise along the ray, σ ∝ z², larger at oblique incidence
    sigma = cam.noise_k * sp.noise_scale * P[:, 2] ** 2 / np.sqrt(np.maximum(cos_c, 0.25))
    t_noisy = t + rng.standard_normal(size=len(idx), dtype=np.float32) * sigma

    # flying pixels: on depth edges (before dropout: mixed returns), a mix of the two depths
    nb_flat = edge_neighbour(t_all, valid, H, W)[idx]
    edge = np.isfinite(nb_flat) & (rng.uniform(size=len(idx)) < sp.flying_p)
    u = rng.uniform(0.15, 0.85, size=len(idx)).astype(np.float32)
    t_noisy = np.where(edge, t_noisy + u * (nb_flat - t_noisy), t_noisy)
    stats["flying"] = int((edge & keep).sum())

    grid = np.full((H * W, 3), np.nan)
    kidx = idx[keep]
    grid[kidx] = d[keep].astype(np.float64) * t_noisy[keep, None].astype(np.float64)
    labels = np.zeros(H * W, np.uint8)
    inst = np.full(H * W, -1, np.int16)
    lab_of = np.array([p.label for p in parts], np.uint8)
    ins_of = np.array([p.instance for p in parts], np.int16)
    labels[kidx] = lab_of[part_idx[keep]]
    inst[kidx] = ins_of[part_idx[keep]]
    part_out = np.full(H * W, -1, np.int32)
    part_out[kidx] = part_idx[keep]
    stats["points"] = int(len(kidx))
    return Render(grid.reshape(H, W, 3), labels.reshape(H, W), inst.reshape(H, W), part_out.reshape(H, W), stats)


def edge_neighbour(t: np.ndarray, valid: np.ndarray, H: int, W: int) -> np.ndarray:
    """Per pixel, the range of its 4-neighbour across a depth edge (NaN where it is on none).

    A pair of valid neighbours is an edge when their ranges differ by more than
    max(8 mm, 2 % of the range); the neighbour with the largest jump is kept.
    """
    tg = np.where(valid, t, np.float32(np.nan)).reshape(H, W)
    nb = np.full((H, W), np.nan, np.float32)
    best = np.zeros((H, W), np.float32)
    pairs = (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
             ((slice(0, -1), slice(None)), (slice(1, None), slice(None))))
    with np.errstate(invalid="ignore"):
        for a, b in pairs:
            for src, dst in ((a, b), (b, a)):
                ts, td = tg[src], tg[dst]
                diff = np.abs(td - ts)
                better = (diff > np.maximum(8.0, 0.02 * ts)) & (diff > best[src])  # NaN compares False
                nb[src] = np.where(better, td, nb[src])
                best[src] = np.where(better, diff, best[src])
    return nb.reshape(-1)


def visible_fraction(parts: list[Part], T_world_cam: np.ndarray, targets_w: np.ndarray, target_part: int,
                     nthreads: int = 1) -> tuple[float, np.ndarray]:
    """Fraction of ``targets_w`` (world points on part ``target_part``) the camera sees, and the
    indices of the parts that block the others (a cheap check before the full render)."""
    import open3d as o3d

    T_cam_world = np.linalg.inv(T_world_cam)
    scene, lookup = build_raycaster(parts, T_cam_world)
    pc = targets_w @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    dist = np.linalg.norm(pc, axis=1)
    dirs = pc / dist[:, None]
    hit = scene.cast_rays(o3d.core.Tensor(np.concatenate([np.zeros_like(dirs), dirs], 1).astype(np.float32)),
                          nthreads=nthreads)
    t = hit["t_hit"].numpy()
    g = hit["geometry_ids"].numpy()
    pidx = np.array([lookup.get(int(x), -1) for x in g])
    seen = (pidx == target_part) | (t > dist - 0.5)
    blockers = np.unique(pidx[~seen & (pidx >= 0)])
    return float(seen.mean()), blockers

"""Triangle-mesh primitives and derrick parts (members, lug plates, clevis, pins, hardware).

Every mesh is a :class:`Part`: numpy vertices (mm) and triangles plus the label it gives to the
points that hit it. Parts are built in a local frame and moved with :func:`transform`; the scene
assembly lives in :mod:`pinpose.synth.scene`. Pure functions: nothing here draws random numbers
except the ``sample_*`` helpers, which take a :class:`numpy.random.Generator`.

Joint frame (one per pin joint): origin at the bore centre on the *outer* face of the outer
clevis plate, +z the plate normal toward the camera side, the plate stack below z = 0, the pin
protruding along +z (before any tilt) to its end face at ``z = protrusion``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

#: Point labels written to labels.npy.
BACKGROUND, PLATE, PIN = 0, 1, 2


@dataclass
class Part:
    """One triangle mesh of the scene.

    Attributes
    ----------
    vertices : ndarray (V, 3) float64, mm
    triangles : ndarray (T, 3) int64
    label : int
        0 background, 1 lug plate, 2 pin.
    instance : int
        Pin id for the pin and its own plates, -1 otherwise.
    kind : str
        What it is (``"pin"``, ``"clevis_outer"``, ``"member"``, ``"bolt"`` ...), for damage and previews.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    label: int = BACKGROUND
    instance: int = -1
    kind: str = "misc"
    meta: dict = field(default_factory=dict)


def transform(part: Part, T: np.ndarray) -> Part:
    """The part with its vertices moved by the 4×4 rigid transform ``T``."""
    v = part.vertices @ T[:3, :3].T + T[:3, 3]
    return Part(v, part.triangles, part.label, part.instance, part.kind, dict(part.meta))


def merge(parts: list[Part], label: int, instance: int, kind: str) -> Part:
    """One part from several meshes (all given the same label)."""
    vs, fs, off = [], [], 0
    for p in parts:
        vs.append(p.vertices)
        fs.append(p.triangles + off)
        off += len(p.vertices)
    return Part(np.concatenate(vs), np.concatenate(fs), label, instance, kind)


def rigid(R: np.ndarray | None = None, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4×4 transform from a rotation matrix and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot_axis(axis, angle_rad: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * (K @ K)


def frame_z(z) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z`` (first two columns arbitrary but fixed)."""
    z = np.asarray(z, dtype=np.float64)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# ----------------------------------------------------------------------------------- primitives
_BOX_F = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
     [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.int64)


def box(size, center=(0.0, 0.0, 0.0), R: np.ndarray | None = None, **kw) -> Part:
    """Axis-aligned box of ``size`` (sx, sy, sz) centred at ``center``, then rotated by ``R`` about it."""
    s = np.asarray(size, dtype=np.float64) / 2
    c = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64) * s
    if R is not None:
        c = c @ np.asarray(R).T
    return Part(c + np.asarray(center, dtype=np.float64), _BOX_F.copy(), **kw)


def revolve(r: np.ndarray, z: np.ndarray, n_seg: int, closed: bool = False,
            dr: Optional[np.ndarray] = None, dz: Optional[np.ndarray] = None,
            phase: float = 0.0, **kw) -> Part:
    """Surface of revolution about +z of the profile ``(r[k], z[k])``.

    Parameters
    ----------
    r, z : ndarray (K,)
        Profile, in order. A point with ``r == 0`` at either end becomes a pole (a cap).
    n_seg : int
        Segments around the axis (6 gives a hexagon).
    closed : bool
        Join the last profile point back to the first (an annulus-like solid).
    dr, dz : ndarray (K, n_seg), optional
        Per-vertex radial and axial offsets (damage such as a mushroomed rim or dents).
    """
    r = np.asarray(r, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    K = len(r)
    th = phase + 2 * np.pi * np.arange(n_seg) / n_seg
    R = np.repeat(r[:, None], n_seg, 1) + (0 if dr is None else dr)
    Z = np.repeat(z[:, None], n_seg, 1) + (0 if dz is None else dz)
    V = np.stack([R * np.cos(th), R * np.sin(th), Z], -1).reshape(-1, 3)
    j = np.arange(n_seg)
    jn = (j + 1) % n_seg
    faces = []
    rows = K if closed else K - 1
    for k in range(rows):
        k2 = (k + 1) % K
        a, b = k * n_seg + j, k * n_seg + jn
        c, d = k2 * n_seg + jn, k2 * n_seg + j
        if r[k] == 0 and not closed:  # pole row: fan
            faces.append(np.stack([a, c, d], 1))
        elif r[k2] == 0 and not closed:
            faces.append(np.stack([a, b, d], 1))
        else:
            faces.append(np.stack([a, b, c], 1))
            faces.append(np.stack([a, c, d], 1))
    return Part(V, np.concatenate(faces).astype(np.int64), **kw)


def cylinder(radius: float, z0: float, z1: float, n_seg: int = 24, **kw) -> Part:
    """Closed cylinder about +z from ``z0`` to ``z1``."""
    return revolve(np.array([0, radius, radius, 0.0]), np.array([z0, z0, z1, z1]), n_seg, **kw)


def annulus(r_in: float, r_out: float, z0: float, z1: float, n_seg: int = 96, **kw) -> Part:
    """Washer / ring: a closed annular solid about +z."""
    return revolve(np.array([r_in, r_out, r_out, r_in]), np.array([z0, z0, z1, z1]), n_seg, closed=True, **kw)


def tube(path: np.ndarray, radius: float, n_seg: int = 10, **kw) -> Part:
    """Open tube of ``radius`` along a polyline ``path`` (P, 3) (a cable, a hose)."""
    P = np.asarray(path, dtype=np.float64)
    tang = np.gradient(P, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ref = np.where(np.abs(tang[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = np.cross(tang, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(tang, u)
    th = 2 * np.pi * np.arange(n_seg) / n_seg
    V = P[:, None] + radius * (np.cos(th)[None, :, None] * u[:, None] + np.sin(th)[None, :, None] * w[:, None])
    j = np.arange(n_seg)
    jn = (j + 1) % n_seg
    faces = []
    for k in range(len(P) - 1):
        a, b = k * n_seg + j, k * n_seg + jn
        c, d = a + n_seg + (jn - j), a + n_seg
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    return Part(V.reshape(-1, 3), np.concatenate(faces).astype(np.int64), **kw)


def ellipsoid(radii, center, R: np.ndarray | None = None, n_seg: int = 10, **kw) -> Part:
    """Closed ellipsoid (a grease blob), ``radii`` along its local x, y, z."""
    k = max(4, n_seg // 2)
    phi = np.linspace(0, np.pi, k + 1)
    p = revolve(np.sin(phi[::-1]) * 1.0, -np.cos(phi[::-1]) * 1.0, n_seg)
    p.vertices[np.isclose(np.abs(p.vertices[:, 2]), 1.0)] *= np.array([0, 0, 1.0])
    v = p.vertices * np.asarray(radii, dtype=np.float64)
    if R is not None:
        v = v @ np.asarray(R).T
    return Part(v + np.asarray(center, dtype=np.float64), p.triangles, **kw)


# ----------------------------------------------------------------------------------- plates
def _ray_segment_t(ux: np.ndarray, uy: np.ndarray, p0, p1) -> np.ndarray:
    """Distance along unit rays from the origin to the segment p0–p1 (inf where they miss)."""
    ex, ey = p1[0] - p0[0], p1[1] - p0[1]
    det = -ux * ey + uy * ex
    ok = np.abs(det) > 1e-12
    det = np.where(ok, det, 1.0)
    t = (-p0[0] * ey + p0[1] * ex) / det
    s = (ux * p0[1] - uy * p0[0]) / det
    return np.where(ok & (t > 0) & (s >= -1e-9) & (s <= 1 + 1e-9), t, np.inf)


def tongue_radius(theta: np.ndarray, half_width: float, length: float, base_half_width: float) -> np.ndarray:
    """Distance from the bore centre to the outline of a lug tongue at polar angle ``theta``.

    The tongue is a half disc of radius ``half_width`` around the bore (+y side) joined to a
    trapezoid running to the weld line ``y = -length`` where it is ``2 * base_half_width`` wide.
    The outline is star-shaped about the bore centre, which the plate triangulation relies on.
    """
    theta = np.asarray(theta, dtype=np.float64)
    ux, uy = np.cos(theta), np.sin(theta)
    a, b = (half_width, 0.0), (base_half_width, -length)
    c, d = (-base_half_width, -length), (-half_width, 0.0)
    t = np.minimum(np.minimum(_ray_segment_t(ux, uy, a, b), _ray_segment_t(ux, uy, b, c)), _ray_segment_t(ux, uy, c, d))
    return np.where(uy < -1e-12, t, half_width)


def plate_with_bore(bore_r: float, half_width: float, length: float, base_half_width: float,
                    z0: float, z1: float, n_seg: int = 192, **kw) -> Part:
    """A flat lug plate from ``z0`` to ``z1`` with a round end around a bore at the origin.

    The outline is sampled at ``n_seg`` polar angles plus the two weld-line corners, so straight
    edges stay straight and the faces stay exactly planar.
    """
    corners = np.arctan2([-length, -length], [base_half_width, -base_half_width]) % (2 * np.pi)
    th = np.sort(np.unique(np.concatenate([2 * np.pi * np.arange(n_seg) / n_seg, corners])))
    ro = tongue_radius(th, half_width, length, base_half_width)
    n = len(th)
    c, s = np.cos(th), np.sin(th)
    rings = [(bore_r, z1), (None, z1), (None, z0), (bore_r, z0)]  # inner-top, outer-top, outer-bottom, inner-bottom
    V = np.concatenate([np.stack([(rr if rr is not None else ro) * c, (rr if rr is not None else ro) * s,
                                  np.full(n, zz)], 1) for rr, zz in rings])
    j = np.arange(n)
    jn = (j + 1) % n
    F = []
    for k in range(4):
        k2 = (k + 1) % 4
        a, b, cc, d = k * n + j, k * n + jn, k2 * n + jn, k2 * n + j
        F += [np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)]
    return Part(V, np.concatenate(F).astype(np.int64), **kw)


# ----------------------------------------------------------------------------------- members
def member_section(kind: str, depth: float, width: float, t_web: float, t_flange: float) -> list[tuple]:
    """Cross-section of a structural member as rectangles ``(cu, cv, su, sv)`` in its (u, v) plane.

    ``u`` runs across the section away from the face the lugs are welded to (the weld face is
    ``u = 0``), ``v`` along that face; the member runs along the third axis.
    """
    if kind == "hbeam":
        return [(t_flange / 2, 0, t_flange, width), (depth - t_flange / 2, 0, t_flange, width),
                (depth / 2, 0, depth - 2 * t_flange, t_web)]
    if kind == "channel":
        return [(t_web / 2, 0, t_web, width), (depth / 2, width / 2 - t_flange / 2, depth, t_flange),
                (depth / 2, -width / 2 + t_flange / 2, depth, t_flange)]
    if kind == "angle":
        return [(t_flange / 2, 0, t_flange, width), (depth / 2, -width / 2 + t_flange / 2, depth, t_flange)]
    if kind == "tube":
        return [(t_web / 2, 0, t_web, width), (depth - t_web / 2, 0, t_web, width),
                (depth / 2, width / 2 - t_web / 2, depth, t_web), (depth / 2, -width / 2 + t_web / 2, depth, t_web)]
    raise ValueError(f"unknown member kind {kind!r}")


MEMBER_KINDS = ("hbeam", "channel", "angle", "tube")


def member(section: str, depth: float, width: float, t_web: float, t_flange: float, length: float,
           T: np.ndarray, **kw) -> Part:
    """A member as boxes, placed by ``T``.

    Local frame: x along the member (centred on 0), the weld face is the plane y = 0 with the
    section behind it (y < 0), and the section's width runs along z.
    """
    boxes = [box((length, su, sv), (0.0, -cu, cv)) for cu, cv, su, sv in member_section(section, depth, width, t_web, t_flange)]
    return transform(merge(boxes, kw.pop("label", BACKGROUND), kw.pop("instance", -1), kw.pop("kind", "member")), T)


def sample_member(rng: np.random.Generator) -> dict:
    """Random member dimensions (mm): 100–400 mm sections."""
    kind = MEMBER_KINDS[rng.integers(len(MEMBER_KINDS))]
    depth = rng.uniform(100, 400)
    width = rng.uniform(100, min(400, depth * 1.2 + 50))
    t = rng.uniform(6, 20)
    return {"kind": kind, "depth": float(depth), "width": float(width), "t_web": float(t * rng.uniform(0.6, 1.0)),
            "t_flange": float(t), "length": float(rng.uniform(1200, 3000))}


# ----------------------------------------------------------------------------------- pin
def pin_profile(radius: float, protrusion: float, chamfer: float, z_bottom: float,
                head_r: float, head_t: float, ring_step: float = 2.5,
                side_z: Sequence[float] = ()) -> tuple[np.ndarray, np.ndarray]:
    """(r, z) profile of a headed pin, head at ``z_bottom``, end face at ``z = protrusion``.

    The end face is split into rings (``ring_step`` mm apart) so it can be dented or domed;
    ``side_z`` adds rings on the shank (for a mushroomed rim).
    """
    sz = np.sort([v for v in side_z if z_bottom < v < protrusion - chamfer])
    rf = radius - chamfer
    n_face = max(2, int(np.ceil(rf / ring_step)))
    face_r = np.linspace(rf, 0, n_face + 1)
    r = np.concatenate([[0, head_r, head_r, radius], np.full(len(sz), radius), [radius], face_r])
    z = np.concatenate([[z_bottom - head_t, z_bottom - head_t, z_bottom, z_bottom], sz, [protrusion - chamfer],
                        np.full(n_face + 1, protrusion)])
    return r, z


def smooth_periodic(rng: np.random.Generator, n: int, harmonics: int = 6) -> np.ndarray:
    """A smooth random periodic function on ``n`` angles, zero mean, max |value| = 1."""
    th = 2 * np.pi * np.arange(n) / n
    f = np.zeros(n)
    for k in range(1, harmonics + 1):
        f += rng.normal() / k * np.cos(k * th + rng.uniform(0, 2 * np.pi))
    f -= f.mean()
    return f / max(np.abs(f).max(), 1e-9)

"""Scene assembly: joints (clevis + lug + pin + members), clutter, camera pose, truth.

World frame = joint 0's frame (see :mod:`pinpose.synth.geometry`). One call of
:func:`make_scene` draws everything from one seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from . import damage as dmg
from . import geometry as geo
from .geometry import BACKGROUND, PIN, PLATE, Part
from .sensor import PRESETS, RANDOM_PRESETS, Camera, SensorParams, make_camera, render, sample_sensor, visible_fraction


# ----------------------------------------------------------------------------------- joints
#: Pin families: ranges (mm) of the pin diameter, the plate thicknesses and the protrusion.
#: ``standard`` is what every training and test split uses; ``light`` (smaller pins in thinner
#: plates) is never drawn at random: it stands in for "another site's hardware" in the
#: fine-tuning evidence (docs/fine-tuning.md).
PIN_FAMILIES: dict[str, dict] = {
    "standard": {"diameter_mm": (40.0, 90.0), "plate_mm": (20.0, 40.0), "protrusion_mm": (15.0, 60.0)},
    "light": {"diameter_mm": (24.0, 40.0), "plate_mm": (10.0, 18.0), "protrusion_mm": (10.0, 30.0)},
}


def pin_family(name: Optional[str]) -> dict:
    """The ranges of a :data:`PIN_FAMILIES` entry (``None``: standard); ``BAD_ARGUMENT`` for an unknown name."""
    if name is None:
        return PIN_FAMILIES["standard"]
    if name not in PIN_FAMILIES:
        from ..errors import PinposeError
        raise PinposeError("BAD_ARGUMENT", f"unknown pin family {name!r}; known: {', '.join(PIN_FAMILIES)}")
    return PIN_FAMILIES[name]


def sample_joint_geometry(rng: np.random.Generator, family: Optional[str] = None) -> dict:
    """Plate stack and bore dimensions of a double-shear joint (mm), from a :data:`PIN_FAMILIES` entry."""
    fam = pin_family(family)
    d = rng.uniform(*fam["diameter_mm"])
    clearance = rng.uniform(0.3, 1.5)
    bore = d / 2 + clearance
    t1, t2 = rng.uniform(*fam["plate_mm"]), rng.uniform(*fam["plate_mm"])
    gap = rng.uniform(1, 5)
    hw = bore + rng.uniform(25, 80)
    return {"diameter": float(d), "bore_r": float(bore), "t_outer": float(t1), "t_lug": float(t2), "gap": float(gap),
            "half_width": float(hw), "length": float(hw + rng.uniform(40, 250)),
            "base_half_width": float(hw * rng.uniform(1.0, 1.5)),
            "lug_half_width": float(bore + rng.uniform(25, 80)), "lug_length": float(hw + rng.uniform(60, 300)),
            "lug_angle_deg": float(rng.uniform(130, 230))}


def sample_pin(rng: np.random.Generator, g: dict, tags: Sequence[str], family: Optional[str] = None) -> dict:
    """Pin, hardware and damage parameters for one joint (mm, pin local frame)."""
    r = g["diameter"] / 2
    p = float(rng.uniform(*pin_family(family)["protrusion_mm"]))
    c = float(rng.uniform(1, 3))
    w = {"kind": "none", "thickness": 0.0, "outer_r": 0.0}
    u = rng.uniform()
    if u < 0.25:
        w = {"kind": "washer", "thickness": float(rng.uniform(3, 8)), "outer_r": float(r + rng.uniform(8, 20))}
    elif u < 0.4:
        w = {"kind": "retaining_ring", "thickness": float(rng.uniform(3, 6)), "outer_r": float(r + rng.uniform(3, 7))}
    pin = {"radius": float(r), "protrusion": p, "chamfer": c, "washer": w,
           "head_r": float(r + rng.uniform(10, 25)), "head_t": float(rng.uniform(12, 30)),
           "cross_hole": None, "tags": [t for t in dmg.TAGS if t in tags and t in dmg.PIN_TAGS]}
    free = p - w["thickness"]
    if free >= 22 and rng.uniform() < 0.4:
        dia = float(rng.uniform(6, min(12, free / 2.2)))
        zc = float(w["thickness"] + free * rng.uniform(0.35, 0.55))
        if zc + dia / 2 < p - c - 3:
            pin["cross_hole"] = {"diameter_mm": dia, "z_mm": zc, "direction_deg": float(rng.uniform(0, 180))}
    face_r = r - c
    if "hammered" in pin["tags"]:
        pin["hammered"] = dmg.sample_hammered(rng, r, face_r)
        pin["chamfer"] = float(rng.uniform(0.2, 0.6))  # beaten flat
    if "partial_end_face" in pin["tags"]:
        pin["partial"] = dmg.sample_partial(rng, r)
    if "grease" in pin["tags"]:
        pin["grease"] = dmg.sample_grease(rng, r, face_r, w["thickness"], p)
    if "oil_stains" in pin["tags"]:
        pin["oil"] = dmg.sample_oil_stains(rng, r, p, g["half_width"])
    if "tilted_pin" in pin["tags"]:
        pin["tilt"] = dmg.sample_tilt(rng)
    return pin


def pin_transform(pin: dict) -> np.ndarray:
    """Pin local → joint frame: a rotation about an in-plane axis through the bore centre (tilt)."""
    if "tilt" not in pin:
        return np.eye(4)
    a = np.radians(pin["tilt"]["direction_deg"])
    return geo.rigid(geo.rot_axis([np.cos(a), np.sin(a), 0.0], np.radians(pin["tilt"]["angle_deg"])))


def build_pin(pin: dict, stack: float, instance: int, n_seg: int = 160) -> list[Part]:
    """The pin (with damage) and its washer/ring and grease, in the joint frame."""
    r, p, c = pin["radius"], pin["protrusion"], pin["chamfer"]
    side_z = []
    if "hammered" in pin:
        lh = pin["hammered"]["lip_height_mm"]
        side_z = list(p - c - lh * np.array([1.0, 0.7, 0.45, 0.25, 0.1]))
    rr, zz = geo.pin_profile(r, p, c, -stack - 0.5, pin["head_r"], pin["head_t"], side_z=side_z)
    dr = dz = None
    if "hammered" in pin:
        dr, dz = dmg.hammer_offsets(rr, zz, n_seg, p, r - c, r, pin["hammered"])
    T = pin_transform(pin)
    parts = [geo.transform(geo.revolve(rr, zz, n_seg, dr=dr, dz=dz, label=PIN, instance=instance, kind="pin"), T)]
    w = pin["washer"]
    if w["kind"] != "none":
        parts.append(geo.annulus(r + 0.3, w["outer_r"], 0.0, w["thickness"], n_seg=96, label=PLATE,
                                 instance=instance, kind=w["kind"]))
    for b in pin.get("grease", []):
        R = geo.frame_z(b["normal"])
        if b["normal"][2] == 0:  # side blob: local x radial, y tangential, z along the axis
            nx = np.array(b["normal"])
            R = np.column_stack([nx, np.cross([0, 0, 1.0], nx), [0, 0, 1.0]])
        parts.append(geo.transform(geo.ellipsoid(b["radii"], b["center"], R, n_seg=12, label=PIN, instance=instance,
                                                 kind="grease"), T))
    return parts


def build_joint(g: dict, pin: dict, instance: int, member_a: dict, rng: np.random.Generator,
                with_member_a: bool = True) -> list[Part]:
    """Clevis (two plates on member A), the lug of member B between them, member B, the pin."""
    t1, t2, gap = g["t_outer"], g["t_lug"], g["gap"]
    stack = 2 * t1 + t2 + 2 * gap
    # label 1 is the plate the pin end protrudes from (its face is the reference plane of the
    # pose); the inner clevis plate and the mating lug are steel of the members: label 0
    plates = [
        geo.plate_with_bore(g["bore_r"], g["half_width"], g["length"], g["base_half_width"], -t1, 0.0,
                            kind="clevis_outer", label=PLATE, instance=instance),
        geo.plate_with_bore(g["bore_r"], g["half_width"], g["length"], g["base_half_width"], -stack, -stack + t1,
                            kind="clevis_inner"),
    ]
    Rl = geo.rot_axis([0, 0, 1.0], np.radians(g["lug_angle_deg"]))
    lug = geo.plate_with_bore(g["bore_r"], g["lug_half_width"], g["lug_length"], g["lug_half_width"] * 1.1,
                              -t1 - gap - t2, -t1 - gap, kind="lug")
    plates.append(geo.transform(lug, geo.rigid(Rl)))
    mb = geo.sample_member(rng)
    mb["width"] = max(mb["width"], t2 + 40)
    # member B runs away from the joint along the lug (a brace whose end carries the lug)
    Rb = Rl @ np.column_stack([(0, -1.0, 0), (1.0, 0, 0), (0, 0, 1.0)])
    mb["length"] *= 0.5
    Tb = geo.rigid(Rb, Rl @ np.array([mb["depth"] / 2, -g["lug_length"] - mb["length"] / 2, -t1 - gap - t2 / 2]))
    parts = plates + [geo.member(mb["kind"], mb["depth"], mb["width"], mb["t_web"], mb["t_flange"], mb["length"],
                                 Tb, kind="member")]
    if with_member_a:
        Ta = geo.rigid(t=(member_a["offset"], -g["length"], -stack / 2))
        parts.append(geo.member(member_a["kind"], member_a["depth"], member_a["width"], member_a["t_web"],
                                member_a["t_flange"], member_a["length"], Ta, kind="member"))
    return parts + build_pin(pin, stack, instance)


def keeper_plate(rng: np.random.Generator, g: dict, pin: dict) -> list[Part]:
    """A bolted keeper bar on the outer plate face beside the pin (clutter), two hex bolts."""
    r_clear = max(pin["radius"], pin["washer"]["outer_r"]) + rng.uniform(8, 25)
    L, wdt, th = rng.uniform(80, 150), rng.uniform(30, 50), rng.uniform(8, 12)
    a = rng.uniform(np.pi * 1.1, np.pi * 1.9)  # on the tongue side, toward the member
    cdir = np.array([np.cos(a), np.sin(a), 0.0])
    centre = cdir * (r_clear + wdt / 2)
    R = geo.rot_axis([0, 0, 1.0], a + np.pi / 2)
    parts = [geo.box((L, wdt, th), centre + [0, 0, th / 2], R, label=BACKGROUND, kind="keeper")]
    for s in (-0.35, 0.35):
        c = centre + R[:, 0] * L * s
        parts += hex_bolt(rng, geo.rigid(t=c + [0, 0, th]))
    return parts


def hex_bolt(rng: np.random.Generator, T: np.ndarray, size: Optional[float] = None) -> list[Part]:
    """A hex head (or nut) with a short bolt end, axis +z of ``T``."""
    s = size or rng.uniform(8, 18)
    h = s * rng.uniform(0.6, 0.9)
    head = geo.revolve(np.array([0, s, s, 0.0]), np.array([0, 0, h, h]), 6, phase=rng.uniform(0, np.pi / 3),
                       kind="bolt")
    end = geo.cylinder(s * 0.55, h, h + rng.uniform(3, 15), n_seg=16, kind="bolt")
    return [geo.transform(head, T), geo.transform(end, T)]


def grating(rng: np.random.Generator, T: np.ndarray) -> list[Part]:
    """A platform grating in its local xy plane (bearing bars on edge along y, cross bars along x), placed by ``T``."""
    n = int(rng.integers(20, 40))
    pitch = rng.uniform(30, 41)
    L = rng.uniform(600, 1400)
    span = n * pitch
    bars = [geo.box((4, L, 30), ((i - n / 2) * pitch, 0, 0)) for i in range(n)]
    step = rng.uniform(80, 110)
    cross = [geo.box((span, 8, 8), (0, y, 11)) for y in np.arange(-L / 2 + step / 2, L / 2, step)]
    return [geo.transform(geo.merge(bars + cross, BACKGROUND, -1, "grating"), T)]


def cable(rng: np.random.Generator, a: np.ndarray, b: np.ndarray) -> Part:
    """A sagging cable from ``a`` to ``b`` (world), radius 5–15 mm."""
    s = np.linspace(0, 1, 40)[:, None]
    sag = rng.uniform(50, 300)
    down = np.array([0, 0, -1.0]) if rng.uniform() < 0.3 else geo.frame_z(b - a)[:, 0]
    path = a + (b - a) * s + down * sag * 4 * s * (1 - s) + rng.normal(0, 5, (1, 3)) * np.sin(np.pi * s * 3)
    return geo.tube(path, rng.uniform(5, 15), n_seg=10, label=BACKGROUND, kind="cable")


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def clutter_parts(rng: np.random.Generator, joints: list[dict], up: np.ndarray) -> list[Part]:
    """Braces, other members, bolts, grating, floor, cables around the joints (world frame)."""
    parts: list[Part] = []
    g0, p0 = joints[0]["geometry"], joints[0]["pin"]
    if rng.uniform() < 0.7:
        parts += keeper_plate(rng, g0, p0)
    for _ in range(int(rng.integers(1, 4))):  # braces and other members at other depths
        mb = geo.sample_member(rng)
        R = random_rotation(rng) if rng.uniform() < 0.5 else geo.rot_axis([0, 0, 1.0], rng.uniform(0, np.pi))
        c = np.array([rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(-900, -150)])
        parts.append(geo.member(mb["kind"], mb["depth"] * 0.6, mb["width"] * 0.6, mb["t_web"], mb["t_flange"],
                                mb["length"], geo.rigid(R, c), kind="brace"))
    for _ in range(int(rng.integers(2, 8))):  # loose bolts and nuts
        c = np.array([rng.uniform(-400, 400), rng.uniform(-400, 400), rng.uniform(-300, 20)])
        parts += hex_bolt(rng, geo.rigid(random_rotation(rng), c))
    down = -up
    if rng.uniform() < 0.6:  # platform grating below
        Tg = geo.rigid(geo.frame_z(up), down * rng.uniform(250, 700) + rng.uniform(-200, 200, 3) * [1, 1, 0])
        parts += grating(rng, Tg)
    if rng.uniform() < 0.5:  # a floor further down
        parts.append(geo.transform(geo.box((5000, 5000, 20), (0, 0, -10), kind="floor"),
                                   geo.rigid(geo.frame_z(up), down * rng.uniform(800, 1600))))
    for _ in range(int(rng.integers(0, 3))):  # cables
        a = rng.uniform([-700, -700, -200], [700, 700, 150])
        b = rng.uniform([-700, -700, -200], [700, 700, 150])
        parts.append(cable(rng, a, b))
    return parts


# ----------------------------------------------------------------------------------- camera
def look_rotation(z_axis: np.ndarray, roll: float) -> np.ndarray:
    """Camera rotation (columns x, y, z in world) with optical axis ``z_axis`` and roll angle."""
    R = geo.frame_z(z_axis)
    c, s = np.cos(roll), np.sin(roll)
    x = c * R[:, 0] + s * R[:, 1]
    return np.column_stack([x, np.cross(z_axis / np.linalg.norm(z_axis), x), R[:, 2]])


AIM_SPREAD = 0.3
"""Default :func:`sample_camera_pose` aim spread: the target within 0.3 of the half field of view."""


def check_aim_spread(value: float, name: str = "aim spread") -> float:
    """``value`` as a float when it is a valid aim spread (0–0.95), else ``BAD_ARGUMENT`` naming ``name``."""
    if not 0.0 <= float(value) <= 0.95:
        from ..errors import PinposeError
        raise PinposeError("BAD_ARGUMENT", f"{name} must be in [0, 0.95], got {value}")
    return float(value)


def sample_camera_pose(rng: np.random.Generator, cam: Camera, target: np.ndarray, normal: np.ndarray,
                       far: bool, aim_spread: float = AIM_SPREAD) -> tuple[np.ndarray, dict]:
    """Camera pose (camera → world) looking at ``target`` on a plate with ``normal`` (toward camera).

    Distance 350–800 mm (``far``: 800–1200 mm) within the preset's working range; optical axis
    0–45° off the plate normal; any roll; the target up to ``aim_spread`` of the vertical half field
    of view off the optical axis (0.3: the middle of the image; 0.9: anywhere but the very edge).
    The random draws do not depend on ``aim_spread``: the same seed gives the same scene, aimed
    differently.
    """
    lo, hi = (800.0, 1200.0) if far else (350.0, 800.0)
    lo = max(lo, cam.range_mm[0] + 40)
    hi = min(hi, cam.range_mm[1] - 60)
    if hi <= lo:
        lo, hi = (cam.range_mm[0] + 40, cam.range_mm[1] - 60)
    for _ in range(100):
        dist = rng.uniform(lo, hi)
        alpha = np.radians(rng.uniform(0, 45))
        az = rng.uniform(0, 2 * np.pi)
        R0 = geo.frame_z(normal)
        v = R0 @ np.array([np.sin(alpha) * np.cos(az), np.sin(alpha) * np.sin(az), np.cos(alpha)])
        C = target + dist * v
        half = np.radians(aim_spread * np.degrees(np.arctan(cam.height / 2 / cam.fy)))
        jit = geo.rot_axis(geo.frame_z(v)[:, 0] * np.cos(rng.uniform(0, 2 * np.pi))
                           + geo.frame_z(v)[:, 1] * np.sin(rng.uniform(0, 2 * np.pi)) + 1e-9, rng.uniform(0, half))
        zc = jit @ (-v)
        view = np.degrees(np.arccos(np.clip(-zc @ normal, -1, 1)))
        if view <= 45.0:
            break
    R = look_rotation(zc, rng.uniform(0, 2 * np.pi))
    T = geo.rigid(R, C)
    return T, {"distance_mm": float(dist), "view_angle_deg": float(view), "approach_angle_deg": float(np.degrees(alpha))}


def robot_base(rng: np.random.Generator, T_world_cam: np.ndarray, up: np.ndarray) -> np.ndarray:
    """A simulated robot base (z up) 0.3–0.9 m below the camera; returns T_world_base."""
    C = T_world_cam[:3, 3]
    o = C - up * rng.uniform(300, 900) + geo.frame_z(up)[:, :2] @ rng.uniform(-600, 600, 2)
    return geo.rigid(look_rotation(up, rng.uniform(0, 2 * np.pi)), o)


# ----------------------------------------------------------------------------------- truth
def end_face_samples(pin: dict, T_world_pin: np.ndarray, n: int = 96) -> np.ndarray:
    """Points on the nominal end face (world), for visibility checks."""
    k = np.arange(n)
    rr = (pin["radius"] - pin["chamfer"] - 1) * np.sqrt((k + 0.5) / n)
    th = k * 2.399963
    pts = np.stack([rr * np.cos(th), rr * np.sin(th), np.full(n, pin["protrusion"] + 0.2)], 1)
    return pts @ T_world_pin[:3, :3].T + T_world_pin[:3, 3]


def pin_truth(pin_id: int, joint: dict, T_cam_world: np.ndarray, scene_tags: Sequence[str]) -> dict:
    """The truth.json entry of one pin (camera frame)."""
    from ..frame import frame_from_normal

    pin, g = joint["pin"], joint["geometry"]
    Tw = joint["T_world_joint"]
    Tp = Tw @ pin_transform(pin)
    Rc = T_cam_world[:3, :3]
    centre = T_cam_world @ (Tp @ np.array([0, 0, pin["protrusion"], 1.0]))
    plate_n = Rc @ Tw[:3, 2]
    axis = -(Rc @ Tp[:3, 2])
    fr = frame_from_normal(-plate_n)
    p = pin["protrusion"]
    out = {
        "id": pin_id,
        "center_mm": [float(v) for v in centre[:3]],
        "normal": [float(v) for v in -plate_n],
        "plate_normal": [float(v) for v in plate_n],
        "axis": [float(v) for v in axis],
        "euler_deg": fr.euler_deg,
        "diameter_mm": float(2 * pin["radius"]),
        "protrusion_mm": float(p),
        "plate_thickness_mm": float(g["t_outer"]),
        "lug_thickness_mm": float(g["t_lug"]),
        "bore_diameter_mm": float(2 * g["bore_r"]),
        "chamfer_mm": float(pin["chamfer"]),
        "washer_mm": float(pin["washer"]["thickness"]),
        "washer_kind": pin["washer"]["kind"],
        "pin_range_mm": [float(p - 6), float(p + 6)],
        "conditions": [t for t in dmg.TAGS if t in pin["tags"] or (t in scene_tags and t not in dmg.PIN_TAGS)],
        "cross_hole": pin["cross_hole"],
        # pin local frame (axis +z, origin on the axis at the outer plate face) → camera
        "T_cam_pin": (T_cam_world @ Tp).tolist(),
    }
    if "partial" in pin:
        out["missing_end_face"] = pin["partial"]
    if "hammered" in pin:
        h = pin["hammered"]
        out["hammered"] = {"flare_mm": h["flare_mm"], "dome_mm": h["dome_mm"], "dents": len(h["dents"])}
    if "tilt" in pin:
        out["tilt_deg"] = pin["tilt"]["angle_deg"]
    if "grease" in pin:
        out["grease_blobs"] = len(pin["grease"])
    if "oil" in pin:
        out["oil_stains"] = pin["oil"]
    return out


# ----------------------------------------------------------------------------------- drops
def make_drop_fn(joints: list[dict], pin_part: dict[int, int], rng: np.random.Generator):
    """The damage that removes returns: oil stains, missing end-face region, cross holes."""
    inv = {j["pin_id"]: np.linalg.inv(j["T_world_joint"] @ pin_transform(j["pin"])) for j in joints}
    invj = {j["pin_id"]: np.linalg.inv(j["T_world_joint"]) for j in joints}
    seed = int(rng.integers(2**31))

    def drop(P_w: np.ndarray, pidx: np.ndarray) -> np.ndarray:
        r = np.random.default_rng(seed)
        out = np.zeros(len(P_w), bool)
        for j in joints:
            pin, k = j["pin"], j["pin_id"]
            on_pin = pidx == pin_part[k]
            L = P_w[on_pin] @ inv[k][:3, :3].T + inv[k][:3, 3]
            m = np.zeros(len(L), bool)
            if "partial" in pin:
                face = L[:, 2] > pin["protrusion"] - pin["chamfer"] - 0.5
                m |= face & dmg.in_partial_region(L[:, :2], pin["partial"])
            ch = pin["cross_hole"]
            if ch is not None:
                a = np.radians(ch["direction_deg"])
                dvec = np.array([np.cos(a), np.sin(a), 0.0])
                q = L - np.array([0, 0, ch["z_mm"]])
                perp = q - np.outer(q @ dvec, dvec)
                m |= np.linalg.norm(perp, axis=1) < ch["diameter_mm"] / 2
            out[np.flatnonzero(on_pin)[m]] = True
            if "oil" in pin:
                mine = on_pin | np.isin(pidx, list(j["plate_parts"]))
                Lj = P_w[mine] @ invj[k][:3, :3].T + invj[k][:3, 3]
                hit = np.zeros(len(Lj), bool)
                u = r.uniform(size=len(Lj))
                for s in pin["oil"]:
                    inside = np.linalg.norm(Lj - np.array(s["center"]), axis=1) < s["radius_mm"]
                    hit |= inside & (u < s["drop"])
                out[np.flatnonzero(mine)[hit]] = True
        return out

    return drop


# ----------------------------------------------------------------------------------- scene
@dataclass
class Scene:
    """One synthetic capture.

    Attributes
    ----------
    points : ndarray (N, 3) float64, mm, camera frame — the finite pixels of ``grid``, row-major
    grid : ndarray (H, W, 3) float64, NaN where nothing returned
    labels : ndarray (N,) uint8 — 0 background, 1 lug plate, 2 pin
    instances : ndarray (N,) int16 — pin id for a pin and its own plates, -1 otherwise
    truth : dict — the truth.json content (see docs/CONTRACTS.md)
    """

    points: np.ndarray
    grid: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    truth: dict
    parts: list = field(default_factory=list, repr=False)
    part_index: Optional[np.ndarray] = field(default=None, repr=False)


def make_scene(seed: int, conditions: Optional[Sequence[str]] = None, camera: Optional[str] = None,
               n_joints: Optional[int] = None, nthreads: int = 0, name: str = "scene",
               sensor: Optional["SensorParams"] = None, family: Optional[str] = None,
               aim_spread: float = AIM_SPREAD) -> Scene:
    """Draw and render one scene.

    Parameters
    ----------
    seed : int
        Everything random comes from ``numpy.random.default_rng(seed)``.
    conditions : sequence of str, optional
        Tags to apply (exactly these; ``[]`` for a clean scene). ``None`` draws them at random
        (0–3 tags, mostly one or two).
    camera : str, optional
        A preset of :data:`pinpose.synth.sensor.PRESETS`; ``None`` draws one of the 2 MP-class presets.
    n_joints : int, optional
        Joints in the scene (default: 1, sometimes 2 or 3).
    nthreads : int
        Open3D ray-casting threads (0: all).
    name : str
        The scene name written into the truth.
    sensor : SensorParams, optional
        Override the drawn sensor behaviour (e.g. ``SensorParams.ideal()`` for noise-free returns
        to check geometry); the rest of the scene is unchanged.
    family : str, optional
        A pin family of :data:`PIN_FAMILIES` (default ``standard``).
    aim_spread : float
        How far off the optical axis the camera's aim point (pin 0's end face) may lie, as a fraction
        of the vertical half field of view (default 0.3; see :func:`sample_camera_pose`). Training
        data for a network should not always have its joint at the image centre.
    """
    check_aim_spread(aim_spread)
    rng = np.random.default_rng(seed)
    if conditions is None:
        tags = dmg.draw_conditions(rng)
    else:
        bad = [t for t in conditions if t not in dmg.TAGS]
        if bad:
            from ..errors import PinposeError
            raise PinposeError("BAD_ARGUMENT", f"unknown condition tag(s) {bad}; known: {', '.join(dmg.TAGS)}")
        tags = [t for t in dmg.TAGS if t in conditions]
    preset = camera or RANDOM_PRESETS[rng.integers(len(RANDOM_PRESETS))]
    if preset not in PRESETS:
        from ..errors import PinposeError
        raise PinposeError("BAD_ARGUMENT", f"unknown camera preset {preset!r}; known: {', '.join(PRESETS)}")
    cam = make_camera(preset)
    if n_joints is None:
        n_joints = int(rng.choice([1, 2, 3], p=[0.8, 0.15, 0.05]))

    # world "up": in the plate plane (pins are horizontal on a derrick), slightly off
    a = rng.uniform(0, 2 * np.pi)
    up = np.array([np.cos(a), np.sin(a), rng.uniform(-0.15, 0.15)])
    up /= np.linalg.norm(up)

    pin_family(family)  # a bad name fails before anything is drawn
    g0 = sample_joint_geometry(rng, family)
    ma = geo.sample_member(rng)
    stack = 2 * g0["t_outer"] + g0["t_lug"] + 2 * g0["gap"]
    ma["width"] = max(ma["width"], stack + 40)
    ma["length"] = max(ma["length"], 800 * n_joints)
    ma["offset"] = float(rng.uniform(-0.25, 0.25) * ma["length"])
    joints = []
    x = 0.0
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    for k in range(n_joints):
        g = dict(g0) if k == 0 else {**g0, "lug_angle_deg": float(rng.uniform(130, 230))}
        ptags = tags if k == 0 else [t for t in tags if rng.uniform() < 0.5]
        pin = sample_pin(rng, g, ptags, family)
        if k > 0:  # further joints along member A, alternating sides
            x = side * (2 * g["half_width"] + rng.uniform(150, 500)) * (1 if k == 1 else -1)
        joints.append({"pin_id": k, "geometry": g, "pin": pin, "T_world_joint": geo.rigid(t=(x, 0.0, 0.0))})

    parts: list[Part] = []
    for j in joints:
        jp = build_joint(j["geometry"], j["pin"], j["pin_id"], {**ma, "offset": ma["offset"] - j["T_world_joint"][0, 3]},
                         rng, with_member_a=(j["pin_id"] == 0))
        jp = [geo.transform(p, j["T_world_joint"]) for p in jp]
        base = len(parts)
        j["pin_part"] = base + next(i for i, p in enumerate(jp) if p.kind == "pin")
        j["plate_parts"] = {base + i for i, p in enumerate(jp) if p.kind in ("clevis_outer", "lug", "clevis_inner")}
        parts += jp
    joint_parts = len(parts)
    if "clutter" in tags:
        parts += clutter_parts(rng, joints, up)

    # camera: resample until pin 0's end face is mostly visible; drop clutter that hides it
    T_wp0 = joints[0]["T_world_joint"] @ pin_transform(joints[0]["pin"])
    target = T_wp0[:3, 3] + T_wp0[:3, 2] * joints[0]["pin"]["protrusion"]
    face_pts = end_face_samples(joints[0]["pin"], T_wp0)
    best = (-1.0, None, None)
    for _attempt in range(60):
        T_world_cam, view = sample_camera_pose(rng, cam, target, np.array([0, 0, 1.0]), "far" in tags, aim_spread)
        frac, _ = visible_fraction(parts[:joint_parts], T_world_cam, face_pts, joints[0]["pin_part"])
        # the projector must light the face too (a structured-light shadow on it is not "clean")
        T_proj = T_world_cam @ geo.rigid(t=cam.projector_mm)
        frac_p, _ = visible_fraction(parts[:joint_parts], T_proj, face_pts, joints[0]["pin_part"])
        if min(frac, frac_p) > best[0]:
            best = (min(frac, frac_p), T_world_cam, view)
        if best[0] > 0.97:
            break
    face_visible, T_world_cam, view = best
    view["end_face_visible"] = float(face_visible)
    if len(parts) > joint_parts:
        _, blockers = visible_fraction(parts, T_world_cam, face_pts, joints[0]["pin_part"])
        _, blockers_p = visible_fraction(parts, T_world_cam @ geo.rigid(t=cam.projector_mm), face_pts,
                                         joints[0]["pin_part"])
        blockers = [b for b in set(blockers) | set(blockers_p) if b >= joint_parts]
        parts = [p for i, p in enumerate(parts) if i not in set(blockers)]

    sp = sample_sensor(rng, "dark" in tags)
    if sensor is not None:
        sp = sensor
    drop = make_drop_fn(joints, {j["pin_id"]: j["pin_part"] for j in joints}, rng)
    rend = render(parts, cam, T_world_cam, sp, rng, drop_fn=drop, nthreads=nthreads)

    T_cam_world = np.linalg.inv(T_world_cam)
    T_world_base = robot_base(rng, T_world_cam, up)
    flat = rend.grid.reshape(-1, 3)
    ok = np.isfinite(flat[:, 0])
    truth = {
        "scene": name,
        "seed": int(seed),
        "conditions": list(tags),
        "units": "mm",
        "pin_family": family or "standard",
        "camera": {"preset": cam.preset, "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy,
                   "cx": cam.cx, "cy": cam.cy, "baseline_mm": cam.baseline_mm,
                   "projector_mm": [float(v) for v in cam.projector_mm], "range_mm": list(cam.range_mm),
                   "noise_sigma_at_500mm": float(cam.noise_k * sp.noise_scale * 500**2)},
        "view": view,
        "T_world_cam": T_world_cam.tolist(),
        "T_base_cam": (np.linalg.inv(T_world_base) @ T_world_cam).tolist(),
        "up_world": [float(v) for v in up],
        "pins": [pin_truth(j["pin_id"], j, T_cam_world, tags) for j in joints],
        "sensor": {**{k: (float(v) if isinstance(v, float) else v) for k, v in sp.__dict__.items()}, **rend.stats},
    }
    return Scene(points=flat[ok].copy(), grid=rend.grid, labels=rend.labels.reshape(-1)[ok].copy(),
                 instances=rend.instances.reshape(-1)[ok].copy(), truth=truth, parts=parts,
                 part_index=rend.part_index.reshape(-1)[ok].copy())

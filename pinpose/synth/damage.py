"""Condition tags: which scenes carry which, and what each does to a pin and its returns.

Tags (exact spelling, see docs/synth.md):

``partial_end_face``  a sector or a chord of the end face (10–40 % of its area) returns nothing
``oil_stains``        dropout blobs on the pin and the plates (oil is dark and glossy)
``hammered``          mushroomed rim flared 1–4 mm with an irregular lip, dents, a domed or dished face (≤ 1 mm)
``grease``            1–5 mm thick blobs on the pin's side and on part of the end face
``tilted_pin``        the pin axis 0.3–1° off the plate normal
``clutter``           braces, bolts and nuts, grating, a floor, cables, other members
``far``               camera 800–1200 mm from the joint (otherwise 350–800 mm)
``dark``              low return rate (dark, weathered steel): heavy speckle dropout, more noise

Damage is described in the pin's local frame (axis +z, end face nominally at ``z = protrusion``,
outer plate face at ``z = 0``); everything here is a pure function of its inputs and a Generator.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from ..errors import PinposeError
from .geometry import smooth_periodic

TAGS: tuple[str, ...] = ("partial_end_face", "oil_stains", "hammered", "grease", "tilted_pin", "clutter", "far", "dark")
#: Tags that act on a pin (the rest act on the scene or the sensor).
PIN_TAGS = frozenset({"partial_end_face", "oil_stains", "hammered", "grease", "tilted_pin"})
#: Probability of 0, 1, 2, 3 tags on a scene drawn at random ("most scenes carry one or two").
TAG_COUNT_P = (0.15, 0.45, 0.30, 0.10)


def parse_conditions(text: Optional[str]) -> tuple[str, tuple[str, ...]]:
    """Parse ``--conditions``.

    Returns ``(mode, tags)``: ``("random", ())`` for None / ``"random"``, ``("clean", ())`` for
    ``"clean"`` (no tags), ``("cycle", ())`` for ``"cycle"`` (scene i carries exactly tag i mod 8),
    ``("forced", tags)`` for a comma list (every scene carries exactly those tags), and
    ``("pool", tags)`` for ``"random:a,b"`` (tags drawn at random from that subset only).
    """
    if text is None or text.strip() in ("", "random"):
        return "random", ()
    t = text.strip()
    if t in ("clean", "none"):
        return "clean", ()
    if t == "cycle":
        return "cycle", ()
    mode = "forced"
    if t.startswith("random:"):
        mode, t = "pool", t[len("random:"):]
    tags = tuple(dict.fromkeys(s.strip() for s in t.split(",") if s.strip()))
    bad = [s for s in tags if s not in TAGS]
    if bad or not tags:
        raise PinposeError("BAD_ARGUMENT", f"unknown condition tag(s) {bad or [text]}; known: {', '.join(TAGS)}, "
                                           "or 'clean', 'random', 'random:a,b', 'cycle'")
    return mode, tags


def draw_conditions(rng: np.random.Generator, pool: Sequence[str] = TAGS) -> list[str]:
    """Random tags for one scene: 0–3 tags (mostly one or two), distinct, in :data:`TAGS` order."""
    k = int(rng.choice(len(TAG_COUNT_P), p=TAG_COUNT_P))
    k = min(k, len(pool))
    picked = set(rng.choice(list(pool), size=k, replace=False).tolist()) if k else set()
    return [t for t in TAGS if t in picked]


def scene_conditions(mode: str, tags: Sequence[str], index: int, rng: np.random.Generator) -> list[str]:
    """The tags of scene ``index`` under a parsed ``--conditions`` mode."""
    if mode == "clean":
        return []
    if mode == "forced":
        return [t for t in TAGS if t in tags]
    if mode == "cycle":
        return [TAGS[index % len(TAGS)]]
    return draw_conditions(rng, tags if mode == "pool" else TAGS)


# ----------------------------------------------------------------------------------- pin damage
def sample_hammered(rng: np.random.Generator, radius: float, face_r: float) -> dict:
    """Mushroomed rim, dents and a domed/dished face."""
    n_dents = int(rng.integers(1, 7))
    ang = rng.uniform(0, 2 * np.pi, n_dents)
    rad = face_r * np.sqrt(rng.uniform(0, 0.9, n_dents))
    return {
        "flare_mm": float(rng.uniform(1, 4)),
        "lip_height_mm": float(rng.uniform(3, 8)),
        "lip_irregularity": float(rng.uniform(0.15, 0.45)),
        "dome_mm": float(rng.uniform(-1, 1)),
        "dents": [{"xy": [float(r * np.cos(a)), float(r * np.sin(a))], "depth_mm": float(rng.uniform(0.2, 1.0)),
                   "sigma_mm": float(rng.uniform(1.5, 5))} for r, a in zip(rad, ang)],
        "seed": int(rng.integers(2**31)),
    }


def hammer_offsets(r: np.ndarray, z: np.ndarray, n_seg: int, protrusion: float, face_r: float, radius: float,
                   h: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex (dr, dz) of a hammered pin profile (see :func:`pinpose.synth.geometry.revolve`)."""
    rng = np.random.default_rng(h["seed"])
    th = 2 * np.pi * np.arange(n_seg) / n_seg
    irregular = 1 + h["lip_irregularity"] * smooth_periodic(rng, n_seg)
    flare = h["flare_mm"] * irregular  # (n_seg,)
    dr = np.zeros((len(r), n_seg))
    dz = np.zeros((len(r), n_seg))
    on_face = np.isclose(z, protrusion)
    # the side within lip_height of the face bulges out, most at the top: (1 - s)^2 profile
    side = (~on_face) & (z > protrusion - h["lip_height_mm"]) & (r >= radius - 1e-9)
    s = np.clip((protrusion - z) / h["lip_height_mm"], 0, 1)
    dr[side] = ((1 - s[side]) ** 2)[:, None] * flare[None, :]
    # the chamfer is beaten out: the top of the side meets the face at the flared radius, slightly rolled over
    top_side = np.where(~on_face)[0][-1]
    dr[top_side] = flare
    dz[top_side] = -0.3 * rng.uniform(0.5, 1.5, n_seg)
    # face: spread outward with the rim, domed/dished, dented
    fr = r[on_face]
    grow = (fr / max(face_r, 1e-9))[:, None] * (flare[None, :] + (radius - face_r) - 0.6)
    dr[on_face] = grow
    rr = (fr[:, None] + grow)
    dz_face = h["dome_mm"] * (1 - np.clip(rr / (radius + flare[None, :]), 0, 1) ** 2)
    x, y = rr * np.cos(th)[None, :], rr * np.sin(th)[None, :]
    for d in h["dents"]:
        dz_face -= d["depth_mm"] * np.exp(-((x - d["xy"][0]) ** 2 + (y - d["xy"][1]) ** 2) / (2 * d["sigma_mm"] ** 2))
    dz[on_face] = dz_face
    return dr, dz


def sample_partial(rng: np.random.Generator, face_r: float) -> dict:
    """A missing sector or chord of the end face, 10–40 % of its area, in the pin's local frame."""
    frac = float(rng.uniform(0.10, 0.40))
    phi = float(rng.uniform(0, 2 * np.pi))
    if rng.uniform() < 0.5:
        return {"kind": "sector", "fraction": frac, "start_deg": float(np.degrees(phi)), "span_deg": 360.0 * frac}
    # chord: the segment {x·d > s} has area fraction frac of the disc of radius face_r
    s = chord_offset(frac) * face_r
    return {"kind": "chord", "fraction": frac, "direction_deg": float(np.degrees(phi)), "offset_mm": float(s)}


def chord_offset(fraction: float) -> float:
    """Offset s/R of a chord cutting off ``fraction`` of a unit disc's area (bisection)."""
    lo, hi = -1.0, 1.0
    for _ in range(60):
        m = (lo + hi) / 2
        area = (np.arccos(m) - m * np.sqrt(1 - m * m)) / np.pi  # segment beyond x = m
        lo, hi = (m, hi) if area > fraction else (lo, m)
    return (lo + hi) / 2


def in_partial_region(local_xy: np.ndarray, region: dict) -> np.ndarray:
    """Whether points (pin local x, y) fall in the missing part of the end face."""
    x, y = local_xy[:, 0], local_xy[:, 1]
    if region["kind"] == "sector":
        a = (np.degrees(np.arctan2(y, x)) - region["start_deg"]) % 360.0
        return a < region["span_deg"]
    d = np.radians(region["direction_deg"])
    return x * np.cos(d) + y * np.sin(d) > region["offset_mm"]


def sample_grease(rng: np.random.Generator, radius: float, face_r: float, z_low: float, protrusion: float) -> list[dict]:
    """Grease blobs (ellipsoids, pin local frame): 2–6 on the side, 1–3 on part of the end face."""
    blobs = []
    for _ in range(int(rng.integers(2, 7))):
        a = rng.uniform(0, 2 * np.pi)
        zc = rng.uniform(z_low + 2, max(z_low + 3, protrusion - 3))
        thick = rng.uniform(1, 5)
        blobs.append({"center": [float(radius * np.cos(a)), float(radius * np.sin(a)), float(zc)],
                      "radii": [float(thick), float(rng.uniform(4, 15)), float(rng.uniform(3, 10))],
                      "normal": [float(np.cos(a)), float(np.sin(a)), 0.0]})
    for _ in range(int(rng.integers(1, 4))):
        a = rng.uniform(0, 2 * np.pi)
        rr = face_r * np.sqrt(rng.uniform(0.05, 0.8))
        thick = rng.uniform(1, 5)
        blobs.append({"center": [float(rr * np.cos(a)), float(rr * np.sin(a)), float(protrusion)],
                      "radii": [float(rng.uniform(3, 10)), float(rng.uniform(3, 8)), float(thick)],
                      "normal": [0.0, 0.0, 1.0]})
    return blobs


def sample_oil_stains(rng: np.random.Generator, radius: float, protrusion: float, plate_extent: float) -> list[dict]:
    """Oil stains as spheres in the joint frame; returns inside them mostly drop out."""
    stains = []
    for _ in range(int(rng.integers(1, 4))):  # on the pin (side or face)
        a = rng.uniform(0, 2 * np.pi)
        if rng.uniform() < 0.5:
            c = [radius * np.cos(a), radius * np.sin(a), rng.uniform(0, protrusion)]
        else:
            rr = (radius - 3) * np.sqrt(rng.uniform(0, 1))
            c = [rr * np.cos(a), rr * np.sin(a), protrusion]
        stains.append({"center": [float(v) for v in c], "radius_mm": float(rng.uniform(4, 14)),
                       "drop": float(rng.uniform(0.75, 1.0))})
    for _ in range(int(rng.integers(2, 6))):  # on the plate face around the pin
        a = rng.uniform(0, 2 * np.pi)
        rr = rng.uniform(radius + 10, max(radius + 20, plate_extent))
        stains.append({"center": [float(rr * np.cos(a)), float(rr * np.sin(a)), 0.0],
                       "radius_mm": float(rng.uniform(8, 35)), "drop": float(rng.uniform(0.75, 1.0))})
    return stains


def sample_tilt(rng: np.random.Generator) -> dict:
    """Pin axis tilt off the plate normal: 0.3–1° about a random in-plane direction."""
    return {"angle_deg": float(rng.uniform(0.3, 1.0)), "direction_deg": float(rng.uniform(0, 360))}

"""Tiny stand-in datasets in the on-disk format of docs/CONTRACTS.md, for tests and smoke runs.

Not a simulator (that is :mod:`pinpose.synth`): a wall, a few boxes, a lug plate disc and a
protruding pin cylinder, sampled directly as points in the camera frame (mm).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = normal / np.linalg.norm(normal)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _disc(rng, c, n, r_in, r_out, spacing):
    u, v = _frame(n)
    k = int(np.pi * (r_out**2 - r_in**2) / spacing**2)
    r = np.sqrt(rng.uniform(r_in**2, r_out**2, k))
    a = rng.uniform(0, 2 * np.pi, k)
    return c + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v


def _cylinder(rng, c, n, r, h, spacing):
    u, v = _frame(n)
    k = int(np.pi * r * h / spacing**2)  # visible half
    a = rng.uniform(0, 2 * np.pi, k)
    z = rng.uniform(0, h, k)
    return c + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v + z[:, None] * n


def make_fake_scene(seed: int, spacing_mm: float = 2.5, two_pins: bool = False) -> dict:
    """Points (N, 3) mm, labels, instances and a truth dict for one fake scene."""
    rng = np.random.default_rng(seed)
    parts, labels, inst, pins = [], [], [], []
    z_wall = rng.uniform(850, 1000)
    wall = np.column_stack([rng.uniform(-450, 450, 30000), rng.uniform(-350, 350, 30000), np.full(30000, z_wall)])
    parts.append(wall)
    labels.append(np.zeros(len(wall), np.uint8))
    inst.append(np.full(len(wall), -1, np.int16))
    for _ in range(3):  # boxes (clutter) in front of the wall
        c = rng.uniform([-400, -300, z_wall - 300], [400, 300, z_wall - 60])
        s = rng.uniform(30, 120, 3)
        k = int(4 * s[0] * s[1] / spacing_mm**2)
        box = c + np.column_stack([rng.uniform(-s[0], s[0], k), rng.uniform(-s[1], s[1], k), np.full(k, -s[2])])
        parts.append(box)
        labels.append(np.zeros(k, np.uint8))
        inst.append(np.full(k, -1, np.int16))
    for pid in range(2 if two_pins else 1):
        centre_plate = np.array([rng.uniform(-150, 150) + (300 * pid - 150 if two_pins else 0), rng.uniform(-120, 120), rng.uniform(550, 700)])
        tilt = rng.normal(0, 0.25, 2)
        n_cam = np.array([tilt[0], tilt[1], -1.0])  # plate normal toward the camera
        n_cam /= np.linalg.norm(n_cam)
        d_pin = rng.uniform(40, 90)
        prot = rng.uniform(15, 60)
        plate = _disc(rng, centre_plate, n_cam, d_pin / 2 + 1, rng.uniform(110, 160), spacing_mm)
        face = _disc(rng, centre_plate + prot * n_cam, n_cam, 0, d_pin / 2, spacing_mm)
        side = _cylinder(rng, centre_plate, n_cam, d_pin / 2, prot, spacing_mm)
        pin = np.concatenate([face, side])
        parts += [plate, pin]
        labels += [np.ones(len(plate), np.uint8), np.full(len(pin), 2, np.uint8)]
        inst += [np.full(len(plate), pid, np.int16), np.full(len(pin), pid, np.int16)]
        pins.append(
            {
                "id": pid,
                "center_mm": (centre_plate + prot * n_cam).tolist(),
                "normal": (-n_cam).tolist(),
                "plate_normal": n_cam.tolist(),
                "axis": (-n_cam).tolist(),
                "diameter_mm": float(d_pin),
                "protrusion_mm": float(prot),
                "pin_range_mm": [float(prot - 6), float(prot + 6)],
                "conditions": [],
            }
        )
    pts = np.concatenate(parts)
    pts += rng.normal(0, 0.2, pts.shape)
    lab = np.concatenate(labels)
    ins = np.concatenate(inst)
    order = rng.permutation(len(pts))
    tags = ["clean"] if not two_pins else ["clutter"]
    truth = {"scene": "", "seed": int(seed), "conditions": tags, "units": "mm", "pins": pins}
    return {"points": pts[order], "labels": lab[order], "instances": ins[order], "truth": truth}


def make_fake_dataset(out_dir, n: int, seed: int = 0, spacing_mm: float = 2.5) -> Path:
    """Write ``n`` fake scenes to ``out_dir`` (cloud.ply, labels.npy, instances.npy, truth.json)."""
    from ..io import write_ply  # noqa: PLC0415

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenes = []
    for i in range(n):
        sc = make_fake_scene(seed * 1000 + i, spacing_mm, two_pins=(i % 4 == 3))
        d = out / f"scene_{i:04d}"
        d.mkdir(exist_ok=True)
        write_ply(d / "cloud.ply", sc["points"])
        np.save(d / "labels.npy", sc["labels"])
        np.save(d / "instances.npy", sc["instances"])
        truth = dict(sc["truth"], scene=d.name)
        (d / "truth.json").write_text(json.dumps(truth))
        scenes.append(d.name)
    (out / "manifest.json").write_text(json.dumps({"fake": True, "seed": seed, "n": n, "scenes": scenes}))
    return out

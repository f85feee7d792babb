"""Every pin cluster the refinement's non-disc step judges, with the truth beside it (a benchmark of
:func:`pinpose.segment.refine.drop_unround_pins`, not a test).

For each scene of a ``pinpose synth`` split (never the test split) the network's unrefined labels
(cached under ``--cache``) are refined on the 2 mm pool up to the non-disc step, and each pin
cluster of 100 points or more whose face is 5 cm or more across is printed as one JSON line: its
size, the share of it that is truly pin (≥ 0.5: a real pin, else a phantom), its face's extent, the
outline's share on one circle seen from the centroid and then from the fitted circle's centre
(rounds 1-3), and, where the refinement found the pin's plate, the cluster's 2nd / 98th percentile
height above it and the angle between its face plane and the plate.

Stop 18 ran it on seeds 2300-2700 (357 clusters: 341 real, 16 phantom): seen from the centroid 5
real pins fell under 0.5 and 2 phantoms stayed over it; two of the real ones were a face with a
wedge missing (0.49 → 0.90 from the circle's centre) and a pin whose biggest plane was its side
wall (88-89° off the plate), the two fixes of ``refine.py``.

Run: ``.venv/bin/python bench/refine_census.py --data /work/data/seg_dev2500 --cache /tmp/labcache > census.jsonl``
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from pinpose import pin as pinmod
from pinpose.bench.runner import list_scenes, load_scene
from pinpose.segment import data as D
from pinpose.segment import refine as R
from pinpose.segment import segment_points


def clusters(pool: np.ndarray, lab: np.ndarray, truth: np.ndarray) -> list[dict]:
    """The clusters ``drop_unround_pins`` judges after ``refine_plate`` and ``drop_stray_pins``."""
    plate: dict = {}
    s = R.seed_pin(pool, lab, seed=0) if np.count_nonzero(lab == 2) < R.SEED_BELOW else lab
    ds = R.drop_stray_pins(pool, R.refine_plate(pool, s, seed=0, grow=True, plate_out=plate))
    idx = np.flatnonzero(ds == 2)
    if len(idx) < 100:
        return []
    comp, sizes = pinmod.linked_components(pool[idx], 6.0)
    out = []
    for k in np.flatnonzero(sizes >= 100):
        own = idx[comp == k]
        p = pool[own]
        face = R.cluster_face(p, seed=0)
        if face is None:
            continue
        normal, uv = face
        extent = float(np.ptp(uv, axis=0).max())
        if extent < R.ROUND_EXTENT_MM:
            continue
        fits = itertools.islice(R.outline_fits(uv, seed=0), 3)
        shares = [round(float(fit["inliers"].mean()), 3) for fit in fits]
        stand = None
        if "normal" in plate:
            h = -((p - plate["centre"]) @ plate["normal"])
            angle = float(np.degrees(np.arccos(min(1.0, abs(float(normal @ plate["normal"]))))))
            stand = [round(float(np.percentile(h, 2)), 1), round(float(np.percentile(h, 98)), 1), round(angle, 1)]
        out.append({"points": int(len(own)), "pin_share": round(float(np.mean(truth[own] == 2)), 3),
                    "extent_mm": round(extent, 1), "outline_shares": shares, "height_angle": stand})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a pinpose synth split (not the test split)")
    ap.add_argument("--cache", required=True, help="folder for the network's unrefined labels, one .npy per scene")
    args = ap.parse_args()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    for folder in list_scenes(args.data):
        sc = load_scene(folder)
        f = cache / f"{Path(args.data).name}_{folder.name}.npy"
        if not f.exists():
            np.save(f, segment_points(sc["points"], seed=0, refine=False))
        pool_idx = D.scene_pools(sc["points"])[0]
        for c in clusters(sc["points"][pool_idx], np.load(f)[pool_idx], sc["labels"][pool_idx]):
            print(json.dumps({"scene": folder.name, **c}), flush=True)


if __name__ == "__main__":
    main()

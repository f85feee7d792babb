"""One of the refinement's constants swept on a dataset (by default the joint reach,
``refine.JOINT_REACH_MM``): mIoU and the paper method end to end on the undamaged scenes, per value.

    python bench/refine_reach.py --data /work/data/seg_dev2700 [--reach 150,200,300,inf] [--limit N]
    python bench/refine_reach.py --data /work/data/seg_dev2700 --constant FOOT_GAP_MM --reach 15,25,40

The network runs once per scene (shipped weights, default inference, the refinement off); the
unrefined 2 mm pool labels and the search's plates are then refined once per value, every
input point takes its voxel's label, and the labels are scored (``pinpose evaluate-seg``'s mIoU:
the mean over scenes of each scene's class-average IoU) and handed to the paper method
(``bench/segment_e2e.py``'s scoring: pin range from the first true pin ± 6 mm; success = every
axis within 1.5 mm and the normal within 1.5°). ``inf``: no reach, stop 19's refinement. The
last column is the paper method on the true labels. Prints a markdown table, and with ``--scenes-out`` the per-scene outcomes (JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from segment_e2e import DAMAGE, score  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--reach", default="150,200,300,inf", help="values in mm (inf: none), comma-separated")
    ap.add_argument("--constant", default="JOINT_REACH_MM", help="the refine module's constant to sweep")
    ap.add_argument("--scenes-out", default=None, help="JSON file: per scene and value, mIoU and the paper's success")
    ap.add_argument("--limit", type=int, default=0)
    a = ap.parse_args()

    import torch
    from rich.progress import track

    torch.set_num_threads(1)
    from pinpose.segment import data as D
    from pinpose.segment import refine
    from pinpose.segment.infer import get_model, segment
    from pinpose.segment.metrics import SegMeter

    reaches = [math.inf if r.strip() == "inf" else float(r) for r in a.reach.split(",")]
    model = get_model(None)[0]
    meters = {r: SegMeter() for r in reaches}
    ok = {r: 0 for r in reaches}
    ok_true = undamaged = 0
    if not isinstance(getattr(refine, a.constant, None), (int, float)):
        ap.error(f"pinpose.segment.refine has no numeric constant {a.constant}")
    shipped = getattr(refine, a.constant)
    per_scene = []
    try:
        for s in track(D.list_scenes(a.data)[: a.limit or None], description="scenes"):
            sc = D.load_scene(s)
            info: dict = {}
            raw = segment(sc.points, model=model, seed=0, refine=False, info=info)
            pool_index, inverse, plates = info["pool_index"], info["pool_inverse"], info["plates"]
            pool, raw_pool = sc.points[pool_index], raw[pool_index]
            tp, pins = sc.truth["pins"][0], sc.truth["pins"]
            counts = not DAMAGE & set(sc.conditions or [])
            if counts:
                undamaged += 1
                ok_true += score(sc.points, sc.labels > 0, tp, pins).get("success", False)
            row = {"scene": sc.name, "undamaged": bool(counts)}
            for r in reaches:
                setattr(refine, a.constant, r)
                lab = refine.refine_labels(pool, raw_pool, seed=0, plates=plates)[inverse]
                meters[r].add(sc.labels, lab, sc.conditions)
                row[str(r)] = {"miou": meters[r].scene_miou[-1]}  # this scene's class-average IoU
                if counts:
                    row[str(r)]["paper_success"] = bool(score(sc.points, lab > 0, tp, pins).get("success", False))
                    ok[r] += row[str(r)]["paper_success"]
            per_scene.append(row)
    finally:
        setattr(refine, a.constant, shipped)
    if a.scenes_out:
        Path(a.scenes_out).write_text(json.dumps(per_scene, indent=1))
    print(f"\n| {a.constant} | mIoU | paper, undamaged (network labels) | paper, undamaged (true labels) |")
    print("|---|---|---|---|")
    for r in reaches:
        name = "none" if math.isinf(r) else f"{r:g}" + (" (shipped)" if r == shipped else "")
        print(f"| {name} | {100 * meters[r].summary()['miou']:.2f} % | {ok[r]}/{undamaged} | {ok_true}/{undamaged} |")


if __name__ == "__main__":
    main()

"""End to end with the network: raw scene in, pose out (paper method), beside the true labels.

    python bench/segment_e2e.py --data /work/data/seg_test [--weights W] [--labels DIR] [--limit N]

For every scene: the paper method (``pinpose.locate``, ``method="paper"``, the pin range from
the scene's nominal protrusion ± 6 mm as in truth.json) on the points the network labels plate
or pin, and on the points the *true* labels call plate or pin. The located pin nearest the
first true pin is scored: success = every axis within 1.5 mm and the normal within 1.5° (the
paper's Table 10 criterion). The paper method returns one pin per scene (from the dominant
plane); it is scored against the true pin nearest it. ``--labels DIR`` reuses labels saved by
``pinpose evaluate-seg --save-labels DIR`` instead of running the network again.
Prints a markdown table per condition tag (a scene counts under each of its tags).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

DAMAGE = {"partial_end_face", "oil_stains", "hammered", "grease", "tilted_pin"}


def score(points, keep, tp, pins):
    from pinpose import locate
    from pinpose.errors import PinposeError

    try:
        res = locate(points[keep], segmentation="none", method="paper", pin_range_mm=tuple(tp["pin_range_mm"]))
    except PinposeError as exc:
        return {"ok": False, "code": exc.code}
    # the paper method gives one pin (from the dominant plane): score it against the true pin
    # it is nearest to (scenes with several joints), pin range from the first pin
    best = res.pins[0]
    tp = min(pins, key=lambda q: np.linalg.norm(np.asarray(q["center_mm"]) - np.asarray(best.center_mm)))
    c_true = np.asarray(tp["center_mm"])
    d = np.abs(np.asarray(best.center_mm) - c_true)
    n = np.asarray(best.normal) / np.linalg.norm(best.normal)
    ang = float(np.degrees(np.arccos(np.clip(n @ np.asarray(tp["normal"]), -1, 1))))
    return {"ok": True, "axis_err_mm": d.tolist(), "normal_err_deg": ang, "success": bool((d <= 1.5).all() and ang <= 1.5)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--labels", default=None)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--no-refine", action="store_true", help="the network's labels as they are (no refinement by the plate plane)")
    a = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from pinpose.segment import data as D
    from pinpose.segment.infer import get_model, segment

    scenes = D.list_scenes(a.data)[: a.limit or None]
    model = None if a.labels else get_model(a.weights)[0]
    rows = []
    for s in scenes:
        sc = D.load_scene(s)
        tp = sc.truth["pins"][0]
        if a.labels:
            pred = np.load(Path(a.labels) / f"{sc.name}.npy")
        else:
            pred = segment(sc.points, model=model, refine=not a.no_refine)
        r = {"scene": sc.name, "conditions": sc.conditions or ["clean"]}
        pins = sc.truth["pins"]
        r["net"] = score(sc.points, pred > 0, tp, pins)
        r["true"] = score(sc.points, sc.labels > 0, tp, pins)
        rows.append(r)
        print(json.dumps(r), flush=True)
    groups = defaultdict(list)
    for r in rows:
        groups["all"].append(r)
        if not DAMAGE & set(r["conditions"]):
            groups["no damage tag (clean, clutter, far, dark)"].append(r)
        for t in r["conditions"]:
            groups[t].append(r)
    rate = lambda rs, k: 100.0 * np.mean([x[k].get("success", False) for x in rs])  # noqa: E731
    print("\n| scenes | n | success, network labels | success, true labels | failures (net / true) |")
    print("|---|---|---|---|---|")
    for g, rs in groups.items():
        f_net = sum(not x["net"]["ok"] for x in rs)
        f_true = sum(not x["true"]["ok"] for x in rs)
        print(f"| {g} | {len(rs)} | {rate(rs, 'net'):.1f}% | {rate(rs, 'true'):.1f}% | {f_net} / {f_true} |")
    if a.json_out:
        Path(a.json_out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

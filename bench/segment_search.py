"""Per-scene mIoU of the segmentation with its search by geometry off and on (a benchmark, not a test).

    .venv/bin/python bench/segment_search.py --data /work/data/seg_dev2700 --out /tmp/ss2700 [--modes off,on]

For every scene of a ``pinpose synth`` dataset: ``segment(search=False)`` and ``segment(search=True)``
(shipped weights, default options otherwise, seed 0), every input point scored against the true
labels as ``pinpose evaluate-seg`` scores them. Writes each mode's labels (``<mode>_<scene>.npy``)
and ``rows.json`` (per scene: mIoU, total and search time in ms) to ``--out``; prints the scenes
whose mIoU differs between the two modes, then each mode's mIoU and median times.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--modes", default="off,on", help="off, on or both (comma-separated)")
    ap.add_argument("--limit", type=int, default=0)
    a = ap.parse_args()

    from pinpose.segment import data as D
    from pinpose.segment.infer import get_model, segment
    from pinpose.segment.metrics import SegMeter

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    modes = [m for m in a.modes.split(",") if m]
    if not set(modes) <= {"off", "on"}:
        raise SystemExit(f"--modes: off and/or on, got {a.modes!r}")
    model, _ = get_model(None)
    meters = {m: SegMeter() for m in modes}
    rows = []
    for s in D.list_scenes(a.data)[: a.limit or None]:
        sc = D.load_scene(s)
        row = {"scene": sc.name}
        for m in modes:
            info: dict = {}
            pred = segment(sc.points, model=model, seed=0, search=(m == "on"), info=info)
            np.save(out / f"{m}_{sc.name}.npy", pred)
            meters[m].add(sc.labels, pred, sc.conditions)
            row[m] = float(meters[m].scene_miou[-1])
            row[m + "_ms"] = info["timing_ms"]["total"]
            row[m + "_search_ms"] = info["timing_ms"].get("search", 0.0)
        rows.append(row)
        if len(modes) == 2 and abs(row["off"] - row["on"]) > 1e-9:
            print(f"{sc.name}: {100 * row['off']:.2f} -> {100 * row['on']:.2f} % (search {row['on_search_ms']:.0f} ms)",
                  flush=True)
    for m in modes:
        print(f"{m}: mIoU {100 * meters[m].summary()['miou']:.2f} %, median {np.median([r[m + '_ms'] for r in rows]):.0f} ms"
              f" per scene, search {np.median([r[m + '_search_ms'] for r in rows]):.0f} ms")
    (out / "rows.json").write_text(json.dumps(rows))


if __name__ == "__main__":
    main()

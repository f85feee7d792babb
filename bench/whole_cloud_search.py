"""What an always-on whole-cloud geometric search would add beside the network's region.

``robust`` with ``--segmentation auto`` searches the region the network marks and falls back to the
whole cloud by geometry only when that region yields no accepted pin. Pins the network misses in a
scene where it found another (a further joint it labels background) are therefore not searched
for. This script measures, per scene of a ``pinpose synth`` split (never the test split), the
default answer and the default merged with a whole-cloud geometric search (``segmentation="none"``
on the raw cloud; duplicates within 15 mm keep the more confident pose, as ``robust`` does), and
scores both like ``pinpose bench``: each truth pin in view takes the nearest pose within the match
gate; accepted poses far from every truth pin are phantoms. It prints outcome transitions, phantoms
and the median time of each search.

Run: ``.venv/bin/python bench/whole_cloud_search.py --data /work/data/dev8600 --out ex8600.jsonl``
(resumable: scenes already in ``--out`` are skipped). Stop 17: seed 8600 (218 pins): 5 missed pins
became correct poses and 1 a wrong accepted pose 27 mm off its pin, no phantom; seed 8500 (217): 1
more correct, 1 phantom; calibration, seed 8000 (132): none more correct (one miss became a
refusal). The whole-cloud search took a median 250-257 ms per scene beside the default's 786-891 ms.
Stop 18 wired it into ``robust`` as ``further_joints`` (``--further-joints``, opt-in), with the
network's word on each pose it adds (a fine pass centred on it must call its end face pin), which
keeps the 6 correct poses of seeds 8500 / 8600 and drops the wrong one and the phantom.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time
from pathlib import Path

import numpy as np
from rich.progress import track

from pinpose.bench.metrics import is_success, pose_errors
from pinpose.bench.runner import list_scenes, load_scene, match_gate_mm, out_of_view, visible_pin_points
from pinpose.errors import PinposeError
from pinpose.pipeline import locate


def outcome(pins, truth_pin: dict) -> tuple[str, float | None]:
    """``("correct" | "wrong" | "rejected:<reason>" | "missed", centre error mm)`` of one truth pin."""
    near = [p for p in pins if np.linalg.norm(np.subtract(p.center_mm, truth_pin["center_mm"])) <= match_gate_mm(truth_pin)]
    if not near:
        return "missed", None
    p = min(near, key=lambda q: float(np.linalg.norm(np.subtract(q.center_mm, truth_pin["center_mm"]))))
    if p.status != "ok":
        return f"rejected:{p.reason}", None
    e = pose_errors(p.center_mm, p.normal, truth_pin)
    return ("correct" if is_success({"status": "ok", "errors": e}, 1.5, 1.5) else "wrong"), float(e["centre"])


def phantoms(pins, truth: dict) -> list[list[float]]:
    """Accepted poses farther than the match gate from every truth pin (in view or not)."""
    return [list(np.round(p.center_mm, 1)) for p in pins if p.status == "ok" and all(
        np.linalg.norm(np.subtract(p.center_mm, tp["center_mm"])) > match_gate_mm(tp) for tp in truth["pins"])]


def merge(pins, radius_mm: float = 15.0) -> list:
    """One pose per pin: of poses within ``radius_mm`` keep accepted before rejected, then the most confident."""
    keep: list = []
    for p in sorted(pins, key=lambda p: (p.status != "ok", -(p.confidence or 0.0))):
        if all(np.linalg.norm(np.subtract(p.center_mm, k.center_mm)) > radius_mm for k in keep):
            keep.append(p)
    return keep


def run_scene(folder: Path, seed: int) -> dict:
    sc = load_scene(folder)
    truth = sc["truth"]
    t0 = time.perf_counter()
    try:
        auto = list(locate(sc["points"], method="robust", segmentation="auto", seed=seed).pins)
    except PinposeError:
        auto = []
    t1 = time.perf_counter()
    try:
        geo = list(locate(sc["points"], method="robust", segmentation="none", seed=seed).pins)
    except PinposeError:
        geo = []
    t2 = time.perf_counter()
    both = merge(auto + geo)
    rec = {"scene": folder.name, "ms_auto": (t1 - t0) * 1e3, "ms_geo": (t2 - t1) * 1e3, "pins": [],
           "phantoms_auto": phantoms(auto, truth), "phantoms_merged": phantoms(both, truth)}
    for tp in truth["pins"]:
        pid = int(tp.get("id", 0))
        if out_of_view(visible_pin_points(sc, pid)):
            continue
        rec["pins"].append({"id": pid, "auto": outcome(auto, tp), "merged": outcome(both, tp)})
    return rec


def summary(records: list[dict]) -> str:
    moves = collections.Counter((p["auto"][0].split(":")[0], p["merged"][0].split(":")[0]) for r in records for p in r["pins"])
    lines = [f"{len(records)} scenes, {sum(len(r['pins']) for r in records)} pins in view"]
    lines += [f"  {a:>8} -> {b:<8} {n}" for (a, b), n in sorted(moves.items())]
    lines.append(f"phantoms: default {sum(len(r['phantoms_auto']) for r in records)}, "
                 f"merged {sum(len(r['phantoms_merged']) for r in records)}")
    if len(records) > 1:  # the first default call loads the network
        lines.append(f"median ms: default {statistics.median(r['ms_auto'] for r in records[1:]):.0f}, "
                     f"whole-cloud search {statistics.median(r['ms_geo'] for r in records):.0f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a pinpose synth split (not the test split)")
    ap.add_argument("--out", required=True, help="JSONL, one record per scene (appended; resumable)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = Path(args.out)
    done = {json.loads(line)["scene"] for line in out.read_text().splitlines()} if out.exists() else set()
    with open(out, "a") as fh:
        for folder in track([f for f in list_scenes(args.data) if f.name not in done], description="scenes"):
            fh.write(json.dumps(run_scene(folder, args.seed)) + "\n")
            fh.flush()
    print(summary([json.loads(line) for line in out.read_text().splitlines()]))


if __name__ == "__main__":
    main()

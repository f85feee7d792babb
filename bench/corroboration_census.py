"""Census of the corroborated-rim rule: every candidate the whole-cloud search scores, and whether
those whose two cues agree are real pins.

    python bench/corroboration_census.py --data /work/data/calib8000 /work/data/dev8500 ... [--shares 0.25,0.2,0.17]

For every scene the robust method's geometry alone runs on the whole cloud (``robust.find_pins``
and ``robust.score_pins``, as the fallback and ``--further-joints`` do: the search that meets the
most non-pins). Each scored candidate, accepted or not, is matched to the nearest true pin. For
each share ``s`` the candidates that ``confidence.corroborated(quality, s)`` calls corroborated
(face rim and side wall both fitted over at least ``s`` of their circles, centres within
``confidence.CORROBORATED_MM``) are counted: how many lie
within 1.5 mm of a true pin (correct), how many do not (wrong), and, of those the rim limits
alone would refuse, how many are correct. Prints a markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True)
    ap.add_argument("--shares", default="0.25,0.2,0.17")
    a = ap.parse_args()

    from rich.progress import track

    from pinpose import confidence, robust
    from pinpose.bench.runner import load_scene
    from pinpose.errors import PinposeError
    from pinpose.options import make_options
    from pinpose.pipeline import Timer

    rows = []
    scenes = [d for root in a.data for d in sorted(Path(root).glob("scene_*"))]
    for d in track(scenes, description="scenes"):
        sc = load_scene(d)
        pts, opts = sc["points"], make_options(method="robust")
        bounds = robust.view_bounds(pts)
        try:
            found, _ = robust.find_pins(pts, opts, Timer(), bounds=bounds)
        except PinposeError:
            continue
        for r in robust.score_pins(found, opts, Timer(), "whole_cloud", bounds):
            dist = min(float(np.linalg.norm(np.subtract(t["center_mm"], r["center_mm"]))) for t in sc["truth"]["pins"])
            rows.append((dist, r["quality"]))
    rim_limit = min(lim.limit for lim in confidence.HARD_LIMITS if lim.key in confidence.RIM_LIMITS)
    print(f"\n{len(rows)} candidates in {len(scenes)} scenes\n")
    print("| share of each circle | both cues agree | within 1.5 mm of a pin | wrong | refused by the rim limits alone (correct) |")
    print("|---|---|---|---|---|")
    for share in (float(x) for x in a.shares.split(",")):
        both = [(dist, q) for dist, q in rows if confidence.corroborated(q, share)]
        limited = [(dist, q) for dist, q in both
                   if min(q.get("face_rim_fraction", 0.0), q.get("rim_fraction", 0.0)) < rim_limit]
        good = sum(dist <= 1.5 for dist, _ in both)
        print(f"| {share:.2f} | {len(both)} | {good} | {len(both) - good} | {len(limited)} ({sum(d <= 1.5 for d, _ in limited)}) |")


if __name__ == "__main__":
    main()

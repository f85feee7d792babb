"""How sure is the network of the pins geometry finds? Every centred pass the pipeline makes (the
segmentation search's looks, ``--further-joints``' confirmations) is logged with further samplings
of the same crop, and the true pin nearest it.

    python bench/look_doubt.py --data /work/data/dev8600 --out looks-8600.jsonl [--samplings 4] [--limit N]

For every scene ``pinpose.locate`` runs as the benchmark runs it (method ``robust``, the shipped
network). Each call of ``pinpose.segment.infer.centred_pass`` is answered as usual; beside it the
same crop is labelled ``--samplings`` more times, each from its own generator (seeds 1000, 1001,
...), with no doubt passes of their own, and one JSON line is written: the scene, the crop's centre
and radius, the share of the face called pin by the pipeline's pass (``share``, after its own doubt
passes when it had any) and by each further sampling (``extra``), the face's point count and the
distance to the nearest true pin (``truth_d``, mm). A look is *on a pin* when ``truth_d`` is under
0.6 of its radius + 5 mm. Stop 33 found the doubt band (``DOUBT_SHARES``) with it (its code then
made one pass a look); the summary printed at the end counts the looks, those whose share is still
in the band (after the doubt passes, with today's code), and those whose share and the majority of
the further samplings disagree about the 0.5 line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a pinpose synth folder (scene_*/ with truth.json)")
    ap.add_argument("--out", type=Path, required=True, help="JSON lines, one per look")
    ap.add_argument("--samplings", type=int, default=4, help="further samplings of each crop")
    ap.add_argument("--limit", type=int, default=0, help="first N scenes only (0: all)")
    args = ap.parse_args()

    from rich.progress import track

    from pinpose import pipeline
    from pinpose.errors import PinposeError
    from pinpose.segment import infer
    from pinpose.segment.data import list_scenes
    from pinpose.synth.dataset import load_scene

    original = infer.centred_pass
    state: dict = {"log": []}

    def logged(model, pts, center_mm, normal, radius_mm, n_points, rng, **kw):
        res = original(model, pts, center_mm, normal, radius_mm, n_points, rng, **kw)
        plain = {k: v for k, v in kw.items() if k not in ("doubt_rng", "doubt_passes")}
        extra = []
        for k in range(args.samplings):
            r2 = original(model, pts, center_mm, normal, radius_mm, n_points, np.random.default_rng(1000 + k),
                          doubt_passes=1, **plain)
            extra.append(None if r2 is None else float(r2[2]))
        pins = state["truth"]["pins"]
        d = [float(np.linalg.norm(np.subtract(p["center_mm"], center_mm))) for p in pins]
        state["log"].append({"scene": state["scene"], "c": [float(x) for x in center_mm], "r": float(radius_mm),
                             "share": None if res is None else float(res[2]), "pts": None if res is None else int(res[3]),
                             "extra": extra, "truth_d": min(d) if d else None})
        return res

    infer.centred_pass = logged
    try:
        scenes = list_scenes(args.data)[: args.limit or None]
    except PinposeError as exc:
        raise SystemExit(str(exc)) from None
    rows = []
    with open(args.out, "w") as f:
        for sc in track(scenes, description="looks"):
            s = load_scene(sc)
            state.update(scene=sc.name, truth=s["truth"], log=[])
            try:
                pipeline.locate(s["points"])
            except Exception:  # noqa: BLE001 (a refusal: the looks made before it still count)
                pass
            for row in state["log"]:
                f.write(json.dumps(row) + "\n")
                rows.append(row)
    lo, hi = infer.DOUBT_SHARES
    doubt = [r for r in rows if r["share"] is not None and lo < r["share"] < hi]
    split = 0
    for r in rows:
        shares = [x for x in [r["share"], *r["extra"]] if x is not None]
        if shares and (shares[0] >= 0.5) != (np.mean(np.asarray(shares) >= 0.5) > 0.5):
            split += 1
    print(f"{len(rows)} looks in {len({r['scene'] for r in rows})} of {len(scenes)} scenes; "
          f"{len(doubt)} still in doubt ({lo}-{hi}); {split} whose answer the further samplings' majority overturns")


if __name__ == "__main__":
    main()

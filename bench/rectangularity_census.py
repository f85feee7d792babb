"""How rectangular are the end faces of accepted poses? A census of ``end_face_rectangularity``
(:func:`pinpose.robust.rectangularity`) over the accepted ``robust`` poses of bench runs.

    python bench/rectangularity_census.py --run RUN_DIR=DATA_DIR [--run ...] [--out census.jsonl]

For every accepted pose of ``RUN_DIR/predictions-robust.jsonl`` (a ``pinpose bench`` output over
the scenes of ``DATA_DIR``), the face is taken from the scene's points as the pose says it lies:
within 1.5 mm of the plane through the pose's centre normal to its axis, within 1.6 radii + 3 mm
of the axis, seen along the axis (an approximation of the pipeline's own face layer, which is fitted
to the face: a tilted face or a neighbour at the face's height can add points). Printed: how many
poses, the percentiles of the figure over the correct ones (within 1.5 mm / 1.5 degrees), the
correct ones above 0.85, and every wrong one; ``--out`` keeps one JSON line per pose. Stop 35 chose
``confidence.RECTANGULAR_SHARE`` (0.9, with ``end_face_extent_ratio`` above 1.15) with it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def face_points(points: np.ndarray, center_mm: np.ndarray, normal: np.ndarray, radius_mm: float) -> np.ndarray:
    """The face's points seen along ``normal``: (N, 2) in the pose's frame (mm)."""
    from pinpose.frame import frame_from_normal

    d = points - center_mm
    uv = d @ frame_from_normal(normal).rotation[:, :2]
    keep = (np.abs(d @ normal) < 1.5) & (np.hypot(uv[:, 0], uv[:, 1]) < 1.6 * radius_mm + 3.0)
    return uv[keep]


def census(run: Path, data: Path) -> list[dict]:
    """One row per accepted ``robust`` pose of ``run`` (its scenes in ``data``)."""
    from rich.progress import track

    from pinpose.bench.metrics import is_success
    from pinpose.robust import rectangularity
    from pinpose.synth.dataset import load_scene

    by_scene: dict[str, list[dict]] = {}
    for line in open(run / "predictions-robust.jsonl"):
        r = json.loads(line)
        if r["status"] == "ok" and r.get("center_mm") is not None:
            by_scene.setdefault(r["scene"], []).append(r)
    rows = []
    for scene, recs in track(sorted(by_scene.items()), description=run.name):
        pts = np.asarray(load_scene(data / scene)["points"], dtype=np.float64)
        pts = pts[np.isfinite(pts).all(axis=1)]
        for r in recs:
            q = r["quality"]
            face = face_points(pts, np.asarray(r["center_mm"]), np.asarray(r["normal"]), 0.5 * (q.get("diameter_mm") or 40.0))
            rect = rectangularity(face) if len(face) >= 20 else None
            rows.append({"run": run.name, "scene": scene, "pin": r["pin_id"], "correct": bool(is_success(r, 1.5, 1.5)),
                         "rectangularity": rect, "extent_ratio": q.get("end_face_extent_ratio"),
                         "face_points": int(len(face)), "conditions": r.get("conditions", [])})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="append", required=True, help="RUN_DIR=DATA_DIR (repeatable)")
    ap.add_argument("--out", type=Path, help="JSON lines, one per pose")
    args = ap.parse_args()
    rows = []
    for spec in args.run:
        run, sep, data = spec.partition("=")
        if not sep or not (Path(run) / "predictions-robust.jsonl").exists() or not Path(data).is_dir():
            raise SystemExit(f"--run {spec!r}: give RUN_DIR=DATA_DIR, a bench output with predictions-robust.jsonl and its synth folder")
        rows += census(Path(run), Path(data))
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    good = [r for r in rows if r["correct"] and r["rectangularity"] is not None]
    x = np.array([r["rectangularity"] for r in good])
    print(f"{len(rows)} accepted poses, {len(good)} correct with a face")
    if len(x):
        print("correct: median %.3f, p90 %.3f, p99 %.3f, max %.3f" % tuple(np.percentile(x, [50, 90, 99, 100])))
    for r in sorted((r for r in good if r["rectangularity"] > 0.85), key=lambda r: -r["rectangularity"]):
        print(f"  correct {r['run']} {r['scene']} pin {r['pin']}: {r['rectangularity']:.3f}, extent {r['extent_ratio']}")
    for r in rows:
        if not r["correct"]:
            print(f"  WRONG {r['run']} {r['scene']} pin {r['pin']}: {r['rectangularity']}, extent {r['extent_ratio']}")


if __name__ == "__main__":
    main()

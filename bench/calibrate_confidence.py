"""Calibrate the robust method's accept/reject threshold on a synthetic calibration split.

Runs ``method=robust`` on every scene of a dataset written by ``pinpose synth`` (a split whose seed
is used neither for training nor for the test set), matches each reported pin to the nearest true
pin, and sweeps the confidence threshold: for each, how many accepted poses are wrong (outside
1.5 mm on any axis or 1.5° of attitude) and how many correct poses are rejected.

Run: ``.venv/bin/python bench/calibrate_confidence.py --data /work/data/calib8000 [--segmentation auto]
[--out results/calibration.jsonl]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import track
from rich.table import Table

import pinpose
from pinpose.frame import euler_zyx_deg, frame_from_normal


def scene_dirs(data: Path) -> list[Path]:
    return sorted(p.parent for p in data.glob("*/truth.json"))


def attitude_error_deg(normal, true_normal) -> float:
    """Largest per-axis difference (roll, pitch, yaw; wrapped) of the paper's frames of two normals."""
    a = euler_zyx_deg(frame_from_normal(normal).rotation)
    b = euler_zyx_deg(frame_from_normal(true_normal).rotation)
    return max(abs((a[k] - b[k] + 180) % 360 - 180) for k in a)


def evaluate(scene: Path, segmentation: str, seed: int) -> list[dict]:
    truth = json.loads((scene / "truth.json").read_text())
    points = pinpose.load_cloud(scene / "cloud.ply").points
    if segmentation == "none":
        points = points[np.load(scene / "labels.npy") > 0]
    rows = []
    try:
        result = pinpose.locate(points, method="robust", segmentation=segmentation, seed=seed)
    except pinpose.PinposeError as exc:
        return [{"scene": scene.name, "conditions": truth["conditions"], "status": exc.code, "wrong": None}]
    for p in result.pins:
        t = min(truth["pins"], key=lambda q: np.linalg.norm(np.subtract(p.center_mm, q["center_mm"])))
        pos = float(np.abs(np.subtract(p.center_mm, t["center_mm"])).max())
        att = attitude_error_deg(p.normal, t["normal"])
        rows.append({"scene": scene.name, "conditions": truth["conditions"], "status": p.status, "reason": p.reason,
                     "confidence": p.confidence, "pos_err_mm": pos, "att_err_deg": att,
                     "wrong": bool(pos > 1.5 or att > 1.5), "quality": p.quality})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--segmentation", default="none", choices=["none", "auto"])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = []
    for scene in track(scene_dirs(args.data), description="robust on the calibration split"):
        rows += evaluate(scene, args.segmentation, args.seed)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    pins = [r for r in rows if r.get("confidence") is not None]
    conf = np.array([r["confidence"] for r in pins])
    wrong = np.array([r["wrong"] for r in pins])
    table = Table(title=f"confidence threshold sweep, {len(pins)} pins ({int(wrong.sum())} wrong), segmentation {args.segmentation}")
    for c in ("threshold", "accepted", "wrong accepted", "wrong rate", "correct rejected"):
        table.add_column(c, justify="right")
    for thr in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        acc = conf >= thr
        wa = int((acc & wrong).sum())
        table.add_row(f"{thr:.1f}", str(int(acc.sum())), str(wa), f"{wa / max(acc.sum(), 1):.3%}",
                      f"{int((~acc & ~wrong).sum())} / {int((~wrong).sum())}")
    Console().print(table)
    for r in pins:
        if r["wrong"] and r["confidence"] >= 0.5:
            Console().print(f"[red]wrong but accepted[/] {r['scene']} {r['conditions']} pos {r['pos_err_mm']:.2f} mm "
                            f"att {r['att_err_deg']:.2f}° conf {r['confidence']:.2f}")


if __name__ == "__main__":
    main()

"""Evidence that fine-tuning on a user's own scans helps (issue 8).

"The user's scans" are scenes from a camera and a pin family that no training split uses
(``pinpose synth --camera user-3mp --family light``: a 3 MP camera with its projector at 45°,
pins of 24–40 mm in 10–18 mm plates). Every step goes through the commands a user runs:

1. ``pinpose synth`` makes ``--n`` scenes (seed ``--seed``, never used elsewhere);
2. each scene's labels are written as a CloudCompare-style PLY (x, y, z + a float
   ``scalar_label`` with *their* values: 7 background, 2 plate, 3 pin) and brought in with
   ``pinpose label import SCAN --labels FILE --map 3:pin,2:plate,7:background --truth truth.json``;
   the first half goes to ``user_ft`` (fine-tuning), the second to ``user_ho`` (held out);
3. before: ``pinpose evaluate-seg`` and ``pinpose bench --segmentation auto`` on ``user_ho``
   (and ``evaluate-seg`` on the first ``--synthetic-check`` scenes of the synthetic test split,
   to see whether fine-tuning made the model forget) with the starting weights;
4. ``pinpose train --init START --data user_ft --mix synth=0.5 --val-fraction 0.2 --p-background 0.25`` (the
   validation part comes out of ``user_ft``; ``user_ho`` is never seen);
5. after: the same evaluations with the fine-tuned weights.

Writes ``OUT/evidence.json`` and ``OUT/evidence.md`` (a before/after table).

    python bench/finetune_evidence.py --out /work/data/finetune --n 40 --epochs 30
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: Their label values (as a user's CloudCompare project might have them) for our 0/1/2.
THEIR_VALUES = {0: 7.0, 1: 2.0, 2: 3.0}


def run(cmd: list[str], log: Path) -> str:
    """Run a pinpose command, tee its stderr to ``log``; stop the script on failure."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    with open(log, "a") as fh:
        fh.write(f"$ {' '.join(cmd)}\n{p.stderr}\n[{time.perf_counter() - t0:.1f} s, rc {p.returncode}]\n")
    if p.returncode != 0:
        sys.exit(f"failed ({p.returncode}): {' '.join(cmd)}\n{p.stderr[-2000:]}")
    return p.stdout


def pinpose(*args: str) -> list[str]:
    return [sys.executable, "-m", "pinpose", *args]


def export_cloudcompare(scene: Path, out_ply: Path) -> None:
    """The scene's labels as a CloudCompare PLY export: x, y, z float32 and a float scalar field."""
    from plyfile import PlyData, PlyElement

    v = PlyData.read(str(scene / "cloud.ply"))["vertex"]
    lab = np.load(scene / "labels.npy")
    their = np.vectorize(THEIR_VALUES.get)(lab).astype(np.float32)
    arr = np.empty(len(lab), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("scalar_label", "f4")])
    arr["x"], arr["y"], arr["z"], arr["scalar_label"] = v["x"], v["y"], v["z"], their
    order = np.random.default_rng(0).permutation(len(arr))  # an export need not keep the scan's order
    PlyData([PlyElement.describe(arr[order], "vertex")], text=False).write(str(out_ply))


def evaluate(tag: str, weights: str, out: Path, ho: Path, synth_test: Path | None, n_synth: int, log: Path) -> dict:
    res = {}
    seg = json.loads(run(pinpose("evaluate-seg", "--data", str(ho), "--weights", weights, "--json"), log).strip().splitlines()[-1])
    res["held_out_seg"] = {k: seg[k] for k in ("miou", "oa", "iou", "scenes")}
    bdir = out / f"bench-{tag}"
    run(pinpose("bench", "--data", str(ho), "--methods", "robust,paper", "--segmentation", "auto",
                "--weights", weights, "--out", str(bdir), "--no-progress"), log)
    summ = json.loads((bdir / "summary.json").read_text())["overall"]
    res["held_out_e2e"] = {
        m: {"n": s["n"], "success_1.5": s["success"]["1.5/1.5"]["rate"], "success_0.5": s["success"]["0.5/0.5"]["rate"],
            "failures": s.get("failure_codes", {})}
        for m, s in summ.items()
    }
    if synth_test is not None and n_synth:
        seg = json.loads(run(pinpose("evaluate-seg", "--data", str(synth_test), "--weights", weights, "--limit", str(n_synth),
                                     "--json"), log).strip().splitlines()[-1])
        res["synthetic_test_seg"] = {k: seg[k] for k in ("miou", "oa", "iou", "scenes")}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--n", type=int, default=40, help="user scans in all (half fine-tune, half held out)")
    ap.add_argument("--seed", type=int, default=31000)
    ap.add_argument("--camera", default="user-3mp")
    ap.add_argument("--family", default="light")
    ap.add_argument("--init", default=str(HERE.parent / "pinpose" / "segment" / "weights" / "pinpose-seg.safetensors"))
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--mix", default="synth=0.5")
    ap.add_argument("--p-background", type=float, default=0.25, help="pinpose train --p-background (docs/fine-tuning.md)")
    ap.add_argument("--synth-test", type=Path, default=Path("/work/data/seg_test"))
    ap.add_argument("--synthetic-check", type=int, default=20, help="synthetic test scenes re-scored before/after")
    a = ap.parse_args()
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "commands.log"
    raw, ft, ho = out / "user_raw", out / "user_ft", out / "user_ho"
    if not (raw / "manifest.json").exists():
        run(pinpose("synth", "--out", str(raw), "--n", str(a.n), "--seed", str(a.seed), "--camera", a.camera,
                    "--family", a.family), log)
    scenes = sorted(p for p in raw.iterdir() if (p / "truth.json").exists())
    half = len(scenes) // 2
    for k, sc in enumerate(scenes):
        dest = ft if k < half else ho
        if (dest / sc.name / "truth.json").exists():
            continue
        cc = out / "cloudcompare" / f"{sc.name}.ply"
        cc.parent.mkdir(exist_ok=True)
        export_cloudcompare(sc, cc)
        run(pinpose("label", "import", str(sc / "cloud.ply"), "--labels", str(cc), "--map", "3:pin,2:plate,7:background",
                    "--truth", str(sc / "truth.json"), "--name", sc.name, "--out", str(dest), "--no-render"), log)
    synth_test = a.synth_test if a.synth_test and a.synth_test.exists() else None
    before = evaluate("before", a.init, out, ho, synth_test, a.synthetic_check, log)
    w = out / "finetuned.safetensors"
    run(pinpose("train", "--init", a.init, "--data", str(ft), "--out", str(w), "--epochs", str(a.epochs), "--lr", str(a.lr),
                "--lr-step", str(max(1, a.epochs // 3)), "--lr-gamma", "0.5", "--mix", a.mix, "--val-fraction", "0.2",
                "--seed", "0", "--p-background", str(a.p_background), "--no-progress"), log)
    report = json.loads(w.with_suffix(".report.json").read_text())
    after = evaluate("after", str(w), out, ho, synth_test, a.synthetic_check, log)
    ev = {"scans": len(scenes), "fine_tune": half, "held_out": len(scenes) - half, "camera": a.camera, "family": a.family,
          "seed": a.seed, "epochs": a.epochs, "lr": a.lr, "mix": a.mix, "p_background": a.p_background, "init": a.init,
          "train_report": {k: report[k] for k in ("init_val", "best_val", "best_epoch", "val_miou_change")},
          "validation_scans": [Path(s).name for s in report["val_scenes"]], "before": before, "after": after}
    (out / "evidence.json").write_text(json.dumps(ev, indent=2))
    rows = ["| | before (shipped) | after (fine-tuned) |", "|---|---|---|"]

    def pct(x):
        return "–" if x is None else f"{100 * x:.1f} %"

    rows.append(f"| held-out user scans: mIoU ({before['held_out_seg']['scenes']} scans) | {pct(before['held_out_seg']['miou'])} | "
                f"{pct(after['held_out_seg']['miou'])} |")
    rows.append("| held-out: IoU background / plate / pin | "
                + " | ".join(" / ".join(f"{100 * v:.1f}" for v in r["held_out_seg"]["iou"]) for r in (before, after)) + " |")
    for m in before["held_out_e2e"]:
        b, f = before["held_out_e2e"][m], after["held_out_e2e"][m]
        rows.append(f"| held-out: `{m}` success 1.5 mm/1.5° ({b['n']} pins) | {pct(b['success_1.5'])} | {pct(f['success_1.5'])} |")
        rows.append(f"| held-out: `{m}` success 0.5 mm/0.5° | {pct(b['success_0.5'])} | {pct(f['success_0.5'])} |")
    if "synthetic_test_seg" in before:
        rows.append(f"| synthetic test split, first {before['synthetic_test_seg']['scenes']} scenes: mIoU | "
                    f"{pct(before['synthetic_test_seg']['miou'])} | {pct(after['synthetic_test_seg']['miou'])} |")
    tr = ev["train_report"]
    md = "\n".join(rows) + (f"\n\nValidation (view-level mIoU on {len(ev['validation_scans'])} of the fine-tuning scans): "
                            f"{pct(tr['init_val']['miou'])} → {pct(tr['best_val']['miou'])} (best epoch {tr['best_epoch']}).\n")
    (out / "evidence.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()

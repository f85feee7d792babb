"""Oracle table: the paper pipeline on the true labels, per condition tag (success at 1.5 mm / 1.5°, MAE).

    .venv/bin/python bench/synth_oracle.py [--n 10] [--camera PRESET] [--method paper]
"""

from __future__ import annotations

import argparse

import numpy as np

from pinpose.synth import TAGS, make_scene
from pinpose.synth.dataset import scene_seed
from pinpose.synth.oracle import oracle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--camera", default=None)
    ap.add_argument("--method", default="paper")
    a = ap.parse_args()
    print(f"| condition | scenes | success (≤1.5 mm & ≤1.5°) | centre MAE mm | centre median mm | normal MAE deg | failures |")
    print("|---|---|---|---|---|---|---|")
    for ci, tag in enumerate(("clean",) + TAGS):
        ce, ne, fails = [], [], 0
        for i in range(a.n):
            s = make_scene(scene_seed(a.seed, ci * 1000 + i), conditions=[] if tag == "clean" else [tag],
                           camera=a.camera, nthreads=1)
            r = oracle(s.points, s.labels, s.instances, s.truth, method=a.method)
            if not r["ok"]:
                fails += 1
                continue
            ce.append(r["center_err_mm"])
            ne.append(r["normal_err_deg"])
        ce, ne = np.array(ce), np.array(ne)
        ok = int(((ce <= 1.5) & (ne <= 1.5)).sum())
        print(f"| {tag} | {a.n} | {ok}/{a.n} | {ce.mean():.2f} | {np.median(ce):.2f} | {ne.mean():.3f} | {fails} |", flush=True)


if __name__ == "__main__":
    main()

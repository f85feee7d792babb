"""Picture: a scene's true labels, the network's, and the network's after the plate refinement.

    python bench/plot_refine.py --data /work/data/seg_val --scenes scene_0000,scene_0008 --out docs/pictures/refine_labels.png

Top view of the 2 mm pool (camera x right, y up); grey background, blue plate, red pin.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--scenes", required=True, help="comma-separated scene names")
    ap.add_argument("--out", required=True)
    ap.add_argument("--weights", default=None)
    a = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pinpose.segment import data as D
    from pinpose.segment.infer import get_model, segment
    from pinpose.segment.metrics import confusion, scores
    from pinpose.segment.refine import refine_labels

    model = get_model(a.weights)[0]
    names = a.scenes.split(",")
    fig, axs = plt.subplots(len(names), 3, figsize=(15, 4.6 * len(names)), squeeze=False)
    colours = np.array([[0.75, 0.75, 0.75], [0.2, 0.4, 0.9], [0.9, 0.2, 0.2]])
    for row, name in zip(axs, names):
        sc = D.load_scene(Path(a.data) / name)
        raw = segment(sc.points, model=model, refine=False)
        fine, inv = D.voxel_downsample(sc.points, 2.0, return_inverse=True)
        pool = sc.points[fine]
        ref = refine_labels(pool, raw[fine])
        for ax, lab, full, title in zip(row, (sc.labels[fine], raw[fine], ref), (sc.labels, raw, ref[inv]),
                                        ("truth", "network", "network + refinement")):
            miou = np.nanmean(scores(confusion(sc.labels, full))["iou"])
            ax.scatter(pool[:, 0], -pool[:, 1], s=0.2, c=colours[lab], linewidths=0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}: {title}" + ("" if title == "truth" else f" (mIoU {100 * miou:.1f} %)"), fontsize=10)
    fig.savefig(a.out, dpi=70, bbox_inches="tight")
    print(a.out)


if __name__ == "__main__":
    main()

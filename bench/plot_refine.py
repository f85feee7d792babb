"""Picture: a scene's true labels, the network's, and the network's after the plate refinement.

    python bench/plot_refine.py --data /work/data/seg_val --scenes scene_0000,scene_0008 --out docs/pictures/refine_labels.png

With ``--compare-search`` the columns are the true labels and the segmentation's refined labels
without and with its search by geometry (``segment(search=False)`` / ``segment(search=True)``).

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
    ap.add_argument("--compare-search", action="store_true", help="columns: truth, without the search, with it")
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
        fine, inv = D.voxel_downsample(sc.points, 2.0, return_inverse=True)
        pool = sc.points[fine]
        if a.compare_search:
            off = segment(sc.points, model=model, search=False)
            on = segment(sc.points, model=model, search=True)
            cols = ((sc.labels[fine], sc.labels, "truth"), (off[fine], off, "without the search"),
                    (on[fine], on, "with the search by geometry"))
        else:
            raw = segment(sc.points, model=model, refine=False, search=False)
            ref = refine_labels(pool, raw[fine])
            cols = ((sc.labels[fine], sc.labels, "truth"), (raw[fine], raw, "network"),
                    (ref, ref[inv], "network + refinement"))
        for ax, (lab, full, title) in zip(row, cols):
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

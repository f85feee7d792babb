"""Segmentation metrics: the paper's Table 2 (mIoU, OA, class-average accuracy and IoU).

Everything is computed from a confusion matrix accumulated over points (``conf[true, pred]``).

* ``iou[c] = TP / (TP + FP + FN)``; ``acc[c] = TP / (TP + FN)`` (recall of class c).
* ``oa`` (overall accuracy) = correct points / all points.
* ``class_avg_acc`` = mean of ``acc`` over classes present in the truth.
* ``class_avg_iou`` = mean of ``iou`` over classes present in the truth or the prediction.
* ``miou`` (mean IoU over *scenes*): for each scene the mean IoU over the classes present
  in its truth or prediction, averaged over scenes. The paper prints the two IoU figures
  separately; with one confusion matrix over all points they would be the same number.

Classes: 0 background, 1 lug plate, 2 pin. The paper's binary target (joint vs rest) is
``binary=True``: classes 1 and 2 merged.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .model import CLASS_NAMES


def confusion(truth: np.ndarray, pred: np.ndarray, num_classes: int = 3) -> np.ndarray:
    t = np.asarray(truth, dtype=np.int64).reshape(-1)
    p = np.asarray(pred, dtype=np.int64).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"{len(t)} true labels vs {len(p)} predicted")
    return np.bincount(t * num_classes + p, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def scores(conf: np.ndarray) -> dict:
    """Per-class IoU / accuracy and the pooled figures of one confusion matrix."""
    conf = np.asarray(conf, dtype=np.float64)
    tp = np.diag(conf)
    t = conf.sum(1)
    p = conf.sum(0)
    union = t + p - tp
    present_t = t > 0
    present = union > 0
    iou = np.where(present, tp / np.maximum(union, 1), np.nan)
    acc = np.where(present_t, tp / np.maximum(t, 1), np.nan)
    total = conf.sum()
    return {
        "oa": float(tp.sum() / total) if total else float("nan"),
        "class_avg_acc": float(np.nanmean(acc)) if present_t.any() else float("nan"),
        "class_avg_iou": float(np.nanmean(iou)) if present.any() else float("nan"),
        "iou": iou.tolist(),
        "acc": acc.tolist(),
        "points": int(total),
    }


def binary(conf: np.ndarray) -> np.ndarray:
    """3-class confusion -> 2-class (background vs plate+pin)."""
    m = np.array([[1, 0, 0], [0, 1, 1]], dtype=conf.dtype)
    return m @ conf @ m.T


class SegMeter:
    """Accumulates confusion matrices per scene and per condition tag."""

    def __init__(self, num_classes: int = 3):
        self.k = num_classes
        self.total = np.zeros((num_classes, num_classes), np.int64)
        self.by_tag: dict[str, np.ndarray] = defaultdict(lambda: np.zeros((self.k, self.k), np.int64))
        self.scene_miou: list[float] = []
        self.scene_miou_by_tag: dict[str, list[float]] = defaultdict(list)

    def add(self, truth, pred, conditions=()) -> np.ndarray:
        c = confusion(truth, pred, self.k)
        self.total += c
        m = scores(c)["class_avg_iou"]
        self.scene_miou.append(m)
        tags = list(conditions) or ["clean"]  # a scene without tags is a clean one
        for tag in tags:
            self.by_tag[tag] += c
            self.scene_miou_by_tag[tag].append(m)
        return c

    @staticmethod
    def _summary(conf, mious) -> dict:
        s = scores(conf)
        s["miou"] = float(np.nanmean(mious)) if len(mious) else float("nan")
        s["scenes"] = len(mious)
        s["binary_iou"] = scores(binary(conf))["iou"]
        return s

    def summary(self) -> dict:
        out = self._summary(self.total, self.scene_miou)
        out["classes"] = list(CLASS_NAMES[: self.k])
        out["by_condition"] = {
            t: self._summary(c, self.scene_miou_by_tag[t]) for t, c in sorted(self.by_tag.items())
        }
        return out


def format_table(summary: dict) -> str:
    """A plain-text table (percent) of a :meth:`SegMeter.summary`."""
    names = summary.get("classes", list(CLASS_NAMES))
    head = ["group", "scenes", "mIoU", "OA", "cls-acc", "cls-IoU"] + [f"IoU {n}" for n in names]
    rows = [["all", *_row(summary, len(names))]]
    for tag, s in summary.get("by_condition", {}).items():
        rows.append([tag, *_row(s, len(names))])
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    fmt = lambda r: "  ".join(str(x).rjust(w) if i else str(x).ljust(w) for i, (x, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths]), *map(fmt, rows)])


def _row(s: dict, k: int) -> list[str]:
    pct = lambda x: "-" if x is None or x != x else f"{100 * x:.2f}"  # noqa: E731
    return [str(s["scenes"]), pct(s["miou"]), pct(s["oa"]), pct(s["class_avg_acc"]), pct(s["class_avg_iou"])] + [
        pct(s["iou"][c]) for c in range(k)
    ]

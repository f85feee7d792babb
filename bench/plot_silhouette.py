"""Picture of the face rim's silhouette bias: the centre's error along the camera's direction.

    python bench/plot_silhouette.py OLD_RUN=NEW_RUN [OLD_RUN=NEW_RUN ...] --out docs/pictures/silhouette.png

Each pair is two ``pinpose bench`` runs of the same scenes with method ``robust`` (before and
after a change). For every pin both accepted within 1.5 mm / 1.5°, the centre's error is split
into its part along the camera's direction in the plate plane (positive: the centre found lies
toward the camera from the truth) and across it; seen at an angle, the far half of an end face's
rim is a silhouette whose last returns fall short of the rim, and a plain circle fit comes out
toward the camera. The figure shows that part against the view angle (the angle between the line
of sight to the centre and the plate normal) for both runs, and the script prints its median per
band of view angles.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pinpose.bench.metrics import is_success  # noqa: E402
from pinpose.bench.runner import read_predictions  # noqa: E402


def along_camera(record: dict) -> tuple[float, float, float]:
    """(error toward the camera in the plate plane, error across it, view angle) of one record, mm and deg."""
    c = np.asarray(record["center_mm"], float)
    n = np.asarray(record["normal"], float)
    n /= np.linalg.norm(n)
    e = np.array([record["errors"][k] for k in "XYZ"], float)  # found minus truth
    sight = -c / np.linalg.norm(c)  # from the centre to the camera (at the origin)
    t = sight - (sight @ n) * n
    view = float(np.degrees(np.arccos(min(abs(sight @ n), 1.0))))
    if np.linalg.norm(t) < 1e-9:
        return 0.0, float(np.linalg.norm(e - (e @ n) * n)), view
    t /= np.linalg.norm(t)
    e_in = e - (e @ n) * n
    return float(e_in @ t), float(np.linalg.norm(e_in - (e_in @ t) * t)), view


def robust_records(run: Path) -> dict:
    """A finished run's robust records by (scene, pin id) (:func:`pinpose.bench.runner.read_predictions`)."""
    return {(r["scene"], r.get("pin_id")): r for r in read_predictions(run)[1]["robust"]}


def pairs(old: Path, new: Path) -> list[tuple[tuple, tuple]]:
    """The along/across/view triples of the pins both runs accepted correct, old and new."""
    a, b = robust_records(old), robust_records(new)
    out = []
    for k, ra in a.items():
        rb = b.get(k)
        if rb is None or not all(r["status"] == "ok" and r.get("errors") and is_success(r, 1.5, 1.5) for r in (ra, rb)):
            continue
        out.append((along_camera(ra), along_camera(rb)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", metavar="OLD=NEW", help="two run folders of the same scenes")
    ap.add_argument("--out", type=Path, required=True, help="the picture (.png)")
    ap.add_argument("--title", default="")
    args = ap.parse_args(argv)
    rows = []
    for p in args.pairs:
        old, sep, new = p.partition("=")
        if not sep:
            print(f"error: {p!r} is not OLD=NEW", file=sys.stderr)
            return 1
        for run in (old, new):
            info = Path(run) / "run.json"
            if not info.is_file() or "robust" not in json.loads(info.read_text()).get("methods", []):
                print(f"error: {run} is no finished `pinpose bench` run of robust (run.json, predictions-robust.jsonl)",
                      file=sys.stderr)
                return 1
        rows += pairs(Path(old), Path(new))
    if not rows:
        print("error: no pin was accepted correct by both runs", file=sys.stderr)
        return 1
    a = np.array([r[0] for r in rows])
    b = np.array([r[1] for r in rows])
    print(f"{len(rows)} pins accepted within 1.5 mm / 1.5 deg by both runs")
    print("| view angle | pins | along the camera, median mm (before / after) | |along|, median mm | across, median mm |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0, 10), (10, 20), (20, 30), (30, 90)):
        m = (a[:, 2] >= lo) & (a[:, 2] < hi)
        if m.any():
            print(f"| {lo}-{hi} deg | {m.sum()} | {np.median(a[m, 0]):+.3f} / {np.median(b[m, 0]):+.3f} | "
                  f"{np.median(np.abs(a[m, 0])):.3f} / {np.median(np.abs(b[m, 0])):.3f} | "
                  f"{np.median(a[m, 1]):.3f} / {np.median(b[m, 1]):.3f} |")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, d, name in ((axes[0], a, "before"), (axes[1], b, "after")):
        ax.scatter(d[:, 2], d[:, 0], s=5, alpha=0.4, color="tab:blue" if name == "before" else "tab:green")
        ax.axhline(0, color="k", lw=0.8)
        edges = np.arange(0, 50, 5)
        mids, meds = [], []
        for lo in edges:
            m = (d[:, 2] >= lo) & (d[:, 2] < lo + 5)
            if m.sum() >= 10:
                mids.append(lo + 2.5)
                meds.append(np.median(d[m, 0]))
        ax.plot(mids, meds, "r-o", ms=4, label="median per 5 deg")
        ax.set_xlabel("view angle (deg): line of sight vs plate normal")
        ax.set_title(f"{name}: median {np.median(d[:, 0]):+.3f} mm, |.| {np.median(np.abs(d[:, 0])):.3f} mm")
        ax.set_ylim(-1.0, 1.0)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left")
    axes[0].set_ylabel("centre error toward the camera, in the plate plane (mm)")
    fig.suptitle(args.title or f"face rim centre error along the camera's direction ({len(rows)} pins)")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.stem + ".partial" + args.out.suffix)
    fig.savefig(tmp, dpi=110)
    tmp.replace(args.out)
    print(f"picture -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

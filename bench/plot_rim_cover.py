"""Picture of `robust`'s rim on greased pins: the rim samples it keeps and those it drops as covered.

    python bench/plot_rim_cover.py --data DIR --scenes 8,42 --out docs/pictures/rim_cover.png

For each scene (with the shipped network, as `pinpose bench --segmentation auto` runs it), the
measurement of the accepted pin nearest the truth's first pin is drawn in its pin frame: the end
face's layer (grey), its rim samples kept (green) and dropped (orange: something higher than the
face at them; blue: a lower surface inward of them in a gap of the face; magenta: cut off from
the face by a gap), the face circle fitted on the kept ones (red, dashed) and the true pin
(black; its face circle, less the chamfer, dotted).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pinpose import centre, robust  # noqa: E402
from pinpose.bench.runner import load_scene  # noqa: E402
from pinpose.pipeline import locate  # noqa: E402


def measure(folder: Path) -> dict:
    """Run the pipeline on one scene and keep what measure_pin saw for the pin nearest the truth's."""
    scene = load_scene(folder)
    truth = scene["truth"]["pins"][0]
    calls, state = [], {}
    orig_measure, orig_cover, orig_fit = robust.measure_pin, robust.rim_cover_tests, centre.fit_circle

    def cover(rim, face_uv, *args):
        above, below, detached = out = orig_cover(rim, face_uv, *args)
        state.update(rim=rim, face=face_uv, covered=above | below | detached, above=above, below=below,
                     detached=detached)
        return out

    def fit(xy, *a, **k):
        r = orig_fit(xy, *a, **k)
        state.setdefault("fits", []).append(r)
        return r

    def spy(pts, pl, *a, **k):
        state.clear()
        r = orig_measure(pts, pl, *a, **k)
        calls.append((pl, r, dict(state)))
        return r

    robust.measure_pin, robust.rim_cover_tests, centre.fit_circle = spy, cover, fit
    try:
        res = locate(scene["points"], method="robust", segmentation="auto", seed=0)
    finally:
        robust.measure_pin, robust.rim_cover_tests, centre.fit_circle = orig_measure, orig_cover, orig_fit
    t = np.asarray(truth["center_mm"])
    pose = min(res.pins, key=lambda p: np.linalg.norm(np.subtract(p.center_mm, t)))
    pl, r, st = min(calls, key=lambda c: np.linalg.norm(c[1]["center_mm"] - np.asarray(pose.center_mm)))
    _, _, rot = robust.pin_coordinates(np.zeros((1, 3)), pl.point, r["end_face_normal"])
    return {"pose": pose, "state": st, "truth": truth,
            "truth_uv": (t - pl.point) @ rot[:, :2], "name": folder.name,
            "error_mm": float(np.linalg.norm(np.subtract(pose.center_mm, t)))}


def draw(ax, m: dict) -> None:
    st, tr = m["state"], m["truth"]
    ax.scatter(*st["face"].T, s=0.2, c="0.75", rasterized=True)
    rim = st["rim"]
    keep = ~st["covered"]
    ax.scatter(*rim[keep].T, s=9, c="tab:green", label="rim samples kept")
    for key, colour, text in (("above", "tab:orange", "dropped: grease on them"),
                              ("below", "tab:blue", "dropped: a lower surface inside them"),
                              ("detached", "tab:purple", "dropped: cut off by a gap")):
        sel = st[key] & st["covered"]
        if sel.any():
            ax.scatter(*rim[sel].T, s=14, c=colour, marker="x", label=text)
    face_fit = (st.get("fits") or [None])[0]
    if face_fit is not None:
        ax.add_patch(plt.Circle(face_fit["centre"], face_fit["radius"], fill=False, ls="--", color="tab:red",
                                label="face circle fitted"))
    c, r = m["truth_uv"], tr["diameter_mm"] / 2
    ax.add_patch(plt.Circle(c, r, fill=False, color="k", label="true pin"))
    ax.add_patch(plt.Circle(c, r - tr["chamfer_mm"], fill=False, color="k", ls=":", label="true face (less the chamfer)"))
    ax.plot(*c, "k+", ms=10)
    ax.set_xlim(c[0] - 1.6 * r, c[0] + 1.6 * r)
    ax.set_ylim(c[1] - 1.6 * r, c[1] + 1.6 * r)
    ax.set_aspect("equal")
    q = m["pose"].quality
    status = m["pose"].status + (f" {m['pose'].reason}" if m["pose"].reason else "")
    short = q.get("rim_short_share")
    ax.set_title(f"{m['name']}: {status}, {m['error_mm']:.2f} mm from the truth\n"
                 f"rim covered {q['rim_covered']:.0%}, rim seen {q['face_rim_fraction']:.0%}"
                 + (f", face short of the circle {short:.0%}" if short is not None else ""), fontsize=9)
    ax.set_xlabel("pin frame u (mm)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--scenes", required=True, help="scene numbers, comma-separated")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    ms = [measure(a.data / f"scene_{int(s):04d}") for s in a.scenes.split(",")]
    fig, axes = plt.subplots(1, len(ms), figsize=(5.2 * len(ms), 5.4), squeeze=False)
    for ax, m in zip(axes[0], ms):
        draw(ax, m)
    axes[0][0].set_ylabel("pin frame v (mm)")
    axes[0][0].legend(loc="lower left", fontsize=7, framealpha=0.9)
    fig.suptitle("robust on greased small pins: rim samples that grease covers are dropped before the circle fit", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    tmp = a.out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=90)
    tmp.replace(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
